//! Bounded Levenberg–Marquardt on a residual vector ([`Lm`], an argmin
//! [`Solver`]; argmin has no bounded least-squares solver).
//!
//! For a mean-squared-error cost `f(x) = |r(x)|^2` (see
//! [`BatchCost::residuals`]) Gauss-Newton uses the curvature `J^T J` the
//! residuals give for free, so it walks along the curved, correlated
//! valleys (the PD's `k_d`-`tau` trade-off) that a quasi-Newton method
//! on the cost alone has to learn step by step. Per iteration:
//!
//! 1. in the unit-cube coordinates `z` of the bounds, with the forward
//!    finite-difference Jacobian `J` of the residuals, the gradient
//!    `g = J^T r` and `A = J^T J`, parameters at a bound whose gradient
//!    points outwards are held (active set);
//! 2. converged when the undamped Gauss-Newton step predicts a relative
//!    decrease below `function_tolerance` (no evaluation needed);
//! 3. the damped step solves `(A + lambda diag(A)) s = -g` (Marquardt
//!    scaling, at most half the cube per coordinate) and is projected
//!    onto the box;
//! 4. the trial point is evaluated **together with** its Jacobian stencil
//!    (`d` forward-difference points) in one parallel batch when the last
//!    step was accepted (near the optimum nearly every step is, so an
//!    iteration costs one batch of `d + 1` simulations: on two cores the
//!    wall time of two); after a rejection only the trial point;
//! 5. accepted when the cost falls: the damping follows Nielsen's rule
//!    (`lambda *= max(1/3, 1 - (2 rho - 1)^3)` with the gain ratio `rho`),
//!    otherwise `lambda` grows by `nu` (doubling).
//!
//! Stops on the relative cost decrease, the step size, the projected
//! gradient, the target cost (polish stop), the iteration limit (the
//! Executor's `max_iters`), when no damping lowers the cost, or on
//! cancellation, always keeping the best point. Every evaluated point
//! lies in the bounds.

// Index loops mirror the formulas.
#![allow(clippy::needless_range_loop)]

use super::local::{LocalLog, LocalState, RefineResult};
use super::{eval_residuals, oracle, run_solver, spd_solve, BatchCost, Bounds, Oracle};
use super::{ProgressFn, Stop};
use crate::fit_error::FitError;
use argmin::core::{Error, Problem, Solver, State, TerminationStatus, KV};
use serde::{Deserialize, Serialize};
use std::time::Instant;

/// Levenberg–Marquardt settings.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct LmOptions {
    /// Largest number of iterations.
    pub max_iterations: usize,
    /// Forward finite-difference step of the Jacobian (unit-cube units).
    pub fd_step: f64,
    /// Converged when an accepted step, or the Gauss-Newton prediction,
    /// lowers the cost by less than this (relative).
    pub function_tolerance: f64,
    /// Converged when the step is shorter than this (unit-cube units, max norm).
    pub step_tolerance: f64,
    /// Converged when the largest projected-gradient component is below
    /// this times the cost.
    pub gradient_tolerance: f64,
    /// Stop as soon as the cost is at or below this (0: never).
    pub target_cost: f64,
    /// Initial damping `lambda` (relative to `diag(J^T J)`).
    pub initial_damping: f64,
}

impl Default for LmOptions {
    fn default() -> Self {
        LmOptions {
            max_iterations: 20,
            fd_step: 1e-5,
            function_tolerance: 1e-6,
            step_tolerance: 1e-9,
            gradient_tolerance: 1e-10,
            target_cost: 0.0,
            initial_damping: 1e-3,
        }
    }
}

/// The LM state (argmin's `IterState`): `param` / `cost` the current
/// iterate (physical units), `residuals` its residual vector, `jacobian`
/// the Jacobian columns in unit-cube coordinates (one `Vec` of residual
/// derivatives per parameter) when known, `hessian` `J^T J`.
pub type LmState = LocalState;

/// Bounded Levenberg–Marquardt (see the module docs).
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct Lm {
    opts: LmOptions,
    bounds: Bounds,
    z: Vec<f64>,
    r: Vec<f64>,
    fz: f64,
    /// Jacobian columns at `z` (unit cube), `None` until evaluated.
    jac: Option<Vec<Vec<f64>>>,
    lambda: f64,
    nu: f64,
    /// Evaluate the trial's stencil with it (the last step was accepted).
    speculate: bool,
    log: LocalLog,
}

fn sq(r: &[f64]) -> f64 {
    r.iter().map(|v| v * v).sum()
}

/// The forward-difference stencil of `z`: one point per coordinate,
/// stepping inwards at the upper bound. Returns the points (unit cube)
/// and the signed steps.
fn stencil(z: &[f64], h: f64) -> (Vec<Vec<f64>>, Vec<f64>) {
    let mut pts = vec![];
    let mut steps = vec![];
    for i in 0..z.len() {
        let s = if z[i] + h <= 1.0 { h } else { -h };
        let mut p = z.to_vec();
        p[i] = (p[i] + s).clamp(0.0, 1.0);
        steps.push(p[i] - z[i]);
        pts.push(p);
    }
    (pts, steps)
}

fn jacobian(r0: &[f64], rs: &[Vec<f64>], steps: &[f64]) -> Vec<Vec<f64>> {
    rs.iter()
        .zip(steps)
        .map(|(ri, s)| {
            r0.iter()
                .zip(ri)
                .map(|(a, b)| if *s != 0.0 { (b - a) / s } else { 0.0 })
                .collect()
        })
        .collect()
}

impl Lm {
    /// Start at `x0` (the residuals and Jacobian there are evaluated in `init`).
    pub fn new(bounds: Bounds, opts: LmOptions, x0: &[f64]) -> Lm {
        Lm {
            z: bounds.to_unit(x0),
            r: vec![],
            fz: f64::INFINITY,
            jac: None,
            lambda: opts.initial_damping.max(0.0),
            nu: 2.0,
            speculate: true,
            opts,
            bounds,
            log: LocalLog::default(),
        }
    }

    /// The Jacobian columns at the current point in physical units
    /// (`d r / d x_i`), when known.
    pub fn jacobian_physical(&self) -> Option<Vec<Vec<f64>>> {
        self.jac.as_ref().map(|cols| {
            cols.iter()
                .enumerate()
                .map(|(i, c)| c.iter().map(|v| v / self.bounds.width(i)).collect())
                .collect()
        })
    }

    /// The stop the last iteration decided (`None`: still running).
    pub fn stop(&self) -> Option<Stop> {
        self.log.stop
    }

    /// Evaluations of this search so far.
    pub fn evaluations(&self) -> usize {
        self.log.evaluations
    }

    fn h(&self) -> f64 {
        self.opts.fd_step.clamp(1e-12, 0.1)
    }

    /// Evaluate `pts`; `None` when cancelled.
    fn eval(
        &mut self,
        problem: &mut Problem<Oracle<'_>>,
        pts: &[Vec<f64>],
    ) -> Result<Option<Vec<Vec<f64>>>, Error> {
        let xs: Vec<Vec<f64>> = pts.iter().map(|z| self.bounds.from_unit(z)).collect();
        let rs = eval_residuals(problem, &xs)?;
        self.log.evaluations += rs.iter().filter(|r| r.is_some()).count();
        Ok(rs.into_iter().collect())
    }

    fn state_out(&self, state: LmState) -> LmState {
        let x = self.bounds.from_unit(&self.z);
        let s = state.param(x).cost(self.fz).residuals(self.r.clone());
        match &self.jac {
            Some(j) => s.jacobian(j.clone()),
            None => s,
        }
    }
}

impl<'a> Solver<Oracle<'a>, LmState> for Lm {
    fn name(&self) -> &str {
        "collic bounded Levenberg-Marquardt"
    }

    fn init(
        &mut self,
        problem: &mut Problem<Oracle<'a>>,
        state: LmState,
    ) -> Result<(LmState, Option<KV>), Error> {
        let (mut pts, steps) = stencil(&self.z, self.h());
        pts.insert(0, self.z.clone());
        let Some(mut rs) = self.eval(problem, &pts)? else {
            self.log.stop = Some(Stop::Cancelled);
            return Ok((state, None));
        };
        let r0 = rs.remove(0);
        self.jac = Some(jacobian(&r0, &rs, &steps));
        self.fz = sq(&r0);
        self.r = r0;
        let o = oracle(problem)?;
        self.log
            .push(o, 0, self.bounds.from_unit(&self.z), self.fz, f64::NAN, 0.0);
        if self.fz <= self.opts.target_cost {
            self.log.stop = Some(Stop::TargetCost);
        }
        if self.opts.max_iterations == 0 {
            self.log.stop = Some(Stop::Disabled);
        }
        Ok((self.state_out(state), None))
    }

    fn next_iter(
        &mut self,
        problem: &mut Problem<Oracle<'a>>,
        state: LmState,
    ) -> Result<(LmState, Option<KV>), Error> {
        let it = state.get_iter() as usize + 1;
        let d = self.bounds.dim();
        let h = self.h();
        if self.jac.is_none() {
            let (pts, steps) = stencil(&self.z, h);
            let Some(rs) = self.eval(problem, &pts)? else {
                self.log.stop = Some(Stop::Cancelled);
                return Ok((self.state_out(state), None));
            };
            self.jac = Some(jacobian(&self.r, &rs, &steps));
        }
        let jac = self.jac.clone().unwrap_or_default();
        let z = self.z.clone();
        let fz = self.fz;
        let g: Vec<f64> = (0..d)
            .map(|i| jac[i].iter().zip(&self.r).map(|(a, b)| a * b).sum())
            .collect();
        let a: Vec<Vec<f64>> = (0..d)
            .map(|i| {
                (0..d)
                    .map(|j| jac[i].iter().zip(&jac[j]).map(|(p, q)| p * q).sum())
                    .collect()
            })
            .collect();
        let free: Vec<usize> = (0..d)
            .filter(|&i| !((z[i] <= 0.0 && g[i] > 0.0) || (z[i] >= 1.0 && g[i] < 0.0)))
            .collect();
        let pg = free.iter().map(|&i| g[i].abs()).fold(0.0, f64::max);
        if free.is_empty() || pg <= self.opts.gradient_tolerance * fz.max(1e-300) {
            self.log.stop = Some(Stop::Gradient);
            return Ok((self.state_out(state), None));
        }
        let af: Vec<Vec<f64>> = free
            .iter()
            .map(|&i| free.iter().map(|&j| a[i][j]).collect())
            .collect();
        let gf: Vec<f64> = free.iter().map(|&i| -g[i]).collect();
        // Converged when even the undamped Gauss-Newton step predicts
        // (almost) nothing: pred = g^T A^-1 g.
        if let Some(gn) = spd_solve(&af, &gf) {
            let pred: f64 = gn.iter().zip(&gf).map(|(s, v)| s * v).sum();
            if pred >= 0.0 && pred < self.opts.function_tolerance * fz {
                self.log.stop = Some(Stop::FunctionTolerance);
                return Ok((self.state_out(state), None));
            }
        }
        let dmax = af.iter().enumerate().map(|(k, r)| r[k]).fold(0.0, f64::max);
        let floor = 1e-12 * dmax.max(1e-300);
        // Damped step (retry with more damping when the system is singular).
        let mut step = None;
        for _ in 0..30 {
            let mut m = af.clone();
            for k in 0..free.len() {
                m[k][k] += self.lambda * m[k][k].max(floor) + 1e-300;
            }
            if let Some(s) = spd_solve(&m, &gf) {
                step = Some(s);
                break;
            }
            self.lambda = (self.lambda * 10.0).max(1e-6);
        }
        let Some(mut sf) = step else {
            self.log.stop = Some(Stop::LineSearch);
            return Ok((self.state_out(state), None));
        };
        let smax = sf.iter().fold(0.0_f64, |m, v| m.max(v.abs()));
        if smax > 0.5 {
            sf.iter_mut().for_each(|v| *v *= 0.5 / smax);
        }
        let mut zt = z.clone();
        for (k, &i) in free.iter().enumerate() {
            zt[i] = (z[i] + sf[k]).clamp(0.0, 1.0);
        }
        let s: Vec<f64> = (0..d).map(|i| zt[i] - z[i]).collect();
        if s.iter().fold(0.0_f64, |m, v| m.max(v.abs())) < self.opts.step_tolerance {
            self.log.stop = Some(Stop::StepTolerance);
            return Ok((self.state_out(state), None));
        }
        // Predicted cost of the (projected) step: |r + J s|^2.
        let lin: Vec<f64> = (0..self.r.len())
            .map(|k| self.r[k] + (0..d).map(|i| jac[i][k] * s[i]).sum::<f64>())
            .collect();
        let pred = fz - sq(&lin);
        let speculate = self.speculate;
        let (mut pts, steps) = if speculate {
            stencil(&zt, h)
        } else {
            (vec![], vec![])
        };
        pts.insert(0, zt.clone());
        let Some(mut rs) = self.eval(problem, &pts)? else {
            self.log.stop = Some(Stop::Cancelled);
            return Ok((self.state_out(state), None));
        };
        let rt = rs.remove(0);
        let ft = sq(&rt);
        let o = oracle(problem)?;
        if ft < fz {
            let rho = if pred > 0.0 { (fz - ft) / pred } else { 1.0 };
            self.lambda *= (1.0 - (2.0 * rho - 1.0).powi(3)).max(1.0 / 3.0);
            self.nu = 2.0;
            self.jac = speculate.then(|| jacobian(&rt, &rs, &steps));
            self.z = zt;
            self.r = rt;
            self.fz = ft;
            self.speculate = true;
            self.log.push(
                o,
                it,
                self.bounds.from_unit(&self.z),
                ft,
                pg,
                s.iter().fold(0.0_f64, |m, v| m.max(v.abs())),
            );
            self.log.report(o, "refine");
            if ft <= self.opts.target_cost {
                self.log.stop = Some(Stop::TargetCost);
            } else if (fz - ft) < self.opts.function_tolerance * fz {
                self.log.stop = Some(Stop::FunctionTolerance);
            }
        } else {
            self.lambda = (self.lambda * self.nu).max(1e-6);
            self.nu *= 2.0;
            self.speculate = false;
            if self.lambda > 1e12 {
                self.log.stop = Some(Stop::LineSearch);
            }
        }
        Ok((self.state_out(state), None))
    }

    fn terminate(&mut self, _state: &LmState) -> TerminationStatus {
        match self.log.stop {
            Some(s) => s.status(),
            None => TerminationStatus::NotTerminated,
        }
    }
}

/// The result of [`levenberg_marquardt`]: the search's history and best
/// point, plus the residuals and (when known) the Jacobian there.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct LmResult {
    /// Best point, cost, history, stop, evaluations.
    pub result: RefineResult,
    /// Residual vector at the best point.
    pub residuals: Vec<f64>,
    /// Jacobian columns at the best point in physical units (`d r / d
    /// x_i`, one `Vec` per parameter), when evaluated there.
    pub jacobian: Option<Vec<Vec<f64>>>,
}

/// Called with the solver and its state after every completed iteration
/// of a checkpointed search ([`LmCheckpoint`]).
pub type LmSaveFn = dyn Fn(&Lm, &LmState) + Send + Sync;

/// Checkpointing of one Levenberg–Marquardt search (issue 16): argmin's
/// checkpointing hook calls `save` after every iteration; `resume` (a
/// solver and state saved so) continues the search exactly where it was,
/// its evaluation count and history included.
pub struct LmCheckpoint {
    /// Continue from this solver and state.
    pub resume: Option<(Lm, LmState)>,
    /// Receives every iteration's solver and state.
    pub save: std::sync::Arc<LmSaveFn>,
}

impl argmin::core::checkpointing::Checkpoint<Lm, LmState> for LmCheckpoint {
    fn save(&self, solver: &Lm, state: &LmState) -> Result<(), Error> {
        // A cancelled iteration is no state to resume from.
        if solver.stop() != Some(Stop::Cancelled) {
            (self.save)(solver, state);
        }
        Ok(())
    }

    fn load(&self) -> Result<Option<(Lm, LmState)>, Error> {
        Ok(self.resume.clone())
    }

    fn frequency(&self) -> argmin::core::checkpointing::CheckpointingFrequency {
        argmin::core::checkpointing::CheckpointingFrequency::Always
    }
}

/// The state as a checkpoint needs it: the copies of the residuals and
/// Jacobian (the solver keeps its own) taken out.
pub fn lean_state(state: &LmState) -> LmState {
    let mut s = state.clone();
    let _ = s.take_residuals();
    let _ = s.take_prev_residuals();
    let _ = s.take_jacobian();
    let _ = s.take_prev_jacobian();
    let _ = s.take_hessian();
    let _ = s.take_prev_hessian();
    s
}

/// Run [`Lm`] from `x0` with argmin's Executor; `progress` receives every
/// accepted iteration as phase `refine`.
pub fn levenberg_marquardt(
    f: &dyn BatchCost,
    bounds: &Bounds,
    x0: &[f64],
    opts: &LmOptions,
    start: Instant,
    progress: Option<&ProgressFn<'_>>,
) -> Result<LmResult, FitError> {
    levenberg_marquardt_checkpointed(f, bounds, x0, opts, start, progress, None)
}

/// [`levenberg_marquardt`] with a checkpoint after every iteration and
/// resumption from one (see [`LmCheckpoint`]; `x0` is ignored when
/// resuming).
pub fn levenberg_marquardt_checkpointed(
    f: &dyn BatchCost,
    bounds: &Bounds,
    x0: &[f64],
    opts: &LmOptions,
    start: Instant,
    progress: Option<&ProgressFn<'_>>,
    checkpoint: Option<LmCheckpoint>,
) -> Result<LmResult, FitError> {
    let solver = Lm::new(bounds.clone(), opts.clone(), x0);
    let max = opts.max_iterations as u64;
    let oracle = Oracle { f, progress, start };
    let (s, st) = match checkpoint {
        None => run_solver(oracle, solver, |s: LmState| s.max_iters(max))?,
        Some(hook) => {
            let res = argmin::core::Executor::new(oracle, solver)
                .configure(|s: LmState| s.max_iters(max))
                .checkpointing(hook)
                .ctrlc(false)
                .run()
                .map_err(|e| FitError::Optimiser(format!("{e:#}")))?;
            (res.solver, res.state)
        }
    };
    let jacobian = s.jacobian_physical();
    let stop = s
        .log
        .stop
        .or_else(|| Stop::from_termination(st.get_termination_status()))
        .unwrap_or(Stop::MaxGenerations);
    if s.r.is_empty() {
        // cancelled before the start was evaluated
        return Ok(LmResult {
            result: RefineResult {
                best: bounds.from_unit(&s.z),
                best_cost: f64::INFINITY,
                steps: s.log.steps,
                stop,
                evaluations: s.log.evaluations,
            },
            residuals: vec![],
            jacobian: None,
        });
    }
    Ok(LmResult {
        result: RefineResult {
            best: bounds.from_unit(&s.z),
            best_cost: s.fz,
            steps: s.log.steps,
            stop,
            evaluations: s.log.evaluations,
        },
        residuals: s.r,
        jacobian,
    })
}
