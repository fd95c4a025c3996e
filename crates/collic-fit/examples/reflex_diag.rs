//! Diagnosis of reflex population fits (issue 12): where does the
//! truth's basin lie on the smoothed search-step cost and on the exact
//! fine-step cost, compared with what the default fit found, and did the
//! swarm ever sample it?
//!
//! ```text
//! cargo run --release -p collic-fit --example reflex_diag -- 3,14 [--width 3e-3] [--fine] [--at STIM,THRESHOLD,TAU]
//! ```
//!
//! (`--fine`: the smoothed law at the fine step instead of the search step.)
//!
//! For each subject: the exact fine cost and the smoothed search cost at
//! the truth and at the fit; the swarm history's best smoothed cost, its
//! point nearest the truth (largest relative parameter error) and how many
//! points lay within 10 % of the truth in every parameter; each
//! multi-start result (smoothed cost, exact fine cost); and the smoothed
//! law's local minimum next to the truth (a simplex on the smoothed
//! search-step cost started at the truth) with its exact fine cost.

use collic_control::ControllerKind;
use collic_fit::calibrate::population::{Population, PopulationOptions};
use collic_fit::calibrate::{calibrate, CalibrationOptions, Evaluator, Fidelity, REFLEX_SMOOTHING};
use collic_fit::optim::{nelder_mead, BatchCost};
use collic_fit::Metric;
use std::time::Instant;

type Result<T> = std::result::Result<T, Box<dyn std::error::Error>>;

fn rel(x: &[f64], t: &[f64]) -> f64 {
    x.iter()
        .zip(t)
        .map(|(a, b)| (a / b - 1.0).abs())
        .fold(0.0, f64::max)
}

fn fmt(x: &[f64]) -> String {
    x.iter()
        .map(|v| format!("{v:.4}"))
        .collect::<Vec<_>>()
        .join(" ")
}

fn main() -> Result<()> {
    let a: Vec<String> = std::env::args().skip(1).collect();
    let only: Vec<usize> = a
        .first()
        .ok_or("usage: reflex_diag SUBJECTS [--width W]")?
        .split(',')
        .map(|s| s.trim().parse())
        .collect::<std::result::Result<_, _>>()?;
    let width: f64 = a
        .iter()
        .position(|s| s == "--width")
        .and_then(|i| a.get(i + 1))
        .map(|s| s.parse())
        .transpose()?
        .unwrap_or(REFLEX_SMOOTHING);
    let at: Option<Vec<f64>> = a
        .iter()
        .position(|s| s == "--at")
        .and_then(|i| a.get(i + 1))
        .map(|s| s.split(',').map(|x| x.trim().parse()).collect())
        .transpose()?;
    let mut popts = PopulationOptions::new(ControllerKind::Reflex);
    popts.only = Some(only.clone());
    let pop = Population::new(popts)?;
    for i in only {
        let (problem, truth) = pop.problem(i)?;
        let fidelity = if a.iter().any(|s| s == "--fine") {
            Fidelity::Fine
        } else {
            Fidelity::Search
        };
        let evs = Evaluator::new(&problem, fidelity, None).with_smoothing(width);
        let evf = Evaluator::new(&problem, Fidelity::Fine, None);
        let c = |e: &Evaluator<'_>, x: &[f64]| e.costs(&[x.to_vec()])[0].unwrap_or(f64::NAN);
        let floor = c(&evf, &truth);
        let s_truth = c(&evs, &truth);
        if let Some(at) = &at {
            // no fit: the costs at a given point and the smoothed minima
            // next to it and next to the truth
            let b = problem.bounds();
            for (name, x0) in [("point", at.clone()), ("truth", truth.clone())] {
                let c0 = c(&evs, &x0);
                let steps: Vec<f64> = (0..x0.len())
                    .map(|j| 0.05 * (x0[j] - b.lo()[j]) / b.width(j))
                    .collect();
                let r = nelder_mead(
                    &evs,
                    b,
                    &x0,
                    c0,
                    &steps,
                    1e-4,
                    150,
                    f64::NEG_INFINITY,
                    Instant::now(),
                );
                println!(
                    "subject {i} {name} [{}]: smoothed (w {width:e}) {c0:.4}, exact fine {:.4}; smoothed minimum next to it [{}] (max rel err to truth {:.1} %) smoothed {:.4} exact fine {:.4}",
                    fmt(&x0), c(&evf, &x0), fmt(&r.best), 100.0 * rel(&r.best, &truth), r.best_cost, c(&evf, &r.best)
                );
            }
            continue;
        }
        let opts = CalibrationOptions::for_controller(ControllerKind::Reflex, Metric::Mse);
        let fit = calibrate(&problem, &opts, None, None)?;
        let xf: Vec<f64> = fit.fitted.iter().map(|f| f.value).collect();
        println!(
            "subject {i}: truth [{}] fit [{}] | exact fine cost: truth {floor:.4} fit {:.4} ({:.2} x) | smoothed (w {width:e}) search cost: truth {s_truth:.4} fit {:.4}",
            fmt(&truth),
            fmt(&xf),
            fit.cost,
            fit.cost / floor,
            c(&evs, &xf)
        );
        let pts: Vec<(Vec<f64>, f64)> = fit
            .history
            .generations
            .iter()
            .flat_map(|g| {
                g.positions
                    .iter()
                    .zip(&g.costs)
                    .filter_map(|(x, c)| c.map(|c| (x.clone(), c)))
            })
            .collect();
        let best = pts
            .iter()
            .min_by(|a, b| a.1.total_cmp(&b.1))
            .ok_or("no history")?;
        let near = pts
            .iter()
            .min_by(|a, b| rel(&a.0, &truth).total_cmp(&rel(&b.0, &truth)))
            .ok_or("no history")?;
        let within = pts.iter().filter(|p| rel(&p.0, &truth) < 0.1).count();
        let below_truth = pts.iter().filter(|p| p.1 < s_truth).count();
        println!(
            "  swarm: {} points ({} generations); best [{}] smoothed {:.4}; nearest truth [{}] (max rel err {:.1} %) smoothed {:.4}; {} points within 10 % of the truth; {} points below the smoothed cost at the truth",
            pts.len(),
            fit.history.generations.len(),
            fmt(&best.0),
            best.1,
            fmt(&near.0),
            100.0 * rel(&near.0, &truth),
            near.1,
            within,
            below_truth
        );
        for (k, l) in fit.history.local_searches.iter().enumerate() {
            if let (Some(s0), Some(s1)) = (l.first(), l.last()) {
                println!(
                    "  multi-start {k}: [{}] ({:.4}) -> [{}] smoothed {:.4} exact fine {:.4}",
                    fmt(&s0.params),
                    s0.cost,
                    fmt(&s1.params),
                    s1.cost,
                    c(&evf, &s1.params)
                );
            }
        }
        let b = problem.bounds();
        let steps: Vec<f64> = (0..truth.len())
            .map(|j| 0.05 * (truth[j] - b.lo()[j]) / b.width(j))
            .collect();
        let r = nelder_mead(
            &evs,
            b,
            &truth,
            s_truth,
            &steps,
            1e-4,
            150,
            f64::NEG_INFINITY,
            Instant::now(),
        );
        println!(
            "  smoothed minimum next to the truth: [{}] (max rel err {:.1} %) smoothed {:.4}, exact fine {:.4} ({} runs)",
            fmt(&r.best),
            100.0 * rel(&r.best, &truth),
            r.best_cost,
            c(&evf, &r.best),
            r.evaluations
        );
    }
    Ok(())
}
