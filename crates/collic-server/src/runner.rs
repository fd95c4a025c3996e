//! The seam between the service and the calibration library: [`JobRunner`].
//!
//! The service owns HTTP, the request envelope (content type, size, token,
//! ids), the queue and the store; a `JobRunner` owns the science: it
//! validates a submission ([`JobRunner::validate`], the same checks `run`
//! makes), parses the trace, builds the objective, runs the optimiser and
//! forward simulations. The
//! product runner is implemented with `collic-fit` by the `collic` binary.

use std::sync::atomic::AtomicBool;

use serde::{Deserialize, Serialize};
use serde_json::Value;

use collic_store::TraceFormat;

/// One field-level validation problem, reported in problem+json `errors`.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct FieldError {
    /// JSON-pointer-like path of the offending field (`/window/end_s`, `trace`).
    pub field: String,
    /// What is wrong, in words (`must be greater than window.start_s`).
    pub reason: String,
}

impl FieldError {
    /// Builds a field error.
    pub fn new(field: impl Into<String>, reason: impl Into<String>) -> Self {
        Self {
            field: field.into(),
            reason: reason.into(),
        }
    }
}

/// Why a job (or a simulation) did not produce a result.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum JobError {
    /// The cancel flag was observed; the job stops without a result.
    #[error("cancelled")]
    Cancelled,
    /// The input is invalid in a way only the runner could see (for a
    /// simulation request this becomes a 422).
    #[error("invalid input")]
    Invalid(Vec<FieldError>),
    /// The fit failed (diverging simulation, optimiser error, ...).
    #[error("{code}: {message}")]
    Failed {
        /// Stable machine-readable code (`diverged`, `trace_parse`, ...).
        code: String,
        /// Human-readable explanation.
        message: String,
    },
}

impl JobError {
    /// A [`JobError::Failed`] with a code and message.
    pub fn failed(code: impl Into<String>, message: impl Into<String>) -> Self {
        JobError::Failed {
            code: code.into(),
            message: message.into(),
        }
    }
}

/// Everything a runner gets for one attempt of a job.
#[derive(Debug, Clone, Copy)]
pub struct JobInput<'a> {
    /// The job's id.
    pub job_id: &'a str,
    /// Attempt number (1 for the first; a job whose worker died is retried).
    pub attempt: i64,
    /// The accepted configuration (see `CalibrationConfig` in `api/openapi.yaml`).
    pub config: &'a Value,
    /// Format of `trace`.
    pub trace_format: TraceFormat,
    /// The raw trace upload (CSV text or C3D bytes), as stored.
    pub trace: &'a [u8],
}

/// A trace as seen by [`JobRunner::validate`] at submission time.
#[derive(Debug, Clone, Copy)]
pub struct TraceInput<'a> {
    /// Format.
    pub format: TraceFormat,
    /// Raw bytes, as uploaded.
    pub bytes: &'a [u8],
}

/// The result of a successful fit; stored as a parameter set with the job in
/// one transaction.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FitOutput {
    /// Fitted values, a JSON object name -> number (`{"k_p": 0.448, ...}`).
    pub parameters: Value,
    /// Final objective cost.
    pub cost: f64,
    /// Ratings of the fitted response (ISO 18571, CORA, ...).
    #[serde(default)]
    pub ratings: Option<Value>,
    /// Uncertainty of the parameters.
    #[serde(default)]
    pub uncertainty: Option<Value>,
    /// Model id used.
    pub model_id: String,
    /// Model version used.
    pub model_version: String,
    /// Seed actually used by the optimiser.
    #[serde(default)]
    pub seed: Option<u64>,
    /// Extra provenance (merged with the service's: job id, attempt, trace hash).
    #[serde(default)]
    pub provenance: Value,
    /// Quality of the fit (`{"verdict": "good" | "suspect" | "poor",
    /// "reasons": [...], ...}`), stored with the parameter set.
    #[serde(default)]
    pub quality: Option<Value>,
}

/// A controller offered by the runner, with its parameter schema.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ControllerInfo {
    /// Name used in configs (`pd`, `reflex`).
    pub name: String,
    /// One-line description.
    pub description: String,
    /// Its tunable parameters.
    pub parameters: Vec<ParameterInfo>,
}

/// One tunable parameter of a controller.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ParameterInfo {
    /// Name (`k_p`).
    pub name: String,
    /// Unit (`1`, `s`, `N/m`).
    pub unit: String,
    /// Default lower bound of the search.
    pub lower: f64,
    /// Default upper bound of the search.
    pub upper: f64,
    /// Description.
    #[serde(default)]
    pub description: String,
}

/// A model offered by the runner.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ModelInfo {
    /// Id (`hyoid-1.2`).
    pub id: String,
    /// Version string.
    pub version: String,
    /// Description.
    #[serde(default)]
    pub description: String,
}

/// A built-in scenario (thorax motion) offered by the runner.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ScenarioInfo {
    /// Name used in configs.
    pub name: String,
    /// Description.
    #[serde(default)]
    pub description: String,
    /// Duration in seconds.
    pub duration_s: f64,
}

/// What the runner offers: listed by `GET /models`, `/scenarios`,
/// `/controllers`, and used to check configs (an empty list disables that check).
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct Catalog {
    /// Models.
    pub models: Vec<ModelInfo>,
    /// Built-in scenarios.
    pub scenarios: Vec<ScenarioInfo>,
    /// Controllers.
    pub controllers: Vec<ControllerInfo>,
}

/// Where a job's optimiser checkpoints go: the job's row in the store,
/// written only by the current lease holder (owner and attempt), like its
/// progress. Given to [`JobRunner::run_with_checkpoints`].
pub trait JobCheckpoints: Send + Sync {
    /// The latest checkpoint of this job (written by an earlier attempt
    /// whose worker died), as stored.
    fn load(&self) -> Option<StoredCheckpoint>;
    /// Stores a checkpoint, replacing the previous one: its stage name,
    /// the evaluations done so far and the runner's opaque bytes. A lost
    /// lease or a database error is the store's to report; the fit goes on
    /// (its result is discarded if the lease is gone).
    fn save(&self, stage: &str, evaluations: u64, bytes: &[u8]);
}

/// A checkpoint as stored for a job.
#[derive(Debug, Clone, PartialEq)]
pub struct StoredCheckpoint {
    /// Attempt that wrote it.
    pub attempt: i64,
    /// Stage name.
    pub stage: String,
    /// Evaluations done when it was written.
    pub evaluations: i64,
    /// The runner's bytes.
    pub data: Vec<u8>,
}

/// Runs calibrations (and forward simulations) for the service.
///
/// Called from dedicated worker threads (never on the async runtime), so `run`
/// may take minutes and use every core. Must be deterministic for a given
/// config and trace (the seed is in the config) so a re-queued job reproduces
/// its result.
pub trait JobRunner: Send + Sync + 'static {
    /// Fits one job. Call `progress` now and then (every optimiser iteration is
    /// ideal) with a JSON object; recognised fields are `iteration` (integer:
    /// the event is also stored in the swarm history), `best_cost`,
    /// `evaluations` (cumulative count, feeds the metrics), `phase` and
    /// `fraction` (0..1). Check `cancel` regularly and return
    /// [`JobError::Cancelled`] once it is set.
    fn run(
        &self,
        job: &JobInput<'_>,
        progress: &mut dyn FnMut(Value),
        cancel: &AtomicBool,
    ) -> Result<FitOutput, JobError>;

    /// [`JobRunner::run`] with checkpoints: a runner that can resume loads
    /// the job's last checkpoint from `checkpoints` and saves new ones as it
    /// goes (every optimiser generation is ideal). The default ignores them.
    fn run_with_checkpoints(
        &self,
        job: &JobInput<'_>,
        progress: &mut dyn FnMut(Value),
        cancel: &AtomicBool,
        checkpoints: std::sync::Arc<dyn JobCheckpoints>,
    ) -> Result<FitOutput, JobError> {
        let _ = checkpoints;
        self.run(job, progress, cancel)
    }

    /// Checks a submission: the config and its trace, with the code `run`
    /// will use, under the service's caps (`limits`: swarm, generations,
    /// trace samples). The service itself checks only the envelope (content
    /// type, size, token, subject id). Every error names its field and
    /// becomes a 422; a job that passes should not fail on its input later.
    fn validate(
        &self,
        _config: &Value,
        _trace: &TraceInput<'_>,
        _limits: &crate::Limits,
    ) -> Result<(), Vec<FieldError>> {
        Ok(())
    }

    /// Whether an uploaded CSV file is a volunteer run file that is its own
    /// scenario (an NBDL run: its jobs fit `nbdl-frontal` built from the
    /// file), as the runner's own parser reads headers: the service keeps
    /// no second definition of the format. The default: none is.
    fn is_run_file(&self, _bytes: &[u8]) -> bool {
        false
    }

    /// Models, scenarios and controllers on offer.
    fn catalog(&self) -> Catalog {
        Catalog::default()
    }

    /// One forward simulation (`POST /simulations`), run on a blocking thread.
    fn simulate(&self, request: &Value) -> Result<Value, JobError>;
}
