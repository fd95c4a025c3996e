//! [`CalibrationOptions`]: every setting of a calibration, with the
//! defaults per controller and objective
//! ([`CalibrationOptions::for_controller`]), so a library caller, the CLI
//! and the service fit alike.

use crate::objective::Metric;
use crate::optim::{LmOptions, PsoOptions, RefineOptions};
use collic_control::ControllerKind;
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;

/// Local search method after the swarm.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum LocalMethod {
    /// Bounded Levenberg–Marquardt on the residual vector
    /// ([`crate::optim::Lm`]): MSE objectives of smooth controllers. The
    /// multi-start searches run in parallel; the fine refinement starts
    /// from the best distinct ones.
    LeastSquares,
    /// Projected BFGS with finite-difference gradients
    /// ([`crate::optim::Bfgs`]): rating objectives (ISO 18571, CORA).
    Gradient,
    /// Compass search ([`crate::optim::Compass`]): for on/off controllers,
    /// whose cost is piecewise constant at the scale of one time step, so
    /// finite-difference gradients are meaningless.
    Pattern,
    /// Nelder–Mead simplex ([`crate::optim::NelderMead`]): derivative-free
    /// like the compass search but follows rotated valleys; with the fine
    /// step it is run from several distinct candidates (`fine_starts`).
    Simplex,
}

impl LocalMethod {
    /// The suitable method: the simplex for the switching `reflex`,
    /// least squares for other controllers with an MSE objective,
    /// gradients otherwise.
    pub fn for_controller(kind: ControllerKind, metric: Metric) -> LocalMethod {
        match (kind, metric) {
            (ControllerKind::Reflex, _) => LocalMethod::Simplex,
            (_, Metric::Mse) => LocalMethod::LeastSquares,
            _ => LocalMethod::Gradient,
        }
    }
}

/// Warm start of the swarm (issue 16 item 3): known good points, e.g. an
/// earlier fit of the same subject, a stored parameter set or a cluster's
/// centroid, put into the swarm's start design (which then has one swarm's
/// worth of points instead of `initial_factor` swarms).
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct WarmStart {
    /// Points: free parameter name -> value (physical units). A free
    /// parameter a point lacks takes the middle of its bounds; other names
    /// are ignored.
    pub points: Vec<BTreeMap<String, f64>>,
    /// Spread per parameter (physical units, a standard deviation): with
    /// `samples > 0`, that many further points are drawn uniformly within
    /// +-2 spreads of the first point (seeded by the calibration's seed).
    #[serde(default)]
    pub spread: BTreeMap<String, f64>,
    /// Points drawn around the first point.
    #[serde(default)]
    pub samples: usize,
    /// Run the whole cold pipeline with the warm points only added to the
    /// swarm's start design. By default (false) a least-squares fit spends
    /// less when warm-started (see `calibrate`'s warm policy: a short swarm
    /// around the points, no delay slices, fewer multi-starts, one fine
    /// search).
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub full_search: bool,
}

/// Calibration settings.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CalibrationOptions {
    /// Global search.
    pub pso: PsoOptions,
    /// Refinement from the best particle (BFGS settings; its
    /// `max_iterations` also caps the fine Levenberg–Marquardt and
    /// simplex searches).
    pub refine: RefineOptions,
    /// Levenberg–Marquardt tolerances ([`LocalMethod::LeastSquares`]; the
    /// iteration limits come from `start_iterations` and
    /// `refine.max_iterations`).
    #[serde(default)]
    pub lm: LmOptions,
    /// Seed of the swarm's random stream.
    pub seed: u64,
    /// Finite-difference Hessian step (fraction of each bound width); 0
    /// skips the uncertainty analysis.
    pub hessian_step: f64,
    /// Multi-start: local searches (at the search step) from this many of
    /// the best, mutually distant points of the PSO history (0: none, the
    /// refinement starts from the best particle).
    pub starts: usize,
    /// Smallest distance between two starts, in search coordinates (unit cube).
    pub start_radius: f64,
    /// Iterations of each local search and of each space-mapping pass.
    pub start_iterations: usize,
    /// Local search method (multi-start, space mapping, refinement).
    pub local_method: LocalMethod,
    /// Passes of output space mapping before the fine refinement (0: none;
    /// use 0 when the search and fine steps are equal).
    pub space_mapping_iterations: usize,
    /// Strain width of the smoothed reflex ([`super::SmoothReflex`]) used
    /// by the swarm and the multi-start searches of a `reflex` calibration
    /// (0: the exact law throughout). The fine phase always uses the exact law.
    #[serde(default)]
    pub smoothing: f64,
    /// Reflex (with `smoothing > 0`): narrower strain widths of the
    /// smoothed law, in turn, on which every multi-start result is refined
    /// (a simplex at the search step) before the exact-law fine stage (a
    /// continuation in the smoothing width; empty: none).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub smoothing_continuation: Vec<f64>,
    /// Reflex (with `smoothing > 0`): strain width of the smoothed law on
    /// which the fine stage first runs Levenberg–Marquardt at the fine step
    /// before the exact-law polish (0: none).
    #[serde(default)]
    pub fine_smoothing: f64,
    /// Fine-step searches from this many of the best distinct multi-start
    /// results (at least 1; [`LocalMethod::Simplex`] and
    /// [`LocalMethod::LeastSquares`]).
    #[serde(default = "one")]
    pub fine_starts: usize,
    /// MSE objectives: stop polishing once the fine cost is at or below
    /// this fraction of the targets' mean square (the weighted cost of a
    /// zero signal). At the default 1e-7 the `dil-braking` head x (mean
    /// square about 600 mm^2) stops at 6e-5 mm^2, a residual of 0.008 mm
    /// rms, far below any measurement noise; a noisy trace never gets
    /// there, so the noisy fit is unchanged. 0: polish until the other
    /// tolerances stop.
    #[serde(default)]
    pub polish_tolerance: f64,
    /// [`LocalMethod::LeastSquares`]: further rounds of multi-start
    /// searches (from the next distinct points of the swarm history) while
    /// the best fine cost stays above `restart_ratio` times the cost the
    /// trace's noise alone gives (0: none). The reflex ([`LocalMethod::Simplex`]
    /// with a smoothed law and a non-empty `restart_smoothing`): at most one
    /// restart round, under the same condition, that follows the
    /// candidates' smoothed minimum down to the narrow widths of
    /// `restart_smoothing` at the fine step before polishing them again on
    /// the exact law (see `calibrate/reflex.rs`).
    #[serde(default)]
    pub restarts: usize,
    /// See `restarts`.
    #[serde(default = "three")]
    pub restart_ratio: f64,
    /// Reflex (with `smoothing > 0` and `restarts > 0`): strain widths of
    /// the smoothed law, in turn, on which the restart round refines its
    /// candidates at the fine step (Levenberg–Marquardt) before the
    /// exact-law polish (empty: no reflex restart).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub restart_smoothing: Vec<f64>,
    /// [`LocalMethod::LeastSquares`]: relative cost decrease below which a
    /// multi-start search at the coarse search step counts as converged
    /// (looser than `lm.function_tolerance`: the coarse step's own
    /// discretisation error makes its optimum only approximate).
    #[serde(default = "start_ftol")]
    pub start_function_tolerance: f64,
    /// MSE objectives with another `local_method` (the reflex's simplex):
    /// run the multi-start searches at the search step as
    /// Levenberg–Marquardt instead (for the smoothed reflex, whose
    /// search-step cost is smooth); the fine stage keeps `local_method`.
    #[serde(default)]
    pub least_squares_starts: bool,
    /// [`LocalMethod::LeastSquares`] with a free delay parameter (named
    /// `delay_parameter`): continuation in the delay. The delay's bounds
    /// are cut into slices this wide (s); in each slice the other
    /// parameters are fitted with the delay held at the slice's centre
    /// (Levenberg–Marquardt at the search step, from the best swarm point
    /// of the slice), and the best slices join the multi-start
    /// candidates. The PD's cost is so sharp in the delay (a basin about
    /// +-10 ms wide) that a swarm can miss the right one; with the delay
    /// held, the gains' landscape is benign. The reflex (smoothed law)
    /// slices its delay too: at the global phases' width (Levenberg–
    /// Marquardt; the results join the multi-start pool) and at the first
    /// `smoothing_continuation` width (the results join the continuation's
    /// candidates; see `calibrate/reflex.rs`). 0: off.
    #[serde(default)]
    pub delay_slice_width: f64,
    /// See `delay_slice_width`.
    #[serde(default = "tau_name")]
    pub delay_parameter: String,
    /// Warm start of the swarm (`None`: the cold start design).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub warm_start: Option<WarmStart>,
}

fn tau_name() -> String {
    "tau".into()
}

fn start_ftol() -> f64 {
    1e-4
}

fn one() -> usize {
    1
}

fn three() -> f64 {
    3.0
}

/// Multi-start simplex searches of a reflex calibration.
pub const REFLEX_STARTS: usize = 4;
/// Generations before the reflex swarm counts as stalled.
pub const REFLEX_STALL: usize = 12;
/// Largest number of generations of the reflex swarm (the smoothed cost
/// keeps improving slowly along its curved valley; the multi-start simplex
/// searches finish the descent).
pub const REFLEX_MAX_GENERATIONS: usize = 45;
/// Iterations of each multi-start simplex search (times 4).
pub const REFLEX_START_ITERATIONS: usize = 10;
/// Strain width of the smoothed reflex in the global phases.
pub const REFLEX_SMOOTHING: f64 = 3e-3;
/// Continuation in the smoothing width of a reflex calibration: the
/// narrower strain widths on which the multi-start results are refined
/// before the exact-law fine stage.
pub const REFLEX_SMOOTHING_CONTINUATION: [f64; 1] = [1e-3];
/// Strain width of the smoothed law of a reflex calibration's fine-step
/// Levenberg–Marquardt before the exact-law polish.
pub const REFLEX_FINE_SMOOTHING: f64 = 0.0;
/// Width of the delay slices of a reflex calibration (s): the multi-start
/// candidates include, for each slice of the delay's bounds, the smoothed
/// law's fit of the other parameters with the delay held at its centre.
pub const REFLEX_DELAY_SLICE: f64 = 0.01;
/// Exact-law fine searches (simplex + Gauss-Newton polish) of a reflex
/// calibration (and of its restart round).
pub const REFLEX_FINE_STARTS: usize = 2;
/// Restart round of a reflex calibration: it runs when the best exact fine
/// cost stays above this multiple of the cost the trace's noise alone
/// gives (the data's own noise estimate, `Objective::noise_cost`; the
/// noise-floor fits end at about 0.9-1.05 times it, session 6's three
/// misses at 1.4-6 times the cost at the truth).
pub const REFLEX_RESTART_RATIO: f64 = 1.2;
/// Strain widths of the smoothed law on which a reflex calibration's
/// restart round follows its candidates' minimum at the fine step (the
/// 3e-4 law is smooth at the 0.5 ms fine step and its minimum lies within
/// about 1 % of the exact law's; at 1e-3 it can be 8 % off in a low
/// threshold).
pub const REFLEX_RESTART_SMOOTHING: [f64; 1] = [3e-4];
/// Candidates of a reflex calibration's restart round: the best distinct
/// fine results and multi-start / continuation results.
pub const REFLEX_RESTART_STARTS: usize = 6;

impl Default for CalibrationOptions {
    /// The settings of a smooth controller with a rating objective
    /// (projected BFGS); see [`CalibrationOptions::for_controller`] for
    /// the per-controller defaults.
    fn default() -> Self {
        Self {
            pso: PsoOptions::default(),
            refine: RefineOptions::default(),
            lm: LmOptions::default(),
            seed: 1,
            hessian_step: 2e-3,
            starts: 4,
            start_radius: 0.1,
            start_iterations: 6,
            space_mapping_iterations: 4,
            local_method: LocalMethod::Gradient,
            smoothing: 0.0,
            smoothing_continuation: vec![],
            fine_smoothing: 0.0,
            fine_starts: 1,
            polish_tolerance: 1e-7,
            restarts: 0,
            restart_ratio: 3.0,
            restart_smoothing: vec![],
            start_function_tolerance: start_ftol(),
            least_squares_starts: false,
            delay_slice_width: 0.0,
            delay_parameter: tau_name(),
            warm_start: None,
        }
    }
}

impl CalibrationOptions {
    /// The default settings for a controller and objective metric: what
    /// `collic calibrate` and the service use unless told otherwise.
    ///
    /// - smooth controllers (PD, PID, ...) with an MSE objective: swarm
    ///   (at most 25 generations, stall test 5), continuation in the delay (10 ms slices), six parallel multi-start
    ///   Levenberg–Marquardt searches at the search step, fine
    ///   Levenberg–Marquardt from the two best distinct results, one
    ///   restart round when the cost stays above three times the trace's
    ///   noise level;
    /// - the on/off `reflex`: a smoothed-reflex swarm (stall test 12
    ///   generations, at most 45), delay slices of 10 ms, four multi-start
    ///   simplex searches on the smoothed law, a continuation to the
    ///   narrower width 1e-3 (with its own delay slices), two exact-law
    ///   fine searches from the best distinct candidates, each a simplex followed by a
    ///   Gauss-Newton polish on a stencil-fitted residual model at shrinking
    ///   scales (the exact law's cost jumps as switching instants move
    ///   between integrator stages), one restart round when the cost stays
    ///   above 1.2 times the trace's noise level (the candidates refined on
    ///   the 3e-4 law at the fine step, the best two polished again on the
    ///   exact law), no space mapping (the
    ///   smoothed coarse model is not a step-size perturbation of the fine
    ///   one);
    /// - rating objectives: swarm, four BFGS multi-starts, four passes of
    ///   output space mapping, fine BFGS.
    pub fn for_controller(kind: ControllerKind, metric: Metric) -> CalibrationOptions {
        let d = CalibrationOptions::default();
        match LocalMethod::for_controller(kind, metric) {
            LocalMethod::Simplex | LocalMethod::Pattern => CalibrationOptions {
                starts: REFLEX_STARTS,
                smoothing: REFLEX_SMOOTHING,
                smoothing_continuation: REFLEX_SMOOTHING_CONTINUATION.to_vec(),
                fine_smoothing: REFLEX_FINE_SMOOTHING,
                delay_slice_width: REFLEX_DELAY_SLICE,
                fine_starts: REFLEX_FINE_STARTS,
                restarts: 1,
                restart_ratio: REFLEX_RESTART_RATIO,
                restart_smoothing: REFLEX_RESTART_SMOOTHING.to_vec(),
                start_iterations: REFLEX_START_ITERATIONS,
                space_mapping_iterations: 0,
                local_method: LocalMethod::Simplex,
                pso: PsoOptions {
                    max_generations: REFLEX_MAX_GENERATIONS,
                    stall_generations: REFLEX_STALL,
                    ..d.pso.clone()
                },
                ..d
            },
            LocalMethod::LeastSquares => CalibrationOptions {
                // The local stages do most of the work: a shorter swarm.
                pso: PsoOptions {
                    max_generations: 25,
                    stall_generations: 5,
                    ..d.pso.clone()
                },
                starts: 6,
                start_radius: 0.15,
                start_iterations: 12,
                space_mapping_iterations: 0,
                local_method: LocalMethod::LeastSquares,
                fine_starts: 2,
                restarts: 1,
                delay_slice_width: 0.01,
                refine: RefineOptions {
                    max_iterations: 15,
                    ..d.refine.clone()
                },
                ..d
            },
            LocalMethod::Gradient => d,
        }
    }
}
