//! The calibration request: one typed, serde-deserialised description of a
//! calibration (controller, scenario, model, objective, window, channels and
//! weights, free parameters, bounds, fixed values, optimiser settings, seed,
//! traces) that rejects unknown fields, and [`CalibrationRequest::problem`],
//! the one way from a request plus its trace bytes to a [`Problem`] and its
//! [`CalibrationOptions`].
//!
//! `collic calibrate` builds a request from its flags, `POST /calibrations`
//! deserialises one from the JSON body (or the multipart `config` part),
//! checks it at submission with [`CalibrationRequest::problem`] and the
//! service's [`RequestLimits`], and the worker builds the same problem from
//! the stored config and trace bytes. No files, no argument strings.
//!
//! ```
//! use collic_fit::request::CalibrationRequest;
//! let r = CalibrationRequest::from_json(&serde_json::json!({
//!     "controller": "pd", "scenario": "dil-braking", "objective": "mse",
//!     "optimiser": {"swarm_size": 8, "generations": 4}, "seed": 3,
//! })).expect("valid request");
//! assert_eq!(r.optimiser.swarm_size, 8);
//! let e = CalibrationRequest::from_json(&serde_json::json!({
//!     "controller": "pd", "optimizer": {"swarm_size": 8},
//! })).expect_err("misspelt field");
//! assert_eq!(e.0[0].field, "optimizer");
//! ```

use crate::c3d::{trace_from_c3d, C3dSpec};
use crate::calibrate::{free_params, CalibrationOptions, ModelInfo, Problem, DEFAULT_SEARCH_DT};
use crate::fit_error::FitError;
use crate::objective::{window_grid, Case, Metric, Objective, Target};
use crate::optim::SwarmSize;
use crate::trace::{Trace, Unit};
use collic_control::request::from_value;
pub use collic_control::request::{FieldError, Models, RequestErrors, ScenarioSpec};
use collic_control::scenario::Window;
use collic_control::{ControllerKind, Scenario};
use serde::{Deserialize, Deserializer, Serialize, Serializer};
use serde_json::Value;
use std::collections::BTreeMap;

/// Latest trace time accepted (s): longer records are not head-neck tests.
pub const MAX_TRACE_TIME_S: f64 = 3600.0;
/// Largest magnitude of a trace value accepted, in the column's unit.
pub const MAX_TRACE_VALUE: f64 = 1e9;

/// One scenario, or one per trace (or, without traces, one case per
/// scenario compared with the scenario's own references).
#[derive(Debug, Clone, PartialEq)]
pub struct Scenarios(pub Vec<ScenarioSpec>);

impl Default for Scenarios {
    fn default() -> Self {
        Scenarios(vec![ScenarioSpec::default()])
    }
}

impl Serialize for Scenarios {
    fn serialize<S: Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        match self.0.as_slice() {
            [one] => one.serialize(s),
            many => many.serialize(s),
        }
    }
}

impl<'de> Deserialize<'de> for Scenarios {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        let v = Value::deserialize(d)?;
        let items = match v {
            Value::Array(a) if a.is_empty() => {
                return Err(serde::de::Error::custom("must not be an empty list"))
            }
            Value::Array(a) => a,
            other => vec![other],
        };
        items
            .into_iter()
            .map(|i| ScenarioSpec::deserialize(i).map_err(serde::de::Error::custom))
            .collect::<Result<Vec<_>, _>>()
            .map(Scenarios)
    }
}

/// The objective: a metric name, or `{"kind": name}`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(untagged)]
pub enum ObjectiveSpec {
    /// `mse`, `iso18571` or `cora`.
    Name(String),
    /// `{"kind": "mse"}`.
    Object(ObjectiveObject),
}

/// The object form of [`ObjectiveSpec`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ObjectiveObject {
    /// Metric name.
    pub kind: String,
}

impl Default for ObjectiveSpec {
    fn default() -> Self {
        ObjectiveSpec::Name("mse".into())
    }
}

impl ObjectiveSpec {
    /// The metric name.
    pub fn name(&self) -> &str {
        match self {
            ObjectiveSpec::Name(n) => n,
            ObjectiveSpec::Object(o) => &o.kind,
        }
    }
}

/// Evaluation window (s); the step defaults to the scenario's (else 10 ms).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct WindowSpec {
    /// Start (s).
    pub start_s: f64,
    /// End (s).
    pub end_s: f64,
    /// Grid step (s).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub step_s: Option<f64>,
}

/// The model an uploaded NBDL run is fitted on when the request names none:
/// the population passive variant with the NBDL markers (issue 13).
pub const NBDL_MODEL: &str = "hyoid-1.2-nbdl";

/// Optimiser settings (defaults: those of `collic calibrate`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct OptimiserSettings {
    /// Particles per generation.
    pub swarm_size: usize,
    /// Largest number of PSO generations (default: the controller's, see
    /// [`CalibrationOptions::for_controller`]).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub generations: Option<usize>,
    /// PSO evaluation budget.
    pub max_evaluations: usize,
    /// Generations without relative improvement above `tolerance` before
    /// the PSO stops (0: never; default: the controller's).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub stall: Option<usize>,
    /// Relative improvement below which a generation counts as stalled.
    pub tolerance: f64,
    /// Run the fine-step refinement (false: `refine_iterations` = 0).
    pub refine: bool,
    /// Largest number of refinement iterations (default: the controller's).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub refine_iterations: Option<usize>,
    /// RK4 step of the refinement and the reported cost (s); default: the
    /// scenario's (0.5 ms).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub dt: Option<f64>,
    /// RK4 step of the PSO runs (s).
    pub search_dt: f64,
}

impl Default for OptimiserSettings {
    fn default() -> Self {
        Self {
            swarm_size: 20,
            generations: None,
            max_evaluations: 100_000,
            stall: None,
            tolerance: 1e-3,
            refine: true,
            refine_iterations: None,
            dt: None,
            search_dt: DEFAULT_SEARCH_DT,
        }
    }
}

/// Format of a trace's bytes.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum TraceFormat {
    /// CSV with unit-suffixed column names ([`crate::trace`]).
    #[default]
    Csv,
    /// C3D motion capture, converted by [`crate::c3d::trace_from_c3d`].
    C3d,
}

/// How to read one trace (its bytes are given to
/// [`CalibrationRequest::problem`] separately).
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TraceSpec {
    /// Format (default CSV).
    #[serde(default)]
    pub format: TraceFormat,
    /// The CSV text inline (JSON bodies); used when no bytes are given.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub content: Option<String>,
    /// Name of the trace in reports and errors (default `trace` or `traces/<k>`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub name: Option<String>,
    /// Weight of this experiment in the objective (default 1).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub weight: Option<f64>,
    /// C3D: head marker label.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub head_marker: Option<String>,
    /// C3D: the one platform marker (translating frame).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub platform_marker: Option<String>,
    /// C3D: three platform markers (origin, x-axis point, plane point).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub platform_markers: Option<Vec<String>>,
    /// C3D: axis `x|y|z` (optionally `-x` ...).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub axis: Option<String>,
    /// C3D: time of the first frame (s).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub time_offset_s: Option<f64>,
    /// C3D: base name of the output column (default `head_d<axis>_platform`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub channel: Option<String>,
}

/// A calibration request (see the module docs). Missing fields take the
/// defaults of `collic calibrate`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CalibrationRequest {
    /// The service's subject id (not used by the fit).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub subject: Option<String>,
    /// Controller name (`pd`, `reflex`, ...).
    pub controller: String,
    /// Scenario(s) (default `dil-braking`).
    #[serde(default)]
    pub scenario: Scenarios,
    /// Model id (default `hyoid-1.2`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub model: Option<String>,
    /// Objective (default `mse`).
    #[serde(default)]
    pub objective: ObjectiveSpec,
    /// Evaluation window (default: the scenario's).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub window: Option<WindowSpec>,
    /// Channels to compare (trace column or scenario channel names), or
    /// `["all"]`. Default: the scenario's primary (first) channel when the
    /// trace has it; with scenario references, all of them.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub channels: Option<Vec<String>>,
    /// Weight of each channel (as many as `channels`; default 1).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub weights: Option<Vec<f64>>,
    /// Free parameters (default: the controller's shared ones).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub free: Option<Vec<String>>,
    /// Bounds overrides `name -> [lower, upper]` (default: the schema's).
    #[serde(default, skip_serializing_if = "BTreeMap::is_empty")]
    pub bounds: BTreeMap<String, [f64; 2]>,
    /// Fixed parameter values (others: the schema defaults).
    #[serde(default, skip_serializing_if = "BTreeMap::is_empty")]
    pub fixed: BTreeMap<String, f64>,
    /// Optimiser settings.
    #[serde(default)]
    pub optimiser: OptimiserSettings,
    /// Seed of the particle swarm.
    #[serde(default = "default_seed")]
    pub seed: u64,
    /// Co-contraction floor of Stim_init.
    #[serde(default, skip_serializing_if = "is_zero")]
    pub min_stim: f64,
    /// The trace (the service's one upload).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub trace: Option<TraceSpec>,
    /// Several traces (a multi-experiment objective).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub traces: Vec<TraceSpec>,
    /// Warm start of the swarm (points, optionally a spread to sample
    /// around the first; see [`crate::calibrate::WarmStart`]).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub warm_start: Option<crate::calibrate::WarmStart>,
}

fn default_seed() -> u64 {
    1
}

fn is_zero(x: &f64) -> bool {
    *x == 0.0
}

/// Caps a service puts on requests (the command line has none).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct RequestLimits {
    /// Largest swarm.
    pub max_swarm: Option<usize>,
    /// Most generations.
    pub max_generations: Option<usize>,
    /// Longest scenario (s of simulated time).
    pub max_scenario_s: Option<f64>,
    /// Most samples in one trace.
    pub max_trace_samples: Option<usize>,
}

/// A problem ready for [`crate::calibrate()`].
pub struct Prepared {
    /// The problem.
    pub problem: Problem,
    /// The options.
    pub options: CalibrationOptions,
}

/// The request field of scenario `k`: `scenario`, or `scenario/k` when the
/// request gives several.
fn scenario_field(many: bool, k: usize) -> String {
    if many {
        format!("scenario/{k}")
    } else {
        "scenario".into()
    }
}

fn fit_error(field: &str, e: FitError) -> FieldError {
    FieldError::new(field, e.to_string())
}

/// The request field a [`Problem::new`] / [`free_params`] error belongs to.
fn problem_field(e: &FitError) -> String {
    let FitError::Input { field, .. } = e else {
        return "controller".into();
    };
    let named = |prefix: &str| {
        field
            .strip_prefix(prefix)
            .and_then(|r| r.split('`').next().map(str::to_string))
    };
    if let Some(n) = named("bounds of `") {
        return format!("bounds/{n}");
    }
    if let Some(n) = named("fixed parameter `") {
        return format!("fixed/{n}");
    }
    if field.starts_with("free parameter") {
        return "free".into();
    }
    match field.as_str() {
        "sim_dt" => "optimiser/dt".into(),
        "search_dt" => "optimiser/search_dt".into(),
        f if f.contains("window") => "window".into(),
        _ => "controller".into(),
    }
}

fn check_trace_magnitudes(trace: &Trace, field: &str) -> Result<(), FieldError> {
    let (t0, t1) = trace.span();
    if t0 < -MAX_TRACE_TIME_S || t1 > MAX_TRACE_TIME_S {
        return Err(FieldError::new(
            field,
            format!(
                "time runs from {t0} to {t1} s; a trace must lie within +-{MAX_TRACE_TIME_S} s"
            ),
        ));
    }
    for c in &trace.columns {
        if let Some(v) = c.values.iter().find(|v| v.abs() > MAX_TRACE_VALUE) {
            return Err(FieldError::new(
                field,
                format!(
                    "column `{}`: {v} is beyond {MAX_TRACE_VALUE:e} {}; not a measurement",
                    c.name(),
                    c.unit.suffix
                ),
            ));
        }
    }
    Ok(())
}

impl CalibrationRequest {
    /// From a JSON value; errors name the field (unknown fields included).
    pub fn from_json(value: &Value) -> Result<CalibrationRequest, RequestErrors> {
        if !value.is_object() {
            return Err(FieldError::new("body", "must be a JSON object").into());
        }
        from_value(value).map_err(RequestErrors::from)
    }

    /// The trace specs in order (`trace` or `traces`).
    pub fn trace_specs(&self) -> Vec<&TraceSpec> {
        self.trace.iter().chain(self.traces.iter()).collect()
    }

    /// The options (after `nbdl-frontal:`) when this request is an NBDL
    /// run file uploaded as the one trace of the built-in `nbdl-frontal`
    /// scenario (a CSV whose header has the run-file columns).
    fn nbdl_upload<'a>(&'a self, traces: &[Option<&[u8]>]) -> Option<&'a str> {
        let [ScenarioSpec::Builtin(text)] = self.scenario.0.as_slice() else {
            return None;
        };
        let params = match text.split_once(':') {
            Some(("nbdl-frontal", p)) => p,
            None if text == "nbdl-frontal" => "",
            _ => return None,
        };
        if self.trace_specs().len() != 1 {
            return None;
        }
        let spec = self.trace_specs()[0];
        if spec.format != TraceFormat::Csv {
            return None;
        }
        let bytes = traces
            .first()
            .copied()
            .flatten()
            .or(spec.content.as_deref().map(str::as_bytes))?;
        let text = std::str::from_utf8(bytes.get(..bytes.len().min(4096))?).ok()?;
        let header = text
            .trim_start_matches('\u{feff}')
            .lines()
            .find(|l| !l.trim().is_empty() && !l.trim_start().starts_with('#'))?;
        // A run file carries the T1 input (`t1_*` columns) or the head
        // relative to T1; any of them makes it one, so a missing or
        // mis-united column is reported by the run-file parser (naming
        // `trace/<column>`), never read as a plain trace of a server-side run.
        header
            .split(',')
            .map(str::trim)
            .any(|c| c.starts_with("t1_") || c.contains("_rel_t1") || c.starts_with("head_roty"))
            .then_some(params)
    }

    fn trace_field(&self, k: usize) -> String {
        if self.trace.is_some() {
            "trace".into()
        } else {
            format!("traces/{k}")
        }
    }

    /// The calibration options of this request: the controller's and
    /// objective's defaults ([`CalibrationOptions::for_controller`]: the
    /// calibration policy, e.g. the reflex's smoothed swarm), then the
    /// request's explicit optimiser settings.
    pub fn options(&self, kind: ControllerKind) -> Result<CalibrationOptions, FieldError> {
        let o = &self.optimiser;
        let metric = Metric::parse(self.objective.name()).map_err(|e| fit_error("objective", e))?;
        let mut opts = CalibrationOptions::for_controller(kind, metric);
        opts.seed = self.seed;
        opts.warm_start = self.warm_start.clone();
        opts.pso.swarm =
            SwarmSize::new(o.swarm_size).map_err(|e| fit_error("optimiser/swarm_size", e))?;
        opts.pso.max_evaluations = o.max_evaluations;
        opts.pso.function_tolerance = o.tolerance;
        if let Some(n) = o.generations {
            opts.pso.max_generations = n;
        }
        if let Some(n) = o.stall {
            opts.pso.stall_generations = n;
        }
        if let Some(n) = o.refine_iterations {
            opts.refine.max_iterations = n;
        }
        if !o.refine {
            opts.refine.max_iterations = 0;
        }
        opts.pso.validate().map_err(|e| fit_error("optimiser", e))?;
        Ok(opts)
    }

    /// Checks everything that needs no model or trace (names, caps, shapes).
    fn check_settings(&self, limits: &RequestLimits, errs: &mut Vec<FieldError>) {
        let o = &self.optimiser;
        if o.swarm_size == 0 {
            errs.push(FieldError::new(
                "optimiser/swarm_size",
                "must be at least 1",
            ));
        }
        if let Some(m) = limits.max_swarm.filter(|m| o.swarm_size > *m) {
            errs.push(FieldError::new(
                "optimiser/swarm_size",
                format!(
                    "{} is above the cap of {m} (COLLIC_MAX_SWARM)",
                    o.swarm_size
                ),
            ));
        }
        if o.generations == Some(0) {
            errs.push(FieldError::new(
                "optimiser/generations",
                "must be at least 1",
            ));
        }
        let generations = o.generations.unwrap_or(100);
        if let Some(m) = limits.max_generations.filter(|m| generations > *m) {
            errs.push(FieldError::new(
                "optimiser/generations",
                format!("{generations} is above the cap of {m} (COLLIC_MAX_GENERATIONS)"),
            ));
        }
        if !(o.tolerance.is_finite() && o.tolerance >= 0.0) {
            errs.push(FieldError::new(
                "optimiser/tolerance",
                "must be a finite number >= 0",
            ));
        }
        if self.trace.is_some() && !self.traces.is_empty() {
            errs.push(FieldError::new("traces", "give trace or traces, not both"));
        }
        if let Some(w) = &self.window {
            for (f, v) in [("window/start_s", w.start_s), ("window/end_s", w.end_s)] {
                if !(v.is_finite() && (0.0..=MAX_TRACE_TIME_S).contains(&v)) {
                    errs.push(FieldError::new(
                        f,
                        format!("{v} is not a time within 0 .. {MAX_TRACE_TIME_S} s"),
                    ));
                }
            }
            if w.end_s <= w.start_s {
                errs.push(FieldError::new(
                    "window/end_s",
                    "must be greater than window/start_s",
                ));
            }
            if let Some(s) = w.step_s {
                if !(s.is_finite() && s > 0.0) {
                    errs.push(FieldError::new("window/step_s", "must be positive"));
                }
            }
        }
        match (&self.channels, &self.weights) {
            (Some(c), _) if c.is_empty() => {
                errs.push(FieldError::new("channels", "must not be empty"))
            }
            (Some(c), Some(w)) if c.len() != w.len() => errs.push(FieldError::new(
                "weights",
                format!("has {} entries, channels has {}", w.len(), c.len()),
            )),
            (None, Some(_)) => errs.push(FieldError::new("weights", "needs channels")),
            _ => {}
        }
        for (i, w) in self.weights.iter().flatten().enumerate() {
            if !(w.is_finite() && *w >= 0.0) {
                errs.push(FieldError::new(
                    format!("weights/{i}"),
                    "must be a finite number >= 0",
                ));
            }
        }
        for (k, t) in self.trace_specs().into_iter().enumerate() {
            if let Some(w) = t.weight.filter(|w| !(w.is_finite() && *w >= 0.0)) {
                errs.push(FieldError::new(
                    format!("{}/weight", self.trace_field(k)),
                    format!("{w} is not a finite number >= 0"),
                ));
            }
        }
        for (name, [lo, hi]) in &self.bounds {
            if !(lo.is_finite() && hi.is_finite() && lo < hi) {
                errs.push(FieldError::new(
                    format!("bounds/{name}"),
                    format!("need finite lower < upper, found [{lo}, {hi}]"),
                ));
            }
        }
        for (name, v) in &self.fixed {
            if !v.is_finite() {
                errs.push(FieldError::new(format!("fixed/{name}"), "must be finite"));
            }
        }
    }

    fn read_trace(
        &self,
        k: usize,
        spec: &TraceSpec,
        bytes: Option<&[u8]>,
        limits: &RequestLimits,
    ) -> Result<Trace, FieldError> {
        let field = self.trace_field(k);
        let name = spec.name.clone().unwrap_or_else(|| field.clone());
        let bytes = match (bytes, &spec.content) {
            (Some(b), _) => b,
            (None, Some(c)) => c.as_bytes(),
            (None, None) => {
                return Err(FieldError::new(
                    &field,
                    "no trace data (give content, or upload the file)",
                ))
            }
        };
        let trace = match spec.format {
            TraceFormat::Csv => {
                if spec.head_marker.is_some()
                    || spec.platform_marker.is_some()
                    || spec.platform_markers.is_some()
                    || spec.axis.is_some()
                {
                    return Err(FieldError::new(
                        format!("{field}/format"),
                        "marker fields need format \"c3d\"",
                    ));
                }
                let text = std::str::from_utf8(bytes)
                    .map_err(|e| FieldError::new(&field, format!("CSV is not UTF-8 text ({e})")))?;
                let text = text.strip_prefix('\u{feff}').unwrap_or(text);
                Trace::parse(text, &name).map_err(|e| fit_error(&field, e))?
            }
            TraceFormat::C3d => {
                let mut errs = vec![];
                let head = spec.head_marker.clone().unwrap_or_default();
                if head.is_empty() {
                    errs.push(format!("{field}/head_marker"));
                }
                let platform = match (&spec.platform_marker, &spec.platform_markers) {
                    (Some(p), None) => vec![p.clone()],
                    (None, Some(v)) if v.len() == 3 => v.clone(),
                    (None, Some(_)) => {
                        return Err(FieldError::new(format!("{field}/platform_markers"), "must be three marker labels (origin, x-axis point, plane point)"))
                    }
                    (Some(_), Some(_)) => {
                        return Err(FieldError::new(format!("{field}/platform_marker"), "give platform_marker or platform_markers, not both"))
                    }
                    (None, None) => {
                        return Err(FieldError::new(format!("{field}/platform_marker"), "is required for a C3D trace (marker label), or platform_markers with three labels"))
                    }
                };
                if let Some(f) = errs.first() {
                    return Err(FieldError::new(
                        f,
                        "is required for a C3D trace (marker label)",
                    ));
                }
                let axis = spec.axis.clone().ok_or_else(|| {
                    FieldError::new(format!("{field}/axis"), "is required for a C3D trace: \"x\", \"y\", \"z\" (or \"-x\", \"-y\", \"-z\")")
                })?;
                let c3d = C3dSpec {
                    head,
                    platform,
                    axis,
                    time_offset_s: spec.time_offset_s.unwrap_or(0.0),
                    channel: spec.channel.clone(),
                };
                trace_from_c3d(bytes, &c3d, &name).map_err(|e| match e {
                    FitError::Input { field: f, message } if f.starts_with("trace/") => {
                        FieldError::new(f.replacen("trace", &field, 1), message)
                    }
                    other => fit_error(&field, other),
                })?
            }
        };
        if let Some(m) = limits.max_trace_samples.filter(|m| trace.time.len() > *m) {
            return Err(FieldError::new(
                &field,
                format!(
                    "{} samples; at most {m} (COLLIC_MAX_TRACE_SAMPLES)",
                    trace.time.len()
                ),
            ));
        }
        check_trace_magnitudes(&trace, &field)?;
        Ok(trace)
    }

    /// The fit problem of this request with the trace bytes (one per
    /// [`CalibrationRequest::trace_specs`] entry; `None` or missing: the
    /// spec's inline `content`). Every error names its request field.
    pub fn problem(
        &self,
        traces: &[Option<&[u8]>],
        models: &Models,
        limits: &RequestLimits,
    ) -> Result<Prepared, RequestErrors> {
        let mut errs = vec![];
        self.check_settings(limits, &mut errs);
        let kind = match self.controller.parse::<ControllerKind>() {
            Ok(k) => Some(k),
            Err(e) => {
                errs.push(FieldError::new("controller", e.to_string()));
                None
            }
        };
        let metric = match Metric::parse(self.objective.name()) {
            Ok(m) => Some(m),
            Err(e) => {
                errs.push(fit_error("objective", e));
                None
            }
        };
        let many = self.scenario.0.len() > 1;
        // An NBDL run file uploaded as the trace of scenario `nbdl-frontal`:
        // the scenario (T1 input, head references) is built from the file.
        if let Some(params) = self.nbdl_upload(traces) {
            let bytes = traces.first().copied().flatten().unwrap_or_default();
            let specs = self.trace_specs();
            let source = specs
                .first()
                .and_then(|s| s.name.clone())
                .unwrap_or_else(|| self.trace_field(0));
            // Without `tilt`, the run starts at its estimated inclination,
            // which needs the model's initial head-T1 vector (a model that
            // does not prepare is reported by the request below).
            let model = models
                .prepare(
                    Some(self.model.as_deref().unwrap_or(NBDL_MODEL)),
                    self.min_stim,
                )
                .ok();
            match collic_control::nbdl::from_upload(
                bytes,
                &source,
                params,
                &self.trace_field(0),
                "scenario",
                model.as_ref().map(|m| &m.model),
            ) {
                Ok(sc) => {
                    let mut upload = self.clone();
                    upload.scenario = Scenarios(vec![ScenarioSpec::Loaded(Box::new(sc))]);
                    upload.trace = None;
                    upload.traces = vec![];
                    // Its named points (T1, head) are markers of the NBDL variant.
                    upload.model.get_or_insert_with(|| NBDL_MODEL.to_string());
                    // Its channels are the file's columns: a channel the
                    // objective cannot rate is the trace's fault.
                    return upload.problem(&[], models, limits).map_err(|mut e| {
                        for f in &mut e.0 {
                            if let Some(col) = f
                                .field
                                .strip_prefix("scenario/")
                                .filter(|c| collic_control::nbdl::CHANNELS.contains(c))
                            {
                                f.field = format!("{}/{col}", self.trace_field(0));
                            }
                        }
                        e
                    });
                }
                Err(p) => {
                    errs.push(FieldError::new(p.field, p.message));
                    return Err(RequestErrors(errs));
                }
            }
        }
        let model = match models.prepare(self.model.as_deref(), self.min_stim) {
            Ok(m) => Some(m),
            Err(e) => {
                errs.push(e);
                None
            }
        };
        // On the model (a built-in NBDL run starts at its estimated
        // inclination, which needs the model's geometry).
        let scenarios: Vec<Scenario> = self
            .scenario
            .0
            .iter()
            .enumerate()
            .filter_map(|(k, s)| {
                s.resolve_on(
                    &scenario_field(many, k),
                    limits.max_scenario_s,
                    model.as_ref().map(|m| &m.model),
                )
                .map_err(|e| errs.push(e))
                .ok()
            })
            .collect();
        let specs = self.trace_specs();
        let mut loaded = vec![];
        for (k, spec) in specs.iter().enumerate() {
            match self.read_trace(k, spec, traces.get(k).copied().flatten(), limits) {
                Ok(t) => loaded.push((spec, t)),
                Err(e) => errs.push(e),
            }
        }
        if !specs.is_empty()
            && scenarios.len() == self.scenario.0.len()
            && self.scenario.0.len() != 1
            && self.scenario.0.len() != specs.len()
        {
            errs.push(FieldError::new(
                "scenario",
                format!(
                    "{} scenarios for {} traces: give one scenario, or one per trace",
                    self.scenario.0.len(),
                    specs.len()
                ),
            ));
        }
        let (Some(kind), Some(metric), Some(pm), true) = (kind, metric, model, errs.is_empty())
        else {
            return Err(RequestErrors(errs));
        };
        let options = self.options(kind)?;
        let channels: Option<Vec<(String, f64)>> = self.channels.as_ref().map(|c| {
            c.iter()
                .enumerate()
                .map(|(i, n)| {
                    (
                        n.clone(),
                        self.weights.as_ref().map(|w| w[i]).unwrap_or(1.0),
                    )
                })
                .collect()
        });
        let all = channels
            .as_ref()
            .is_some_and(|c| c.len() == 1 && c[0].0 == "all");
        let window_for = |sc: &Scenario| -> Result<Window, FieldError> {
            let default_step = sc.window.map(|w| w.step).unwrap_or(0.01);
            match &self.window {
                Some(w) => {
                    let w = Window {
                        start: w.start_s,
                        end: w.end_s,
                        step: w.step_s.unwrap_or(default_step),
                    };
                    window_grid(&w, "window").map_err(|e| fit_error("window", e))?;
                    Ok(w)
                }
                None => sc.window.ok_or_else(|| {
                    FieldError::new(
                        "window",
                        format!("scenario `{}` has no window; give one", sc.name),
                    )
                }),
            }
        };
        // Errors of a target: a missing column is the channels' fault, a
        // grid outside the trace the window's.
        let target_field = |e: &FitError, trace_field: &str| -> String {
            let s = e.to_string();
            if s.contains("trace covers only") || s.contains("grid points") {
                "window".into()
            } else if self.channels.is_some() {
                "channels".into()
            } else {
                trace_field.into()
            }
        };
        let mut cases = vec![];
        if loaded.is_empty() {
            for (k, sc) in scenarios.iter().enumerate() {
                let w = window_for(sc)?;
                let chosen: Vec<(String, f64)> = match &channels {
                    Some(c) if !all => c.clone(),
                    _ => sc
                        .output
                        .channels
                        .iter()
                        .filter(|c| c.reference.is_some())
                        .map(|c| (c.name.clone(), 1.0))
                        .collect(),
                };
                let targets = chosen
                    .iter()
                    .map(|(n, wt)| Target::from_reference(sc, n, &w, *wt))
                    .collect::<Result<Vec<_>, _>>()
                    .map_err(|e| {
                        fit_error(
                            if self.channels.is_some() {
                                "channels"
                            } else {
                                "scenario"
                            },
                            e,
                        )
                    })?;
                for t in &targets {
                    t.rating_check(metric).map_err(|e| {
                        fit_error(&format!("{}/{}", scenario_field(many, k), t.channel), e)
                    })?;
                }
                cases.push(Case {
                    name: describe(sc),
                    scenario: sc.clone(),
                    weight: 1.0,
                    targets,
                });
            }
        } else {
            for (k, (spec, trace)) in loaded.iter().enumerate() {
                let tfield = self.trace_field(k);
                let sc = &scenarios[if scenarios.len() == 1 { 0 } else { k }];
                let w = window_for(sc)?;
                let matching = |name: &str| Target::from_trace(sc, trace, name, &w, 1.0).is_ok();
                let every = || -> Vec<(String, f64)> {
                    trace
                        .columns
                        .iter()
                        .map(|c| (c.name(), 1.0))
                        .filter(|(n, _)| matching(n))
                        .collect()
                };
                let chosen: Vec<(String, f64)> = match &channels {
                    Some(c) if !all => c.clone(),
                    Some(_) => every(),
                    None => {
                        let primary = sc.output.channels.first().map(|c| {
                            Unit::split(&c.name)
                                .map(|(b, _)| b.to_string())
                                .unwrap_or(c.name.clone())
                        });
                        match primary {
                            Some(p) if trace.column(&p).is_some() => vec![(p, 1.0)],
                            _ => every(),
                        }
                    }
                };
                if chosen.is_empty() {
                    // Say why: a window outside the trace, or no matching column.
                    let first = trace.columns.first().map(|c| c.name()).unwrap_or_default();
                    let why = Target::from_trace(sc, trace, &first, &w, 1.0).err();
                    return Err(match why {
                        Some(e) if target_field(&e, &tfield) == "window" => fit_error("window", e).into(),
                        _ => FieldError::new(
                            tfield,
                            format!(
                                "no column matches a measured channel of scenario `{}` ({}); the trace has {}",
                                sc.name,
                                sc.output.channels.iter().map(|c| c.name.as_str()).collect::<Vec<_>>().join(", "),
                                trace.columns.iter().map(|c| c.name()).collect::<Vec<_>>().join(", ")
                            ),
                        )
                        .into(),
                    });
                }
                let targets = chosen
                    .iter()
                    .map(|(n, wt)| Target::from_trace(sc, trace, n, &w, *wt))
                    .collect::<Result<Vec<_>, _>>()
                    .map_err(|e| {
                        let f = target_field(&e, &tfield);
                        fit_error(&f, e)
                    })?;
                for t in &targets {
                    t.rating_check(metric)
                        .map_err(|e| fit_error(&format!("{tfield}/{}", t.column), e))?;
                }
                cases.push(Case {
                    name: spec.name.clone().unwrap_or(tfield),
                    scenario: sc.clone(),
                    weight: spec.weight.unwrap_or(1.0),
                    targets,
                });
            }
        }
        let objective = Objective::new(metric, cases).map_err(|e| fit_error("objective", e))?;
        let names = self.free.clone().unwrap_or_default();
        let bounds: BTreeMap<String, (f64, f64)> = self
            .bounds
            .iter()
            .map(|(k, [lo, hi])| (k.clone(), (*lo, *hi)))
            .collect();
        let free = free_params(kind, &names, &bounds)
            .map_err(|e| FieldError::new(problem_field(&e), e.to_string()))?;
        let sim_dt = self
            .optimiser
            .dt
            .unwrap_or_else(|| scenarios[0].sim_options().dt);
        let info = ModelInfo {
            name: pm.name.clone(),
            version: pm.version.clone(),
            path: None,
        };
        // A tilted NBDL start (`nbdl-frontal:...,tilt=DEG`) is held by its
        // own settled stimulation.
        let mut stim_init = pm.stim_init.clone();
        if let Some(sc) = scenarios.iter().find(|s| s.name == "nbdl-frontal") {
            match collic_control::nbdl::inclined_stim_init(&pm.model, sc, self.min_stim) {
                Ok(Some(si)) => stim_init = si,
                Ok(None) => {}
                Err(e) => return Err(FieldError::new("scenario", e.to_string()).into()),
            }
        }
        let problem = Problem::new(
            pm.model.clone(),
            info,
            stim_init,
            kind,
            free,
            self.fixed.clone(),
            objective,
            sim_dt,
            Some(self.optimiser.search_dt),
        )
        .map_err(|e| FieldError::new(problem_field(&e), e.to_string()))?;
        Ok(Prepared { problem, options })
    }
}

fn describe(sc: &Scenario) -> String {
    match sc.description.split('`').nth(1) {
        Some(src) if sc.name == "nbdl-frontal" => format!("{} {src}", sc.name),
        _ => sc.name.clone(),
    }
}
