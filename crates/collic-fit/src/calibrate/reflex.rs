//! The reflex's global phase beyond the smoothed-law swarm (issue 12):
//! a continuation in the delay for the multi-start candidates and a
//! continuation in the smoothing width between the smoothed multi-start
//! searches and the exact-law fine stage. A child module of `pipeline`
//! (it uses the pipeline's context and helpers).
//!
//! Why (docs/calibration.md, "Population benchmark"): in the population's
//! wrong-basin fits the swarm never sampled the truth's basin (no swarm
//! point within 10 % of the truth, none below the smoothed cost at the
//! truth), although the smoothed law's local minimum next to the truth is
//! 20-300 x lower than what the multi-start searches reached: the
//! smoothed cost is sharp in the delay, and the multi-start searches from
//! the best swarm points stay in a wrong delay basin. And with a strain
//! width comparable to a low threshold, the smoothed law's minimum moves
//! far from the truth (the smoothed law fires partly well below the
//! threshold), so the exact fine stage starts outside the exact law's
//! narrow bowl.

use super::super::options::REFLEX_RESTART_STARTS;
use super::{
    chain, coarse_lm_options, delay_slices, dist, history_points, polish_exact, select_from,
    select_starts, Ctx, Evaluator, Fidelity, RefineResult, SlicePlan, StageReport,
};
use crate::checkpoint::{Journal, SOURCE_FINE_SMOOTHED, SOURCE_NARROW, SOURCE_RESTART};
use crate::optim::{
    levenberg_marquardt, nelder_mead, BatchCost, Generation, LmOptions, Sliced, Stop,
};
use rayon::prelude::*;
use std::sync::Arc;

/// The multi-start points of a reflex calibration: the best mutually
/// distant points of the swarm history, joined (with a smoothed law and
/// `delay_slice_width > 0`) by the results of the delay slices at the
/// global phases' width (`delay_slices`: the other parameters fitted with
/// the delay held at each slice's centre; it pushes its stage report).
/// The delay slices at the first narrower width join later, in [`narrow`].
pub(super) fn multi_starts(
    ctx: &Ctx<'_>,
    generations: &[Generation],
    stages: &mut Vec<StageReport>,
) -> Vec<(Vec<f64>, f64)> {
    let opts = ctx.opts;
    if ctx.smoothing > 0.0 && opts.delay_slice_width > 0.0 {
        if let Ok((slices, _)) = delay_slices(ctx, None, generations, stages) {
            if !slices.is_empty() {
                let mut pool = history_points(generations);
                pool.extend(slices);
                return select_from(pool, &ctx.map, opts.starts, opts.start_radius, &[]);
            }
        }
    }
    select_starts(generations, &ctx.map, opts.starts, opts.start_radius, &[])
}

/// The continuation widths of a calibration: `smoothing_continuation`'s
/// widths below the global phases' width (none without smoothing).
fn widths(ctx: &Ctx<'_>) -> Vec<f64> {
    if ctx.smoothing <= 0.0 {
        return vec![];
    }
    ctx.opts
        .smoothing_continuation
        .iter()
        .copied()
        .filter(|w| w.is_finite() && *w > 0.0 && *w < ctx.smoothing)
        .collect()
}

/// Continuation in the delay at width `ev`'s smoothing: the delay's
/// bounds cut into slices `delay_slice_width` wide; in each, the other
/// parameters fitted (Levenberg–Marquardt at the search step, at most 6
/// iterations) with the delay held at the slice's centre, from the best
/// swarm point of the slice (else the best overall), all in parallel.
/// Returns the slices' results (full parameter vectors).
fn slices(ctx: &Ctx<'_>, ev: &Evaluator<'_>, generations: &[Generation]) -> Vec<RefineResult> {
    let b = ctx.bounds();
    let Some(plan) = SlicePlan::new(ctx, generations) else {
        return vec![];
    };
    let lm = plan.lm_options(ctx.opts);
    (0..plan.n)
        .into_par_iter()
        .filter_map(|k| {
            let sliced = Sliced {
                inner: ev,
                index: plan.j,
                value: plan.centre(k),
            };
            let start = plan.start(k);
            let sb = sliced.bounds(b).ok()?;
            let r = levenberg_marquardt(&sliced, &sb, &sliced.narrow(&start), &lm, ctx.start, None)
                .ok()?;
            let r = r.result;
            r.best_cost.is_finite().then(|| RefineResult {
                best: sliced.widen(&r.best),
                steps: r
                    .steps
                    .into_iter()
                    .map(|mut s| {
                        s.params = sliced.widen(&s.params);
                        s
                    })
                    .collect(),
                ..r
            })
        })
        .collect()
}

/// One evaluator per smoothing width of `widths` at `fidelity`, the `k`-th
/// journalled (when there is a journal) under source `source + k`.
fn smoothed_evaluators<'a>(
    ctx: &Ctx<'a>,
    journal: Option<&Arc<Journal>>,
    fidelity: Fidelity,
    widths: &[f64],
    source: u32,
) -> Vec<Evaluator<'a>> {
    let evs: Vec<Evaluator<'a>> = widths
        .iter()
        .map(|w| Evaluator::new(ctx.problem, fidelity, ctx.cancel).with_smoothing(*w))
        .collect();
    if let Some(j) = journal {
        for (k, ev) in evs.iter().enumerate() {
            ev.attach(j, source + k as u32);
        }
    }
    evs
}

/// Continuation in the smoothing width (and, at the first narrower width,
/// in the delay): every distinct multi-start result is refined by a
/// simplex (steps 5 % of each value, `4 start_iterations` iterations) at
/// the search step on the smoothed law of each width of
/// `smoothing_continuation` in turn (narrower than the global phases'
/// width); at the first of them the delay slices ([`slices`]) are fitted
/// too and the best `starts` mutually distant slice results (not within
/// `start_radius` of a refined multi-start result) join the candidates
/// and continue through the remaining widths. So the exact-law fine stage
/// starts from the smoothed minimum closest to the exact law's, in the
/// delay basin the narrow law prefers. The results' costs are those at
/// the narrowest width (the fine stage ranks them at that width). Returns
/// the results and the simulations spent; pushes a
/// `smoothing_continuation` stage report.
pub(super) fn narrow(
    ctx: &Ctx<'_>,
    journal: Option<&Arc<Journal>>,
    local: Vec<RefineResult>,
    generations: &[Generation],
    stages: &mut Vec<StageReport>,
) -> (Vec<RefineResult>, usize) {
    let opts = ctx.opts;
    let widths = widths(ctx);
    if widths.is_empty() || local.is_empty() || ctx.cancelled() {
        return (local, 0);
    }
    let evs = smoothed_evaluators(ctx, journal, Fidelity::Search, &widths, SOURCE_NARROW);
    let refine = |ev: &Evaluator<'_>, r: RefineResult| -> RefineResult {
        if ev.cancelled() {
            return r;
        }
        let Some(c0) = ev.costs(std::slice::from_ref(&r.best))[0] else {
            return r;
        };
        let x0 = r.best.clone();
        let n = nelder_mead(
            ev,
            ctx.bounds(),
            &x0,
            c0,
            &ctx.rel_steps(&x0, CONTINUATION_STEP),
            0.002,
            opts.start_iterations * 4,
            f64::NEG_INFINITY,
            ctx.start,
        );
        chain(r, n)
    };
    // distinct multi-start results only
    let mut local = local;
    local.sort_by(|a, b| a.best_cost.total_cmp(&b.best_cost));
    let mut distinct: Vec<RefineResult> = vec![];
    for r in local {
        let u = ctx.map.to_u(&r.best);
        if distinct
            .iter()
            .all(|c| dist(&ctx.map.to_u(&c.best), &u) >= 0.25 * opts.start_radius)
        {
            distinct.push(r);
        }
    }
    // the first width: the multi-start results and the delay slices
    let mut cands: Vec<RefineResult> = distinct
        .into_par_iter()
        .map(|r| refine(&evs[0], r))
        .collect();
    let mut sl = slices(ctx, &evs[0], generations);
    sl.sort_by(|a, b| a.best_cost.total_cmp(&b.best_cost));
    let n_sliced = sl.len();
    let mut taken = 0;
    for r in sl {
        if taken >= opts.starts {
            break;
        }
        let u = ctx.map.to_u(&r.best);
        if cands
            .iter()
            .all(|c| dist(&ctx.map.to_u(&c.best), &u) >= 0.25 * opts.start_radius)
        {
            cands.push(r);
            taken += 1;
        }
    }
    // the further widths
    for ev in &evs[1..] {
        cands = cands.into_par_iter().map(|r| refine(ev, r)).collect();
    }
    let n: usize = evs.iter().map(|e| e.evaluations()).sum();
    let diverged: usize = evs.iter().map(|e| e.diverged()).sum();
    // They are search-step simulations like the others: counted with the
    // search-step evaluator's (the fit's totals and checkpoints).
    ctx.evs
        .restore_counts(ctx.evs.evaluations() + n, ctx.evs.diverged() + diverged);
    let best = cands
        .iter()
        .min_by(|a, b| a.best_cost.total_cmp(&b.best_cost));
    let solver = format!(
        "collic bounded Nelder-Mead on the smoothed law of width {} ({} delay slices at the first; search step)",
        widths
            .iter()
            .map(|w| format!("{w:e}"))
            .collect::<Vec<_>>()
            .join(", "),
        n_sliced
    );
    stages.push(match best {
        Some(b) => StageReport::new(
            "smoothing_continuation",
            &solver,
            b.stop,
            cands.len(),
            b.steps.len().saturating_sub(1),
            n,
            b.best_cost,
        ),
        None => StageReport::new(
            "smoothing_continuation",
            &solver,
            Stop::Disabled,
            0,
            0,
            n,
            f64::NAN,
        ),
    });
    (cands, n)
}

/// Simplex steps of [`narrow`] (fraction of each value): the narrower
/// law's minimum lies within a few percent of the wider one's, except in
/// the delay and a low threshold (tens of percent; the simplex expands).
/// (Levenberg–Marquardt instead stalled on the narrow laws' small-scale
/// roughness at the search step: population subject 24's slice at 70 ms
/// ended at 36 x the cost the simplex reached.)
const CONTINUATION_STEP: f64 = 0.05;

/// The exact-law fine stage of a reflex calibration from `x0` (exact
/// fine cost `c0`): with `fine_smoothing > 0` (and a smoothed law), first
/// Levenberg–Marquardt (`refine.max_iterations`) at the fine step on the
/// smoothed law of that width, which is smooth at the fine step and whose
/// minimum lies close to the exact law's (the search step's narrow laws
/// are rough: a strain crossing of 3e-4 takes less than a 5 ms step);
/// then `polish_exact` (exact-law simplex and Gauss-Newton polish) from
/// the better, by the exact fine cost, of `x0` and that result. The
/// smoothed fine runs are counted with `evf`'s.
pub(super) fn polish(
    ctx: &Ctx<'_>,
    journal: Option<&Arc<Journal>>,
    evf: &Evaluator<'_>,
    x0: &[f64],
    c0: f64,
) -> RefineResult {
    let w = ctx.opts.fine_smoothing;
    if ctx.smoothing <= 0.0 || w.is_nan() || w <= 0.0 || ctx.cancelled() {
        return polish_exact(ctx, evf, x0, c0);
    }
    let ev = Evaluator::new(ctx.problem, Fidelity::Fine, ctx.cancel).with_smoothing(w);
    if let Some(j) = journal {
        ev.attach(j, SOURCE_FINE_SMOOTHED);
    }
    let lm = LmOptions {
        max_iterations: ctx.opts.refine.max_iterations.min(FINE_SMOOTHED_ITERATIONS),
        ..coarse_lm_options(ctx.opts)
    };
    let r = levenberg_marquardt(&ev, ctx.bounds(), x0, &lm, ctx.start, None).ok();
    evf.restore_counts(
        evf.evaluations() + ev.evaluations(),
        evf.diverged() + ev.diverged(),
    );
    let Some(r) = r.map(|r| r.result) else {
        return polish_exact(ctx, evf, x0, c0);
    };
    let Some(c1) = evf.costs(std::slice::from_ref(&r.best))[0] else {
        return polish_exact(ctx, evf, x0, c0);
    };
    if c1 < c0 {
        let x1 = r.best.clone();
        let smoothed = RefineResult { best_cost: c1, ..r };
        chain(smoothed, polish_exact(ctx, evf, &x1, c1))
    } else {
        polish_exact(ctx, evf, x0, c0)
    }
}

/// Iterations of the smoothed fine-step Levenberg–Marquardt of [`polish`].
const FINE_SMOOTHED_ITERATIONS: usize = 8;

/// `restart_smoothing`'s valid widths.
fn restart_widths(ctx: &Ctx<'_>) -> Vec<f64> {
    ctx.opts
        .restart_smoothing
        .iter()
        .copied()
        .filter(|w| w.is_finite() && *w > 0.0)
        .collect()
}

/// Whether [`restart`] runs after the fine results `fine`: a smoothed law
/// with `restarts > 0` and restart widths, not cancelled, a noise estimate,
/// and the best fine cost above `restart_ratio` times the noise cost.
pub(super) fn restart_due(ctx: &Ctx<'_>, fine: &[RefineResult]) -> bool {
    let opts = ctx.opts;
    if opts.restarts == 0
        || ctx.smoothing <= 0.0
        || restart_widths(ctx).is_empty()
        || ctx.cancelled()
    {
        return false;
    }
    let Some(noise) = ctx.problem.objective.noise_cost() else {
        return false;
    };
    let noise = noise.max(ctx.target);
    let best = fine
        .iter()
        .map(|r| r.best_cost)
        .fold(f64::INFINITY, f64::min);
    best.is_finite() && best > opts.restart_ratio * noise
}

/// The restart round of a reflex calibration: when the best exact fine
/// cost (`fine`'s) stays above `restart_ratio` times the cost the trace's
/// noise alone gives ([`restart_due`]), the best [`REFLEX_RESTART_STARTS`]
/// mutually distant points of the fine results (best first) and of the
/// multi-start / continuation results `local` (ranked on the narrowest
/// continuation law) are refined at the fine step on the smoothed law of
/// each width of `restart_smoothing` in turn (Levenberg–Marquardt, at most
/// [`RESTART_ITERATIONS`] iterations each, in parallel); the best
/// `fine_starts` distinct results, ranked on the narrowest of those laws
/// (the exact cost cannot rank points outside its bowl, about 0.1 % wide),
/// are taken further down that law's long threshold-delay valley
/// (Levenberg–Marquardt, at most [`RESTART_LONG_ITERATIONS`] iterations,
/// the fine stage's tolerances), scanned along the delay on that law
/// ([`delay_scan`]: the valley has local minima a few percent apart in the
/// delay) and then polished on the exact law ([`polish_exact`]), in
/// parallel.
///
/// Why (docs/calibration.md, "Session 7"): the misses of session 6 end in
/// the right basin of the narrow smoothed law but a few percent (subject
/// 16: 4 % in the threshold) to tens of percent (a low threshold, subject
/// 24) from the exact law's narrow bowl, beyond the exact simplex's reach;
/// the 3e-4 law is smooth at the fine step and its minimum lies within
/// about 1 % of the exact law's (subject 16: 0.9 % from the truth, exact
/// cost there 1.0 x the cost at the truth); the delay scan found subject
/// 16's and 20's minima next to the truth 1.5 % and 7.5 % along the delay
/// from where the searches had stopped (0.94 and 0.98 x the cost at the
/// truth after the polish, from 1.43 and 2.36 x). Fits at the noise floor
/// do not run it.
///
/// Returns `None` when the round does not run, else the polished results
/// and the simulations spent (all counted with `evf`'s; the smoothed ones
/// journalled as `SOURCE_RESTART + k`).
pub(super) fn restart(
    ctx: &Ctx<'_>,
    journal: Option<&Arc<Journal>>,
    evf: &Evaluator<'_>,
    local: &[RefineResult],
    fine: &[RefineResult],
) -> Option<(Vec<RefineResult>, usize)> {
    if !restart_due(ctx, fine) {
        return None;
    }
    let opts = ctx.opts;
    let evs = smoothed_evaluators(
        ctx,
        journal,
        Fidelity::Fine,
        &restart_widths(ctx),
        SOURCE_RESTART,
    );
    let before = evf.evaluations();
    // candidates: the fine results, then the multi-start / continuation
    // results, each ranked by its own cost
    let mut ranked_fine: Vec<&RefineResult> = fine.iter().collect();
    ranked_fine.sort_by(|a, b| a.best_cost.total_cmp(&b.best_cost));
    let mut ranked_local: Vec<&RefineResult> = local.iter().collect();
    ranked_local.sort_by(|a, b| a.best_cost.total_cmp(&b.best_cost));
    let mut cands: Vec<Vec<f64>> = vec![];
    for r in ranked_fine.into_iter().chain(ranked_local) {
        if cands.len() >= REFLEX_RESTART_STARTS {
            break;
        }
        let u = ctx.map.to_u(&r.best);
        if r.best_cost.is_finite()
            && cands
                .iter()
                .all(|c| dist(&ctx.map.to_u(c), &u) >= 0.25 * opts.start_radius)
        {
            cands.push(r.best.clone());
        }
    }
    let lm = LmOptions {
        max_iterations: RESTART_ITERATIONS,
        ..coarse_lm_options(opts)
    };
    let mut smoothed: Vec<RefineResult> = cands
        .into_iter()
        .map(|x| RefineResult {
            best: x,
            best_cost: f64::INFINITY,
            steps: vec![],
            stop: Stop::Disabled,
            evaluations: 0,
        })
        .collect();
    for ev in &evs {
        if ctx.cancelled() {
            break;
        }
        smoothed = smoothed
            .into_par_iter()
            .map(
                |r| match levenberg_marquardt(ev, ctx.bounds(), &r.best, &lm, ctx.start, None) {
                    Ok(n) if n.result.best_cost.is_finite() => {
                        if r.steps.is_empty() {
                            n.result
                        } else {
                            chain(r, n.result)
                        }
                    }
                    _ => r,
                },
            )
            .collect();
    }
    // the best distinct ones on the narrowest law: to its minimum, then
    // polished on the exact law
    smoothed.sort_by(|a, b| a.best_cost.total_cmp(&b.best_cost));
    let mut picks: Vec<RefineResult> = vec![];
    for r in smoothed {
        if picks.len() >= opts.fine_starts.max(1) {
            break;
        }
        let u = ctx.map.to_u(&r.best);
        if r.best_cost.is_finite()
            && picks
                .iter()
                .all(|c| dist(&ctx.map.to_u(&c.best), &u) >= 0.25 * opts.start_radius)
        {
            picks.push(r);
        }
    }
    let long = LmOptions {
        max_iterations: RESTART_LONG_ITERATIONS,
        target_cost: 0.0,
        ..opts.lm.clone()
    };
    let out: Vec<RefineResult> = match evs.last() {
        Some(ev) if !ctx.cancelled() => picks
            .into_par_iter()
            .filter_map(|r| {
                let x0 = r.best.clone();
                let mut r = match levenberg_marquardt(ev, ctx.bounds(), &x0, &long, ctx.start, None)
                {
                    Ok(n) if n.result.best_cost <= r.best_cost => chain(r, n.result),
                    _ => r,
                };
                if let Some(s) = delay_scan(ctx, ev, &r.best) {
                    if s.best_cost < r.best_cost {
                        r = chain(r, s);
                    }
                }
                let x = r.best.clone();
                let c = evf.costs(std::slice::from_ref(&x))[0]?;
                let p = polish_exact(ctx, evf, &x, c);
                Some(chain(RefineResult { best_cost: c, ..r }, p))
            })
            .collect(),
        _ => vec![],
    };
    let n: usize = evs.iter().map(|e| e.evaluations()).sum();
    let diverged: usize = evs.iter().map(|e| e.diverged()).sum();
    evf.restore_counts(evf.evaluations() + n, evf.diverged() + diverged);
    Some((out, evf.evaluations() - before))
}

/// Iterations of each smoothed fine-step Levenberg–Marquardt search of
/// [`restart`] (per width).
const RESTART_ITERATIONS: usize = 10;
/// Iterations of the further Levenberg–Marquardt search of [`restart`]
/// on its narrowest law from its best candidates (the narrow law's
/// threshold-delay valley is long and curved: subject 16's search was
/// still descending after 10 iterations, 3.5 % from the minimum).
const RESTART_LONG_ITERATIONS: usize = 40;

/// Relative delay offsets of [`delay_scan`] (fractions of the delay):
/// -15 % to +15 % in steps of 1.5 %.
const DELAY_SCAN: [f64; 20] = [
    -0.15, -0.135, -0.12, -0.105, -0.09, -0.075, -0.06, -0.045, -0.03, -0.015, 0.015, 0.03, 0.045,
    0.06, 0.075, 0.09, 0.105, 0.12, 0.135, 0.15,
];

/// A scan along the delay on `ev`'s law from `x` (the restart round's
/// narrowest law): the delay held at `x`'s times `1 + DELAY_SCAN[k]`, the
/// other parameters fitted by Levenberg–Marquardt (at most 6 iterations)
/// from `x`'s, all in parallel; then a free Levenberg–Marquardt search
/// from the best slice. The narrow law's threshold-delay valley has local
/// minima a few percent apart along the delay (subject 16: a search from
/// 3.5 % off the minimum next to the truth stops there). `None` without a
/// delay parameter.
fn delay_scan(ctx: &Ctx<'_>, ev: &Evaluator<'_>, x: &[f64]) -> Option<RefineResult> {
    let b = ctx.bounds();
    let j = ctx
        .problem
        .free
        .iter()
        .position(|f| f.name == ctx.opts.delay_parameter)?;
    if ctx.problem.dim() < 2 || ctx.cancelled() {
        return None;
    }
    let lm = LmOptions {
        max_iterations: 6,
        ..coarse_lm_options(ctx.opts)
    };
    let best = DELAY_SCAN
        .par_iter()
        .filter_map(|o| {
            let value = (x[j] * (1.0 + o)).clamp(b.lo()[j], b.hi()[j]);
            let sliced = Sliced {
                inner: ev,
                index: j,
                value,
            };
            let sb = sliced.bounds(b).ok()?;
            let r = levenberg_marquardt(&sliced, &sb, &sliced.narrow(x), &lm, ctx.start, None)
                .ok()?
                .result;
            r.best_cost
                .is_finite()
                .then(|| (sliced.widen(&r.best), r.best_cost))
        })
        .min_by(|a, b| a.1.total_cmp(&b.1))?;
    let long = LmOptions {
        max_iterations: RESTART_ITERATIONS,
        target_cost: 0.0,
        ..ctx.opts.lm.clone()
    };
    let r = levenberg_marquardt(ev, b, &best.0, &long, ctx.start, None).ok()?;
    Some(r.result)
}
