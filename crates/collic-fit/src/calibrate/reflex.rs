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
    chain, delay_slices, history_points, select_from, select_starts, Ctx, Evaluator, Fidelity,
    RefineResult, StageReport,
};
use crate::optim::{nelder_mead, BatchCost, Generation, Stop};
use rayon::prelude::*;

/// The multi-start points of a reflex calibration: the best mutually
/// distant points of the swarm history, joined (with a smoothed law and
/// `delay_slice_width > 0`) by the results of the delay slices (the
/// other parameters fitted on the smoothed law with the delay held at
/// each slice's centre; `delay_slices` pushes its stage report).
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

/// Continuation in the smoothing width: every multi-start result is
/// refined by a simplex at the search step on the smoothed law of each
/// width of `smoothing_continuation` in turn (narrower than the global
/// phases' width), so the exact-law fine stage starts from the smoothed
/// minimum closest to the exact law's. The results' costs are those at
/// the narrowest width (so the fine stage ranks them at that width).
/// Returns the results and the simulations spent; pushes a
/// `smoothing_continuation` stage report.
pub(super) fn narrow(
    ctx: &Ctx<'_>,
    local: Vec<RefineResult>,
    stages: &mut Vec<StageReport>,
) -> (Vec<RefineResult>, usize) {
    let opts = ctx.opts;
    let widths: Vec<f64> = opts
        .smoothing_continuation
        .iter()
        .copied()
        .filter(|w| w.is_finite() && *w > 0.0 && *w < ctx.smoothing)
        .collect();
    if ctx.smoothing <= 0.0 || widths.is_empty() || local.is_empty() || ctx.cancelled() {
        return (local, 0);
    }
    let evs: Vec<Evaluator<'_>> = widths
        .iter()
        .map(|w| Evaluator::new(ctx.problem, Fidelity::Search, ctx.cancel).with_smoothing(*w))
        .collect();
    let out: Vec<RefineResult> = local
        .into_par_iter()
        .map(|r| {
            let mut r = r;
            for ev in &evs {
                if ev.cancelled() {
                    break;
                }
                let Some(c0) = ev.costs(std::slice::from_ref(&r.best))[0] else {
                    break;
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
                r = chain(r, n);
            }
            r
        })
        .collect();
    let n: usize = evs.iter().map(|e| e.evaluations()).sum();
    let best = out
        .iter()
        .min_by(|a, b| a.best_cost.total_cmp(&b.best_cost));
    stages.push(match best {
        Some(b) => StageReport::new(
            "smoothing_continuation",
            &format!(
                "collic bounded Nelder-Mead, smoothed law of width {} (search step)",
                widths
                    .iter()
                    .map(|w| format!("{w:e}"))
                    .collect::<Vec<_>>()
                    .join(", ")
            ),
            b.stop,
            out.len(),
            b.steps.len().saturating_sub(1),
            n,
            b.best_cost,
        ),
        None => StageReport::new(
            "smoothing_continuation",
            "collic bounded Nelder-Mead",
            Stop::Disabled,
            0,
            0,
            n,
            f64::NAN,
        ),
    });
    (out, n)
}

/// Simplex steps of [`narrow`] (fraction of each value): the narrower
/// law's minimum lies within a few percent of the wider one's, except in
/// the delay and a low threshold (tens of percent; the simplex expands).
const CONTINUATION_STEP: f64 = 0.05;
