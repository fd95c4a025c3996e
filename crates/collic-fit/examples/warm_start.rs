//! Warm start (issue 16 item 3): a second trace of the same subject,
//! fitted cold and warm-started from the first trace's fit (its point and
//! standard errors as the spread, 5 samples around it). Prints the
//! simulations each fit needed (in all and per stage), its final cost, and
//! the simulations each fit needed to reach the cold fit's final cost
//! (within 0.1 %): those before its fine stage plus the fine simulations
//! up to the first fine iterate (or the end of the first fine batch) at or
//! below that cost.
//!
//! `cargo run --release -p collic-fit --example warm_start [controller] [--full-search] [--subjects N]`
//! (default `pd`; the synthetic subject of the DiL paper, 0.3 mm noise;
//! `--full-search`: the warm points only seed the cold pipeline's swarm;
//! `--subjects N`: instead, the first `N` subjects of the population
//! benchmark (`collic_fit::calibrate::population::subjects`), one line
//! each and a summary).

use std::collections::BTreeMap;
use std::sync::Mutex;

use collic_fit::calibrate::{calibrate, synthesise, Fit, SynthOptions, WarmStart};
use collic_fit::optim::Progress;
use collic_fit::request::{CalibrationRequest, Models, RequestLimits};
use collic_model::library::ModelLibrary;

fn trace(models: &Models, controller: &str, truth: &BTreeMap<String, f64>, seed: u64) -> Vec<u8> {
    let pm = models.prepare(None, 0.0).expect("model");
    let sc = collic_control::Scenario::builtin("dil-braking", &BTreeMap::new()).expect("scenario");
    let t = synthesise(
        &pm.model,
        &pm.stim_init,
        controller.parse().expect("controller"),
        truth,
        &sc,
        &SynthOptions {
            dt: 1e-3,
            length_unit: "mm".into(),
            angle_unit: "deg".into(),
            noise_std: 0.3,
            seed,
            sim: None,
        },
    )
    .expect("synth");
    let dir = std::env::temp_dir().join(format!("collic-warm-{}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("dir");
    let p = dir.join(format!("t{seed}.csv"));
    t.save(&p).expect("save");
    std::fs::read(&p).expect("read")
}

/// Fits `bytes` (warm-started when `warm` is given).
fn fit(
    models: &Models,
    controller: &str,
    bytes: &[u8],
    warm: Option<WarmStart>,
) -> (Fit, Vec<(usize, f64)>) {
    let req = CalibrationRequest::from_json(&serde_json::json!({
        "controller": controller, "scenario": "dil-braking", "seed": 3,
        "trace": {"name": "t.csv"},
    }))
    .expect("request");
    let p = req
        .problem(&[Some(bytes)], models, &RequestLimits::default())
        .expect("problem");
    let mut opts = p.options;
    opts.warm_start = warm;
    let series = Mutex::new(vec![]);
    let record = |pr: &Progress<'_>| {
        if matches!(pr.phase, "fine" | "refine") {
            if let Ok(mut s) = series.lock() {
                s.push((pr.phase, pr.evaluations, pr.best_cost));
            }
        }
    };
    let f = calibrate(&p.problem, &opts, None, Some(&record)).expect("fit");
    // `refine` (every accepted fine iteration) reports the fine step's own
    // evaluations, after every search-step stage (unless a restart round
    // runs); `fine` (after each batch of fine searches) all of them.
    let before_fine = f.evaluations.pso + f.evaluations.local_searches;
    let series = series
        .into_inner()
        .unwrap_or_default()
        .into_iter()
        .map(|(phase, e, c)| {
            (
                if phase == "refine" {
                    before_fine + e
                } else {
                    e
                },
                c,
            )
        })
        .collect();
    (f, series)
}

/// The warm start of a second trace from the fit `f1` of the first.
fn warm_from(f1: &Fit, full_search: bool) -> WarmStart {
    let point: BTreeMap<String, f64> = f1
        .fitted
        .iter()
        .map(|p| (p.name.clone(), p.value))
        .collect();
    let spread: BTreeMap<String, f64> = f1
        .fitted
        .iter()
        .map(|p| (p.name.clone(), p.std_error.unwrap_or(0.02 * (p.hi - p.lo))))
        .collect();
    WarmStart {
        points: vec![point],
        spread,
        samples: 5,
        full_search,
    }
}

/// Cold vs warm over the first `n` population subjects.
fn population(models: &Models, controller: &str, n: usize, full_search: bool) {
    let kind = controller.parse().expect("controller");
    let subjects = collic_fit::calibrate::population::subjects(kind, n.saturating_sub(1));
    println!("subject  cold sims  warm sims  ratio  cold cost     warm cost     warm/cold cost");
    let mut ratios = vec![];
    let mut worst_cost = 1.0f64;
    for (i, s) in subjects.iter().enumerate() {
        let truth: BTreeMap<String, f64> = s.iter().map(|(k, v)| (k.to_string(), *v)).collect();
        let first = trace(models, controller, &truth, 1);
        let second = trace(models, controller, &truth, 2);
        let (f1, _) = fit(models, controller, &first, None);
        let (cold, _) = fit(models, controller, &second, None);
        let (warm, _) = fit(
            models,
            controller,
            &second,
            Some(warm_from(&f1, full_search)),
        );
        let r = cold.evaluations.total as f64 / warm.evaluations.total as f64;
        ratios.push(r);
        worst_cost = worst_cost.max(warm.cost / cold.cost);
        println!(
            "{i:7}  {:9}  {:9}  {r:5.2}  {:.6e}  {:.6e}  {:.6}",
            cold.evaluations.total,
            warm.evaluations.total,
            cold.cost,
            warm.cost,
            warm.cost / cold.cost
        );
    }
    ratios.sort_by(f64::total_cmp);
    let mean = ratios.iter().sum::<f64>() / ratios.len().max(1) as f64;
    println!(
        "{} subjects: simulations cold / warm mean {mean:.2}x, min {:.2}x, max {:.2}x; \
         worst warm / cold final cost {worst_cost:.6}",
        ratios.len(),
        ratios.first().copied().unwrap_or(f64::NAN),
        ratios.last().copied().unwrap_or(f64::NAN),
    );
}

fn main() {
    let controller = std::env::args()
        .nth(1)
        .filter(|a| !a.starts_with("--"))
        .unwrap_or_else(|| "pd".into());
    let models = Models::new(ModelLibrary::bundled());
    let args: Vec<String> = std::env::args().collect();
    let full_search = args.iter().any(|a| a == "--full-search");
    if let Some(n) = args
        .iter()
        .position(|a| a == "--subjects")
        .and_then(|i| args.get(i + 1))
        .and_then(|v| v.parse::<usize>().ok())
    {
        population(&models, &controller, n, full_search);
        return;
    }
    let truth: BTreeMap<String, f64> = match controller.as_str() {
        "reflex" => [
            ("stim_max", 0.0896),
            ("delta_eps_lim", 0.0154),
            ("tau", 0.1084),
        ],
        _ => [("k_p", 0.448), ("k_d", 0.05), ("tau", 0.1032)],
    }
    .iter()
    .map(|(k, v)| (k.to_string(), *v))
    .collect();
    let first = trace(&models, &controller, &truth, 1);
    let second = trace(&models, &controller, &truth, 2);
    let (f1, _) = fit(&models, &controller, &first, None);
    let (cold, cold_series) = fit(&models, &controller, &second, None);
    let (warm, series) = fit(
        &models,
        &controller,
        &second,
        Some(warm_from(&f1, full_search)),
    );
    println!(
        "controller {controller}; first trace fitted cold: cost {:.6e}, {} simulations",
        f1.cost, f1.evaluations.total
    );
    for (name, f) in [("cold", &cold), ("warm", &warm)] {
        println!(
            "second trace {name}: cost {:.6e}, {} simulations in all (swarm {}, local searches {}, refinement {})",
            f.cost, f.evaluations.total, f.evaluations.pso, f.evaluations.local_searches, f.evaluations.refinement
        );
    }
    println!(
        "swarm stage: {:.2}x fewer simulations",
        cold.evaluations.pso as f64 / warm.evaluations.pso.max(1) as f64
    );
    println!(
        "ratio in all: {:.2}x fewer simulations; cost warm / cold = {:.6}",
        cold.evaluations.total as f64 / warm.evaluations.total as f64,
        warm.cost / cold.cost
    );
    // Simulations until a fit's fine stage first reaches `target`.
    let reach = |f: &Fit, series: &[(usize, f64)], target: f64| -> Option<usize> {
        if f.stages.iter().any(|s| s.stage == "restart") {
            return None; // a restart round interleaves search-step runs
        }
        series
            .iter()
            .filter(|(_, c)| *c <= target)
            .map(|(e, _)| *e)
            .min()
    };
    let target = cold.cost * 1.001;
    match (
        reach(&cold, &cold_series, target),
        reach(&warm, &series, target),
    ) {
        (Some(c), Some(w)) => println!(
            "to the cold fit's final cost {:.6e} (+0.1 %): cold {c} simulations, warm {w}: {:.2}x fewer",
            cold.cost,
            c as f64 / w as f64
        ),
        (c, w) => println!(
            "to the cold fit's final cost {:.6e} (+0.1 %): cold {c:?}, warm {w:?} \
             (None: not reached in the fine stage, or a restart round ran)",
            cold.cost
        ),
    }
    let stops: Vec<String> = warm
        .stages
        .iter()
        .map(|s| format!("{} {} ({} sims)", s.stage, s.reason.name(), s.evaluations))
        .collect();
    println!("warm stages: {}", stops.join(", "));
    let stops: Vec<String> = cold
        .stages
        .iter()
        .map(|s| format!("{} {} ({} sims)", s.stage, s.reason.name(), s.evaluations))
        .collect();
    println!("cold stages: {}", stops.join(", "));
}
