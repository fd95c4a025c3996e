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

use super::{
    chain, coarse_lm_options, delay_slices, dist, history_points, polish_exact, select_from,
    select_starts, Ctx, Evaluator, Fidelity, RefineResult, SlicePlan, StageReport,
};
use crate::checkpoint::{Journal, SOURCE_FINE_SMOOTHED, SOURCE_NARROW};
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
    let evs: Vec<Evaluator<'_>> = widths
        .iter()
        .map(|w| Evaluator::new(ctx.problem, Fidelity::Search, ctx.cancel).with_smoothing(*w))
        .collect();
    if let Some(j) = journal {
        for (k, ev) in evs.iter().enumerate() {
            ev.attach(j, SOURCE_NARROW + k as u32);
        }
    }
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
