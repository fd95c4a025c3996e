//! The optimisers: a seeded particle swarm ([`pso`]) for the global search
//! and a projected quasi-Newton refinement ([`refine`]) with parallel
//! finite-difference gradients, plus the finite-difference Hessian used for
//! the uncertainty ([`fd_hessian`]).
//!
//! Both work through a [`BatchCost`]: a batch of points is evaluated at once
//! (in parallel by the implementor), and an evaluation may be skipped
//! (`None`) when the run was cancelled. Every iterate is projected onto the
//! [`Bounds`]; no point outside them is ever evaluated.
//!
//! # Why not argmin's `ParticleSwarm`
//!
//! argmin 0.11's PSO was the suggested starting point. It is seeded and
//! bounded and can evaluate particles in parallel, but the calibration also
//! needs (a) stopping on an evaluation budget and on stagnation (argmin
//! stops on iterations, target cost and time only), (b) cancellation that
//! keeps the best point found so far (an argmin cost function can only
//! abort the whole run with an error), and (c) every particle of every
//! generation in the history together with the evaluation count (only
//! reachable through a custom observer on the population state). Each is a
//! workaround around argmin; the swarm itself is thirty lines, so it is
//! written here: global-best PSO with Clerc-Kennedy constriction
//! coefficients, a ChaCha8 stream for the random numbers (reproducible
//! across platforms and thread counts) and absorbing walls at the bounds.

// Index loops mirror the formulas in numerical code.
#![allow(clippy::needless_range_loop)]

use crate::fit_error::FitError;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use std::time::Instant;

/// Largest swarm accepted by [`SwarmSize::new`].
pub const MAX_SWARM: usize = 10_000;

/// Box bounds `lo < hi` (finite) for every parameter.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Bounds {
    lo: Vec<f64>,
    hi: Vec<f64>,
}

impl Bounds {
    /// Check `lo[i] < hi[i]`, both finite, for every `i`; `names` label
    /// the errors.
    pub fn new(lo: Vec<f64>, hi: Vec<f64>, names: &[String]) -> Result<Bounds, FitError> {
        if lo.len() != hi.len() || lo.is_empty() {
            return Err(FitError::input(
                "bounds",
                format!(
                    "{} lower and {} upper bounds: need equal, non-zero counts",
                    lo.len(),
                    hi.len()
                ),
            ));
        }
        for i in 0..lo.len() {
            let name = names.get(i).map(String::as_str).unwrap_or("?");
            if !(lo[i].is_finite() && hi[i].is_finite() && lo[i] < hi[i]) {
                return Err(FitError::input(
                    format!("bounds of `{name}`"),
                    format!(
                        "need finite lo < hi, found lo = {} and hi = {}",
                        lo[i], hi[i]
                    ),
                ));
            }
        }
        Ok(Bounds { lo, hi })
    }

    /// Number of parameters.
    pub fn dim(&self) -> usize {
        self.lo.len()
    }

    /// Lower bounds.
    pub fn lo(&self) -> &[f64] {
        &self.lo
    }

    /// Upper bounds.
    pub fn hi(&self) -> &[f64] {
        &self.hi
    }

    /// Clamp `x` into the box.
    pub fn project(&self, x: &mut [f64]) {
        for i in 0..x.len() {
            x[i] = x[i].clamp(self.lo[i], self.hi[i]);
        }
    }

    /// Whether `x` lies in the box.
    pub fn contains(&self, x: &[f64]) -> bool {
        x.len() == self.dim() && (0..x.len()).all(|i| x[i] >= self.lo[i] && x[i] <= self.hi[i])
    }

    /// Map from the unit cube.
    pub fn from_unit(&self, z: &[f64]) -> Vec<f64> {
        (0..z.len())
            .map(|i| (self.lo[i] + z[i] * (self.hi[i] - self.lo[i])).clamp(self.lo[i], self.hi[i]))
            .collect()
    }

    /// Map to the unit cube.
    pub fn to_unit(&self, x: &[f64]) -> Vec<f64> {
        (0..x.len())
            .map(|i| ((x[i] - self.lo[i]) / (self.hi[i] - self.lo[i])).clamp(0.0, 1.0))
            .collect()
    }

    /// Width of the box per parameter.
    pub fn width(&self, i: usize) -> f64 {
        self.hi[i] - self.lo[i]
    }
}

/// The PSO's search coordinates: `u` in the unit cube maps to
/// `x = lo + s sinh(u asinh((hi - lo) / s))` per parameter with scale `s`
/// (linear, `x = lo + u (hi - lo)`, without one). With `s` well below the
/// width this is log-like: a gain of order `s` in a range of `100 s` gets as
/// much room as the decades above it, which the PD's narrow `k_d` valley
/// needs (the optimum lies in the lowest 5 % of `[0, 2]`).
#[derive(Debug, Clone, PartialEq)]
pub struct SearchMap {
    bounds: Bounds,
    scales: Vec<Option<f64>>,
}

impl SearchMap {
    /// A map for `bounds` with per-parameter scales (non-positive or
    /// non-finite scales are treated as linear).
    pub fn new(bounds: Bounds, scales: Vec<Option<f64>>) -> SearchMap {
        let scales = (0..bounds.dim())
            .map(|i| {
                scales
                    .get(i)
                    .copied()
                    .flatten()
                    .filter(|s| s.is_finite() && *s > 0.0)
            })
            .collect();
        SearchMap { bounds, scales }
    }

    /// Unit-cube coordinates to parameters (always within the bounds).
    pub fn to_x(&self, u: &[f64]) -> Vec<f64> {
        let b = &self.bounds;
        (0..u.len())
            .map(|i| {
                let u = u[i].clamp(0.0, 1.0);
                let x = match self.scales[i] {
                    None => b.lo[i] + u * b.width(i),
                    Some(s) => b.lo[i] + s * (u * (b.width(i) / s).asinh()).sinh(),
                };
                x.clamp(b.lo[i], b.hi[i])
            })
            .collect()
    }

    /// Parameters to unit-cube coordinates.
    pub fn to_u(&self, x: &[f64]) -> Vec<f64> {
        let b = &self.bounds;
        (0..x.len())
            .map(|i| {
                let d = (x[i] - b.lo[i]).clamp(0.0, b.width(i));
                match self.scales[i] {
                    None => d / b.width(i),
                    Some(s) => (d / s).asinh() / (b.width(i) / s).asinh(),
                }
            })
            .collect()
    }
}

/// A [`BatchCost`] over search coordinates: maps every point with a
/// [`SearchMap`] before evaluating it.
pub struct Mapped<'a> {
    /// The cost over parameters.
    pub inner: &'a dyn BatchCost,
    /// The map.
    pub map: &'a SearchMap,
}

impl BatchCost for Mapped<'_> {
    fn costs(&self, us: &[Vec<f64>]) -> Vec<Option<f64>> {
        let xs: Vec<Vec<f64>> = us.iter().map(|u| self.map.to_x(u)).collect();
        self.inner.costs(&xs)
    }
    fn evaluations(&self) -> usize {
        self.inner.evaluations()
    }
    fn cancelled(&self) -> bool {
        self.inner.cancelled()
    }
}

/// A swarm size between 1 and [`MAX_SWARM`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct SwarmSize(usize);

impl SwarmSize {
    /// Check `1 <= n <= MAX_SWARM`.
    pub fn new(n: usize) -> Result<SwarmSize, FitError> {
        if n == 0 || n > MAX_SWARM {
            Err(FitError::input(
                "swarm",
                format!("swarm size {n} is not within 1 ..= {MAX_SWARM}"),
            ))
        } else {
            Ok(SwarmSize(n))
        }
    }

    /// The size.
    pub fn get(self) -> usize {
        self.0
    }
}

impl Default for SwarmSize {
    fn default() -> Self {
        SwarmSize(20)
    }
}

/// Particle swarm settings.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PsoOptions {
    /// Particles per generation (default 20, as the DiL paper).
    pub swarm: SwarmSize,
    /// Largest number of generations (the initial one counts as generation 0).
    pub max_generations: usize,
    /// Evaluation budget: no generation is started that would exceed it.
    pub max_evaluations: usize,
    /// Stop when the best cost improved by less than `function_tolerance`
    /// (relative) over this many generations (0: never).
    pub stall_generations: usize,
    /// Relative improvement below which a generation counts as stalled.
    pub function_tolerance: f64,
    /// Velocity update rule.
    pub variant: PsoVariant,
    /// Inertia weight `w` ([`PsoVariant::Constriction`]; the adaptive
    /// variant starts at 1.1 and adapts within 0.1 ..= 1.1).
    pub inertia: f64,
    /// Cognitive coefficient `c1`.
    pub cognitive: f64,
    /// Social coefficient `c2`.
    pub social: f64,
    /// Largest velocity per step as a fraction of the bound width.
    pub max_velocity: f64,
    /// The initial generation evaluates `initial_factor * swarm` points of
    /// a Latin hypercube and keeps the best `swarm` as the particles.
    pub initial_factor: usize,
}

impl Default for PsoOptions {
    fn default() -> Self {
        Self {
            swarm: SwarmSize::default(),
            max_generations: 100,
            max_evaluations: 100_000,
            stall_generations: 6,
            function_tolerance: 1e-3,
            variant: PsoVariant::Adaptive,
            inertia: 0.7298,
            cognitive: 1.49,
            social: 1.49,
            max_velocity: 1.0,
            initial_factor: 4,
        }
    }
}

impl PsoOptions {
    /// Check the numbers.
    pub fn validate(&self) -> Result<(), FitError> {
        SwarmSize::new(self.swarm.0)?;
        if self.initial_factor == 0 || self.initial_factor > 100 {
            return Err(FitError::input(
                "initial_factor",
                format!("{} is not within 1 ..= 100", self.initial_factor),
            ));
        }
        if self.max_evaluations < self.swarm.0 * self.initial_factor {
            return Err(FitError::input(
                "max_evaluations",
                format!(
                    "{} is less than one generation ({} particles)",
                    self.max_evaluations, self.swarm.0
                ),
            ));
        }
        for (n, v) in [
            ("function_tolerance", self.function_tolerance),
            ("inertia", self.inertia),
            ("cognitive", self.cognitive),
            ("social", self.social),
            ("max_velocity", self.max_velocity),
        ] {
            if !(v.is_finite() && v >= 0.0) {
                return Err(FitError::input(
                    n,
                    format!("must be finite and >= 0, found {v}"),
                ));
            }
        }
        Ok(())
    }
}

/// Velocity update rule of [`pso`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum PsoVariant {
    /// Global best with a fixed inertia (Clerc-Kennedy constriction values
    /// 0.7298 / 1.49618 by default).
    Constriction,
    /// The scheme of MATLAB's `particleswarm` (the DiL paper's optimiser,
    /// after Mezura-Montes & Coello Coello 2011 and Pedersen 2010): every
    /// particle follows the best of a random neighbourhood whose size grows
    /// while the swarm stalls (from a quarter of the swarm up to all of it)
    /// and the inertia adapts in 0.1 ..= 1.1 (doubled after repeated
    /// improvement, halved after repeated stalls). Keeps the swarm
    /// exploring longer than the global-best rule.
    Adaptive,
}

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

/// Evaluates batches of parameter vectors (in the bounds).
pub trait BatchCost: Sync {
    /// Costs of `xs` in order; `None` for points skipped after cancellation.
    fn costs(&self, xs: &[Vec<f64>]) -> Vec<Option<f64>>;
    /// Evaluations done so far.
    fn evaluations(&self) -> usize;
    /// Whether the run was cancelled.
    fn cancelled(&self) -> bool;
}

/// What a progress callback receives.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Progress<'a> {
    /// `pso`, `local` (after the multi-start searches), `fine` (after each
    /// fine simplex search) or `refine`.
    pub phase: &'static str,
    /// Generation (PSO) or iteration (refinement).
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

/// One PSO generation in the history.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Generation {
    /// Index (0 = initial swarm).
    pub generation: usize,
    /// Every particle's position.
    pub positions: Vec<Vec<f64>>,
    /// Every particle's cost (null when skipped by cancellation).
    pub costs: Vec<Option<f64>>,
    /// Best cost so far.
    pub best_cost: f64,
    /// Best position so far.
    pub best_position: Vec<f64>,
    /// Evaluations so far.
    pub evaluations: usize,
    /// Seconds since the start.
    pub elapsed_s: f64,
}

/// Why an optimiser phase stopped.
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
    /// No step length lowered the cost.
    LineSearch,
    /// Cancelled by the caller.
    Cancelled,
    /// Phase disabled.
    Disabled,
    /// The cost reached the requested target (far below any meaningful level).
    TargetCost,
}

/// Result of [`pso`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PsoResult {
    /// Best position.
    pub best: Vec<f64>,
    /// Its cost.
    pub best_cost: f64,
    /// Every generation.
    pub generations: Vec<Generation>,
    /// Why it stopped.
    pub stop: Stop,
}

/// Global-best particle swarm in `bounds`, seeded. Particles start
/// uniformly in the box with velocities uniform in +-`max_velocity` of the
/// width; positions leaving the box are put on the wall and that velocity
/// component is zeroed.
pub fn pso(
    f: &dyn BatchCost,
    bounds: &Bounds,
    opts: &PsoOptions,
    seed: u64,
    start: Instant,
    progress: Option<&ProgressFn<'_>>,
) -> Result<PsoResult, FitError> {
    opts.validate()?;
    let n = opts.swarm.get();
    let d = bounds.dim();
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    // Initial design: a Latin hypercube of `initial_factor * n` points;
    // the best `n` become the swarm.
    let m = n * opts.initial_factor.clamp(1, 100);
    let mut init: Vec<Vec<f64>> = vec![vec![0.0; d]; m];
    for j in 0..d {
        let mut perm: Vec<usize> = (0..m).collect();
        for k in (1..m).rev() {
            let r = rng.random_range(0..=k);
            perm.swap(k, r);
        }
        for (k, p) in perm.iter().enumerate() {
            let u = (*p as f64 + rng.random::<f64>()) / m as f64;
            init[k][j] = (bounds.lo[j] + u * bounds.width(j)).clamp(bounds.lo[j], bounds.hi[j]);
        }
    }
    let mut x: Vec<Vec<f64>> = init[..n].to_vec();
    let mut v: Vec<Vec<f64>> = (0..n)
        .map(|_| {
            (0..d)
                .map(|j| (2.0 * rng.random::<f64>() - 1.0) * opts.max_velocity * bounds.width(j))
                .collect()
        })
        .collect();
    let mut pbest = x.clone();
    let mut pcost = vec![f64::INFINITY; n];
    let mut best = x[0].clone();
    let mut best_cost = f64::INFINITY;
    let mut generations = vec![];
    let mut stall_ref = f64::INFINITY;
    let mut stall = 0usize;
    let used0 = f.evaluations();
    let mut stop = Stop::MaxGenerations;
    // Adaptive-variant state (MATLAB particleswarm).
    let min_hood = (n / 4).max(2).min(n);
    let mut hood = min_hood;
    let mut w_adapt = 1.1_f64;
    let mut counter = 0usize;
    let mut hood_best: Vec<usize> = (0..n).collect();
    for g in 0..opts.max_generations.max(1) {
        if g > 0 {
            if opts.variant == PsoVariant::Adaptive {
                for (i, hb) in hood_best.iter_mut().enumerate() {
                    // the best personal best among `hood` random others and i
                    let mut b = i;
                    for _ in 1..hood {
                        let k = rng.random_range(0..n);
                        if pcost[k] < pcost[b] {
                            b = k;
                        }
                    }
                    *hb = b;
                }
            }
            let w = match opts.variant {
                PsoVariant::Constriction => opts.inertia,
                PsoVariant::Adaptive => w_adapt,
            };
            for i in 0..n {
                for j in 0..d {
                    let (r1, r2): (f64, f64) = (rng.random(), rng.random());
                    let vmax = opts.max_velocity * bounds.width(j);
                    let social = match opts.variant {
                        PsoVariant::Constriction => best[j],
                        PsoVariant::Adaptive => pbest[hood_best[i]][j],
                    };
                    let vij = w * v[i][j]
                        + opts.cognitive * r1 * (pbest[i][j] - x[i][j])
                        + opts.social * r2 * (social - x[i][j]);
                    v[i][j] = vij.clamp(-vmax, vmax);
                    x[i][j] += v[i][j];
                    if x[i][j] < bounds.lo[j] {
                        x[i][j] = bounds.lo[j];
                        v[i][j] = 0.0;
                    } else if x[i][j] > bounds.hi[j] {
                        x[i][j] = bounds.hi[j];
                        v[i][j] = 0.0;
                    }
                }
            }
        }
        let prev_best = best_cost;
        let pts = if g == 0 { init.clone() } else { x.clone() };
        let costs = f.costs(&pts);
        if g == 0 {
            let key = |k: usize| costs[k].unwrap_or(f64::INFINITY);
            let mut idx: Vec<usize> = (0..m).collect();
            idx.sort_by(|&a, &b| key(a).total_cmp(&key(b)));
            for (i, &k) in idx[..n].iter().enumerate() {
                x[i] = init[k].clone();
                pbest[i] = init[k].clone();
                pcost[i] = key(k);
            }
            best = x[0].clone();
            best_cost = pcost[0];
        }
        for i in 0..n {
            if g == 0 {
                break;
            }
            if let Some(c) = costs[i] {
                if c < pcost[i] {
                    pcost[i] = c;
                    pbest[i] = x[i].clone();
                }
                if c < best_cost {
                    best_cost = c;
                    best = x[i].clone();
                }
            }
        }
        // Adaptive variant: neighbourhood and inertia updates.
        if g > 0 && opts.variant == PsoVariant::Adaptive {
            if best_cost < prev_best {
                counter = counter.saturating_sub(1);
                hood = min_hood;
                if counter < 2 {
                    w_adapt *= 2.0;
                } else if counter > 5 {
                    w_adapt /= 2.0;
                }
                w_adapt = w_adapt.clamp(0.1, 1.1);
            } else {
                counter += 1;
                hood = (hood + min_hood).min(n);
            }
        }
        let evals = f.evaluations();
        let elapsed_s = start.elapsed().as_secs_f64();
        generations.push(Generation {
            generation: g,
            positions: pts,
            costs,
            best_cost,
            best_position: best.clone(),
            evaluations: evals,
            elapsed_s,
        });
        if let Some(p) = progress {
            p(&Progress {
                phase: "pso",
                generation: g,
                evaluations: evals,
                best_cost,
                best_params: &best,
                elapsed_s,
            });
        }
        if f.cancelled() {
            stop = Stop::Cancelled;
            break;
        }
        // Stagnation: relative improvement over the reference value.
        if best_cost < stall_ref - opts.function_tolerance * stall_ref.abs().max(1e-300)
            || !stall_ref.is_finite()
        {
            stall_ref = best_cost;
            stall = 0;
        } else {
            stall += 1;
        }
        if opts.stall_generations > 0 && stall >= opts.stall_generations {
            stop = Stop::Stagnation;
            break;
        }
        if evals - used0 + n > opts.max_evaluations {
            stop = Stop::MaxEvaluations;
            break;
        }
    }
    if !best_cost.is_finite() {
        return Err(FitError::input(
            "pso",
            "no particle could be evaluated (cancelled before the first generation)",
        ));
    }
    Ok(PsoResult {
        best,
        best_cost,
        generations,
        stop,
    })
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
    /// Evaluations so far.
    pub evaluations: usize,
    /// Seconds since the start.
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
}

/// Finite-difference gradient in unit-cube coordinates `z` (central where
/// both neighbours are inside the cube, one-sided at a bound), evaluated as
/// one parallel batch. `None` when cancelled.
fn fd_gradient(f: &dyn BatchCost, bounds: &Bounds, z: &[f64], fz: f64, h: f64) -> Option<Vec<f64>> {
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
    let c = f.costs(&pts);
    let mut plus = vec![None; d];
    let mut minus = vec![None; d];
    for (k, &(i, s)) in kind.iter().enumerate() {
        let v = c[k]?;
        if s > 0.0 {
            plus[i] = Some(v);
        } else {
            minus[i] = Some(v);
        }
    }
    Some(
        (0..d)
            .map(|i| match (plus[i], minus[i]) {
                (Some(p), Some(m)) => (p - m) / (2.0 * h),
                (Some(p), None) => (p - fz) / h,
                (None, Some(m)) => (fz - m) / h,
                (None, None) => 0.0,
            })
            .collect(),
    )
}

/// Projected BFGS from `x0` (cost `f0`) in the unit-cube coordinates of
/// `bounds`: parameters at a bound whose gradient points outwards are held
/// (active set); the search direction is the BFGS direction on the free
/// ones (steepest descent after a reset); trial points `P(z + a d)` are
/// projected onto the box, step lengths `a = 1, 1/2, 1/4, ...` are tried
/// `line_search_batch` at a time in parallel and the first satisfying the
/// Armijo condition (in that order: the result does not depend on the
/// batch size) is taken. Every evaluated point lies in the bounds.
pub fn refine(
    f: &dyn BatchCost,
    bounds: &Bounds,
    x0: &[f64],
    f0: f64,
    opts: &RefineOptions,
    start: Instant,
    progress: Option<&ProgressFn<'_>>,
) -> RefineResult {
    let d = bounds.dim();
    let mut z = bounds.to_unit(x0);
    let mut fz = f0;
    let mut steps = vec![RefineStep {
        iteration: 0,
        params: bounds.from_unit(&z),
        cost: fz,
        projected_gradient: f64::NAN,
        step_length: 0.0,
        evaluations: f.evaluations(),
        elapsed_s: start.elapsed().as_secs_f64(),
    }];
    if opts.max_iterations == 0 {
        return RefineResult {
            best: bounds.from_unit(&z),
            best_cost: fz,
            steps,
            stop: Stop::Disabled,
        };
    }
    let h = opts.fd_step.clamp(1e-10, 0.1);
    let mut hinv = identity(d);
    let mut fresh = true;
    let mut prev: Option<(Vec<f64>, Vec<f64>)> = None; // (z, g) of the last iterate
    let mut stop = Stop::MaxGenerations;
    let batch = opts.line_search_batch.max(1);
    for it in 1..=opts.max_iterations {
        if fz <= opts.target_cost {
            stop = Stop::TargetCost;
            break;
        }
        let Some(g) = fd_gradient(f, bounds, &z, fz, h) else {
            stop = Stop::Cancelled;
            break;
        };
        // BFGS update of the inverse Hessian with the last step.
        if let Some((zp, gp)) = &prev {
            let s: Vec<f64> = (0..d).map(|i| z[i] - zp[i]).collect();
            let y: Vec<f64> = (0..d).map(|i| g[i] - gp[i]).collect();
            let sy = dot(&s, &y);
            if sy > 1e-12 * norm(&s) * norm(&y) && sy > 0.0 {
                if fresh {
                    // Shanno-Phua scaling of the initial matrix.
                    let gamma = sy / dot(&y, &y);
                    hinv.iter_mut().flatten().for_each(|v| *v *= gamma);
                    fresh = false;
                }
                bfgs_update(&mut hinv, &s, &y, sy);
            } else {
                hinv = identity(d);
                fresh = true;
            }
        }
        let active: Vec<bool> = (0..d)
            .map(|i| (z[i] <= 0.0 && g[i] > 0.0) || (z[i] >= 1.0 && g[i] < 0.0))
            .collect();
        let pg = (0..d)
            .map(|i| if active[i] { 0.0 } else { g[i].abs() })
            .fold(0.0, f64::max);
        if pg <= opts.gradient_tolerance * fz.abs().max(1e-12) || pg == 0.0 {
            stop = Stop::Gradient;
            break;
        }
        let mut dir = vec![0.0; d];
        for i in 0..d {
            if active[i] {
                continue;
            }
            for j in 0..d {
                if !active[j] {
                    dir[i] -= hinv[i][j] * g[j];
                }
            }
        }
        if fresh || dot(&dir, &g) >= 0.0 {
            hinv = identity(d);
            fresh = true;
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
        let mut accepted: Option<(Vec<f64>, f64, f64)> = None;
        let mut a = 1.0;
        let mut cancelled = false;
        'ls: for _round in 0..opts.line_search_rounds.max(1) {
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
            let pts: Vec<Vec<f64>> = trial.iter().map(|t| bounds.from_unit(t)).collect();
            let costs = f.costs(&pts);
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
            stop = Stop::Cancelled;
            break;
        }
        let Some((zn, fnew, al)) = accepted else {
            stop = Stop::LineSearch;
            break;
        };
        prev = Some((z.clone(), g));
        let rel = (fz - fnew) / fz.abs().max(1e-300);
        z = zn;
        fz = fnew;
        let params = bounds.from_unit(&z);
        let elapsed_s = start.elapsed().as_secs_f64();
        if let Some(p) = progress {
            p(&Progress {
                phase: "refine",
                generation: it,
                evaluations: f.evaluations(),
                best_cost: fz,
                best_params: &params,
                elapsed_s,
            });
        }
        steps.push(RefineStep {
            iteration: it,
            params,
            cost: fz,
            projected_gradient: pg,
            step_length: al,
            evaluations: f.evaluations(),
            elapsed_s,
        });
        if rel < opts.function_tolerance {
            stop = Stop::FunctionTolerance;
            break;
        }
    }
    RefineResult {
        best: bounds.from_unit(&z),
        best_cost: fz,
        steps,
        stop,
    }
}

/// Derivative-free bounded compass (pattern) search in the unit-cube
/// coordinates of `bounds`, for costs that are piecewise constant at small
/// scales (on/off controllers sampled once per time step): all `2 d` points
/// `z +- s e_i` (clamped to the cube) are evaluated as one parallel batch;
/// the best improving one is taken (and the step grows by 1.5), otherwise
/// the step halves; stops below `min_step` or after `max_iterations`.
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
    let d = bounds.dim();
    let mut z = bounds.to_unit(x0);
    let mut fz = f0;
    let mut s = step.clamp(1e-12, 0.5);
    let mut steps = vec![RefineStep {
        iteration: 0,
        params: bounds.from_unit(&z),
        cost: fz,
        projected_gradient: f64::NAN,
        step_length: s,
        evaluations: f.evaluations(),
        elapsed_s: start.elapsed().as_secs_f64(),
    }];
    let mut stop = Stop::MaxGenerations;
    for it in 1..=max_iterations {
        if s < min_step {
            stop = Stop::FunctionTolerance;
            break;
        }
        let mut trial = vec![];
        for i in 0..d {
            for sign in [1.0, -1.0] {
                let mut t = z.clone();
                t[i] = (t[i] + sign * s).clamp(0.0, 1.0);
                if t[i] != z[i] {
                    trial.push(t);
                }
            }
        }
        let pts: Vec<Vec<f64>> = trial.iter().map(|t| bounds.from_unit(t)).collect();
        let costs = f.costs(&pts);
        if costs.iter().any(|c| c.is_none()) {
            stop = Stop::Cancelled;
            break;
        }
        let best = costs
            .iter()
            .enumerate()
            .filter_map(|(k, c)| c.map(|c| (k, c)))
            .min_by(|a, b| a.1.total_cmp(&b.1));
        match best {
            Some((k, c)) if c < fz => {
                z = trial[k].clone();
                fz = c;
                s *= 1.5;
            }
            _ => s *= 0.5,
        }
        steps.push(RefineStep {
            iteration: it,
            params: bounds.from_unit(&z),
            cost: fz,
            projected_gradient: f64::NAN,
            step_length: s,
            evaluations: f.evaluations(),
            elapsed_s: start.elapsed().as_secs_f64(),
        });
    }
    RefineResult {
        best: bounds.from_unit(&z),
        best_cost: fz,
        steps,
        stop,
    }
}

fn identity(d: usize) -> Vec<Vec<f64>> {
    (0..d)
        .map(|i| (0..d).map(|j| if i == j { 1.0 } else { 0.0 }).collect())
        .collect()
}

fn dot(a: &[f64], b: &[f64]) -> f64 {
    a.iter().zip(b).map(|(x, y)| x * y).sum()
}

fn norm(a: &[f64]) -> f64 {
    dot(a, a).sqrt()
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

/// Finite-difference Hessian of the cost at `x` (physical units), with
/// steps `h_i = step * width_i`; the stencil centre is moved inwards by
/// `h_i` where `x` sits closer than that to a bound, so every point is in
/// the bounds. All `1 + 2d + 2d(d-1)` points are evaluated as one batch.
/// Returns `(hessian, gradient at the centre, centre)`, or `None` when
/// cancelled.
pub fn fd_hessian(f: &dyn BatchCost, bounds: &Bounds, x: &[f64], step: f64) -> Option<HessianAt> {
    let d = x.len();
    let h: Vec<f64> = (0..d).map(|i| step * bounds.width(i)).collect();
    let c: Vec<f64> = (0..d)
        .map(|i| x[i].clamp(bounds.lo[i] + h[i], bounds.hi[i] - h[i]))
        .collect();
    let shifted = |pairs: &[(usize, f64)]| {
        let mut p = c.clone();
        for &(i, s) in pairs {
            p[i] += s * h[i];
        }
        bounds.project(&mut p);
        p
    };
    let mut pts = vec![c.clone()];
    for i in 0..d {
        pts.push(shifted(&[(i, 1.0)]));
        pts.push(shifted(&[(i, -1.0)]));
    }
    for i in 0..d {
        for j in i + 1..d {
            for (a, b) in [(1.0, 1.0), (1.0, -1.0), (-1.0, 1.0), (-1.0, -1.0)] {
                pts.push(shifted(&[(i, a), (j, b)]));
            }
        }
    }
    let v: Option<Vec<f64>> = f.costs(&pts).into_iter().collect();
    let v = v?;
    let f0 = v[0];
    let mut hess = vec![vec![0.0; d]; d];
    for i in 0..d {
        hess[i][i] = (v[1 + 2 * i] - 2.0 * f0 + v[2 + 2 * i]) / (h[i] * h[i]);
    }
    let mut k = 1 + 2 * d;
    for i in 0..d {
        for j in i + 1..d {
            let val = (v[k] - v[k + 1] - v[k + 2] + v[k + 3]) / (4.0 * h[i] * h[j]);
            hess[i][j] = val;
            hess[j][i] = val;
            k += 4;
        }
    }
    let grad = (0..d)
        .map(|i| (v[1 + 2 * i] - v[2 + 2 * i]) / (2.0 * h[i]))
        .collect();
    Some((hess, grad, c))
}

/// `(hessian, gradient, stencil centre)` of [`fd_hessian`].
pub type HessianAt = (Vec<Vec<f64>>, Vec<f64>, Vec<f64>);

/// Inverse of a symmetric positive-definite matrix by Cholesky; `None`
/// when it is not positive definite.
pub fn spd_inverse(a: &[Vec<f64>]) -> Option<Vec<Vec<f64>>> {
    let n = a.len();
    let mut l = vec![vec![0.0; n]; n];
    for i in 0..n {
        for j in 0..=i {
            let mut s = a[i][j];
            for k in 0..j {
                s -= l[i][k] * l[j][k];
            }
            if i == j {
                if s.is_nan() || s <= 0.0 || !s.is_finite() {
                    return None;
                }
                l[i][i] = s.sqrt();
            } else {
                l[i][j] = s / l[j][j];
            }
        }
    }
    // inverse of L, then L^-T L^-1
    let mut li = vec![vec![0.0; n]; n];
    for i in 0..n {
        li[i][i] = 1.0 / l[i][i];
        for j in 0..i {
            let mut s = 0.0;
            for k in j..i {
                s -= l[i][k] * li[k][j];
            }
            li[i][j] = s / l[i][i];
        }
    }
    let mut inv = vec![vec![0.0; n]; n];
    for i in 0..n {
        for j in 0..n {
            let mut s = 0.0;
            for k in i.max(j)..n {
                s += li[k][i] * li[k][j];
            }
            inv[i][j] = s;
        }
    }
    Some(inv)
}

/// Bounded Nelder–Mead simplex search in the unit-cube coordinates of
/// `bounds`, for costs without useful derivatives (on/off controllers):
/// unlike [`pattern_search`] it adapts the simplex to rotated, curved
/// valleys (parameters trading against each other). Each iteration
/// evaluates the reflection, expansion and both contractions of the worst
/// vertex as one parallel batch (clamped to the cube) and applies the
/// standard rules (coefficients 1, 2, 1/2, shrink 1/2). The initial simplex
/// is `z0` plus `step[i]` along each axis `i` (unit-cube units; minus
/// where that leaves the cube). Stops when the simplex is smaller than
/// `min_size` times the initial steps (largest coordinate distance from
/// the best vertex, per axis), when the best cost reaches `target`, or
/// after `max_iterations`; a simplex that collapsed restarts once from the
/// best vertex with a quarter of the initial steps (the usual remedy for a
/// simplex stuck on a plateau edge). Every evaluated point lies in the
/// bounds.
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
    let d = bounds.dim();
    let mut best_z = bounds.to_unit(x0);
    let mut best_f = f0;
    let mut steps = vec![RefineStep {
        iteration: 0,
        params: bounds.from_unit(&best_z),
        cost: best_f,
        projected_gradient: f64::NAN,
        step_length: step.iter().cloned().fold(0.0, f64::max),
        evaluations: f.evaluations(),
        elapsed_s: start.elapsed().as_secs_f64(),
    }];
    let mut stop = Stop::MaxGenerations;
    let mut it = 0;
    let step: Vec<f64> = (0..d)
        .map(|i| step.get(i).copied().unwrap_or(0.05).clamp(1e-9, 0.5))
        .collect();
    let clamp = |z: &mut Vec<f64>| z.iter_mut().for_each(|v| *v = v.clamp(0.0, 1.0));
    'restarts: for (round, shrink) in [1.0, 0.25].into_iter().enumerate() {
        if best_f <= target || it >= max_iterations {
            break;
        }
        let mut simplex: Vec<(Vec<f64>, f64)> = vec![(best_z.clone(), best_f)];
        let mut verts = vec![];
        for i in 0..d {
            let mut v = best_z.clone();
            let s = shrink * step[i];
            v[i] = if v[i] + s <= 1.0 { v[i] + s } else { v[i] - s };
            clamp(&mut v);
            verts.push(v);
        }
        let pts: Vec<Vec<f64>> = verts.iter().map(|v| bounds.from_unit(v)).collect();
        let cs = f.costs(&pts);
        for (v, c) in verts.into_iter().zip(cs) {
            let Some(c) = c else {
                stop = Stop::Cancelled;
                break 'restarts;
            };
            simplex.push((v, c));
        }
        loop {
            simplex.sort_by(|a, b| a.1.total_cmp(&b.1));
            if simplex[0].1 < best_f {
                best_f = simplex[0].1;
                best_z = simplex[0].0.clone();
            }
            let size = simplex[1..]
                .iter()
                .map(|(v, _)| {
                    v.iter()
                        .zip(&simplex[0].0)
                        .zip(&step)
                        .map(|((a, b), s)| (a - b).abs() / s)
                        .fold(0.0, f64::max)
                })
                .fold(0.0, f64::max);
            if best_f <= target {
                stop = Stop::TargetCost;
                break 'restarts;
            }
            if size < min_size {
                stop = Stop::FunctionTolerance;
                if round == 0 {
                    continue 'restarts;
                }
                break 'restarts;
            }
            if it >= max_iterations {
                stop = Stop::MaxGenerations;
                break 'restarts;
            }
            it += 1;
            let worst = simplex[d].clone();
            let centroid: Vec<f64> = (0..d)
                .map(|k| simplex[..d].iter().map(|(v, _)| v[k]).sum::<f64>() / d as f64)
                .collect();
            let along = |a: f64| {
                let mut p: Vec<f64> = (0..d)
                    .map(|k| centroid[k] + a * (centroid[k] - worst.0[k]))
                    .collect();
                clamp(&mut p);
                p
            };
            let trial = [along(1.0), along(2.0), along(0.5), along(-0.5)];
            let pts: Vec<Vec<f64>> = trial.iter().map(|v| bounds.from_unit(v)).collect();
            let cs = f.costs(&pts);
            if cs.iter().any(|c| c.is_none()) {
                stop = Stop::Cancelled;
                break 'restarts;
            }
            let c: Vec<f64> = cs.into_iter().flatten().collect();
            let (fr, fe, foc, fic) = (c[0], c[1], c[2], c[3]);
            let (f_best, f_second) = (simplex[0].1, simplex[d - 1].1);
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
                Some((k, fk)) => simplex[d] = (trial[k].clone(), fk),
                None => {
                    let b = simplex[0].0.clone();
                    let shrunk: Vec<Vec<f64>> = simplex[1..]
                        .iter()
                        .map(|(v, _)| v.iter().zip(&b).map(|(p, q)| q + 0.5 * (p - q)).collect())
                        .collect();
                    let pts: Vec<Vec<f64>> = shrunk.iter().map(|v| bounds.from_unit(v)).collect();
                    let cs = f.costs(&pts);
                    if cs.iter().any(|c| c.is_none()) {
                        stop = Stop::Cancelled;
                        break 'restarts;
                    }
                    for (slot, (v, c)) in simplex[1..]
                        .iter_mut()
                        .zip(shrunk.into_iter().zip(cs.into_iter().flatten()))
                    {
                        *slot = (v, c);
                    }
                }
            }
            let cur = simplex
                .iter()
                .min_by(|a, b| a.1.total_cmp(&b.1))
                .map(|(v, c)| (v.clone(), *c))
                .unwrap_or((best_z.clone(), best_f));
            steps.push(RefineStep {
                iteration: it,
                params: bounds.from_unit(if cur.1 < best_f { &cur.0 } else { &best_z }),
                cost: cur.1.min(best_f),
                projected_gradient: f64::NAN,
                step_length: size,
                evaluations: f.evaluations(),
                elapsed_s: start.elapsed().as_secs_f64(),
            });
        }
    }
    RefineResult {
        best: bounds.from_unit(&best_z),
        best_cost: best_f,
        steps,
        stop,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::sync::atomic::{AtomicUsize, Ordering};

    struct Quad {
        n: AtomicUsize,
        bounds: Bounds,
        outside: AtomicUsize,
    }
    impl BatchCost for Quad {
        fn costs(&self, xs: &[Vec<f64>]) -> Vec<Option<f64>> {
            self.n.fetch_add(xs.len(), Ordering::SeqCst);
            xs.iter()
                .map(|x| {
                    if !self.bounds.contains(x) {
                        self.outside.fetch_add(1, Ordering::SeqCst);
                    }
                    // minimum at (2, -1) outside the box in x[1] (box x1 >= 0)
                    Some((x[0] - 2.0).powi(2) + 10.0 * (x[1] + 1.0).powi(2) + x[0] * x[1])
                })
                .collect()
        }
        fn evaluations(&self) -> usize {
            self.n.load(Ordering::SeqCst)
        }
        fn cancelled(&self) -> bool {
            false
        }
    }

    /// A rotated, curved valley quantised to steps of 1e-4 (piecewise
    /// constant like the exact reflex's cost): gradients are useless, the
    /// simplex must still follow the valley and stay in the box.
    struct Valley {
        n: AtomicUsize,
        bounds: Bounds,
        outside: AtomicUsize,
    }
    impl BatchCost for Valley {
        fn costs(&self, xs: &[Vec<f64>]) -> Vec<Option<f64>> {
            self.n.fetch_add(xs.len(), Ordering::SeqCst);
            xs.iter()
                .map(|x| {
                    if !self.bounds.contains(x) {
                        self.outside.fetch_add(1, Ordering::SeqCst);
                    }
                    let q = |v: f64| (v / 1e-4).round() * 1e-4;
                    let (a, b) = (q(x[0]), q(x[1]));
                    Some(100.0 * (b - a * a).powi(2) + (1.0 - a).powi(2))
                })
                .collect()
        }
        fn evaluations(&self) -> usize {
            self.n.load(Ordering::SeqCst)
        }
        fn cancelled(&self) -> bool {
            false
        }
    }

    #[test]
    fn nelder_mead_follows_a_quantised_curved_valley_in_bounds() {
        let b = Bounds::new(vec![-1.5, -0.5], vec![1.5, 1.5], &[]).unwrap();
        let v = Valley {
            n: AtomicUsize::new(0),
            bounds: b.clone(),
            outside: AtomicUsize::new(0),
        };
        let t = Instant::now();
        let x0 = [-1.2, 1.0];
        let f0 = v.costs(&[x0.to_vec()])[0].unwrap();
        let r = nelder_mead(&v, &b, &x0, f0, &[0.1, 0.1], 1e-4, 400, 0.0, t);
        assert_eq!(v.outside.load(Ordering::SeqCst), 0);
        assert!(r.best_cost < 1e-4, "{} at {:?}", r.best_cost, r.best);
        assert!((r.best[0] - 1.0).abs() < 0.02 && (r.best[1] - 1.0).abs() < 0.04);
        // the compass search with the same budget stalls in the valley
        let p = pattern_search(&v, &b, &x0, f0, 0.1, 1e-4, 100, t);
        println!("simplex {} vs compass {}", r.best_cost, p.best_cost);
        // history is monotone
        assert!(r.steps.windows(2).all(|w| w[1].cost <= w[0].cost));
        // a target stops it early
        let early = nelder_mead(&v, &b, &x0, f0, &[0.1, 0.1], 1e-4, 400, 1.0, t);
        assert_eq!(early.stop, Stop::TargetCost);
        assert!(early.best_cost <= 1.0);
    }

    #[test]
    fn pso_and_refine_stay_in_bounds_and_find_the_constrained_minimum() {
        let b = Bounds::new(vec![-5.0, 0.0], vec![5.0, 5.0], &[]).unwrap();
        let q = Quad {
            n: AtomicUsize::new(0),
            bounds: b.clone(),
            outside: AtomicUsize::new(0),
        };
        let t = Instant::now();
        let p = pso(&q, &b, &PsoOptions::default(), 3, t, None).unwrap();
        let r = refine(
            &q,
            &b,
            &p.best,
            p.best_cost,
            &RefineOptions::default(),
            t,
            None,
        );
        assert_eq!(q.outside.load(Ordering::SeqCst), 0);
        // constrained minimum: x1 = 0, x0 = 2
        assert!((r.best[0] - 2.0).abs() < 1e-3, "{:?}", r.best);
        assert!(r.best[1].abs() < 1e-9, "{:?}", r.best);
        let (h, _, _) = fd_hessian(&q, &b, &r.best, 1e-3).unwrap();
        assert!((h[0][0] - 2.0).abs() < 1e-4 && (h[1][1] - 20.0).abs() < 1e-3);
        assert!((h[0][1] - 1.0).abs() < 1e-4);
        assert_eq!(q.outside.load(Ordering::SeqCst), 0);
        let inv = spd_inverse(&h).unwrap();
        assert!((inv[0][0] * h[0][0] + inv[0][1] * h[1][0] - 1.0).abs() < 1e-9);
    }

    #[test]
    fn bad_settings_are_errors() {
        assert!(SwarmSize::new(0).is_err());
        assert!(SwarmSize::new(MAX_SWARM + 1).is_err());
        assert!(Bounds::new(vec![1.0], vec![1.0], &["a".into()]).is_err());
        assert!(Bounds::new(vec![f64::NAN], vec![1.0], &["a".into()]).is_err());
    }
}
