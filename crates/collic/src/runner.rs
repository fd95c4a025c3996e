//! The product [`JobRunner`] of `collic serve`: a job's config is a
//! [`CalibrationRequest`]; with the stored trace bytes it becomes the fit
//! problem through [`CalibrationRequest::problem`], the same call that
//! validates a submission (no temp files, no argument strings).

use collic_control::request::{Models, SimulationLimits, SimulationRequest};
use collic_control::scenario::BUILTINS;
use collic_control::{schema, Scenario};
use collic_fit::calibrate::calibrate_checkpointed;
use collic_fit::checkpoint::{Checkpoint, CheckpointSink, Checkpointing};
use collic_fit::request::{self, CalibrationRequest, RequestLimits, TraceSpec};
use collic_model::library::ModelLibrary;
use collic_server::{
    Catalog, ControllerInfo, FieldError, FitOutput, JobCheckpoints, JobError, JobInput, JobRunner,
    Limits, ModelInfo, ParameterInfo, ScenarioInfo, TraceInput,
};
use collic_store::TraceFormat;
use serde_json::{json, Value};
use std::sync::atomic::AtomicBool;
use std::sync::mpsc;
use std::sync::Arc;

/// Longest scenario a service request may simulate (s of simulated time).
pub const MAX_SCENARIO_S: f64 = 30.0;

/// Runs service jobs with collic-fit over a model library.
pub struct FitRunner {
    models: Models,
}

fn field_errors(e: request::RequestErrors) -> Vec<FieldError> {
    e.0.into_iter()
        .map(|f| FieldError::new(f.field, f.reason))
        .collect()
}

impl FitRunner {
    /// A runner over `library` (compiled, settled models are cached).
    pub fn new(library: ModelLibrary) -> Self {
        Self {
            models: Models::new(library),
        }
    }

    /// The job config as a request for one uploaded trace of `format`.
    fn request(config: &Value, format: TraceFormat) -> Result<CalibrationRequest, Vec<FieldError>> {
        let mut r = CalibrationRequest::from_json(config).map_err(field_errors)?;
        if !r.traces.is_empty() {
            return Err(vec![FieldError::new(
                "traces",
                "the service takes one trace per job (use trace)",
            )]);
        }
        let spec = r.trace.get_or_insert_with(TraceSpec::default);
        spec.format = match format {
            TraceFormat::C3d => request::TraceFormat::C3d,
            _ => request::TraceFormat::Csv,
        };
        spec.content = None;
        Ok(r)
    }

    fn prepare(
        &self,
        config: &Value,
        format: TraceFormat,
        bytes: &[u8],
        limits: &RequestLimits,
    ) -> Result<request::Prepared, Vec<FieldError>> {
        let r = Self::request(config, format)?;
        r.problem(&[Some(bytes)], &self.models, limits)
            .map_err(field_errors)
    }
}

/// At most this many samples per curve in [`curves`] (longer series are
/// decimated by a stride).
const MAX_CURVE_POINTS: usize = 600;

fn decimate(v: &[f64], stride: usize) -> Vec<f64> {
    v.iter().step_by(stride.max(1)).copied().collect()
}

/// The series the dashboard plots for a finished fit (`collic-curves/1`):
/// measured vs simulated signal per target on the objective's window grid,
/// the mean muscle activation over time per case, and every PSO particle per
/// generation (with the free parameters' names, units and bounds). A failed
/// re-simulation leaves `fit` and `activation` empty and says why in `error`.
fn curves(problem: &collic_fit::calibrate::Problem, fit: &collic_fit::calibrate::Fit) -> Value {
    let x: Vec<f64> = fit.fitted.iter().map(|f| f.value).collect();
    let mut fits = vec![];
    let mut activation = vec![];
    let mut error = Value::Null;
    match problem.responses(&x) {
        Ok(rs) => {
            for (k, case) in problem.objective.cases.iter().enumerate() {
                let Some(resp) = rs.get(k) else { continue };
                for t in &case.targets {
                    match t.simulated(&case.scenario, resp) {
                        Ok(sim) => fits.push(json!({
                            "case": case.name,
                            "channel": t.channel,
                            "column": t.column,
                            "unit": t.unit,
                            "time_s": t.grid,
                            "measured": t.values,
                            "simulated": sim,
                        })),
                        Err(e) => error = json!(e.to_string()),
                    }
                }
                if let (Some(time), Some(mean)) =
                    (resp.channel("time_s"), resp.channel("activation_mean"))
                {
                    let stride = time.len().div_ceil(MAX_CURVE_POINTS);
                    activation.push(json!({
                        "case": case.name,
                        "time_s": decimate(&time, stride),
                        "activation_mean": decimate(&mean, stride),
                    }));
                }
            }
        }
        Err(e) => error = json!(e.to_string()),
    }
    let generations: Vec<Value> = fit
        .history
        .generations
        .iter()
        .map(|g| {
            json!({
                "generation": g.generation,
                "evaluations": g.evaluations,
                "best_cost": g.best_cost,
                "positions": g.positions,
            })
        })
        .collect();
    json!({
        "schema": "collic-curves/1",
        "fit": fits,
        "activation": activation,
        "swarm": {
            "parameters": problem.free.iter().map(|f| json!({
                "name": f.name, "unit": f.unit, "lo": f.lo, "hi": f.hi,
            })).collect::<Vec<_>>(),
            "generations": generations,
        },
        "error": error,
    })
}

impl FitRunner {
    /// One job: the fit, resumed from the job's checkpoint when there is
    /// one (issue 16), checkpointing into `checkpoints` as it goes.
    fn fit(
        &self,
        job: &JobInput<'_>,
        progress: &mut dyn FnMut(Value),
        cancel: &AtomicBool,
        checkpoints: Option<Arc<dyn JobCheckpoints>>,
    ) -> Result<FitOutput, JobError> {
        let prepared = self
            .prepare(
                job.config,
                job.trace_format,
                job.trace,
                &RequestLimits::default(),
            )
            .map_err(JobError::Invalid)?;
        let (problem, opts) = (prepared.problem, prepared.options);
        // The last checkpoint of an earlier attempt of this job, if any.
        let stored = checkpoints.as_ref().and_then(|c| c.load());
        let resume: Option<Checkpoint> = stored
            .as_ref()
            .and_then(|c| Checkpoint::from_bytes(&c.data).ok());
        let (resume_fit, checkpoints_fit) = (resume.clone(), checkpoints.clone());
        let (tx, rx) = mpsc::channel::<Value>();
        let (problem_ref, opts_ref) = (&problem, &opts);
        let fit = std::thread::scope(|s| {
            let worker = s.spawn(move || {
                // `iteration` numbers every progress event of the job (the
                // store keys the history by it); `generation` restarts per phase.
                let seq = std::sync::atomic::AtomicI64::new(0);
                let send = move |p: &collic_fit::optim::Progress<'_>| {
                    let iteration = seq.fetch_add(1, std::sync::atomic::Ordering::Relaxed) + 1;
                    let _ = tx.send(json!({
                        "phase": p.phase,
                        "iteration": iteration,
                        "generation": p.generation,
                        "evaluations": p.evaluations,
                        "best_cost": p.best_cost,
                        "best_params": p.best_params,
                        "elapsed_s": p.elapsed_s,
                    }));
                };
                let run = |resume: Option<Checkpoint>| {
                    let cp = Checkpointing {
                        resume,
                        sink: checkpoints_fit
                            .clone()
                            .map(|c| Arc::new(JobSink(c)) as Arc<dyn CheckpointSink>),
                    };
                    calibrate_checkpointed(
                        problem_ref,
                        opts_ref,
                        Some(cancel),
                        Some(&send),
                        Some(&cp),
                    )
                };
                match resume_fit {
                    // A checkpoint of another problem (or a corrupt one): start over.
                    Some(r) => run(Some(r)).or_else(|e| match e {
                        collic_fit::FitError::Input { .. } => run(None),
                        e => Err(e),
                    }),
                    None => run(None),
                }
            });
            for v in rx {
                progress(v);
            }
            worker.join()
        })
        .map_err(|_| JobError::failed("panic", "the calibration panicked"))?
        .map_err(|e| JobError::failed("fit_failed", e.to_string()))?;
        if fit.cancelled {
            return Err(JobError::Cancelled);
        }
        let curves = curves(&problem, &fit);
        let parameters: serde_json::Map<String, Value> = fit
            .fitted
            .iter()
            .map(|p| (p.name.clone(), json!(p.value)))
            .collect();
        Ok(FitOutput {
            parameters: Value::Object(parameters),
            cost: fit.cost,
            ratings: Some(json!(fit.ratings)),
            uncertainty: Some(json!({"fitted": fit.fitted, "analysis": fit.uncertainty})),
            model_id: fit.model.name.clone(),
            model_version: fit.model.version.clone(),
            seed: Some(fit.seed),
            quality: fit.quality.as_ref().map(|q| json!(q)),
            provenance: json!({
                "collic_version": env!("CARGO_PKG_VERSION"),
                "collic_fit_version": fit.crate_version,
                "controller": fit.controller,
                "objective": fit.objective,
                "all_parameters": fit.parameters,
                "settings": fit.settings,
                "evaluations": fit.evaluations,
                "wall_time": fit.wall_time,
                "sim_dt": fit.sim_dt,
                "search_dt": fit.search_dt,
                "stages": fit.stages,
                "threads": fit.threads,
                "cpu_time_s": fit.cpu_time_s,
                "curves": curves,
                "resumed_from": stored.as_ref().filter(|_| resume.is_some()).map(|c| json!({
                    "attempt": c.attempt, "stage": c.stage, "evaluations": c.evaluations,
                })),
                "simulations_this_attempt": fit.evaluations.total
                    - resume
                        .as_ref()
                        .map(|r| r.total_evaluations())
                        .unwrap_or(0)
                        .min(fit.evaluations.total),
            }),
        })
    }
}

/// A job's store checkpoints as a collic-fit checkpoint sink.
struct JobSink(Arc<dyn JobCheckpoints>);

impl CheckpointSink for JobSink {
    fn save(&self, stage: &str, evaluations: usize, bytes: &[u8]) {
        self.0.save(stage, evaluations as u64, bytes);
    }
}

impl JobRunner for FitRunner {
    fn run(
        &self,
        job: &JobInput<'_>,
        progress: &mut dyn FnMut(Value),
        cancel: &AtomicBool,
    ) -> Result<FitOutput, JobError> {
        self.fit(job, progress, cancel, None)
    }

    fn run_with_checkpoints(
        &self,
        job: &JobInput<'_>,
        progress: &mut dyn FnMut(Value),
        cancel: &AtomicBool,
        checkpoints: Arc<dyn JobCheckpoints>,
    ) -> Result<FitOutput, JobError> {
        self.fit(job, progress, cancel, Some(checkpoints))
    }

    fn is_run_file(&self, bytes: &[u8]) -> bool {
        std::str::from_utf8(bytes).is_ok_and(collic_control::nbdl::is_run_header)
    }

    fn validate(
        &self,
        config: &Value,
        trace: &TraceInput<'_>,
        limits: &Limits,
    ) -> Result<(), Vec<FieldError>> {
        let limits = RequestLimits {
            max_swarm: Some(limits.max_swarm as usize),
            max_generations: Some(limits.max_generations as usize),
            max_scenario_s: Some(MAX_SCENARIO_S),
            max_trace_samples: Some(limits.max_trace_samples),
        };
        self.prepare(config, trace.format, trace.bytes, &limits)
            .map(|_| ())
    }

    fn catalog(&self) -> Catalog {
        let lib = self.models.library();
        let models = lib
            .ids()
            .into_iter()
            .filter_map(|id| {
                let m = lib.load(&id).ok()?;
                Some(ModelInfo {
                    id,
                    version: m.version,
                    description: m.description,
                })
            })
            .collect();
        let scenarios = BUILTINS
            .iter()
            .filter_map(|n| {
                let s = Scenario::builtin(n, &Default::default()).ok()?;
                Some(ScenarioInfo {
                    name: n.to_string(),
                    description: s.description.clone(),
                    duration_s: s.duration,
                })
            })
            .collect();
        let controllers = collic_control::registry()
            .into_iter()
            .map(|(k, _)| ControllerInfo {
                name: k.name().into(),
                description: k.summary().into(),
                parameters: schema(k)
                    .into_iter()
                    .map(|p| ParameterInfo {
                        name: p.name,
                        unit: p.unit,
                        lower: p.min,
                        upper: p.max,
                        description: p.description,
                    })
                    .collect(),
            })
            .collect();
        Catalog {
            models,
            scenarios,
            controllers,
        }
    }

    fn simulate(&self, request: &Value) -> Result<Value, JobError> {
        let r: SimulationRequest = collic_control::request::from_value(request)
            .map_err(|e| JobError::Invalid(vec![FieldError::new(e.field, e.reason)]))?;
        let out = r
            .run(
                &self.models,
                &SimulationLimits {
                    max_duration_s: MAX_SCENARIO_S,
                },
            )
            .map_err(|e| JobError::Invalid(field_errors(e)))?;
        Ok(out.to_json())
    }
}
