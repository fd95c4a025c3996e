//! Recovery of known parameters from synthesised traces.

use crate::support::*;
use collic_fit::calibrate::{calibrate, CalibrationOptions, Fit};

fn check_in_bounds(fit: &Fit) {
    let inside = |x: &[f64]| {
        fit.fitted
            .iter()
            .zip(x)
            .all(|(p, v)| *v >= p.lo && *v <= p.hi)
    };
    for g in &fit.history.generations {
        for x in &g.positions {
            assert!(inside(x), "PSO particle outside the bounds: {x:?}");
        }
    }
    for steps in fit
        .history
        .local_searches
        .iter()
        .chain(&fit.history.space_mapping)
        .chain(std::iter::once(&fit.history.refinement))
    {
        for s in steps {
            assert!(
                inside(&s.params),
                "refinement iterate outside: {:?}",
                s.params
            );
        }
    }
    if let Some(u) = &fit.uncertainty {
        assert!(inside(&u.centre));
    }
}

fn report(fit: &Fit, truth: &[(&str, f64)]) {
    println!("{}", fit.summary());
    for (p, (n, t)) in fit.fitted.iter().zip(truth) {
        println!(
            "  {n}: {:.5} vs {t} ({:+.2} %)",
            p.value,
            100.0 * (p.value / t - 1.0)
        );
    }
}

#[test]
fn pd_noise_free_recovers_table1_within_1_percent() {
    let (problem, opts) = build_problem(&args("pd", pd_clean())).expect("problem");
    let fit = calibrate(&problem, &opts, None, None).expect("fit");
    report(&fit, &PD_TRUTH);
    for (p, (n, t)) in fit.fitted.iter().zip(PD_TRUTH) {
        assert_eq!(p.name, n);
        assert!((p.value / t - 1.0).abs() < 0.01, "{n} = {} vs {t}", p.value);
    }
    assert!(fit.cost < 1e-3, "cost {}", fit.cost);
    // exact to the polish level: good, and the last search converged
    let q = fit.quality.as_ref().expect("quality");
    assert_eq!(q.verdict, collic_fit::Verdict::Good, "{}", q.summary());
    assert!(fit.stages.last().is_some_and(|s| s.reason.converged()));
    check_in_bounds(&fit);
    // JSON round trip of the whole fit (NaN-free numbers, serialisable).
    let text = serde_json::to_string(&fit).expect("serialise");
    assert!(text.contains("\"k_p\""));
    let u = fit.uncertainty.as_ref().expect("uncertainty");
    let corr = u.correlation.as_ref().expect("positive definite Hessian");
    for (i, row) in corr.iter().enumerate() {
        assert!((row[i] - 1.0).abs() < 1e-9);
        assert!(row.iter().all(|c| c.abs() <= 1.0 + 1e-9));
    }
}

/// A subject whose truth is on a bound (PD with no delay): the fit ends
/// on it, its `bound_cost_change` (the Gauss-Newton prediction for 1 % of
/// the bound width inside) agrees with a simulation there, and the
/// verdict's `at_bound` finding reads `held`.
#[test]
fn a_truth_on_a_bound_is_reported_held_there() {
    let truth = [("k_p", 0.448), ("k_d", 0.05), ("tau", 0.0)];
    let trace = synth("pd", &truth, 0.0, "pd-no-delay.csv");
    let (problem, opts) = build_problem(&args("pd", &trace)).expect("problem");
    let fit = calibrate(&problem, &opts, None, None).expect("fit");
    report(&fit, &truth);
    let tau = fit
        .fitted
        .iter()
        .position(|p| p.name == "tau")
        .expect("tau");
    let p = &fit.fitted[tau];
    assert!(p.at_bound, "{p:?}");
    for (k, q) in fit.fitted.iter().enumerate() {
        assert_eq!(q.bound_cost_change.is_some(), k == tau, "{q:?}");
    }
    let predicted = p.bound_cost_change.expect("prediction");
    let mut x: Vec<f64> = fit.fitted.iter().map(|q| q.value).collect();
    x[tau] += 0.01 * (p.hi - p.lo);
    let simulated = problem.cost(&x).expect("probe") - fit.cost;
    println!(
        "1 % inside: predicted {predicted:.4e}, simulated {simulated:.4e}, cost {:.3e}",
        fit.cost
    );
    assert!(
        simulated > 0.01 * fit.cost && (predicted / simulated - 1.0).abs() < 0.3,
        "predicted {predicted} vs simulated {simulated} (cost {})",
        fit.cost
    );
    let q = fit.quality.as_ref().expect("quality");
    assert!(
        q.reasons.iter().any(|r| r.code == "at_bound"
            && r.message
                .starts_with("tau is on its lower bound 0: held there")),
        "{}",
        q.summary()
    );
}

#[test]
fn pd_with_half_mm_noise_reaches_the_noise_floor() {
    let (problem, opts) = build_problem(&args("pd", pd_noisy())).expect("problem");
    let truth: Vec<f64> = PD_TRUTH.iter().map(|(_, v)| *v).collect();
    let floor = problem.cost(&truth).expect("cost at truth");
    let fit = calibrate(&problem, &opts, None, None).expect("fit");
    report(&fit, &PD_TRUTH);
    println!(
        "noise floor (cost at the truth) {floor:.5} mm^2, fit {:.5}",
        fit.cost
    );
    // 0.5 mm noise: expected floor 0.25 mm^2 (0.187 for this realisation on 101 points)
    assert!((0.1..0.4).contains(&floor), "floor {floor}");
    assert!(
        (fit.cost - floor).abs() <= 0.1 * floor,
        "cost {} vs floor {floor}",
        fit.cost
    );
    for (p, (n, t)) in fit.fitted.iter().zip(PD_TRUTH) {
        // with noise: each within 10 % (achieved: under 1 %)
        assert!((p.value / t - 1.0).abs() < 0.10, "{n} = {} vs {t}", p.value);
        let se = p.std_error.expect("standard error");
        assert!(se > 0.0 && se.is_finite());
    }
    let q = fit.quality.as_ref().expect("quality");
    assert_eq!(q.verdict, collic_fit::Verdict::Good, "{}", q.summary());
    check_in_bounds(&fit);
}

/// Noise-free reflex recovery bar: the cost must fall below a fifth of
/// the floor that 0.5 mm noise would give (0.25 mm^2), i.e. a residual
/// under 0.23 mm rms (achieved: 0.016 mm^2 for Table 1).
const REFLEX_CLEAN_COST: f64 = 0.05;

#[test]
fn reflex_noise_free_recovers_table1_within_5_percent() {
    let (problem, opts) = build_problem(&args("reflex", reflex_clean())).expect("problem");
    let fit = calibrate(&problem, &opts, None, None).expect("fit");
    report(&fit, &REFLEX_TRUTH);
    for (p, (n, t)) in fit.fitted.iter().zip(REFLEX_TRUTH) {
        assert_eq!(p.name, n);
        assert!((p.value / t - 1.0).abs() < 0.05, "{n} = {} vs {t}", p.value);
    }
    assert!(fit.cost < REFLEX_CLEAN_COST, "cost {}", fit.cost);
    check_in_bounds(&fit);
}

#[test]
fn reflex_second_subject_with_half_mm_noise_reaches_the_noise_floor() {
    let (problem, opts) = build_problem(&args("reflex", reflex_subject2_noisy())).expect("problem");
    let truth: Vec<f64> = REFLEX_SUBJECT2.iter().map(|(_, v)| *v).collect();
    let floor = problem.cost(&truth).expect("cost at truth");
    let fit = calibrate(&problem, &opts, None, None).expect("fit");
    report(&fit, &REFLEX_SUBJECT2);
    println!(
        "noise floor (cost at the truth) {floor:.5} mm^2, fit {:.5}",
        fit.cost
    );
    assert!((0.1..0.4).contains(&floor), "floor {floor}");
    assert!(
        fit.cost <= 1.1 * floor,
        "cost {} vs floor {floor}",
        fit.cost
    );
    for (p, (n, t)) in fit.fitted.iter().zip(REFLEX_SUBJECT2) {
        assert!((p.value / t - 1.0).abs() < 0.10, "{n} = {} vs {t}", p.value);
    }
    check_in_bounds(&fit);
    // The uncertainty of the exact (jagged) law's fit is the residuals'
    // Gauss-Newton curvature, which a switching instant that jumps between
    // RK4 stages cannot make indefinite (the cost's finite-difference
    // Hessian could): a covariance exists, and any verdict it gives is
    // about the parameters (here stim_max and delta_eps_lim trade off).
    let q = fit.quality.as_ref().expect("quality");
    assert!(
        q.reasons.iter().all(|r| r.code != "hessian"),
        "{}",
        q.summary()
    );
    let u = fit.uncertainty.as_ref().expect("uncertainty");
    assert!(u.covariance.is_some(), "{}", q.summary());
    assert!(u.method.starts_with("Gauss-Newton"), "{}", u.method);
}

#[test]
fn seeded_runs_are_reproducible_and_cancellation_keeps_the_best() {
    let mut a = args("pd", pd_clean());
    a.req.optimiser.swarm_size = 6;
    a.req.optimiser.generations = Some(3);
    a.req.optimiser.refine_iterations = Some(2);
    let (problem, mut opts) = build_problem(&a).expect("problem");
    opts.pso.initial_factor = 1;
    opts.starts = 1;
    opts.space_mapping_iterations = 1;
    opts.start_iterations = 1;
    opts.hessian_step = 0.0;
    // a few delay slices (covered, but cheap), no restart round
    opts.delay_slice_width = 0.05;
    opts.restarts = 0;
    let f1 = calibrate(&problem, &opts, None, None).expect("fit 1");
    let f2 = calibrate(&problem, &opts, None, None).expect("fit 2");
    let vals =
        |f: &collic_fit::Fit| -> Vec<u64> { f.fitted.iter().map(|p| p.value.to_bits()).collect() };
    assert_eq!(vals(&f1), vals(&f2));
    assert_eq!(f1.cost.to_bits(), f2.cost.to_bits());
    let pos = |f: &collic_fit::Fit| -> Vec<Vec<Vec<f64>>> {
        f.history
            .generations
            .iter()
            .map(|g| g.positions.clone())
            .collect()
    };
    assert_eq!(pos(&f1), pos(&f2));
    assert_eq!(f1.evaluations.total, f2.evaluations.total);
    let mut o3 = opts.clone();
    o3.seed = 2;
    let f3 = calibrate(&problem, &o3, None, None).expect("fit 3");
    assert_ne!(pos(&f1), pos(&f3), "another seed gives another swarm");
    // Cancellation: set after the first generation; the fit is the best so far.
    let cancel = std::sync::atomic::AtomicBool::new(false);
    let gens = std::sync::atomic::AtomicUsize::new(0);
    let cb = |p: &collic_fit::optim::Progress<'_>| {
        assert!(p.best_cost.is_finite() && p.best_params.len() == 3);
        if gens.fetch_add(1, std::sync::atomic::Ordering::SeqCst) == 0 {
            cancel.store(true, std::sync::atomic::Ordering::SeqCst);
        }
    };
    let fc = calibrate(&problem, &opts, Some(&cancel), Some(&cb)).expect("cancelled fit");
    assert!(fc.cancelled);
    assert_eq!(fc.history.generations.len(), 1);
    assert_eq!(fc.evaluations.total, 6);
    assert!(fc.cost.is_finite());
}

#[test]
fn every_corner_of_the_box_costs_a_finite_number() {
    // Extreme gains make the head run away; the simulator stops with
    // `Diverged` and the objective returns its finite penalty.
    let (problem, _) = build_problem(&args("pd", pd_clean())).expect("problem");
    let b = problem.bounds().clone();
    let mut pts = vec![];
    for mask in 0..8u32 {
        pts.push(
            (0..3)
                .map(|i| {
                    if mask & (1 << i) != 0 {
                        b.hi()[i]
                    } else {
                        b.lo()[i]
                    }
                })
                .collect::<Vec<f64>>(),
        );
    }
    let ev = collic_fit::calibrate::Evaluator::new(
        &problem,
        collic_fit::calibrate::Fidelity::Search,
        None,
    );
    let costs = collic_fit::optim::BatchCost::costs(&ev, &pts);
    for (x, c) in pts.iter().zip(&costs) {
        let c = c.expect("evaluated");
        assert!(c.is_finite() && c >= 0.0, "{x:?}: {c}");
    }
    println!("corner costs {costs:?}, diverged {}", ev.diverged());
    let opts = CalibrationOptions::default();
    assert!(opts.pso.validate().is_ok());
}
