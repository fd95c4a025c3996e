//! Calibration: a [`Problem`] (model, controller, free parameters with
//! bounds, objective) solved by [`calibrate`] into a serialisable [`Fit`]
//! with uncertainty, the stop reason of every stage and a quality verdict.
//!
//! - [`problem`](Problem): the problem, its two simulation fidelities and
//!   its runs;
//! - [`Evaluator`]: parallel, counting, cancellable batch evaluation
//!   (costs and residual vectors);
//! - [`CalibrationOptions`]: settings with the defaults per controller
//!   ([`CalibrationOptions::for_controller`]);
//! - [`calibrate`]: the pipeline (swarm, multi-start, fine refinement,
//!   uncertainty, quality);
//! - [`SmoothReflex`]: the smoothed reflex of the global phases;
//! - [`Fit`] and its parts: the report;
//! - [`synthesise`]: synthesised traces;
//! - [`population`]: the population robustness benchmark (issue 12).
//!
//! Cancellation (an [`AtomicBool`](std::sync::atomic::AtomicBool)) is
//! checked before every evaluation and ends the calibration with the
//! best point so far.

mod evaluator;
mod options;
mod pipeline;
pub mod population;
mod problem;
mod report;
mod smooth;
mod synth;

pub use evaluator::Evaluator;
pub use options::{
    CalibrationOptions, LocalMethod, WarmStart, REFLEX_DELAY_SLICE, REFLEX_FINE_SMOOTHING,
    REFLEX_FINE_STARTS, REFLEX_MAX_GENERATIONS, REFLEX_RESTART_RATIO, REFLEX_RESTART_SMOOTHING,
    REFLEX_RESTART_STARTS, REFLEX_SMOOTHING, REFLEX_SMOOTHING_CONTINUATION, REFLEX_STALL,
    REFLEX_STARTS, REFLEX_START_ITERATIONS,
};
pub use pipeline::{calibrate, calibrate_checkpointed, AT_BOUND_FRACTION};
pub use problem::{free_params, Fidelity, FreeParam, ModelInfo, Problem, DEFAULT_SEARCH_DT};
pub use report::{Evaluations, Fit, FitHistory, FittedParam, StageReport, Uncertainty, WallTime};
pub use smooth::SmoothReflex;
pub use synth::{synthesise, SynthOptions};
