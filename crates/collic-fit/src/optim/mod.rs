//! The optimisers, each an [argmin](https://argmin-rs.org) 0.11 [`Solver`]
//! run by argmin's [`Executor`](argmin::core::Executor):
//!
//! | solver | module | state | used for |
//! |---|---|---|---|
//! | [`Swarm`] | [`swarm`] | [`SwarmState`] (argmin's `PopulationState`) | the global search |
//! | [`Lm`] | [`lm`] | [`LmState`] (argmin's `IterState`) | bounded Levenberg–Marquardt on residual vectors (MSE objectives) |
//! | [`Bfgs`] | [`local`] | [`LocalState`] | projected BFGS (rating objectives) |
//! | [`NelderMead`] | [`local`] | [`LocalState`] | bounded simplex (the on/off reflex) |
//! | [`Compass`] | [`local`] | [`LocalState`] | compass search |
//!
//! plus the finite-difference Hessian and the symmetric-matrix helpers of
//! [`hessian`], and the [`Bounds`] / [`SearchMap`] of [`bounds`].
//!
//! # How a run works
//!
//! Every solver evaluates points through an [`Oracle`] (the argmin
//! "problem"): a [`BatchCost`] that evaluates a whole batch at once (in
//! parallel on rayon's pool, one simulator per worker thread), counts the
//! evaluations and answers `None` for points skipped after cancellation,
//! plus an optional progress callback. Each `next_iter` evaluates one or
//! two batches (a swarm generation; a Jacobian stencil together with the
//! trial step; a simplex's four trial points). Every iterate is projected
//! onto the [`Bounds`]: no point outside them is ever evaluated.
//!
//! A run ends through argmin's termination machinery: the Executor's
//! iteration limit (`max_iters` = generations or iterations) and, for our
//! own criteria, [`Solver::terminate`], which reports the [`Stop`] the
//! last iteration set (evaluation budget, stagnation, tolerances, target
//! cost, cancellation) as `TerminationReason::SolverExit(stop name)`.
//! [`Stop::from_termination`] maps argmin's reason back. The best point
//! is always kept (in the state's `best_*` fields and in the solver's
//! history), so a cancelled or budget-limited run still returns it.
//!
//! # State layout (for checkpoint / resume)
//!
//! Every solver and every state is `serde`-serialisable (argmin feature
//! `serde1`; the swarm's ChaCha8 stream with `rand_chacha/serde`), so an
//! `(solver, state)` pair saved after any iteration resumes exactly:
//!
//! - **swarm**: the state's `population` holds every [`Particle`]
//!   (position, velocity, cost, personal best) in unit-cube search
//!   coordinates, `best_individual` / `best_cost` the global best, `iter`
//!   the generation; the solver holds the settings, the random stream
//!   (mid-sequence), the adaptive-neighbourhood state, the stagnation
//!   counter, its evaluation count and the whole history
//!   ([`Generation`]s).
//! - **local searches** (`IterState<Vec<f64>, Vec<f64>, Vec<Vec<f64>>,
//!   Vec<Vec<f64>>, Vec<f64>, f64>`): `param` / `cost` are the current
//!   iterate in physical units and `best_param` / `best_cost` the best;
//!   LM also keeps its residuals (`residuals`) and Jacobian columns in
//!   unit-cube coordinates (`jacobian`, one `Vec` per parameter) at the
//!   current iterate, BFGS its gradient and inverse-Hessian approximation;
//!   the solvers hold their damping / simplex / step length, their
//!   evaluation count, their stop and their per-iteration history
//!   ([`RefineStep`]s).
//!
//! # Why our own solvers
//!
//! argmin's `ParticleSwarm` has neither our variant (MATLAB's adaptive
//! neighbourhood and inertia, which the DiL paper used), nor a Latin
//! hypercube start design, nor absorbing walls; its `NelderMead` and
//! quasi-Newton solvers are unbounded and evaluate one point at a time;
//! its `GaussNewton` has no bounds and no damping. Bounds, batched
//! parallel evaluations and the evaluation budget are what the
//! calibration needs, so every solver is our own `Solver` implementation
//! on argmin's states, executor and termination hook. argmin's `rayon`
//! feature is not used: it parallelises `bulk_cost` one call per point,
//! while our [`BatchCost`] reuses one simulator per worker thread.

// Index loops mirror the formulas in numerical code.
#![allow(clippy::needless_range_loop)]

pub mod bounds;
pub mod hessian;
pub mod lm;
pub mod local;
pub mod swarm;

pub use bounds::{Bounds, Mapped, SearchMap, Sliced};
pub use hessian::{fd_hessian, spd_inverse, spd_solve, symmetric_eigenvalues, HessianAt};
pub use lm::{
    lean_state, levenberg_marquardt, levenberg_marquardt_checkpointed, Lm, LmCheckpoint, LmOptions,
    LmResult, LmSaveFn, LmState,
};
pub use local::{
    nelder_mead, pattern_search, refine, Bfgs, Compass, LocalState, NelderMead, RefineOptions,
    RefineResult, RefineStep,
};
pub use swarm::{
    pso, Generation, Particle, PsoOptions, PsoResult, PsoVariant, Swarm, SwarmSize, SwarmState,
    MAX_SWARM,
};

use crate::fit_error::FitError;
use argmin::core::{Executor, Solver, State, TerminationReason, TerminationStatus};
use serde::{Deserialize, Serialize};
use std::time::Instant;

/// Evaluates batches of parameter vectors (in the bounds).
pub trait BatchCost: Sync {
    /// Costs of `xs` in order; `None` for points skipped after cancellation.
    fn costs(&self, xs: &[Vec<f64>]) -> Vec<Option<f64>>;
    /// Evaluations done so far.
    fn evaluations(&self) -> usize;
    /// Whether the run was cancelled.
    fn cancelled(&self) -> bool;
    /// Whether [`BatchCost::residuals`] gives a true residual vector
    /// (the cost is its sum of squares). `false` by default.
    fn has_residuals(&self) -> bool {
        false
    }
    /// Residual vectors `r(x)` with `cost(x) = |r(x)|^2`, `None` for
    /// skipped points. A failed (diverged) evaluation returns a vector
    /// whose squares sum to the penalty. The default wraps the cost as a
    /// one-element residual `sqrt(cost)` (consistent, but without the
    /// structure Levenberg–Marquardt exploits).
    fn residuals(&self, xs: &[Vec<f64>]) -> Vec<Option<Vec<f64>>> {
        self.costs(xs)
            .into_iter()
            .map(|c| c.map(|c| vec![c.max(0.0).sqrt()]))
            .collect()
    }
}

/// What a progress callback receives.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Progress<'a> {
    /// `pso`, `local` (after the multi-start searches), `fine` (after each
    /// fine search) or `refine` (each fine iteration).
    pub phase: &'static str,
    /// Generation (PSO) or iteration (local searches).
    pub generation: usize,
    /// Evaluations so far (all phases).
    pub evaluations: usize,
    /// Best cost so far.
    pub best_cost: f64,
    /// Best parameters so far.
    pub best_params: &'a [f64],
    /// Seconds since the calibration started.
    pub elapsed_s: f64,
}

/// Progress callback type.
pub type ProgressFn<'a> = dyn Fn(&Progress<'_>) + Sync + 'a;

/// The argmin "problem" every solver of this module runs on: the batch
/// evaluator, an optional progress callback and the clock of the
/// calibration.
pub struct Oracle<'a> {
    /// Evaluates batches.
    pub f: &'a dyn BatchCost,
    /// Called after every generation / iteration (phase given by the solver).
    pub progress: Option<&'a ProgressFn<'a>>,
    /// When the calibration started (for `elapsed_s`).
    pub start: Instant,
}

impl<'a> Oracle<'a> {
    /// An oracle without progress reports.
    pub fn new(f: &'a dyn BatchCost, start: Instant) -> Oracle<'a> {
        Oracle {
            f,
            progress: None,
            start,
        }
    }

    /// Seconds since the start.
    pub fn elapsed(&self) -> f64 {
        self.start.elapsed().as_secs_f64()
    }
}

/// The oracle inside an argmin problem (an error when it was taken out).
pub(crate) fn oracle<'p, 'a>(
    p: &'p argmin::core::Problem<Oracle<'a>>,
) -> Result<&'p Oracle<'a>, argmin::core::Error> {
    p.problem
        .as_ref()
        .ok_or_else(|| argmin::core::Error::msg("the optimisation problem was taken out"))
}

/// Evaluate costs through the problem (counted as `cost_count`).
pub(crate) fn eval_costs(
    p: &mut argmin::core::Problem<Oracle<'_>>,
    xs: &[Vec<f64>],
) -> Result<Vec<Option<f64>>, argmin::core::Error> {
    p.bulk_problem("cost_count", xs.len(), |o| Ok(o.f.costs(xs)))
}

/// Evaluate residual vectors through the problem (counted as `cost_count`).
pub(crate) fn eval_residuals(
    p: &mut argmin::core::Problem<Oracle<'_>>,
    xs: &[Vec<f64>],
) -> Result<Vec<Option<Vec<f64>>>, argmin::core::Error> {
    p.bulk_problem("cost_count", xs.len(), |o| Ok(o.f.residuals(xs)))
}

/// Run `solver` on `oracle` with argmin's [`Executor`] (no Ctrl-C
/// handler: cancellation comes through the [`BatchCost`]); `init`
/// configures the initial state (`max_iters`, `param`, `cost`, ...).
/// Returns the final solver and state.
pub fn run_solver<S, I>(
    oracle: Oracle<'_>,
    solver: S,
    init: impl FnOnce(I) -> I,
) -> Result<(S, I), FitError>
where
    S: for<'b> Solver<Oracle<'b>, I>,
    I: State,
{
    let res = Executor::new(oracle, solver)
        .configure(init)
        .ctrlc(false)
        .run()
        .map_err(|e| FitError::Optimiser(format!("{e:#}")))?;
    Ok((res.solver, res.state))
}

/// Why an optimiser stage stopped (detailed; [`Stop::reason`] gives the
/// coarse category shown to users).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Stop {
    /// Generation or iteration limit.
    MaxGenerations,
    /// Evaluation budget.
    MaxEvaluations,
    /// No relative improvement above the tolerance for the set number of generations.
    Stagnation,
    /// Projected gradient below tolerance.
    Gradient,
    /// Cost decrease below tolerance.
    FunctionTolerance,
    /// Step below tolerance (Levenberg–Marquardt).
    StepTolerance,
    /// No step length (or damping) lowered the cost.
    LineSearch,
    /// Cancelled by the caller.
    Cancelled,
    /// Phase disabled.
    Disabled,
    /// The cost reached the requested target (far below any meaningful level).
    TargetCost,
}

/// The coarse stop categories (issue 16: "why it stopped").
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum StopReason {
    /// The evaluation budget ran out.
    Budget,
    /// No improvement for the set number of generations.
    Stagnation,
    /// A convergence tolerance (cost decrease, step, gradient, no
    /// descent left, or the polish target) was met.
    Tolerance,
    /// The iteration / generation limit.
    Iterations,
    /// Cancelled by the caller (the best point so far is kept).
    Cancelled,
    /// The stage was disabled or skipped.
    Skipped,
    /// The stage was done by an earlier attempt and restored from its
    /// checkpoint (nothing run in this attempt; the detailed `stop` is
    /// the one the earlier attempt recorded). Serialised `resumed_from`
    /// (`resumed-from` is read too).
    #[serde(alias = "resumed-from")]
    ResumedFrom,
}

impl StopReason {
    /// Lower-case name as serialised.
    pub fn name(self) -> &'static str {
        match self {
            StopReason::Budget => "budget",
            StopReason::Stagnation => "stagnation",
            StopReason::Tolerance => "tolerance",
            StopReason::Iterations => "iterations",
            StopReason::Cancelled => "cancelled",
            StopReason::Skipped => "skipped",
            StopReason::ResumedFrom => "resumed_from",
        }
    }

    /// Whether this ends a stage as converged (tolerance or stagnation).
    pub fn converged(self) -> bool {
        matches!(self, StopReason::Tolerance | StopReason::Stagnation)
    }
}

impl Stop {
    /// Snake-case name as serialised.
    pub fn name(self) -> &'static str {
        match self {
            Stop::MaxGenerations => "max_generations",
            Stop::MaxEvaluations => "max_evaluations",
            Stop::Stagnation => "stagnation",
            Stop::Gradient => "gradient",
            Stop::FunctionTolerance => "function_tolerance",
            Stop::StepTolerance => "step_tolerance",
            Stop::LineSearch => "line_search",
            Stop::Cancelled => "cancelled",
            Stop::Disabled => "disabled",
            Stop::TargetCost => "target_cost",
        }
    }

    /// The coarse category.
    pub fn reason(self) -> StopReason {
        match self {
            Stop::MaxGenerations => StopReason::Iterations,
            Stop::MaxEvaluations => StopReason::Budget,
            Stop::Stagnation => StopReason::Stagnation,
            Stop::Gradient
            | Stop::FunctionTolerance
            | Stop::StepTolerance
            | Stop::LineSearch
            | Stop::TargetCost => StopReason::Tolerance,
            Stop::Cancelled => StopReason::Cancelled,
            Stop::Disabled => StopReason::Skipped,
        }
    }

    /// As argmin's termination status (what [`Solver::terminate`] returns).
    pub fn status(self) -> TerminationStatus {
        TerminationStatus::Terminated(TerminationReason::SolverExit(self.name().to_string()))
    }

    /// Back from argmin's termination reason (`None`: still running).
    pub fn from_termination(status: &TerminationStatus) -> Option<Stop> {
        let TerminationStatus::Terminated(r) = status else {
            return None;
        };
        Some(match r {
            TerminationReason::MaxItersReached => Stop::MaxGenerations,
            TerminationReason::TargetCostReached => Stop::TargetCost,
            TerminationReason::Interrupt => Stop::Cancelled,
            TerminationReason::SolverConverged => Stop::FunctionTolerance,
            TerminationReason::Timeout => Stop::MaxEvaluations,
            TerminationReason::SolverExit(s) => ALL_STOPS
                .iter()
                .copied()
                .find(|x| x.name() == s)
                .unwrap_or(Stop::FunctionTolerance),
        })
    }
}

const ALL_STOPS: [Stop; 10] = [
    Stop::MaxGenerations,
    Stop::MaxEvaluations,
    Stop::Stagnation,
    Stop::Gradient,
    Stop::FunctionTolerance,
    Stop::StepTolerance,
    Stop::LineSearch,
    Stop::Cancelled,
    Stop::Disabled,
    Stop::TargetCost,
];

/// Unit-cube helpers shared by the local solvers.
pub(crate) fn dot(a: &[f64], b: &[f64]) -> f64 {
    a.iter().zip(b).map(|(x, y)| x * y).sum()
}

pub(crate) fn norm(a: &[f64]) -> f64 {
    dot(a, a).sqrt()
}

pub(crate) fn identity(d: usize) -> Vec<Vec<f64>> {
    (0..d)
        .map(|i| (0..d).map(|j| if i == j { 1.0 } else { 0.0 }).collect())
        .collect()
}

#[cfg(test)]
mod tests;
