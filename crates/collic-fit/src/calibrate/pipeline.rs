//! [`calibrate`]: the stages of a calibration.
//!
//! 1. **swarm** ([`crate::optim::Swarm`]) at the coarse search step, in the
//!    search coordinates of [`SearchMap`] (the reflex threshold capped at
//!    its passive plateau);
//! 2. **multi-start** local searches at the search step from the best,
//!    mutually distant points of the whole swarm history, in parallel;
//! 3. for [`LocalMethod::LeastSquares`]: **fine** Levenberg–Marquardt at
//!    the fine step from the best distinct multi-start results (in
//!    parallel), then a **restart** round of further multi-starts (from
//!    the next distinct points of the history) while the best fine cost
//!    stays far above what the trace's noise alone gives; otherwise
//!    (rating objectives, the reflex) output **space mapping** and the
//!    fine BFGS / simplex searches;
//! 4. **uncertainty** at the optimum: the Gauss-Newton Hessian `2 J^T J`
//!    from the residual Jacobian (MSE objectives) or a finite-difference
//!    Hessian of the cost, standard errors and correlations;
//! 5. the **quality** verdict ([`crate::quality`]).
//!
//! Every stage records why it stopped ([`StageReport`]).

use super::evaluator::Evaluator;
use super::options::{CalibrationOptions, LocalMethod};
use super::problem::{Fidelity, Problem};
use super::report::{
    Evaluations, Fit, FitHistory, FittedParam, StageReport, Uncertainty, WallTime,
};
use crate::checkpoint::{
    BatchStart, Journal, LocalCheckpoints, SearchSlot, SOURCE_ANCHOR, SOURCE_FINE, SOURCE_MAPPED,
    SOURCE_SEARCH,
};
use crate::fit_error::FitError;
use crate::objective::{Metric, Signals};
use crate::optim::{
    fd_hessian, levenberg_marquardt, levenberg_marquardt_checkpointed, nelder_mead, pattern_search,
    refine, spd_inverse, BatchCost, Bounds, Generation, LmCheckpoint, LmOptions, LmResult, Mapped,
    Progress, ProgressFn, RefineOptions, RefineResult, SearchMap, Stop,
};
use crate::quality::{assess, bound_probe_point, Evidence};
use rayon::prelude::*;
use std::sync::atomic::AtomicBool;
use std::sync::{Arc, Mutex};
use std::time::Instant;

#[path = "reflex.rs"]
mod reflex;

/// Weighted mean square of the MSE targets (the cost of a zero signal).
fn signal_power(problem: &Problem) -> f64 {
    let zeros: Signals = problem
        .objective
        .cases
        .iter()
        .map(|c| {
            c.targets
                .iter()
                .map(|t| vec![0.0; t.values.len()])
                .collect()
        })
        .collect();
    problem.objective.cost_of_signals(&zeros)
}

fn dist(a: &[f64], b: &[f64]) -> f64 {
    a.iter()
        .zip(b)
        .map(|(p, q)| (p - q) * (p - q))
        .sum::<f64>()
        .sqrt()
}

/// Every evaluated point of the swarm history with its cost.
fn history_points(generations: &[Generation]) -> Vec<(Vec<f64>, f64)> {
    generations
        .iter()
        .flat_map(|g| {
            g.positions
                .iter()
                .zip(&g.costs)
                .filter_map(|(x, c)| c.map(|c| (x.clone(), c)))
        })
        .collect()
}

/// The `k` best evaluated points of the swarm history that lie at least
/// `radius` apart in search coordinates and at least `radius` from every
/// point of `avoid` (search coordinates).
fn select_starts(
    generations: &[Generation],
    map: &SearchMap,
    k: usize,
    radius: f64,
    avoid: &[Vec<f64>],
) -> Vec<(Vec<f64>, f64)> {
    select_from(history_points(generations), map, k, radius, avoid)
}

/// [`select_starts`] from any pool of points with costs.
fn select_from(
    mut all: Vec<(Vec<f64>, f64)>,
    map: &SearchMap,
    k: usize,
    radius: f64,
    avoid: &[Vec<f64>],
) -> Vec<(Vec<f64>, f64)> {
    all.sort_by(|a, b| a.1.total_cmp(&b.1));
    let mut out: Vec<(Vec<f64>, f64, Vec<f64>)> = vec![];
    for (x, c) in all {
        if out.len() >= k {
            break;
        }
        let u = map.to_u(&x);
        let far = out.iter().all(|(_, _, v)| dist(&u, v) >= radius)
            && avoid.iter().all(|v| dist(&u, v) >= radius);
        if far {
            out.push((x, c, u));
        }
    }
    out.into_iter().map(|(x, c, _)| (x, c)).collect()
}

/// Process CPU time (user + system, all threads) from `/proc/self/stat`
/// (Linux; USER_HZ is 100 for that interface), `None` elsewhere.
fn process_cpu_s() -> Option<f64> {
    let s = std::fs::read_to_string("/proc/self/stat").ok()?;
    let rest = &s[s.rfind(')')? + 2..];
    let f: Vec<&str> = rest.split_whitespace().collect();
    let utime: f64 = f.get(11)?.parse().ok()?;
    let stime: f64 = f.get(12)?.parse().ok()?;
    Some((utime + stime) / 100.0)
}

/// What the local stages hand to the report.
struct LocalOutcome {
    /// The kept fine result.
    best: RefineResult,
    /// Its residuals and Jacobian (least squares), for the uncertainty.
    lm: Option<LmResult>,
    /// The fine-step cost where the fine stage started.
    fine_start_cost: Option<f64>,
    /// Every multi-start search (search step).
    local: Vec<RefineResult>,
    /// Every space-mapping pass.
    mapping: Vec<Vec<crate::optim::RefineStep>>,
    /// The other fine searches (history) and the distinct ones' results.
    other_fine: Vec<RefineResult>,
    /// Coarse evaluations of the local stages (search step).
    n_local: usize,
    /// Corrected coarse evaluations of the space mapping.
    n_map_coarse: usize,
    /// Fine evaluations of the space mapping.
    n_map_fine: usize,
}

/// The shared context of the stages.
struct Ctx<'a> {
    problem: &'a Problem,
    opts: &'a CalibrationOptions,
    cancel: Option<&'a AtomicBool>,
    progress: Option<&'a ProgressFn<'a>>,
    start: Instant,
    evs: Evaluator<'a>,
    evf: Evaluator<'a>,
    map: SearchMap,
    /// Polish target (MSE; 0 otherwise).
    target: f64,
    smoothing: f64,
}

impl Ctx<'_> {
    fn bounds(&self) -> &Bounds {
        self.problem.bounds()
    }

    fn cancelled(&self) -> bool {
        self.evf.cancelled()
    }

    /// Per-axis simplex steps (unit cube of the bounds): `frac` of the
    /// value's distance from the lower bound, at least 2 % of the width.
    fn rel_steps(&self, x: &[f64], frac: f64) -> Vec<f64> {
        let b = self.bounds();
        (0..x.len())
            .map(|i| frac * ((x[i] - b.lo()[i]).abs() / b.width(i)).max(0.02))
            .collect()
    }

    fn report(&self, phase: &'static str, generation: usize, evaluations: usize, r: &RefineResult) {
        if let Some(f) = self.progress {
            f(&Progress {
                phase,
                generation,
                evaluations,
                best_cost: r.best_cost,
                best_params: &r.best,
                elapsed_s: self.start.elapsed().as_secs_f64(),
            });
        }
    }

    fn total_evaluations(&self) -> usize {
        self.evs.evaluations() + self.evf.evaluations()
    }
}

fn best_of(rs: &[RefineResult]) -> Option<&RefineResult> {
    rs.iter().min_by(|a, b| a.best_cost.total_cmp(&b.best_cost))
}

/// The stage report of several parallel searches: the stop of the best.
fn stage_of(stage: &str, solver: &str, rs: &[RefineResult], evaluations: usize) -> StageReport {
    match best_of(rs) {
        Some(b) => StageReport::new(
            stage,
            solver,
            b.stop,
            rs.len(),
            b.steps.len().saturating_sub(1),
            evaluations,
            b.best_cost,
        ),
        None => StageReport::new(stage, solver, Stop::Disabled, 0, 0, evaluations, f64::NAN),
    }
}

/// Calibrate (see the module docs): swarm at the search step, local
/// searches, fine refinement, uncertainty and the quality verdict. The
/// cancel flag ends the run with the best point so far (`Fit::cancelled`).
pub fn calibrate(
    problem: &Problem,
    opts: &CalibrationOptions,
    cancel: Option<&AtomicBool>,
    progress: Option<&ProgressFn<'_>>,
) -> Result<Fit, FitError> {
    calibrate_checkpointed(problem, opts, cancel, progress, None)
}

/// [`calibrate`] with checkpoints (see [`crate::checkpoint`]): written
/// to `cp.sink` after every swarm generation and at the swarm's end, and
/// resumed from `cp.resume` (refused when it belongs to another problem,
/// options or seed). With the same seed a resumed fit gives the result of
/// an uninterrupted one.
pub fn calibrate_checkpointed(
    problem: &Problem,
    opts: &CalibrationOptions,
    cancel: Option<&AtomicBool>,
    progress: Option<&ProgressFn<'_>>,
    cp: Option<&crate::checkpoint::Checkpointing>,
) -> Result<Fit, FitError> {
    let warm = warm_policy(problem, opts);
    let opts = warm.as_ref().unwrap_or(opts);
    opts.pso.validate()?;
    let start = Instant::now();
    let cpu0 = process_cpu_s();
    let smoothing = if problem.can_smooth() {
        opts.smoothing
    } else {
        0.0
    };
    let bounds = problem.bounds();
    // Stop polishing far below any meaningful cost (MSE only).
    let target = match problem.objective.metric {
        Metric::Mse => opts.polish_tolerance.max(0.0) * signal_power(problem),
        _ => 0.0,
    };
    // The swarm's box: the reflex threshold is capped just above its
    // passive plateau (see [`Problem::reflex_plateau`]); the local
    // searches and the refinement use the full bounds.
    let mut search_box = bounds.clone();
    if let Some((j, strain)) = problem.reflex_plateau() {
        let lo = bounds.lo()[j];
        let cap = (lo + 1.05 * (strain - lo).max(0.0)).min(bounds.hi()[j]);
        if cap > lo {
            let mut hi = bounds.hi().to_vec();
            hi[j] = cap;
            search_box = Bounds::new(bounds.lo().to_vec(), hi, &[])?;
        }
    }
    let ctx = Ctx {
        problem,
        opts,
        cancel,
        progress,
        start,
        evs: Evaluator::new(problem, Fidelity::Search, cancel).with_smoothing(smoothing),
        evf: Evaluator::new(problem, Fidelity::Fine, cancel),
        map: SearchMap::new(search_box, problem.free.iter().map(|f| f.scale).collect()),
        target,
        smoothing,
    };
    let mut stages = vec![];

    // 1. Swarm in search coordinates.
    let unit = Bounds::new(vec![0.0; bounds.dim()], vec![1.0; bounds.dim()], &[])?;
    let mapped = Mapped {
        inner: &ctx.evs,
        map: &ctx.map,
    };
    let mapped_progress = |pr: &Progress<'_>| {
        if let Some(f) = progress {
            let x = ctx.map.to_x(pr.best_params);
            f(&Progress {
                best_params: &x,
                ..pr.clone()
            });
        }
    };
    let fingerprint = crate::checkpoint::fingerprint(opts, bounds, problem.objective.points());
    let resumed_at = cp
        .and_then(|c| c.resume.as_ref())
        .map(|r| r.total_evaluations());
    if let Some(r) = cp.and_then(|c| c.resume.as_ref()) {
        r.check(&fingerprint)?;
        match &r.stage {
            crate::checkpoint::Stage::Local { local, .. } => {
                ctx.evs.restore_counts(r.evaluations, r.diverged);
                ctx.evf
                    .restore_counts(local.fine_evaluations, local.fine_diverged);
            }
            // the journal's simulations count again as they are replayed
            crate::checkpoint::Stage::Journal { swarm, .. } => {
                ctx.evs.restore_counts(swarm.0, swarm.1)
            }
            _ => ctx.evs.restore_counts(r.evaluations, r.diverged),
        }
    }
    let counts = || (ctx.evs.evaluations(), ctx.evs.diverged());
    let seeds = warm_seeds(problem, &ctx.map, opts)?;
    let swarm = crate::checkpoint::swarm_stage(
        &crate::checkpoint::SwarmRun {
            f: &mapped,
            counts: &counts,
            bounds: &unit,
            opts: &opts.pso,
            seed: opts.seed,
            start,
            progress: progress.map(|_| &mapped_progress as &ProgressFn<'_>),
            fingerprint: &fingerprint,
            seeds,
        },
        cp,
    )?;
    let n_pso = swarm.evaluations;
    // The local stages' checkpoints (least squares): with a sink, or to
    // replay a `local` checkpoint.
    let (restored, local_resume) = match swarm.restored {
        crate::checkpoint::SwarmRestored::No => (None, None),
        crate::checkpoint::SwarmRestored::MidSwarm => (Some(false), None),
        crate::checkpoint::SwarmRestored::Whole(l) => (Some(true), l),
    };
    let least_squares_path =
        opts.local_method == LocalMethod::LeastSquares && problem.objective.metric == Metric::Mse;
    let sink = cp.and_then(|c| c.sink.clone());
    let local_ck = (least_squares_path && (sink.is_some() || local_resume.is_some())).then(|| {
        crate::checkpoint::LocalCheckpoints::new(
            sink,
            &fingerprint,
            swarm.result.clone(),
            n_pso,
            local_resume.map(|l| (l, resumed_at.unwrap_or(0))),
        )
    });
    // The other local methods' journal: with a sink, or to replay a
    // `journal` checkpoint.
    let journal_resume = cp
        .and_then(|c| c.resume.as_ref())
        .and_then(|r| match &r.stage {
            crate::checkpoint::Stage::Journal { entries, .. } => {
                Some((entries.clone(), r.total_evaluations()))
            }
            _ => None,
        });
    let has_sink = cp.is_some_and(|c| c.sink.is_some());
    let journal = (!least_squares_path && (has_sink || journal_resume.is_some())).then(|| {
        let j = Journal::new(
            cp.and_then(|c| c.sink.clone()),
            &fingerprint,
            swarm.result.clone(),
            (n_pso, ctx.evs.diverged()),
            journal_resume,
        );
        ctx.evs.attach(&j, SOURCE_SEARCH);
        ctx.evf.attach(&j, SOURCE_FINE);
        j
    });
    let mut p = swarm.result;
    p.best = ctx.map.to_x(&p.best);
    for g in &mut p.generations {
        g.best_position = ctx.map.to_x(&g.best_position);
        for x in &mut g.positions {
            *x = ctx.map.to_x(x);
        }
    }
    let t_pso = start.elapsed().as_secs_f64();
    let swarm_report = StageReport::new(
        "swarm",
        "collic particle swarm",
        p.stop,
        1,
        p.generations.len(),
        n_pso,
        p.best_cost,
    );
    stages.push(match (restored, resumed_at) {
        (Some(whole), Some(at)) => swarm_report.resumed(at, whole),
        _ => swarm_report,
    });

    // 2-3. Local searches and the fine refinement.
    let out = if least_squares_path {
        least_squares(&ctx, local_ck.as_ref(), &p.generations, &mut stages)?
    } else {
        legacy_local(
            &ctx,
            journal.as_ref(),
            &p.best,
            p.best_cost,
            &p.generations,
            &mut stages,
        )
    };
    if let Some(j) = &journal {
        j.stage("uncertainty");
    }
    let n_ref = ctx.evf.evaluations() + out.n_map_fine;
    let t_ref = start.elapsed().as_secs_f64() - t_pso;
    let r = &out.best;
    let x = r.best.clone();
    let cost = r.best_cost;

    // 4. Uncertainty.
    let ratings = problem.scores(&x).unwrap_or_default();
    let d = problem.dim();
    let m = problem.objective.points();
    let dof = m.saturating_sub(d).max(1) as f64;
    // (Hessian, gradient, centre, method)
    type HessianAt = (Vec<Vec<f64>>, Vec<f64>, Vec<f64>, String);
    let hess: Option<HessianAt> = if opts.hessian_step > 0.0 && !ctx.cancelled() {
        // Every mean-squared-error fit has residuals, whatever its local
        // method: J^T J is the least-squares curvature, positive
        // semi-definite by construction, where the finite-difference
        // Hessian of a jagged cost (the exact reflex law's switching
        // instants) can come out indefinite at a true minimum.
        if problem.objective.metric == Metric::Mse {
            gauss_newton(&ctx, &x, out.lm.as_ref())
        } else {
            fd_hessian(&ctx.evf, bounds, &x, opts.hessian_step).map(|(h, g, c)| {
                (
                    h,
                    g,
                    c,
                    format!(
                        "central finite-difference Hessian H of the cost (step {} of each bound width); \
                         covariance 2 J H^-1 / (m - p), exact for a mean-squared-error cost with \
                         independent residuals (J = residual variance (m - p) / m); for rating \
                         objectives the same formula is a heuristic",
                        opts.hessian_step
                    ),
                )
            })
        }
    } else {
        None
    };
    let mut uncertainty = hess.as_ref().map(|(h, _, c, method)| {
        let cov = spd_inverse(h).map(|inv| {
            inv.iter()
                .map(|row| {
                    row.iter()
                        .map(|v| 2.0 * cost * v / dof)
                        .collect::<Vec<f64>>()
                })
                .collect::<Vec<_>>()
        });
        let corr = cov.as_ref().map(|cv| {
            (0..d)
                .map(|i| {
                    (0..d)
                        .map(|j| cv[i][j] / (cv[i][i] * cv[j][j]).sqrt())
                        .collect::<Vec<f64>>()
                })
                .collect::<Vec<_>>()
        });
        Uncertainty {
            method: method.clone(),
            hessian: h.clone(),
            centre: c.clone(),
            points: m,
            residual_variance: m as f64 * cost / dof,
            covariance: cov,
            correlation: corr,
            evaluations: 0,
        }
    });
    let fitted = problem
        .free
        .iter()
        .enumerate()
        .map(|(i, f)| {
            let w = f.hi - f.lo;
            let at_bound =
                (x[i] - f.lo) <= AT_BOUND_FRACTION * w || (f.hi - x[i]) <= AT_BOUND_FRACTION * w;
            // g(x) ~ g(c) + H (x - c) from the stencil centred at c
            let gradient = hess
                .as_ref()
                .map(|(h, g, c, _)| {
                    g[i] + (0..x.len()).map(|j| h[i][j] * (x[j] - c[j])).sum::<f64>()
                })
                .unwrap_or(f64::NAN);
            let bound_cost_change = hess.as_ref().filter(|_| at_bound).map(|(h, ..)| {
                let step = bound_probe_point(x[i], f.lo, f.hi) - x[i];
                gradient * step + 0.5 * h[i][i] * step * step
            });
            let (std_error, cip) = match &uncertainty {
                Some(u) => (
                    u.covariance.as_ref().map(|c| c[i][i].sqrt()),
                    0.5 * u.hessian[i][i] * (0.01 * x[i]).powi(2),
                ),
                None => (None, f64::NAN),
            };
            FittedParam {
                name: f.name.clone(),
                unit: f.unit.clone(),
                value: x[i],
                lo: f.lo,
                hi: f.hi,
                at_bound,
                std_error,
                gradient,
                cost_increase_1pct: cip,
                bound_cost_change,
            }
        })
        .collect::<Vec<_>>();
    let n_unc = ctx.evf.evaluations() + out.n_map_fine - n_ref;
    if let Some(u) = &mut uncertainty {
        u.evaluations = n_unc;
    }

    // 5. Quality.
    let params: Vec<(String, f64, f64, f64, bool)> = fitted
        .iter()
        .map(|f| (f.name.clone(), f.value, f.lo, f.hi, f.at_bound))
        .collect();
    let bound_changes: Vec<Option<f64>> = fitted.iter().map(|f| f.bound_cost_change).collect();
    let std_errors: Vec<Option<f64>> = fitted.iter().map(|f| f.std_error).collect();
    let rms: Vec<(String, String, String, f64)> = ratings
        .iter()
        .map(|s| (s.case.clone(), s.column.clone(), s.unit.clone(), s.rmse))
        .collect();
    let u_best = ctx.map.to_u(&x);
    let alternatives: Vec<(Vec<f64>, f64)> = out
        .other_fine
        .iter()
        .filter(|o| dist(&ctx.map.to_u(&o.best), &u_best) > 0.03)
        .map(|o| (o.best.clone(), o.best_cost))
        .collect();
    let cancelled = ctx.cancelled();
    let quality = assess(
        &problem.objective,
        &Evidence {
            params: &params,
            std_errors: uncertainty.as_ref().map(|_| std_errors.as_slice()),
            correlation: uncertainty.as_ref().and_then(|u| u.correlation.as_deref()),
            uncertainty_ran: uncertainty.is_some(),
            bound_changes: &bound_changes,
            rms: &rms,
            final_stop: r.stop,
            cancelled,
            polish_tolerance: opts.polish_tolerance,
            alternatives: &alternatives,
            cost,
        },
    );
    let total = start.elapsed().as_secs_f64();
    let refine_stop = r.stop;
    let mut local_hist: Vec<Vec<crate::optim::RefineStep>> =
        out.local.into_iter().map(|l| l.steps).collect();
    local_hist.extend(out.other_fine.into_iter().map(|l| l.steps));
    Ok(Fit {
        crate_version: env!("CARGO_PKG_VERSION").to_string(),
        model: problem.model_info.clone(),
        controller: problem.controller.name().to_string(),
        parameters: problem.params(&x),
        fitted,
        objective: problem.objective.metric.name().to_string(),
        cost,
        pso_cost: p.best_cost,
        pso_cost_fine: out.fine_start_cost,
        ratings,
        uncertainty,
        evaluations: Evaluations {
            pso: n_pso,
            local_searches: out.n_local,
            space_mapping: out.n_map_coarse,
            refinement: n_ref,
            uncertainty: n_unc,
            total: ctx.total_evaluations() + out.n_map_coarse + out.n_map_fine,
            diverged: ctx.evs.diverged() + ctx.evf.diverged(),
        },
        wall_time: WallTime {
            pso_s: t_pso,
            refinement_s: t_ref,
            uncertainty_s: total - t_pso - t_ref,
            total_s: total,
        },
        seed: opts.seed,
        settings: opts.clone(),
        sim_dt: problem.sim_opts.first().map(|o| o.dt).unwrap_or(0.0),
        search_dt: problem.search_opts.first().map(|o| o.dt).unwrap_or(0.0),
        pso_stop: p.stop,
        refine_stop,
        cancelled,
        threads: rayon::current_num_threads(),
        stages,
        quality: Some(quality),
        cpu_time_s: match (cpu0, process_cpu_s()) {
            (Some(a), Some(b)) => Some(b - a),
            _ => None,
        },
        history: FitHistory {
            generations: p.generations,
            local_searches: local_hist,
            space_mapping: out.mapping,
            refinement: out.best.steps,
        },
    })
}

/// A fitted value within this fraction of its bound width from a bound is
/// reported `at_bound` (and the quality verdict says so): 0.1 %, so that a
/// value such as `k_d` 1.99999 of 2, which a refinement creeping along a
/// flat valley leaves just short of the bound, counts as on it.
pub const AT_BOUND_FRACTION: f64 = 1e-3;

/// Generations of the swarm of a warm-started least-squares fit.
pub const WARM_GENERATIONS: usize = 3;
/// Multi-start searches of a warm-started least-squares fit.
pub const WARM_STARTS: usize = 2;

/// The options of a warm-started least-squares fit (issue 16 item 3; `None`
/// for a cold fit, a `full_search` warm start or another local method,
/// which keep `opts`): the warm points already sit in the right basin, so
/// the swarm (seeded with them) runs at most [`WARM_GENERATIONS`]
/// generations, the delay slices are skipped (the points know the delay),
/// at most [`WARM_STARTS`] multi-start searches run (the best distinct
/// points of the short history: the warm points and the best the swarm
/// found around them) and one fine search. The restart round stays: when
/// the fit ends far above the noise (a warm start from another subject)
/// it searches again from other points of the history.
fn warm_policy(problem: &Problem, opts: &CalibrationOptions) -> Option<CalibrationOptions> {
    let w = opts.warm_start.as_ref()?;
    let least_squares =
        opts.local_method == LocalMethod::LeastSquares && problem.objective.metric == Metric::Mse;
    if w.full_search || w.points.is_empty() || !least_squares {
        return None;
    }
    let mut o = opts.clone();
    o.pso.max_generations = o.pso.max_generations.min(WARM_GENERATIONS);
    o.delay_slice_width = 0.0;
    o.starts = o.starts.min(WARM_STARTS);
    o.fine_starts = 1;
    Some(o)
}

/// The warm-start points of `opts.warm_start` in the swarm's search
/// coordinates (empty without a warm start).
fn warm_seeds(
    problem: &Problem,
    map: &SearchMap,
    opts: &CalibrationOptions,
) -> Result<Vec<Vec<f64>>, FitError> {
    use rand::{Rng, SeedableRng};
    let Some(w) = &opts.warm_start else {
        return Ok(vec![]);
    };
    let b = problem.bounds();
    let mut xs: Vec<Vec<f64>> = vec![];
    for (i, p) in w.points.iter().enumerate() {
        let x: Vec<f64> = problem
            .free
            .iter()
            .enumerate()
            .map(|(j, f)| match p.get(&f.name) {
                Some(v) if v.is_finite() => Ok(v.clamp(b.lo()[j], b.hi()[j])),
                Some(v) => Err(FitError::input(
                    format!("warm_start/points/{i}/{}", f.name),
                    format!("must be a finite number, found {v}"),
                )),
                None => Ok(0.5 * (b.lo()[j] + b.hi()[j])),
            })
            .collect::<Result<_, _>>()?;
        xs.push(x);
    }
    if w.samples > 0 {
        let Some(first) = xs.first().cloned() else {
            return Err(FitError::input(
                "warm_start/samples",
                "needs a point to draw around",
            ));
        };
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(opts.seed ^ 0x5741_524d_5354_4152);
        for _ in 0..w.samples.min(10_000) {
            let x: Vec<f64> = problem
                .free
                .iter()
                .enumerate()
                .map(|(j, f)| {
                    let s = w.spread.get(&f.name).copied().unwrap_or(0.0).abs();
                    let s = if s.is_finite() { s } else { 0.0 };
                    let u: f64 = rng.random::<f64>() * 2.0 - 1.0;
                    (first[j] + 2.0 * s * u).clamp(b.lo()[j], b.hi()[j])
                })
                .collect();
            xs.push(x);
        }
    }
    Ok(xs.iter().map(|x| map.to_u(x)).collect())
}

/// The Gauss-Newton Hessian `2 J^T J` and gradient `2 J^T r` of the cost
/// at `x` (physical units), from the Levenberg–Marquardt Jacobian when it
/// was evaluated at `x`, else from a central-difference Jacobian (step
/// `hessian_step` of each bound width, one batch of `2 d` fine runs).
#[allow(clippy::type_complexity)]
fn gauss_newton(
    ctx: &Ctx<'_>,
    x: &[f64],
    lm: Option<&LmResult>,
) -> Option<(Vec<Vec<f64>>, Vec<f64>, Vec<f64>, String)> {
    let d = x.len();
    let b = ctx.bounds();
    let known = lm.and_then(|l| {
        let same = l.result.best == x;
        l.jacobian
            .clone()
            .filter(|_| same)
            .map(|j| (j, l.residuals.clone()))
    });
    let (jac, r, how) = match known {
        Some((j, r)) => (
            j,
            r,
            format!(
                "the Levenberg-Marquardt Jacobian at the optimum (forward differences, step {} of each bound width)",
                ctx.opts.lm.fd_step
            ),
        ),
        None => {
            let step = ctx.opts.hessian_step;
            let mut pts = vec![x.to_vec()];
            let mut hs = vec![];
            for i in 0..d {
                let h = step * b.width(i);
                let mut up = x.to_vec();
                let mut dn = x.to_vec();
                up[i] = (x[i] + h).min(b.hi()[i]);
                dn[i] = (x[i] - h).max(b.lo()[i]);
                hs.push(up[i] - dn[i]);
                pts.push(up);
                pts.push(dn);
            }
            let rs: Option<Vec<Vec<f64>>> = ctx.evf.residuals(&pts).into_iter().collect();
            let rs = rs?;
            let jac: Vec<Vec<f64>> = (0..d)
                .map(|i| {
                    rs[1 + 2 * i]
                        .iter()
                        .zip(&rs[2 + 2 * i])
                        .map(|(u, v)| if hs[i] > 0.0 { (u - v) / hs[i] } else { 0.0 })
                        .collect()
                })
                .collect();
            (
                jac,
                rs[0].clone(),
                format!(
                    "a central-difference Jacobian of the residuals (step {step} of each bound width)"
                ),
            )
        }
    };
    let h: Vec<Vec<f64>> = (0..d)
        .map(|i| {
            (0..d)
                .map(|j| 2.0 * jac[i].iter().zip(&jac[j]).map(|(p, q)| p * q).sum::<f64>())
                .collect()
        })
        .collect();
    let g: Vec<f64> = (0..d)
        .map(|i| 2.0 * jac[i].iter().zip(&r).map(|(p, q)| p * q).sum::<f64>())
        .collect();
    Some((
        h,
        g,
        x.to_vec(),
        format!(
            "Gauss-Newton Hessian H = 2 J^T J of the mean-squared-error cost from {how}; \
             covariance 2 J H^-1 / (m - p) = s^2 (J^T J)^-1 for independent residuals \
             (J = cost, s^2 = residual variance)"
        ),
    ))
}

/// Continuation in the delay (see
/// [`CalibrationOptions::delay_slice_width`]): one Levenberg–Marquardt
/// search per delay slice at the search step with the delay held at the
/// slice's centre, from the best swarm point of the slice (else the best
/// overall), all in parallel. Returns the slices' best points (full
/// The delay slices of a calibration (`delay_slice_width > 0` and a free
/// delay among at least two free parameters): the delay's bounds cut into
/// `n` slices `delay_slice_width` wide (at most 1000), and the swarm
/// history by cost, from which each slice's search starts.
struct SlicePlan {
    /// Index of the delay among the free parameters.
    j: usize,
    /// Number of slices.
    n: usize,
    /// The delay's lower bound.
    lo: f64,
    /// Half a slice's width.
    half: f64,
    /// The swarm history, best first (not empty).
    pool: Vec<(Vec<f64>, f64)>,
}

impl SlicePlan {
    /// `None` when slicing is off or impossible (or the fit is cancelled).
    fn new(ctx: &Ctx<'_>, generations: &[Generation]) -> Option<SlicePlan> {
        let opts = ctx.opts;
        let problem = ctx.problem;
        let b = ctx.bounds();
        let j = problem
            .free
            .iter()
            .position(|f| f.name == opts.delay_parameter)?;
        if opts.delay_slice_width.is_nan()
            || opts.delay_slice_width <= 0.0
            || problem.dim() < 2
            || ctx.cancelled()
        {
            return None;
        }
        let (lo, hi) = (b.lo()[j], b.hi()[j]);
        let n = ((hi - lo) / opts.delay_slice_width)
            .ceil()
            .clamp(1.0, 1000.0) as usize;
        let mut pool = history_points(generations);
        pool.sort_by(|a, b| a.1.total_cmp(&b.1));
        (!pool.is_empty()).then(|| SlicePlan {
            j,
            n,
            lo,
            half: 0.5 * (hi - lo) / n as f64,
            pool,
        })
    }

    /// The delay at slice `k`'s centre.
    fn centre(&self, k: usize) -> f64 {
        self.lo + (2 * k + 1) as f64 * self.half
    }

    /// Slice `k`'s start: its best swarm point, else the best overall.
    fn start(&self, k: usize) -> Vec<f64> {
        let centre = self.centre(k);
        self.pool
            .iter()
            .find(|(x, _)| (x[self.j] - centre).abs() <= self.half)
            .unwrap_or(&self.pool[0])
            .0
            .clone()
    }

    /// The slices' Levenberg–Marquardt settings: the multi-start's, at
    /// most 6 iterations.
    fn lm_options(&self, opts: &CalibrationOptions) -> LmOptions {
        LmOptions {
            max_iterations: opts.start_iterations.min(6),
            ..coarse_lm_options(opts)
        }
    }
}

/// parameter vectors) with their costs, and the evaluations.
#[allow(clippy::type_complexity)]
fn delay_slices(
    ctx: &Ctx<'_>,
    ck: Option<&Arc<LocalCheckpoints>>,
    generations: &[Generation],
    stages: &mut Vec<StageReport>,
) -> Result<(Vec<(Vec<f64>, f64)>, usize), FitError> {
    let b = ctx.bounds();
    let Some(plan) = SlicePlan::new(ctx, generations) else {
        return Ok((vec![], 0));
    };
    let lm = plan.lm_options(ctx.opts);
    let (results, evaluations, resumed) = lm_batch(
        ctx,
        ck,
        "delay_slices",
        false,
        plan.n,
        |k, hook| -> Result<LmResult, FitError> {
            let sliced = crate::optim::Sliced {
                inner: &ctx.evs,
                index: plan.j,
                value: plan.centre(k),
            };
            let start = plan.start(k);
            let sb = sliced.bounds(b)?;
            let r = levenberg_marquardt_checkpointed(
                &sliced,
                &sb,
                &sliced.narrow(&start),
                &lm,
                ctx.start,
                None,
                hook,
            )?;
            Ok(LmResult {
                result: RefineResult {
                    best: sliced.widen(&r.result.best),
                    ..r.result
                },
                residuals: vec![],
                jacobian: None,
            })
        },
    )?;
    let results: Vec<RefineResult> = results.into_iter().map(|r| r.result).collect();
    stages.push(resumed_stage(
        stage_of(
            "delay_slices",
            &format!(
                "collic bounded Levenberg-Marquardt, {} held (search step)",
                ctx.opts.delay_parameter
            ),
            &results,
            evaluations,
        ),
        ck,
        resumed,
    ));
    Ok((
        results
            .into_iter()
            .filter(|r| r.best_cost.is_finite())
            .map(|r| (r.best, r.best_cost))
            .collect(),
        evaluations,
    ))
}

/// A batch of `n` parallel Levenberg–Marquardt searches of the local
/// stages (`run(k, hook)` runs search `k`), checkpointed through `ck` (see
/// [`LocalCheckpoints`]): replayed when the resumed checkpoint finished
/// it, continued when it was running. Returns the results in order, their
/// simulations and whether the batch came from the checkpoint
/// (`Some(true)`: whole, `Some(false)`: continued).
#[allow(clippy::type_complexity)]
fn lm_batch(
    ctx: &Ctx<'_>,
    ck: Option<&Arc<LocalCheckpoints>>,
    stage: &str,
    fine: bool,
    n: usize,
    run: impl Fn(usize, Option<LmCheckpoint>) -> Result<LmResult, FitError> + Sync,
) -> Result<(Vec<LmResult>, usize, Option<bool>), FitError> {
    let total = |rs: &[LmResult]| rs.iter().map(|r| r.result.evaluations).sum::<usize>();
    let Some(ck) = ck else {
        let rs: Vec<LmResult> = (0..n)
            .into_par_iter()
            .map(|k| run(k, None))
            .collect::<Result<_, _>>()?;
        let ev = total(&rs);
        return Ok((rs, ev, None));
    };
    let counts = |e: &Evaluator<'_>| (e.evaluations(), e.diverged());
    match ck.begin(stage, fine, n, counts(&ctx.evs), counts(&ctx.evf))? {
        BatchStart::Replayed(rs) => {
            let ev = total(&rs);
            Ok((rs, ev, Some(true)))
        }
        BatchStart::Run(slots, resumed) => {
            let rs: Vec<LmResult> = slots
                .into_par_iter()
                .enumerate()
                .map(|(k, slot)| {
                    let from = match slot {
                        SearchSlot::Done { result } => return Ok(result),
                        SearchSlot::Running { solver, state } => Some((solver, state)),
                        SearchSlot::Pending => None,
                    };
                    let r = run(k, Some(ck.hook(k, from)))?;
                    ck.done(k, &r);
                    Ok(r)
                })
                .collect::<Result<_, FitError>>()?;
            if !ctx.cancelled() {
                ck.finish(&rs, counts(&ctx.evs), counts(&ctx.evf));
            }
            let ev = total(&rs);
            Ok((rs, ev, resumed.then_some(false)))
        }
    }
}

/// `report` marked as resumed from `ck`'s checkpoint when `resumed`.
fn resumed_stage(
    report: StageReport,
    ck: Option<&Arc<LocalCheckpoints>>,
    resumed: Option<bool>,
) -> StageReport {
    match (resumed, ck.and_then(|c| c.resumed_at())) {
        (Some(whole), Some(at)) => report.resumed(at, whole),
        _ => report,
    }
}

/// The Levenberg–Marquardt settings of a multi-start search at the search step.
fn coarse_lm_options(opts: &CalibrationOptions) -> LmOptions {
    LmOptions {
        max_iterations: opts.start_iterations,
        target_cost: 0.0,
        function_tolerance: opts
            .start_function_tolerance
            .max(opts.lm.function_tolerance),
        ..opts.lm.clone()
    }
}

/// Levenberg–Marquardt stages (MSE objectives of smooth controllers):
/// parallel multi-start LM at the search step, fine LM from the best
/// distinct results, restart rounds while the fine cost stays far above
/// the noise level.
fn least_squares(
    ctx: &Ctx<'_>,
    ck: Option<&Arc<LocalCheckpoints>>,
    generations: &[Generation],
    stages: &mut Vec<StageReport>,
) -> Result<LocalOutcome, FitError> {
    let opts = ctx.opts;
    let bounds = ctx.bounds();
    let coarse_opts = coarse_lm_options(opts);
    let fine_opts = LmOptions {
        max_iterations: opts.refine.max_iterations,
        target_cost: opts.lm.target_cost.max(ctx.target),
        ..opts.lm.clone()
    };
    // The noise level the fit should reach (floored by the polish target).
    let noise_cost = ctx
        .problem
        .objective
        .noise_cost()
        .map(|c| c.max(ctx.target));
    let mut avoid: Vec<Vec<f64>> = vec![];
    let mut local: Vec<RefineResult> = vec![];
    let mut fine: Vec<LmResult> = vec![];
    let mut fine_start_cost = None;
    let mut n_local = 0;
    // Continuation in the delay: the best slice of each delay joins the
    // candidates of the first round.
    let slices = delay_slices(ctx, ck, generations, stages)?;
    n_local += slices.1;
    for round in 0..=opts.restarts {
        if ctx.cancelled() {
            break;
        }
        let starts = if round == 0 && !slices.0.is_empty() {
            let mut pool = history_points(generations);
            pool.extend(slices.0.iter().cloned());
            select_from(pool, &ctx.map, opts.starts, opts.start_radius, &avoid)
        } else {
            select_starts(
                generations,
                &ctx.map,
                opts.starts,
                opts.start_radius,
                &avoid,
            )
        };
        if starts.is_empty() {
            break;
        }
        let stage = if round == 0 { "multi_start" } else { "restart" };
        let (results, evaluations, resumed) =
            lm_batch(ctx, ck, stage, false, starts.len(), |k, hook| {
                levenberg_marquardt_checkpointed(
                    &ctx.evs,
                    bounds,
                    &starts[k].0,
                    &coarse_opts,
                    ctx.start,
                    None,
                    hook,
                )
            })?;
        n_local += evaluations;
        for (x0, _) in &starts {
            avoid.push(ctx.map.to_u(x0));
        }
        let coarse: Vec<RefineResult> = results.into_iter().map(|r| r.result).collect();
        for c in &coarse {
            avoid.push(ctx.map.to_u(&c.best));
        }
        stages.push(resumed_stage(
            stage_of(
                stage,
                "collic bounded Levenberg-Marquardt (search step)",
                &coarse,
                evaluations,
            ),
            ck,
            resumed,
        ));
        if let Some(b) = best_of(&coarse) {
            ctx.report("local", coarse.len(), ctx.total_evaluations(), b);
        }
        // Fine searches from the best distinct results within a factor
        // of the best (the coarse step may rank close basins wrongly).
        let mut ranked: Vec<&RefineResult> = coarse.iter().collect();
        ranked.sort_by(|a, b| a.best_cost.total_cmp(&b.best_cost));
        let best_coarse = ranked.first().map(|r| r.best_cost).unwrap_or(f64::INFINITY);
        let mut cands: Vec<Vec<f64>> = vec![];
        for r in ranked {
            if cands.len() >= opts.fine_starts.max(1) {
                break;
            }
            if r.best_cost > 2.0 * best_coarse.max(1e-300) && !cands.is_empty() {
                break;
            }
            let u = ctx.map.to_u(&r.best);
            let done = fine
                .iter()
                .any(|f| dist(&ctx.map.to_u(&f.result.best), &u) < 0.25 * opts.start_radius);
            if done
                || cands
                    .iter()
                    .any(|c| dist(&ctx.map.to_u(c), &u) < 0.25 * opts.start_radius)
            {
                continue;
            }
            cands.push(r.best.clone());
        }
        local.extend(coarse);
        if ctx.cancelled() || cands.is_empty() {
            break;
        }
        // The parallel fine searches report only improvements of the best
        // cost so far (one monotone `refine` series).
        let best_seen = Mutex::new(f64::INFINITY);
        let merged = |pr: &Progress<'_>| {
            if let Some(f) = ctx.progress {
                let better = match best_seen.lock() {
                    Ok(mut b) if pr.best_cost <= *b => {
                        *b = pr.best_cost;
                        true
                    }
                    _ => false,
                };
                if better {
                    f(pr);
                }
            }
        };
        let fwd = ctx.progress.map(|_| &merged as &ProgressFn<'_>);
        let (runs, evaluations, resumed) =
            lm_batch(ctx, ck, "fine", true, cands.len(), |k, hook| {
                levenberg_marquardt_checkpointed(
                    &ctx.evf, bounds, &cands[k], &fine_opts, ctx.start, fwd, hook,
                )
            })?;
        if fine_start_cost.is_none() {
            fine_start_cost = runs
                .iter()
                .filter_map(|r| r.result.steps.first().map(|s| s.cost))
                .min_by(f64::total_cmp);
        }
        let rs: Vec<RefineResult> = runs.iter().map(|r| r.result.clone()).collect();
        stages.push(resumed_stage(
            stage_of(
                "fine",
                "collic bounded Levenberg-Marquardt (fine step)",
                &rs,
                evaluations,
            ),
            ck,
            resumed,
        ));
        if let Some(b) = best_of(&rs) {
            ctx.report("fine", rs.len(), ctx.total_evaluations(), b);
        }
        fine.extend(runs);
        let best = fine
            .iter()
            .map(|f| f.result.best_cost)
            .fold(f64::INFINITY, f64::min);
        match noise_cost {
            Some(nc) if best > opts.restart_ratio * nc => continue,
            _ => break,
        }
    }
    let k = (0..fine.len()).min_by(|&a, &b| {
        fine[a]
            .result
            .best_cost
            .total_cmp(&fine[b].result.best_cost)
    });
    let lm = match k {
        Some(k) => fine.swap_remove(k),
        None => {
            // cancelled (or no start): the best point known, unrefined
            let b = best_of(&local).cloned();
            let (x, c) = match b {
                Some(b) => (b.best, b.best_cost),
                None => {
                    let g = generations
                        .last()
                        .ok_or_else(|| FitError::Optimiser("no swarm generation".into()))?;
                    (g.best_position.clone(), g.best_cost)
                }
            };
            // report the fine cost unless cancelled
            let c = if ctx.cancelled() {
                c
            } else {
                ctx.evf.costs(std::slice::from_ref(&x))[0].unwrap_or(c)
            };
            let r = RefineResult {
                best: x.clone(),
                best_cost: c,
                steps: vec![],
                stop: if ctx.cancelled() {
                    Stop::Cancelled
                } else {
                    Stop::Disabled
                },
                evaluations: 0,
            };
            LmResult {
                result: r,
                residuals: vec![],
                jacobian: None,
            }
        }
    };
    Ok(LocalOutcome {
        best: lm.result.clone(),
        lm: Some(lm),
        fine_start_cost,
        local,
        mapping: vec![],
        other_fine: fine.into_iter().map(|f| f.result).collect(),
        n_local,
        n_map_coarse: 0,
        n_map_fine: 0,
    })
}

/// One local search of the derivative-based or derivative-free methods
/// from `x0` (cost `c0`) on `f`.
fn local_search(
    ctx: &Ctx<'_>,
    f: &dyn BatchCost,
    x0: &[f64],
    c0: f64,
    iterations: usize,
    // (compass step, simplex step fraction, simplex size tolerance)
    (compass, frac, size): (f64, f64, f64),
) -> RefineResult {
    let bounds = ctx.bounds();
    match ctx.opts.local_method {
        LocalMethod::Gradient | LocalMethod::LeastSquares => refine(
            f,
            bounds,
            x0,
            c0,
            &RefineOptions {
                max_iterations: iterations,
                ..ctx.opts.refine.clone()
            },
            ctx.start,
            None,
        ),
        LocalMethod::Pattern => {
            pattern_search(f, bounds, x0, c0, compass, 1e-4, iterations * 4, ctx.start)
        }
        LocalMethod::Simplex => nelder_mead(
            f,
            bounds,
            x0,
            c0,
            &ctx.rel_steps(x0, frac),
            size,
            iterations * 4,
            f64::NEG_INFINITY,
            ctx.start,
        ),
    }
}

fn solver_name(m: LocalMethod) -> &'static str {
    match m {
        LocalMethod::Gradient | LocalMethod::LeastSquares => "collic projected BFGS",
        LocalMethod::Pattern => "collic compass search",
        LocalMethod::Simplex => "collic bounded Nelder-Mead",
    }
}

/// The BFGS / compass / simplex stages: parallel multi-start at the
/// search step, output space mapping, fine search(es).
fn legacy_local(
    ctx: &Ctx<'_>,
    journal: Option<&Arc<Journal>>,
    pso_best: &[f64],
    pso_cost: f64,
    generations: &[Generation],
    stages: &mut Vec<StageReport>,
) -> LocalOutcome {
    // Journal marks: a stage starts (the journal's (hits, simulations)
    // then), a stage's report marked as resumed when the journal gave it
    // simulations (whole when it ran none of its own).
    let begin = |name: &str| {
        journal.map(|j| {
            j.stage(name);
            (j.hits(), j.recorded())
        })
    };
    let mark = |report: StageReport, at_start: Option<(usize, usize)>| match (
        journal.and_then(|j| j.resumed_at().map(|at| (j, at))),
        at_start,
    ) {
        (Some((j, at)), Some((hits, recorded))) if j.hits() > hits => {
            report.resumed(at, j.recorded() == recorded)
        }
        _ => report,
    };
    let mut mark_start = begin("multi_start");
    let opts = ctx.opts;
    let problem = ctx.problem;
    let bounds = ctx.bounds();
    let (evs, evf) = (&ctx.evs, &ctx.evf);
    let solver = solver_name(opts.local_method);
    let start_solver = if opts.least_squares_starts && evs.has_residuals() {
        "collic bounded Levenberg-Marquardt"
    } else {
        solver
    };
    // Multi-start: local searches at the search step from the best
    // mutually distant points of the whole swarm history, in parallel.
    let before_slices = evs.evaluations();
    let starts = reflex::multi_starts(ctx, generations, stages);
    let before = evs.evaluations();
    let lm_starts = opts.least_squares_starts && evs.has_residuals();
    let coarse_lm = coarse_lm_options(opts);
    let local: Vec<RefineResult> = if ctx.cancelled() {
        vec![]
    } else {
        starts
            .par_iter()
            .map(|(x0, c0)| {
                if lm_starts {
                    levenberg_marquardt(evs, bounds, x0, &coarse_lm, ctx.start, None)
                        .map(|r| r.result)
                        .unwrap_or_else(|_| RefineResult {
                            best: x0.clone(),
                            best_cost: *c0,
                            steps: vec![],
                            stop: Stop::Cancelled,
                            evaluations: 0,
                        })
                } else {
                    local_search(ctx, evs, x0, *c0, opts.start_iterations, (0.05, 0.2, 0.02))
                }
            })
            .collect()
    };
    let n_local = evs.evaluations() - before;
    if !local.is_empty() {
        stages.push(mark(
            stage_of(
                "multi_start",
                &format!("{start_solver} (search step)"),
                &local,
                n_local,
            ),
            mark_start,
        ));
    }
    // The reflex's smoothing-width continuation (its own stage report).
    let narrow_start = begin("smoothing_continuation");
    let pushed = stages.len();
    let (local, n_narrow) = reflex::narrow(ctx, journal, local, generations, stages);
    if stages.len() > pushed {
        if let Some(last) = stages.pop() {
            stages.push(mark(last, narrow_start));
        }
    }
    let n_local = n_local + n_narrow + before - before_slices;
    if opts.space_mapping_iterations > 0 {
        mark_start = begin("space_mapping");
    }
    if let Some(best) = best_of(&local) {
        ctx.report("local", local.len(), evs.evaluations(), best);
    }
    let (x_start, _) = local
        .iter()
        .map(|r| (r.best.clone(), r.best_cost))
        .chain(std::iter::once((pso_best.to_vec(), pso_cost)))
        .min_by(|a, b| a.1.total_cmp(&b.1))
        .unwrap_or((pso_best.to_vec(), pso_cost));
    // Output space mapping: optimise the search-step model corrected by the
    // fine-minus-coarse signal difference at the current point (so its
    // cost there equals the fine cost), re-anchor at the new point, repeat.
    let mut x_cur = x_start.clone();
    let mut f_cur = None;
    let mut mapping = vec![];
    let mut n_map_coarse = 0;
    let mut n_map_fine = 0;
    let mut map_stop = None;
    if !ctx.cancelled() {
        for pass in 0..opts.space_mapping_iterations {
            if ctx.cancelled() || f_cur.is_some_and(|f| f <= ctx.target) {
                break;
            }
            let anchor = |k: u32, fidelity: Fidelity| match journal {
                Some(j) => j.signals(SOURCE_ANCHOR + 2 * pass as u32 + k, &x_cur, || {
                    problem.signals(&x_cur, fidelity)
                }),
                None => problem.signals(&x_cur, fidelity),
            };
            let (Ok(sf), Ok(sc)) = (anchor(0, Fidelity::Fine), anchor(1, Fidelity::Search)) else {
                break;
            };
            n_map_fine += 1;
            n_map_coarse += 1;
            let fc = problem.objective.cost_of_signals(&sf);
            f_cur = Some(fc);
            let corr: Signals = sf
                .iter()
                .zip(&sc)
                .map(|(a, b)| {
                    a.iter()
                        .zip(b)
                        .map(|(u, v)| u.iter().zip(v).map(|(p, q)| p - q).collect())
                        .collect()
                })
                .collect();
            let evc = Evaluator::new(problem, Fidelity::Search, ctx.cancel)
                .with_smoothing(ctx.smoothing)
                .with_corrections(corr);
            if let Some(j) = journal {
                evc.attach(j, SOURCE_MAPPED + pass as u32);
            }
            let r = local_search(
                ctx,
                &evc,
                &x_cur,
                fc,
                opts.start_iterations,
                (0.01, 0.05, 0.05),
            );
            n_map_coarse += evc.evaluations();
            map_stop = Some(r.stop);
            let Some(f_new) = evf.costs(std::slice::from_ref(&r.best))[0] else {
                break;
            };
            mapping.push(r.steps);
            if f_new < fc {
                let rel = (fc - f_new) / fc.abs().max(1e-300);
                x_cur = r.best;
                f_cur = Some(f_new);
                if rel < 1e-3 {
                    break;
                }
            } else {
                break;
            }
        }
    }
    if let Some(s) = map_stop {
        stages.push(mark(
            StageReport::new(
                "space_mapping",
                &format!("{solver} (corrected search step)"),
                s,
                mapping.len(),
                mapping
                    .last()
                    .map(|m| m.len().saturating_sub(1))
                    .unwrap_or(0),
                n_map_coarse + n_map_fine,
                f_cur.unwrap_or(f64::NAN),
            ),
            mark_start,
        ));
    }
    mark_start = begin("fine");
    let x_start = x_cur;
    // The start's cost at the fine step (the refinement's start).
    let f0 = if ctx.cancelled() {
        None
    } else if f_cur.is_some() {
        f_cur
    } else {
        evf.costs(std::slice::from_ref(&x_start))[0]
    };
    let disabled = |x: &[f64], c: f64| RefineResult {
        best: x.to_vec(),
        best_cost: c,
        steps: vec![],
        stop: if ctx.cancelled() {
            Stop::Cancelled
        } else {
            Stop::Disabled
        },
        evaluations: 0,
    };
    let refine_opts = RefineOptions {
        target_cost: opts.refine.target_cost.max(ctx.target),
        ..opts.refine.clone()
    };
    let before = evf.evaluations();
    let mut fine_runs: Vec<RefineResult> = vec![];
    let r = match f0 {
        Some(f0) if opts.local_method == LocalMethod::Pattern => pattern_search(
            evf,
            bounds,
            &x_start,
            f0,
            2e-3,
            1e-5,
            opts.refine.max_iterations,
            ctx.start,
        ),
        Some(f0) if opts.local_method == LocalMethod::Simplex => {
            // Fine, exact-law simplex searches from the best distinct
            // candidates (the best multi-start results by their search-step
            // cost, the point reached so far first).
            let mut cands: Vec<(Vec<f64>, Option<f64>)> = vec![(x_start.clone(), Some(f0))];
            let mut ranked: Vec<&RefineResult> = local.iter().collect();
            ranked.sort_by(|a, b| a.best_cost.total_cmp(&b.best_cost));
            for l in ranked {
                if cands.len() >= opts.fine_starts.max(1) {
                    break;
                }
                let u = ctx.map.to_u(&l.best);
                let far = cands
                    .iter()
                    .all(|(c, _)| dist(&u, &ctx.map.to_u(c)) >= 0.25 * opts.start_radius);
                if far {
                    cands.push((l.best.clone(), None));
                }
            }
            let missing: Vec<Vec<f64>> = cands
                .iter()
                .filter(|(_, c)| c.is_none())
                .map(|(x, _)| x.clone())
                .collect();
            let mut fc = evf.costs(&missing).into_iter();
            for (_, c) in cands.iter_mut().filter(|(_, c)| c.is_none()) {
                *c = fc.next().flatten();
            }
            for (x0, c0) in &cands {
                let Some(c0) = *c0 else { continue };
                if ctx.cancelled() || fine_runs.iter().any(|r| r.best_cost <= ctx.target) {
                    break;
                }
                let run = reflex::polish(ctx, journal, evf, x0, c0);
                fine_runs.push(run);
                if let Some(r) = fine_runs.last() {
                    ctx.report("fine", fine_runs.len(), ctx.total_evaluations(), r);
                }
            }
            let best = (0..fine_runs.len())
                .min_by(|&a, &b| fine_runs[a].best_cost.total_cmp(&fine_runs[b].best_cost));
            match best {
                Some(k) => fine_runs.swap_remove(k),
                None => disabled(&x_start, f0),
            }
        }
        Some(f0) => refine(
            evf,
            bounds,
            &x_start,
            f0,
            &refine_opts,
            ctx.start,
            ctx.progress,
        ),
        None => disabled(&x_start, pso_cost),
    };
    stages.push(mark(
        StageReport::new(
            "fine",
            &format!("{solver} (fine step)"),
            r.stop,
            1 + fine_runs.len(),
            r.steps.len().saturating_sub(1),
            evf.evaluations() - before,
            r.best_cost,
        ),
        mark_start,
    ));
    // The reflex's restart round while the fit stays far above the noise
    // (its own stage report; the better result replaces the fine one).
    let mut r = r;
    let fine_all: Vec<RefineResult> = std::iter::once(&r).chain(&fine_runs).cloned().collect();
    if opts.local_method == LocalMethod::Simplex && reflex::restart_due(ctx, &fine_all) {
        let restart_start = begin("restart");
        if let Some((mut rs, n)) = reflex::restart(ctx, journal, evf, &local, &fine_all) {
            stages.push(mark(
                stage_of(
                    "restart",
                    "collic bounded Levenberg-Marquardt on the narrow smoothed law, then bounded Nelder-Mead and Gauss-Newton polish on the exact law (fine step)",
                    &rs,
                    n,
                ),
                restart_start,
            ));
            if let Some(b) = best_of(&rs) {
                ctx.report("fine", rs.len(), ctx.total_evaluations(), b);
            }
            let k = (0..rs.len()).min_by(|&a, &b| rs[a].best_cost.total_cmp(&rs[b].best_cost));
            if let Some(k) = k.filter(|&k| rs[k].best_cost < r.best_cost) {
                let b = rs.swap_remove(k);
                fine_runs.push(std::mem::replace(&mut r, b));
            }
            fine_runs.extend(rs);
        }
    }
    LocalOutcome {
        best: r,
        lm: None,
        fine_start_cost: f0,
        local,
        mapping,
        other_fine: fine_runs,
        n_local,
        n_map_coarse,
        n_map_fine,
    }
}

/// Relative scales of [`scaled_gauss_newton`] in the reflex's fine stage,
/// largest first (fractions of each parameter's distance from its lower
/// bound): the bowl of the exact-law cost is about 0.1 % wide.
const POLISH_SCALES: [f64; 3] = [1e-2, 3e-3, 1e-3];
/// Evaluation budget of [`scaled_gauss_newton`] in the reflex's fine stage.
const POLISH_EVALUATIONS: usize = 100;
/// Gauss-Newton iterations at one scale of [`scaled_gauss_newton`].
const POLISH_ITERATIONS: usize = 3;

/// Least-squares polish of a cost that is jagged at small scales (the
/// exact on/off reflex law at the fine step): Gauss-Newton on a residual
/// model fitted over a stencil of width `h`, at the shrinking relative
/// scales `scales` (`h_i = s * (x_i - lo_i)`, at least `s` times 0.5 % of
/// the bound width), at most `max_evaluations` runs.
///
/// The exact reflex law switches on or off at the integrator's stages, so
/// its response, and the cost, change in jumps as a switching instant
/// moves from one stage to the next (and a strain peak that grazes the
/// threshold fires the reflex for a whole stage or not at all): within
/// about 1e-4 of each parameter the cost is constant, a little further it
/// jumps by tens of percent (and near the cliffs of the delay by several
/// times), on top of a smooth bowl only about 0.1 % wide (cost within 10 %
/// of its minimum). Finite differences at a small step see the jumps; a
/// simplex on them stalls. Here the residual vector is fitted by a linear
/// model (least squares, intercept and Jacobian) through the centre and
/// the `2 d` stencil points `x +- h e_i`, i.e. a Jacobian and a residual
/// averaged over the stencil, which follow the bowl and not the jumps;
/// the Gauss-Newton step of that model (bounded to `4 h` per axis) and its
/// half are tried, the best point evaluated so far becomes the centre, and
/// the scale shrinks when the step no longer improves it. Every batch (the
/// stencil, the two trial points) is evaluated in parallel.
fn scaled_gauss_newton(
    ctx: &Ctx<'_>,
    f: &dyn BatchCost,
    x0: &[f64],
    c0: f64,
    scales: &[f64],
    max_evaluations: usize,
) -> RefineResult {
    let b = ctx.bounds();
    let d = x0.len();
    // Simulations this search asked for, counted here rather than read off
    // `f`: `f` may be shared with searches running beside this one (the
    // restart round polishes its picks in parallel), and a budget read off
    // a shared counter would stop this search at a schedule-dependent
    // point (a resumed fit would then differ from the uninterrupted one).
    let mut used = 0usize;
    let mut steps = vec![crate::optim::RefineStep {
        iteration: 0,
        params: x0.to_vec(),
        cost: c0,
        projected_gradient: f64::NAN,
        step_length: 0.0,
        evaluations: 0,
        elapsed_s: ctx.start.elapsed().as_secs_f64(),
    }];
    let mut best = (x0.to_vec(), c0);
    let mut stop = Stop::FunctionTolerance;
    let ssq = |r: &[f64]| r.iter().map(|v| v * v).sum::<f64>();
    let first = f.residuals(std::slice::from_ref(&best.0)).pop();
    used += 1;
    let Some(Some(mut r_best)) = first else {
        return RefineResult {
            best: best.0,
            best_cost: c0,
            steps,
            stop: Stop::Cancelled,
            evaluations: used,
        };
    };
    best.1 = ssq(&r_best);
    let mut iteration = 0;
    'scales: for &s in scales {
        for _ in 0..POLISH_ITERATIONS {
            if f.cancelled() {
                stop = Stop::Cancelled;
                break 'scales;
            }
            if best.1 <= ctx.target {
                stop = Stop::TargetCost;
                break 'scales;
            }
            if used + 2 * d + 2 > max_evaluations {
                stop = Stop::MaxEvaluations;
                break 'scales;
            }
            let x = best.0.clone();
            let h: Vec<f64> = (0..d)
                .map(|i| s * (x[i] - b.lo()[i]).abs().max(5e-3 * b.width(i)))
                .collect();
            // stencil
            let mut pts = vec![];
            for i in 0..d {
                for sign in [1.0, -1.0] {
                    let mut p = x.clone();
                    p[i] = (x[i] + sign * h[i]).clamp(b.lo()[i], b.hi()[i]);
                    pts.push(p);
                }
            }
            let rs: Option<Vec<Vec<f64>>> = f.residuals(&pts).into_iter().collect();
            used += pts.len();
            let Some(rs) = rs else {
                stop = Stop::Cancelled;
                break 'scales;
            };
            // linear model r(x + h z) = a + J z, least squares over the
            // centre and the stencil (z in units of h)
            let mut zs: Vec<Vec<f64>> = vec![vec![0.0; d]];
            zs.extend(
                pts.iter()
                    .map(|p| (0..d).map(|i| (p[i] - x[i]) / h[i]).collect()),
            );
            let mut all_r: Vec<&Vec<f64>> = vec![&r_best];
            all_r.extend(rs.iter());
            let n = d + 1;
            let mut ata = vec![vec![0.0; n]; n];
            for z in &zs {
                let row: Vec<f64> = std::iter::once(1.0).chain(z.iter().copied()).collect();
                for p in 0..n {
                    for q in 0..n {
                        ata[p][q] += row[p] * row[q];
                    }
                }
            }
            let Some(inv) = spd_inverse(&ata) else {
                break;
            };
            // coefficient vectors: coef[p] = sum_k (inv row_k)[p] r_k
            let m = r_best.len();
            let mut coef = vec![vec![0.0; m]; n];
            for (z, r) in zs.iter().zip(&all_r) {
                let row: Vec<f64> = std::iter::once(1.0).chain(z.iter().copied()).collect();
                let w: Vec<f64> = (0..n)
                    .map(|p| (0..n).map(|q| inv[p][q] * row[q]).sum())
                    .collect();
                for p in 0..n {
                    for (c, v) in coef[p].iter_mut().zip(r.iter()) {
                        *c += w[p] * v;
                    }
                }
            }
            let a = &coef[0];
            let jac = &coef[1..];
            let mut jtj = vec![vec![0.0; d]; d];
            let mut jta = vec![0.0; d];
            for i in 0..d {
                for j in 0..d {
                    jtj[i][j] = jac[i].iter().zip(&jac[j]).map(|(p, q)| p * q).sum();
                }
                jta[i] = jac[i].iter().zip(a).map(|(p, q)| p * q).sum();
            }
            for (i, row) in jtj.iter_mut().enumerate() {
                row[i] += 1e-6 * row[i] + 1e-300;
            }
            let Some(jinv) = spd_inverse(&jtj) else {
                break;
            };
            let mut z: Vec<f64> = (0..d)
                .map(|i| -(0..d).map(|j| jinv[i][j] * jta[j]).sum::<f64>())
                .collect();
            let zmax = z.iter().fold(0.0f64, |m, v| m.max(v.abs()));
            if zmax > 4.0 {
                for v in &mut z {
                    *v *= 4.0 / zmax;
                }
            }
            let trial = |t: f64| -> Vec<f64> {
                (0..d)
                    .map(|i| (x[i] + t * z[i] * h[i]).clamp(b.lo()[i], b.hi()[i]))
                    .collect()
            };
            let tries = vec![trial(1.0), trial(0.5)];
            let rt: Option<Vec<Vec<f64>>> = f.residuals(&tries).into_iter().collect();
            used += tries.len();
            let Some(rt) = rt else {
                stop = Stop::Cancelled;
                break 'scales;
            };
            let before = best.1;
            let mut stepped = false;
            for (k, (p, r)) in pts.iter().zip(rs).chain(tries.iter().zip(rt)).enumerate() {
                let c = ssq(&r);
                if c < best.1 {
                    best = (p.clone(), c);
                    r_best = r;
                    stepped = k >= 2 * d;
                }
            }
            iteration += 1;
            steps.push(crate::optim::RefineStep {
                iteration,
                params: best.0.clone(),
                cost: best.1,
                projected_gradient: f64::NAN,
                step_length: dist(&x, &best.0),
                evaluations: used,
                elapsed_s: ctx.start.elapsed().as_secs_f64(),
            });
            if !stepped || best.1 > before * (1.0 - 1e-3) {
                // the model's step no longer helps at this scale
                continue 'scales;
            }
        }
    }
    RefineResult {
        best: best.0,
        best_cost: best.1,
        steps,
        stop,
        evaluations: used,
    }
}

/// Chain two results of successive searches (the second started at the
/// first's best).
fn chain(mut a: RefineResult, b: RefineResult) -> RefineResult {
    let off = a.evaluations;
    let it = a.steps.len();
    a.steps.extend(b.steps.into_iter().skip(1).map(|mut s| {
        s.iteration += it;
        s.evaluations += off;
        s
    }));
    RefineResult {
        best: b.best,
        best_cost: b.best_cost,
        steps: a.steps,
        stop: b.stop,
        evaluations: off + b.evaluations,
    }
}

/// The exact-law fine polish of a reflex calibration: a Nelder–Mead
/// simplex (steps 3 % of each value, `refine.max_iterations`) brings the
/// start into the narrow bowl of the exact-law cost, then
/// [`scaled_gauss_newton`] at [`POLISH_SCALES`] polishes it where the
/// simplex stalls on the cost's jumps (MSE objectives; others keep the
/// simplex result).
fn polish_exact(ctx: &Ctx<'_>, evf: &Evaluator<'_>, x0: &[f64], c0: f64) -> RefineResult {
    let b = ctx.bounds();
    let r = nelder_mead(
        evf,
        b,
        x0,
        c0,
        &ctx.rel_steps(x0, 0.03),
        0.02,
        ctx.opts.refine.max_iterations,
        ctx.target,
        ctx.start,
    );
    if !evf.has_residuals() || ctx.cancelled() || r.best_cost <= ctx.target {
        return r;
    }
    let (x, c) = (r.best.clone(), r.best_cost);
    let g = scaled_gauss_newton(ctx, evf, &x, c, &POLISH_SCALES, POLISH_EVALUATIONS);
    chain(r, g)
}
