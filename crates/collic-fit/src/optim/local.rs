//! The local searches after the swarm, each an argmin [`Solver`] on
//! [`LocalState`] (argmin's `IterState`; `param` in physical units),
//! working in the unit-cube coordinates of the [`Bounds`]:
//!
//! - [`Bfgs`]: projected BFGS with parallel finite-difference gradients
//!   and a batched Armijo line search (smooth rating objectives);
//! - [`NelderMead`]: bounded, batched simplex (costs without useful
//!   derivatives: the on/off reflex);
//! - [`Compass`]: compass (pattern) search.
//!
//! [`refine`], [`nelder_mead`] and [`pattern_search`] run them with
//! argmin's Executor and return a [`RefineResult`].

// Index loops mirror the formulas.
#![allow(clippy::needless_range_loop)]

use super::{dot, eval_costs, identity, norm, oracle, run_solver, BatchCost, Bounds, Oracle};
use super::{Progress, ProgressFn, Stop};
use crate::fit_error::FitError;
use argmin::core::{Error, IterState, Problem, Solver, State, TerminationStatus, KV};
use serde::{Deserialize, Serialize};
use std::time::Instant;

/// The local searches' argmin state: `param` / `cost` the current iterate
/// (physical units), `best_param` / `best_cost` the best; BFGS adds its
/// gradient (`grad`, unit-cube coordinates) and inverse-Hessian
/// approximation (`inv_hessian`); Levenberg–Marquardt its residuals and
/// Jacobian columns.
pub type LocalState = IterState<Vec<f64>, Vec<f64>, Vec<Vec<f64>>, Vec<Vec<f64>>, Vec<f64>, f64>;

/// Refinement settings.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RefineOptions {
    /// Largest number of quasi-Newton iterations (0 disables refinement).
    pub max_iterations: usize,
    /// Finite-difference step as a fraction of each bound width.
    pub fd_step: f64,
    /// Stop when the largest projected-gradient component (cost per unit
    /// bound width) falls below this times `max(cost, 1e-12)`.
    pub gradient_tolerance: f64,
    /// Stop when an iteration lowers the cost by less than this (relative).
    pub function_tolerance: f64,
    /// Step lengths tried per parallel line-search batch.
    pub line_search_batch: usize,
    /// Batches tried before the line search gives up.
    pub line_search_rounds: usize,
    /// Stop as soon as the cost is at or below this (0: never).
    #[serde(default)]
    pub target_cost: f64,
}

impl Default for RefineOptions {
    fn default() -> Self {
        Self {
            max_iterations: 30,
            fd_step: 1e-4,
            gradient_tolerance: 1e-6,
            function_tolerance: 1e-7,
            line_search_batch: 2,
            line_search_rounds: 5,
            target_cost: 0.0,
        }
    }
}

/// One refinement iteration in the history.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RefineStep {
    /// Iteration (0 = the starting point).
    pub iteration: usize,
    /// Parameters after the iteration.
    pub params: Vec<f64>,
    /// Cost after the iteration.
    pub cost: f64,
    /// Largest projected-gradient component (cost per bound width) at the
    /// start of the iteration.
    pub projected_gradient: f64,
    /// Accepted step length (0 when none).
    pub step_length: f64,
    /// Evaluations of this search so far (deterministic even when
    /// several searches run in parallel).
    pub evaluations: usize,
    /// Seconds since the start of the calibration.
    pub elapsed_s: f64,
}

/// Result of [`refine`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RefineResult {
    /// Best point.
    pub best: Vec<f64>,
    /// Its cost.
    pub best_cost: f64,
    /// Every iteration.
    pub steps: Vec<RefineStep>,
    /// Why it stopped.
    pub stop: Stop,
    /// Evaluations of this search.
    #[serde(default)]
    pub evaluations: usize,
}

/// Finite-difference gradient in unit-cube coordinates `z` (central where
/// both neighbours are inside the cube, one-sided at a bound), evaluated as
/// one parallel batch. `None` when cancelled.
fn fd_gradient(
    problem: &mut Problem<Oracle<'_>>,
    bounds: &Bounds,
    z: &[f64],
    fz: f64,
    h: f64,
) -> Result<(Option<Vec<f64>>, usize), Error> {
    let d = z.len();
    let mut pts = vec![];
    let mut kind = vec![];
    for i in 0..d {
        let (up, dn) = (z[i] + h <= 1.0, z[i] - h >= 0.0);
        for (ok, s) in [(up, h), (dn, -h)] {
            if ok {
                let mut p = z.to_vec();
                p[i] += s;
                pts.push(bounds.from_unit(&p));
                kind.push((i, s));
            }
        }
    }
    let c = eval_costs(problem, &pts)?;
    let n = c.iter().filter(|v| v.is_some()).count();
    if c.iter().any(|v| v.is_none()) {
        return Ok((None, n));
    }
    let mut plus = vec![None; d];
    let mut minus = vec![None; d];
    for (k, &(i, s)) in kind.iter().enumerate() {
        let v = c[k].unwrap_or(f64::NAN);
        if s > 0.0 {
            plus[i] = Some(v);
        } else {
            minus[i] = Some(v);
        }
    }
    let g = (0..d)
        .map(|i| match (plus[i], minus[i]) {
            (Some(p), Some(m)) => (p - m) / (2.0 * h),
            (Some(p), None) => (p - fz) / h,
            (None, Some(m)) => (fz - m) / h,
            (None, None) => 0.0,
        })
        .collect();
    Ok((Some(g), n))
}

/// `H <- (I - rho s y^T) H (I - rho y s^T) + rho s s^T`.
fn bfgs_update(h: &mut [Vec<f64>], s: &[f64], y: &[f64], sy: f64) {
    let d = s.len();
    let rho = 1.0 / sy;
    let hy: Vec<f64> = (0..d).map(|i| dot(&h[i], y)).collect();
    let yhy = dot(y, &hy);
    for i in 0..d {
        for j in 0..d {
            h[i][j] += -rho * (s[i] * hy[j] + hy[i] * s[j]) + (rho * rho * yhy + rho) * s[i] * s[j];
        }
    }
}

/// What every local solver keeps besides its state: the history, its
/// evaluation count and the stop its last iteration decided.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct LocalLog {
    /// Every iteration (0 = the start).
    pub steps: Vec<RefineStep>,
    /// Evaluations of this search.
    pub evaluations: usize,
    /// Set when an iteration decided to stop.
    pub stop: Option<Stop>,
}

impl LocalLog {
    pub(crate) fn push(
        &mut self,
        o: &Oracle<'_>,
        iteration: usize,
        params: Vec<f64>,
        cost: f64,
        pg: f64,
        step: f64,
    ) {
        self.steps.push(RefineStep {
            iteration,
            params,
            cost,
            projected_gradient: pg,
            step_length: step,
            evaluations: self.evaluations,
            elapsed_s: o.elapsed(),
        });
    }

    fn status(&self) -> TerminationStatus {
        match self.stop {
            Some(s) => s.status(),
            None => TerminationStatus::NotTerminated,
        }
    }

    pub(crate) fn report(&self, o: &Oracle<'_>, phase: &'static str) {
        if let (Some(p), Some(s)) = (o.progress, self.steps.last()) {
            p(&Progress {
                phase,
                generation: s.iteration,
                evaluations: o.f.evaluations(),
                best_cost: s.cost,
                best_params: &s.params,
                elapsed_s: s.elapsed_s,
            });
        }
    }

    /// The result of a finished search.
    fn result(self, bounds: &Bounds, z: &[f64], fz: f64, state: &LocalState) -> RefineResult {
        let stop = self
            .stop
            .or_else(|| Stop::from_termination(state.get_termination_status()))
            .unwrap_or(Stop::MaxGenerations);
        RefineResult {
            best: bounds.from_unit(z),
            best_cost: fz,
            steps: self.steps,
            stop,
            evaluations: self.evaluations,
        }
    }
}

fn count(c: &[Option<f64>]) -> usize {
    c.iter().filter(|v| v.is_some()).count()
}

/// What the local solvers share for their start and their result: the
/// bounds, the best point so far with its cost, and the log.
trait LocalSearch: Sized {
    /// The bounds, the best point (unit-cube coordinates) and its cost.
    fn best(&self) -> (&Bounds, &[f64], f64);

    /// The log of the search.
    fn log_mut(&mut self) -> &mut LocalLog;

    /// The start (iteration 0, at the best point, step length `step`), and
    /// `stop` when the search ends there.
    fn start(
        &mut self,
        problem: &mut Problem<Oracle<'_>>,
        state: LocalState,
        step: f64,
        stop: Option<Stop>,
    ) -> Result<(LocalState, Option<KV>), Error> {
        let o = oracle(problem)?;
        let (bounds, z, fz) = self.best();
        let x = bounds.from_unit(z);
        let log = self.log_mut();
        log.push(o, 0, x.clone(), fz, f64::NAN, step);
        if stop.is_some() {
            log.stop = stop;
        }
        Ok((state.param(x).cost(fz), None))
    }

    /// The result of the finished search.
    fn into_result(mut self, state: &LocalState) -> RefineResult {
        let log = std::mem::take(self.log_mut());
        let (bounds, z, fz) = self.best();
        log.result(bounds, z, fz, state)
    }
}

/// Projected BFGS in the unit-cube coordinates of the bounds: parameters
/// at a bound whose gradient points outwards are held (active set); the
/// search direction is the BFGS direction on the free ones (steepest
/// descent after a reset); trial points `P(z + a d)` are projected onto
/// the box, step lengths `a = 1, 1/2, 1/4, ...` are tried
/// `line_search_batch` at a time in parallel and the first satisfying the
/// Armijo condition (in that order: the result does not depend on the
/// batch size) is taken. Every evaluated point lies in the bounds.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct Bfgs {
    opts: RefineOptions,
    bounds: Bounds,
    z: Vec<f64>,
    fz: f64,
    hinv: Vec<Vec<f64>>,
    fresh: bool,
    /// `(z, g)` of the last iterate.
    prev: Option<(Vec<f64>, Vec<f64>)>,
    log: LocalLog,
}

impl Bfgs {
    /// Start at `x0` with known cost `f0`.
    pub fn new(bounds: Bounds, opts: RefineOptions, x0: &[f64], f0: f64) -> Bfgs {
        let d = bounds.dim();
        Bfgs {
            z: bounds.to_unit(x0),
            fz: f0,
            hinv: identity(d),
            fresh: true,
            prev: None,
            opts,
            bounds,
            log: LocalLog::default(),
        }
    }
}

impl LocalSearch for Bfgs {
    fn best(&self) -> (&Bounds, &[f64], f64) {
        (&self.bounds, &self.z, self.fz)
    }
    fn log_mut(&mut self) -> &mut LocalLog {
        &mut self.log
    }
}

impl<'a> Solver<Oracle<'a>, LocalState> for Bfgs {
    fn name(&self) -> &str {
        "collic projected BFGS"
    }

    fn init(
        &mut self,
        problem: &mut Problem<Oracle<'a>>,
        state: LocalState,
    ) -> Result<(LocalState, Option<KV>), Error> {
        let stop = (self.opts.max_iterations == 0).then_some(Stop::Disabled);
        self.start(problem, state, 0.0, stop)
    }

    fn next_iter(
        &mut self,
        problem: &mut Problem<Oracle<'a>>,
        state: LocalState,
    ) -> Result<(LocalState, Option<KV>), Error> {
        let it = state.get_iter() as usize + 1;
        let d = self.bounds.dim();
        let (z, fz) = (self.z.clone(), self.fz);
        if fz <= self.opts.target_cost {
            self.log.stop = Some(Stop::TargetCost);
            return Ok((state, None));
        }
        let h = self.opts.fd_step.clamp(1e-10, 0.1);
        let (g, n) = fd_gradient(problem, &self.bounds, &z, fz, h)?;
        self.log.evaluations += n;
        let Some(g) = g else {
            self.log.stop = Some(Stop::Cancelled);
            return Ok((state, None));
        };
        // BFGS update of the inverse Hessian with the last step.
        if let Some((zp, gp)) = &self.prev {
            let s: Vec<f64> = (0..d).map(|i| z[i] - zp[i]).collect();
            let y: Vec<f64> = (0..d).map(|i| g[i] - gp[i]).collect();
            let sy = dot(&s, &y);
            if sy > 1e-12 * norm(&s) * norm(&y) && sy > 0.0 {
                if self.fresh {
                    // Shanno-Phua scaling of the initial matrix.
                    let gamma = sy / dot(&y, &y);
                    self.hinv.iter_mut().flatten().for_each(|v| *v *= gamma);
                    self.fresh = false;
                }
                bfgs_update(&mut self.hinv, &s, &y, sy);
            } else {
                self.hinv = identity(d);
                self.fresh = true;
            }
        }
        let active: Vec<bool> = (0..d)
            .map(|i| (z[i] <= 0.0 && g[i] > 0.0) || (z[i] >= 1.0 && g[i] < 0.0))
            .collect();
        let pg = (0..d)
            .map(|i| if active[i] { 0.0 } else { g[i].abs() })
            .fold(0.0, f64::max);
        if pg <= self.opts.gradient_tolerance * fz.abs().max(1e-12) || pg == 0.0 {
            self.log.stop = Some(Stop::Gradient);
            return Ok((state.gradient(g), None));
        }
        let mut dir = vec![0.0; d];
        for i in 0..d {
            if active[i] {
                continue;
            }
            for j in 0..d {
                if !active[j] {
                    dir[i] -= self.hinv[i][j] * g[j];
                }
            }
        }
        if self.fresh || dot(&dir, &g) >= 0.0 {
            self.hinv = identity(d);
            self.fresh = true;
            // Steepest descent scaled so that the linear model predicts
            // half the cost as decrease.
            let gg: f64 = (0..d).filter(|&i| !active[i]).map(|i| g[i] * g[i]).sum();
            let scale = if gg > 0.0 { 0.5 * fz.abs() / gg } else { 0.0 };
            for i in 0..d {
                dir[i] = if active[i] { 0.0 } else { -g[i] * scale };
            }
        }
        // Keep the first trial step within the cube's size.
        let dmax = dir.iter().fold(0.0_f64, |m, v| m.max(v.abs()));
        if dmax > 0.5 {
            dir.iter_mut().for_each(|v| *v *= 0.5 / dmax);
        }
        let batch = self.opts.line_search_batch.max(1);
        let mut accepted: Option<(Vec<f64>, f64, f64)> = None;
        let mut a = 1.0;
        let mut cancelled = false;
        'ls: for _round in 0..self.opts.line_search_rounds.max(1) {
            let alphas: Vec<f64> = (0..batch).map(|k| a * 0.5f64.powi(k as i32)).collect();
            a *= 0.5f64.powi(batch as i32);
            let trial: Vec<Vec<f64>> = alphas
                .iter()
                .map(|&al| {
                    (0..d)
                        .map(|i| (z[i] + al * dir[i]).clamp(0.0, 1.0))
                        .collect::<Vec<f64>>()
                })
                .collect();
            let pts: Vec<Vec<f64>> = trial.iter().map(|t| self.bounds.from_unit(t)).collect();
            let costs = eval_costs(problem, &pts)?;
            self.log.evaluations += count(&costs);
            for (k, c) in costs.iter().enumerate() {
                let Some(c) = *c else {
                    cancelled = true;
                    break 'ls;
                };
                let dec: f64 = (0..d).map(|i| g[i] * (trial[k][i] - z[i])).sum();
                if c <= fz + 1e-4 * dec && c < fz {
                    accepted = Some((trial[k].clone(), c, alphas[k]));
                    break 'ls;
                }
            }
        }
        if cancelled {
            self.log.stop = Some(Stop::Cancelled);
            return Ok((state.gradient(g), None));
        }
        let Some((zn, fnew, al)) = accepted else {
            self.log.stop = Some(Stop::LineSearch);
            return Ok((state.gradient(g), None));
        };
        self.prev = Some((z.clone(), g.clone()));
        let rel = (fz - fnew) / fz.abs().max(1e-300);
        self.z = zn;
        self.fz = fnew;
        let params = self.bounds.from_unit(&self.z);
        let o = oracle(problem)?;
        self.log.push(o, it, params.clone(), fnew, pg, al);
        self.log.report(o, "refine");
        if rel < self.opts.function_tolerance {
            self.log.stop = Some(Stop::FunctionTolerance);
        }
        Ok((
            state
                .param(params)
                .cost(fnew)
                .gradient(g)
                .inv_hessian(self.hinv.clone()),
            None,
        ))
    }

    fn terminate(&mut self, _state: &LocalState) -> TerminationStatus {
        self.log.status()
    }
}

/// Run [`Bfgs`] from `x0` (cost `f0`); `progress` receives every accepted
/// iteration as phase `refine`.
pub fn refine(
    f: &dyn BatchCost,
    bounds: &Bounds,
    x0: &[f64],
    f0: f64,
    opts: &RefineOptions,
    start: Instant,
    progress: Option<&ProgressFn<'_>>,
) -> RefineResult {
    let solver = Bfgs::new(bounds.clone(), opts.clone(), x0, f0);
    let max = opts.max_iterations as u64;
    let oracle = Oracle { f, progress, start };
    finish(
        run_solver(oracle, solver, |s: LocalState| s.max_iters(max)),
        bounds,
        x0,
        f0,
    )
}

/// The result of a run, or the start point when the Executor failed
/// (which our solvers only do when the problem was taken out).
fn finish<S: LocalSearch>(
    r: Result<(S, LocalState), FitError>,
    bounds: &Bounds,
    x0: &[f64],
    f0: f64,
) -> RefineResult {
    match r {
        Ok((s, st)) => s.into_result(&st),
        Err(_) => RefineResult {
            best: bounds.from_unit(&bounds.to_unit(x0)),
            best_cost: f0,
            steps: vec![],
            stop: Stop::Cancelled,
            evaluations: 0,
        },
    }
}

/// Derivative-free bounded compass (pattern) search in the unit-cube
/// coordinates of the bounds, for costs that are piecewise constant at
/// small scales (on/off controllers sampled once per time step): all `2 d`
/// points `z +- s e_i` (clamped to the cube) are evaluated as one parallel
/// batch; the best improving one is taken (and the step grows by 1.5),
/// otherwise the step halves; stops below `min_step` or after the
/// iteration limit.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct Compass {
    bounds: Bounds,
    z: Vec<f64>,
    fz: f64,
    step: f64,
    min_step: f64,
    log: LocalLog,
}

impl Compass {
    /// Start at `x0` (cost `f0`) with step `step` (unit cube).
    pub fn new(bounds: Bounds, x0: &[f64], f0: f64, step: f64, min_step: f64) -> Compass {
        Compass {
            z: bounds.to_unit(x0),
            fz: f0,
            step: step.clamp(1e-12, 0.5),
            min_step,
            bounds,
            log: LocalLog::default(),
        }
    }
}

impl LocalSearch for Compass {
    fn best(&self) -> (&Bounds, &[f64], f64) {
        (&self.bounds, &self.z, self.fz)
    }
    fn log_mut(&mut self) -> &mut LocalLog {
        &mut self.log
    }
}

impl<'a> Solver<Oracle<'a>, LocalState> for Compass {
    fn name(&self) -> &str {
        "collic compass search"
    }

    fn init(
        &mut self,
        problem: &mut Problem<Oracle<'a>>,
        state: LocalState,
    ) -> Result<(LocalState, Option<KV>), Error> {
        let stop = (self.step < self.min_step).then_some(Stop::FunctionTolerance);
        self.start(problem, state, self.step, stop)
    }

    fn next_iter(
        &mut self,
        problem: &mut Problem<Oracle<'a>>,
        state: LocalState,
    ) -> Result<(LocalState, Option<KV>), Error> {
        let it = state.get_iter() as usize + 1;
        let d = self.bounds.dim();
        let s = self.step;
        let mut trial = vec![];
        for i in 0..d {
            for sign in [1.0, -1.0] {
                let mut t = self.z.clone();
                t[i] = (t[i] + sign * s).clamp(0.0, 1.0);
                if t[i] != self.z[i] {
                    trial.push(t);
                }
            }
        }
        let pts: Vec<Vec<f64>> = trial.iter().map(|t| self.bounds.from_unit(t)).collect();
        let costs = eval_costs(problem, &pts)?;
        self.log.evaluations += count(&costs);
        if costs.iter().any(|c| c.is_none()) {
            self.log.stop = Some(Stop::Cancelled);
            return Ok((state, None));
        }
        let best = costs
            .iter()
            .enumerate()
            .filter_map(|(k, c)| c.map(|c| (k, c)))
            .min_by(|a, b| a.1.total_cmp(&b.1));
        match best {
            Some((k, c)) if c < self.fz => {
                self.z = trial[k].clone();
                self.fz = c;
                self.step *= 1.5;
            }
            _ => self.step *= 0.5,
        }
        let x = self.bounds.from_unit(&self.z);
        let o = oracle(problem)?;
        self.log
            .push(o, it, x.clone(), self.fz, f64::NAN, self.step);
        if self.step < self.min_step {
            self.log.stop = Some(Stop::FunctionTolerance);
        }
        Ok((state.param(x).cost(self.fz), None))
    }

    fn terminate(&mut self, _state: &LocalState) -> TerminationStatus {
        self.log.status()
    }
}

/// Run [`Compass`] from `x0` (cost `f0`).
#[allow(clippy::too_many_arguments)]
pub fn pattern_search(
    f: &dyn BatchCost,
    bounds: &Bounds,
    x0: &[f64],
    f0: f64,
    step: f64,
    min_step: f64,
    max_iterations: usize,
    start: Instant,
) -> RefineResult {
    let solver = Compass::new(bounds.clone(), x0, f0, step, min_step);
    finish(
        run_solver(Oracle::new(f, start), solver, |s: LocalState| {
            s.max_iters(max_iterations as u64)
        }),
        bounds,
        x0,
        f0,
    )
}

/// Bounded Nelder–Mead simplex search in the unit-cube coordinates of the
/// bounds, for costs without useful derivatives (on/off controllers):
/// unlike [`Compass`] it adapts the simplex to rotated, curved valleys
/// (parameters trading against each other). Each iteration evaluates the
/// reflection, expansion and both contractions of the worst vertex as one
/// parallel batch (clamped to the cube) and applies the standard rules
/// (coefficients 1, 2, 1/2, shrink 1/2). The initial simplex is `z0` plus
/// `step[i]` along each axis `i` (unit-cube units; minus where that leaves
/// the cube). Stops when the simplex is smaller than `min_size` times the
/// initial steps (largest coordinate distance from the best vertex, per
/// axis), when the best cost reaches `target`, or at the iteration limit;
/// a simplex that collapsed restarts once from the best vertex with a
/// quarter of the initial steps (the usual remedy for a simplex stuck on a
/// plateau edge). Every evaluated point lies in the bounds.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct NelderMead {
    bounds: Bounds,
    step: Vec<f64>,
    min_size: f64,
    target: f64,
    best_z: Vec<f64>,
    best_f: f64,
    /// Restart round (0: initial simplex, 1: the restart with a quarter
    /// of the steps).
    round: usize,
    /// Vertices (unit cube) with costs; empty until (re)built.
    simplex: Vec<(Vec<f64>, f64)>,
    /// Size of the simplex at the last check (in initial steps).
    size: f64,
    log: LocalLog,
}

impl NelderMead {
    /// Start at `x0` (cost `f0`) with per-axis initial steps `step` (unit
    /// cube), size tolerance `min_size` and target cost `target`.
    pub fn new(
        bounds: Bounds,
        x0: &[f64],
        f0: f64,
        step: &[f64],
        min_size: f64,
        target: f64,
    ) -> NelderMead {
        let d = bounds.dim();
        let step: Vec<f64> = (0..d)
            .map(|i| step.get(i).copied().unwrap_or(0.05).clamp(1e-9, 0.5))
            .collect();
        NelderMead {
            best_z: bounds.to_unit(x0),
            best_f: f0,
            bounds,
            size: step.iter().cloned().fold(0.0, f64::max),
            step,
            min_size,
            target,
            round: 0,
            simplex: vec![],
            log: LocalLog::default(),
        }
    }

    /// Build the simplex of the current round around the best vertex;
    /// `false` when cancelled.
    fn build(&mut self, problem: &mut Problem<Oracle<'_>>) -> Result<bool, Error> {
        let d = self.bounds.dim();
        let shrink = if self.round == 0 { 1.0 } else { 0.25 };
        let mut simplex = vec![(self.best_z.clone(), self.best_f)];
        let mut verts = vec![];
        for i in 0..d {
            let mut v = self.best_z.clone();
            let s = shrink * self.step[i];
            v[i] = if v[i] + s <= 1.0 { v[i] + s } else { v[i] - s };
            v[i] = v[i].clamp(0.0, 1.0);
            verts.push(v);
        }
        let pts: Vec<Vec<f64>> = verts.iter().map(|v| self.bounds.from_unit(v)).collect();
        let cs = eval_costs(problem, &pts)?;
        self.log.evaluations += count(&cs);
        for (v, c) in verts.into_iter().zip(cs) {
            let Some(c) = c else {
                return Ok(false);
            };
            simplex.push((v, c));
        }
        self.simplex = simplex;
        Ok(true)
    }

    /// Sort, update the best vertex and decide whether to stop or
    /// restart. Returns `true` when an iteration should follow.
    fn check(&mut self) -> bool {
        let d = self.bounds.dim();
        self.simplex.sort_by(|a, b| a.1.total_cmp(&b.1));
        if self.simplex[0].1 < self.best_f {
            self.best_f = self.simplex[0].1;
            self.best_z = self.simplex[0].0.clone();
        }
        self.size = self.simplex[1..=d]
            .iter()
            .map(|(v, _)| {
                v.iter()
                    .zip(&self.simplex[0].0)
                    .zip(&self.step)
                    .map(|((a, b), s)| (a - b).abs() / s)
                    .fold(0.0, f64::max)
            })
            .fold(0.0, f64::max);
        if self.best_f <= self.target {
            self.log.stop = Some(Stop::TargetCost);
            return false;
        }
        if self.size < self.min_size {
            if self.round == 0 {
                self.round = 1;
                self.simplex.clear();
                return true;
            }
            self.log.stop = Some(Stop::FunctionTolerance);
            return false;
        }
        true
    }
}

impl LocalSearch for NelderMead {
    fn best(&self) -> (&Bounds, &[f64], f64) {
        (&self.bounds, &self.best_z, self.best_f)
    }
    fn log_mut(&mut self) -> &mut LocalLog {
        &mut self.log
    }
}

impl<'a> Solver<Oracle<'a>, LocalState> for NelderMead {
    fn name(&self) -> &str {
        "collic bounded Nelder-Mead"
    }

    fn init(
        &mut self,
        problem: &mut Problem<Oracle<'a>>,
        state: LocalState,
    ) -> Result<(LocalState, Option<KV>), Error> {
        let stop = (self.best_f <= self.target).then_some(Stop::TargetCost);
        self.start(problem, state, self.size, stop)
    }

    fn next_iter(
        &mut self,
        problem: &mut Problem<Oracle<'a>>,
        state: LocalState,
    ) -> Result<(LocalState, Option<KV>), Error> {
        let it = state.get_iter() as usize + 1;
        let d = self.bounds.dim();
        // (Re)build and check until an iteration is due.
        loop {
            if self.simplex.is_empty() && !self.build(problem)? {
                self.log.stop = Some(Stop::Cancelled);
                return Ok((state, None));
            }
            if !self.check() {
                return Ok((state, None));
            }
            if !self.simplex.is_empty() {
                break;
            }
        }
        let worst = self.simplex[d].clone();
        let centroid: Vec<f64> = (0..d)
            .map(|k| self.simplex[..d].iter().map(|(v, _)| v[k]).sum::<f64>() / d as f64)
            .collect();
        let along = |a: f64| -> Vec<f64> {
            (0..d)
                .map(|k| (centroid[k] + a * (centroid[k] - worst.0[k])).clamp(0.0, 1.0))
                .collect()
        };
        let trial = [along(1.0), along(2.0), along(0.5), along(-0.5)];
        let pts: Vec<Vec<f64>> = trial.iter().map(|v| self.bounds.from_unit(v)).collect();
        let cs = eval_costs(problem, &pts)?;
        self.log.evaluations += count(&cs);
        if cs.iter().any(|c| c.is_none()) {
            self.log.stop = Some(Stop::Cancelled);
            return Ok((state, None));
        }
        let c: Vec<f64> = cs.into_iter().flatten().collect();
        let (fr, fe, foc, fic) = (c[0], c[1], c[2], c[3]);
        let (f_best, f_second) = (self.simplex[0].1, self.simplex[d - 1].1);
        let replace = if fr < f_best {
            Some(if fe < fr { (1, fe) } else { (0, fr) })
        } else if fr < f_second {
            Some((0, fr))
        } else if fr < worst.1 {
            (foc <= fr).then_some((2, foc))
        } else {
            (fic < worst.1).then_some((3, fic))
        };
        match replace {
            Some((k, fk)) => self.simplex[d] = (trial[k].clone(), fk),
            None => {
                let b = self.simplex[0].0.clone();
                let shrunk: Vec<Vec<f64>> = self.simplex[1..]
                    .iter()
                    .map(|(v, _)| v.iter().zip(&b).map(|(p, q)| q + 0.5 * (p - q)).collect())
                    .collect();
                let pts: Vec<Vec<f64>> = shrunk.iter().map(|v| self.bounds.from_unit(v)).collect();
                let cs = eval_costs(problem, &pts)?;
                self.log.evaluations += count(&cs);
                if cs.iter().any(|c| c.is_none()) {
                    self.log.stop = Some(Stop::Cancelled);
                    return Ok((state, None));
                }
                for (slot, (v, c)) in self.simplex[1..]
                    .iter_mut()
                    .zip(shrunk.into_iter().zip(cs.into_iter().flatten()))
                {
                    *slot = (v, c);
                }
            }
        }
        let cur = self
            .simplex
            .iter()
            .min_by(|a, b| a.1.total_cmp(&b.1))
            .map(|(v, c)| (v.clone(), *c))
            .unwrap_or((self.best_z.clone(), self.best_f));
        if cur.1 < self.best_f {
            self.best_f = cur.1;
            self.best_z = cur.0;
        }
        let x = self.bounds.from_unit(&self.best_z);
        let o = oracle(problem)?;
        self.log
            .push(o, it, x.clone(), self.best_f, f64::NAN, self.size);
        Ok((state.param(x).cost(self.best_f), None))
    }

    fn terminate(&mut self, _state: &LocalState) -> TerminationStatus {
        self.log.status()
    }
}

/// Run [`NelderMead`] from `x0` (cost `f0`).
#[allow(clippy::too_many_arguments)]
pub fn nelder_mead(
    f: &dyn BatchCost,
    bounds: &Bounds,
    x0: &[f64],
    f0: f64,
    step: &[f64],
    min_size: f64,
    max_iterations: usize,
    target: f64,
    start: Instant,
) -> RefineResult {
    let solver = NelderMead::new(bounds.clone(), x0, f0, step, min_size, target);
    finish(
        run_solver(Oracle::new(f, start), solver, |s: LocalState| {
            s.max_iters(max_iterations as u64)
        }),
        bounds,
        x0,
        f0,
    )
}
