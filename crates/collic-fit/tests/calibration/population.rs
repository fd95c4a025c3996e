//! A fixed handful of the robustness population of issue 12
//! (`cargo run --release -p collic-fit --example robustness`; the whole
//! population is a benchmark, not a test), and the quality verdict of fits
//! that must not come out `good`.

use crate::support::*;
use collic_fit::calibrate::{calibrate, Fit};
use collic_fit::optim::StopReason;
use collic_fit::Verdict;

/// Every iterate of every stage inside the bounds.
fn check_in_bounds(fit: &Fit) {
    let inside = |x: &[f64]| {
        fit.fitted
            .iter()
            .zip(x)
            .all(|(p, v)| *v >= p.lo && *v <= p.hi)
    };
    for g in &fit.history.generations {
        assert!(g.positions.iter().all(|x| inside(x)), "particle outside");
    }
    for s in fit
        .history
        .local_searches
        .iter()
        .flatten()
        .chain(&fit.history.refinement)
    {
        assert!(inside(&s.params), "iterate outside: {:?}", s.params);
    }
}

/// Calibrate a PD subject synthesised with 0.3 mm noise (noise seed
/// `noise_seed`) with the defaults and seed 1; the final cost must be
/// within 10 % of the cost at the truth, every parameter within `tol`,
/// the verdict `good`, every stage's stop recorded.
fn subject(truth: [(&str, f64); 3], noise_seed: u64, tol: f64) {
    let name = format!(
        "pop-{:.4}-{:.4}-{:.4}-{noise_seed}.csv",
        truth[0].1, truth[1].1, truth[2].1
    );
    let trace = synth_seeded("pd", &truth, 0.3, noise_seed, &name);
    let (problem, opts) = build_problem(&args("pd", &trace)).expect("problem");
    let x: Vec<f64> = truth.iter().map(|(_, v)| *v).collect();
    let at_truth = problem.cost(&x).expect("cost at the truth");
    let fit = calibrate(&problem, &opts, None, None).expect("fit");
    println!("{}\ncost at the truth {at_truth:.5}", fit.summary());
    assert!(
        fit.cost <= 1.1 * at_truth,
        "{truth:?}: cost {} vs {at_truth} at the truth (a wrong basin)",
        fit.cost
    );
    for (p, (n, t)) in fit.fitted.iter().zip(truth) {
        assert_eq!(p.name, n);
        assert!((p.value / t - 1.0).abs() < tol, "{n} = {} vs {t}", p.value);
        assert!(p.std_error.is_some_and(|s| s > 0.0 && s.is_finite()));
    }
    let q = fit.quality.as_ref().expect("quality");
    assert_eq!(q.verdict, Verdict::Good, "{}", q.summary());
    let ratio = q.residuals[0].ratio.expect("noise estimate");
    assert!((0.8..1.2).contains(&ratio), "residual / noise {ratio}");
    // why each stage stopped, in order
    let stages: Vec<&str> = fit.stages.iter().map(|s| s.stage.as_str()).collect();
    assert_eq!(stages[0], "swarm", "{stages:?}");
    for stage in ["delay_slices", "multi_start", "fine"] {
        assert!(stages.contains(&stage), "no {stage} in {stages:?}");
    }
    let fine = fit
        .stages
        .iter()
        .rfind(|s| s.stage == "fine")
        .expect("fine");
    assert!(fine.reason.converged(), "fine stage: {:?}", fine.stop);
    assert!(fit.stages.iter().all(|s| s.reason != StopReason::Cancelled));
    check_in_bounds(&fit);
}

/// Issue 12's case: with seed 1 the previous pipeline ended in the corner
/// basin (`k_p 0.448, k_d 0.0051, tau 0.0005`, cost 1.557 mm^2).
#[test]
fn the_issue_12_subject_reaches_the_noise_floor_with_seed_1() {
    subject([("k_p", 0.4), ("k_d", 0.06), ("tau", 0.09)], 1, 0.03);
}

/// Population subjects (ChaCha8 seed 12 of the robustness example, noise
/// seed 1000 + subject): a weak-gain, long-delay one and a stiff,
/// well-damped, short-delay one.
#[test]
fn population_subjects_reach_the_noise_floor() {
    subject(
        [("k_p", 0.1017), ("k_d", 0.2350), ("tau", 0.1096)],
        1001,
        0.05,
    );
    subject(
        [("k_p", 0.4591), ("k_d", 0.1867), ("tau", 0.1300)],
        1002,
        0.05,
    );
}

/// Fits that must not come out `good`: a starved budget (one small swarm
/// generation, no local search, no refinement) and the corner basin of
/// issue 12 (bounds that exclude the truth's delay and damping, so the fit
/// ends where the previous pipeline did).
#[test]
fn starved_and_wrong_basin_fits_are_not_good() {
    let trace = synth_seeded(
        "pd",
        &[("k_p", 0.4), ("k_d", 0.06), ("tau", 0.09)],
        0.3,
        1,
        "bad-fits.csv",
    );
    let mut a = args("pd", &trace);
    a.req.optimiser.swarm_size = 4;
    a.req.optimiser.generations = Some(1);
    a.req.optimiser.refine_iterations = Some(0);
    let (problem, mut opts) = build_problem(&a).expect("problem");
    opts.pso.initial_factor = 1;
    opts.starts = 0;
    opts.restarts = 0;
    let fit = calibrate(&problem, &opts, None, None).expect("starved fit");
    let q = fit.quality.as_ref().expect("quality");
    println!("starved: cost {} | {}", fit.cost, q.summary());
    assert_ne!(q.verdict, Verdict::Good, "{}", q.summary());
    assert!(q.reasons.iter().any(|r| r.code == "residual"));
    assert_eq!(fit.evaluations.pso, 4);

    let mut a = args("pd", &trace);
    a.req.bounds.insert("k_d".into(), [0.0, 0.01]);
    a.req.bounds.insert("tau".into(), [0.0, 0.005]);
    let (problem, opts) = build_problem(&a).expect("problem");
    let fit = calibrate(&problem, &opts, None, None).expect("corner fit");
    let q = fit.quality.as_ref().expect("quality");
    println!("corner: {}", fit.summary());
    assert!(fit.cost > 1.0, "cost {}", fit.cost);
    assert_ne!(q.verdict, Verdict::Good, "{}", q.summary());
    let r = &q.residuals[0];
    assert!(r.ratio.is_some_and(|x| x > 3.0), "{r:?}");
}

/// A reflex subject of the population that the swarm's best points put in
/// a wrong delay basin (subject 3: truth `stim_max 0.139, delta_eps_lim
/// 0.0136, tau 0.0634`; commit 1bee24d ended at tau 0.0435, 475 x the cost
/// at the truth): the delay slices and the smoothing continuation must
/// bring the fit within 10 % of the cost at the truth.
#[test]
fn reflex_subject_in_a_wrong_delay_basin_of_the_swarm_reaches_the_truth() {
    use collic_control::ControllerKind;
    use collic_fit::calibrate::population::{Population, PopulationOptions, SUCCESS_RATIO};
    let mut opts = PopulationOptions::new(ControllerKind::Reflex);
    opts.only = Some(vec![3]);
    let pop = Population::new(opts).expect("population");
    let r = pop.run_subject(3).expect("fit");
    println!("{}", r.line());
    assert!(
        r.ratio <= SUCCESS_RATIO,
        "cost {} = {} x the cost at the truth",
        r.cost,
        r.ratio
    );
    for (n, e) in r.names.iter().zip(&r.error_percent) {
        assert!(e.abs() < 5.0, "{n}: {e:+.2} %");
    }
    let stages: Vec<&str> = r.stages.iter().map(|s| s.stage.as_str()).collect();
    for stage in [
        "swarm",
        "delay_slices",
        "multi_start",
        "smoothing_continuation",
        "fine",
    ] {
        assert!(stages.contains(&stage), "no {stage} in {stages:?}");
    }
}
