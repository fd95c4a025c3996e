//! Typed requests shared by the command line and the service: which
//! scenario ([`ScenarioSpec`]: a built-in with parameters, an inline
//! scenario document, or one the caller loaded), a cache of compiled and
//! settled models ([`Models`]), and one forward simulation
//! ([`SimulationRequest`], what `POST /simulations` and `collic simulate
//! --scenario` both run through [`simulate_scenario`]).
//!
//! Errors are [`FieldError`]s naming the request field (`scenario/duration`,
//! `parameters/k_p`) so a service can answer them as they are.

use crate::error::ControlError;
use crate::scenario::{channels_for, Scenario, BUILTINS};
use crate::{build, schema, ControllerKind, Params};
use collic_model::library::{ModelLibrary, DEFAULT_MODEL_ID};
use collic_sim::statics::{settle, SettleOptions};
use collic_sim::{simulate, ChannelSet, Response, SimModel};
use serde::{Deserialize, Serialize};
use serde_json::Value;
use std::collections::{BTreeMap, HashMap};
use std::sync::{Arc, Mutex};

/// One problem with a request: the field (a `/`-separated path such as
/// `optimiser/swarm_size`) and what is wrong with it.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct FieldError {
    /// Path of the offending field.
    pub field: String,
    /// What is wrong, in words.
    pub reason: String,
}

impl FieldError {
    /// A field error.
    pub fn new(field: impl Into<String>, reason: impl Into<String>) -> Self {
        Self {
            field: field.into(),
            reason: reason.into(),
        }
    }
}

impl std::fmt::Display for FieldError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{}: {}", self.field, self.reason)
    }
}

impl std::error::Error for FieldError {}

/// Every problem of a rejected request.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct RequestErrors(pub Vec<FieldError>);

impl std::fmt::Display for RequestErrors {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let lines: Vec<String> = self.0.iter().map(|e| e.to_string()).collect();
        write!(f, "{}", lines.join("; "))
    }
}

impl std::error::Error for RequestErrors {}

impl From<FieldError> for RequestErrors {
    fn from(e: FieldError) -> Self {
        RequestErrors(vec![e])
    }
}

/// Deserialises `T` from a JSON value, naming the offending field: an
/// unknown field (`optimizer`) by its own path, a wrong type by the path
/// of the value (`bounds/k_p/0`).
pub fn from_value<T: serde::de::DeserializeOwned>(value: &Value) -> Result<T, FieldError> {
    serde_path_to_error::deserialize(value).map_err(|e| {
        let path = e.path().to_string();
        let inner = e.into_inner().to_string();
        let mut field: String = path
            .trim_start_matches('.')
            .replace(['[', '.'], "/")
            .replace(']', "");
        if let Some(rest) = inner.strip_prefix("unknown field `") {
            if let Some((name, _)) = rest.split_once('`') {
                if !field.is_empty() && !field.ends_with(name) {
                    field = format!("{field}/{name}");
                } else if field.is_empty() {
                    field = name.to_string();
                }
                let expected = rest.split_once(", expected ").map(|x| x.1).unwrap_or("");
                return FieldError::new(
                    field,
                    format!(
                        "unknown field (expected {})",
                        expected.trim_end_matches('.')
                    ),
                );
            }
        }
        if field.is_empty() {
            field = "body".into();
        }
        FieldError::new(field, inner)
    })
}

/// A scenario as a request gives it.
#[derive(Debug, Clone, PartialEq)]
pub enum ScenarioSpec {
    /// A built-in by name, with optional parameters: `nbdl-frontal:run=1636`,
    /// `jari-rear-3.6g:seat_angle_deg=20,duration=0.5`.
    Builtin(String),
    /// An inline scenario document (the JSON schema of [`Scenario`]).
    Inline(Value),
    /// A scenario the caller has loaded already (a file read by the CLI).
    Loaded(Box<Scenario>),
}

impl Default for ScenarioSpec {
    fn default() -> Self {
        ScenarioSpec::Builtin("dil-braking".into())
    }
}

impl Serialize for ScenarioSpec {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        match self {
            ScenarioSpec::Builtin(n) => s.serialize_str(n),
            ScenarioSpec::Inline(v) => v.serialize(s),
            ScenarioSpec::Loaded(sc) => sc.serialize(s),
        }
    }
}

impl<'de> Deserialize<'de> for ScenarioSpec {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        match Value::deserialize(d)? {
            Value::String(s) => Ok(ScenarioSpec::Builtin(s)),
            v @ Value::Object(_) => Ok(ScenarioSpec::Inline(v)),
            _ => Err(serde::de::Error::custom(
                "must be a built-in scenario name or an inline scenario object",
            )),
        }
    }
}

/// Parses one `name=value` item: the trimmed name, not empty, and a finite
/// value. The error names the item (`` `item`: what is wrong ``); the caller
/// puts the flag or the field in front. The one parser of assignments: the
/// scenario parameters of a request and the command line's `--param`,
/// `--set`, `--start`, `--channels` go through it.
pub fn parse_assignment(item: &str) -> Result<(&str, f64), String> {
    let (k, v) = item
        .split_once('=')
        .ok_or_else(|| format!("`{item}`: expected NAME=VALUE"))?;
    let (k, v) = (k.trim(), v.trim());
    if k.is_empty() {
        return Err(format!("`{item}`: the name is empty"));
    }
    let x: f64 = v
        .parse()
        .map_err(|_| format!("`{item}`: `{v}` is not a number"))?;
    if !x.is_finite() {
        return Err(format!("`{item}`: `{k}` = {v} is not a finite number"));
    }
    Ok((k, x))
}

/// Parses `name=value` pairs separated by commas (see [`parse_assignment`]);
/// a name given twice is an error. Errors name `field`.
pub fn parse_assignments(text: &str, field: &str) -> Result<BTreeMap<String, f64>, FieldError> {
    let mut out = BTreeMap::new();
    for kv in text.split(',').map(str::trim).filter(|s| !s.is_empty()) {
        let (k, x) = parse_assignment(kv).map_err(|e| FieldError::new(field, e))?;
        if out.insert(k.to_string(), x).is_some() {
            return Err(FieldError::new(field, format!("`{k}` is given twice")));
        }
    }
    Ok(out)
}

fn control_field(prefix: &str, e: ControlError) -> FieldError {
    match e {
        ControlError::Input { field, message } => {
            let f = field.replace('.', "/");
            let f = f
                .strip_prefix(&format!("{prefix}/"))
                .map(str::to_string)
                .unwrap_or(f);
            FieldError::new(format!("{prefix}/{f}"), message)
        }
        other => FieldError::new(prefix, other.to_string()),
    }
}

impl ScenarioSpec {
    /// The scenario; `field` names this spec in errors (`scenario`,
    /// `scenario/1`); `max_duration_s` caps its duration.
    pub fn resolve(
        &self,
        field: &str,
        max_duration_s: Option<f64>,
    ) -> Result<Scenario, FieldError> {
        self.resolve_on(field, max_duration_s, None)
    }

    /// [`ScenarioSpec::resolve`] for a calibration on `model`: a built-in
    /// `nbdl-frontal` run then starts at its estimated inclination
    /// ([`Scenario::builtin_on`]).
    pub fn resolve_on(
        &self,
        field: &str,
        max_duration_s: Option<f64>,
        model: Option<&SimModel>,
    ) -> Result<Scenario, FieldError> {
        let sc = match self {
            ScenarioSpec::Builtin(spec) => {
                let (name, rest) = spec.split_once(':').unwrap_or((spec.as_str(), ""));
                if !BUILTINS.contains(&name) {
                    return Err(FieldError::new(
                        field,
                        format!(
                            "unknown scenario `{name}` (built-ins: {}; or give an inline scenario object)",
                            BUILTINS.join(", ")
                        ),
                    ));
                }
                let params = parse_assignments(rest, field)?;
                Scenario::builtin_on(name, &params, model)
                    .map_err(|e| FieldError::new(field, e.to_string()))?
            }
            ScenarioSpec::Inline(v) => {
                Scenario::from_json(&v.to_string()).map_err(|e| control_field(field, e))?
            }
            ScenarioSpec::Loaded(sc) => (**sc).clone(),
        };
        if let Some(cap) = max_duration_s {
            if sc.duration > cap {
                return Err(FieldError::new(
                    format!("{field}/duration"),
                    format!("{} s is above the service's cap of {cap} s", sc.duration),
                ));
            }
        }
        Ok(sc)
    }
}

/// A compiled, settled model: what every simulation request needs.
#[derive(Debug)]
pub struct PreparedModel {
    /// The model id.
    pub id: String,
    /// The model's own name.
    pub name: String,
    /// Its version string.
    pub version: String,
    /// Compiled model.
    pub model: SimModel,
    /// `Stim_init` (settling stimulation, one per muscle) for `min_stim`.
    pub stim_init: Vec<f64>,
}

/// A [`ModelLibrary`] with a cache of compiled and settled models (settling
/// is deterministic, so the cache does not change any result).
#[derive(Debug, Default)]
pub struct Models {
    library: ModelLibrary,
    cache: Mutex<HashMap<(String, u64), Arc<PreparedModel>>>,
}

impl Models {
    /// Over a library.
    pub fn new(library: ModelLibrary) -> Self {
        Self {
            library,
            cache: Mutex::new(HashMap::new()),
        }
    }

    /// The library.
    pub fn library(&self) -> &ModelLibrary {
        &self.library
    }

    /// Model `id` (default [`DEFAULT_MODEL_ID`]) compiled and settled with
    /// co-contraction floor `min_stim`; errors name the field `model`.
    pub fn prepare(
        &self,
        id: Option<&str>,
        min_stim: f64,
    ) -> Result<Arc<PreparedModel>, FieldError> {
        let id = id.unwrap_or(DEFAULT_MODEL_ID);
        if !(min_stim.is_finite() && (0.0..1.0).contains(&min_stim)) {
            return Err(FieldError::new(
                "min_stim",
                format!("{min_stim} is not within [0, 1)"),
            ));
        }
        let key = (id.to_string(), min_stim.to_bits());
        if let Some(p) = self.cache.lock().ok().and_then(|c| c.get(&key).cloned()) {
            return Ok(p);
        }
        let m = self
            .library
            .load(id)
            .map_err(|e| FieldError::new("model", e.to_string()))?;
        let model = SimModel::new(&m)
            .map_err(|e| FieldError::new("model", format!("model `{id}` does not compile: {e}")))?;
        let st = settle(
            &model,
            &SettleOptions {
                check_duration: 0.0,
                min_stim,
                ..Default::default()
            },
        )
        .map_err(|e| FieldError::new("model", format!("model `{id}`: settling failed: {e}")))?;
        let p = Arc::new(PreparedModel {
            id: id.to_string(),
            name: m.name.clone(),
            version: m.version.clone(),
            model,
            stim_init: st.stim_init,
        });
        if let Ok(mut c) = self.cache.lock() {
            c.insert(key, p.clone());
        }
        Ok(p)
    }
}

/// Which simulator channels a simulation records.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ChannelChoice {
    /// Coordinates and head kinematics.
    Minimal,
    /// Plus thorax and per-muscle channels.
    #[default]
    Default,
    /// Everything, including all coordinates, energies and markers.
    All,
}

impl ChannelChoice {
    /// The channel set.
    pub fn set(self) -> ChannelSet {
        match self {
            ChannelChoice::Minimal => ChannelSet::minimal(),
            ChannelChoice::Default => ChannelSet::default(),
            ChannelChoice::All => ChannelSet::all(),
        }
    }
}

/// One forward simulation: a scenario with a controller and its parameters.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SimulationRequest {
    /// Controller name (`collic controllers`).
    pub controller: String,
    /// Controller parameters (others take their defaults).
    #[serde(default)]
    pub parameters: BTreeMap<String, f64>,
    /// The scenario (default `dil-braking`).
    #[serde(default)]
    pub scenario: ScenarioSpec,
    /// Model id (default `hyoid-1.2`).
    #[serde(default)]
    pub model: Option<String>,
    /// Simulated time (s); default the scenario's.
    #[serde(default)]
    pub duration_s: Option<f64>,
    /// Recorded channels.
    #[serde(default)]
    pub channels: ChannelChoice,
}

/// Caps of a simulation request.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SimulationLimits {
    /// Longest simulated time (s).
    pub max_duration_s: f64,
}

impl Default for SimulationLimits {
    fn default() -> Self {
        Self {
            max_duration_s: 30.0,
        }
    }
}

/// The response with the scenario's measured channels appended as
/// `scenario_<name>` columns.
pub fn with_measured(sc: &Scenario, resp: &Response) -> Result<Response, ControlError> {
    let mut names = resp.names.clone();
    let mut cols = vec![];
    for c in &sc.output.channels {
        names.push(format!("scenario_{}", c.name));
        cols.push(sc.measure(&c.name, resp)?);
    }
    let w = resp.names.len();
    let rows: Vec<Vec<f64>> = (0..resp.rows())
        .map(|r| {
            let mut row = resp.values[r * w..(r + 1) * w].to_vec();
            row.extend(cols.iter().map(|c| c[r]));
            row
        })
        .collect();
    Ok(Response::from_rows(names, &rows))
}

/// Simulates `sc` with controller `ctrl` on a prepared model, recording
/// `channels` plus whatever the scenario's measured channels read; returns
/// the raw response and the one with the measured channels appended.
pub fn simulate_scenario(
    model: &SimModel,
    sc: &Scenario,
    ctrl: &mut dyn collic_sim::Controller,
    channels: ChannelSet,
) -> Result<(Response, Response), ControlError> {
    let mut opts = sc.sim_options();
    opts.channels = channels_for(sc, channels);
    let resp = simulate(model, &sc.motion, ctrl, &opts)?;
    let out = with_measured(sc, &resp)?;
    Ok((resp, out))
}

impl SimulationRequest {
    /// Checks the request and runs it: the channels of
    /// [`simulate_scenario`] (measured channels appended).
    pub fn run(
        &self,
        models: &Models,
        limits: &SimulationLimits,
    ) -> Result<Response, RequestErrors> {
        let mut errs = vec![];
        let kind = match self.controller.parse::<ControllerKind>() {
            Ok(k) => Some(k),
            Err(e) => {
                errs.push(FieldError::new("controller", e.to_string()));
                None
            }
        };
        if kind == Some(ControllerKind::Table) {
            errs.push(FieldError::new(
                "controller",
                "`table` needs an excitation table; use the command line",
            ));
        }
        if let Some(k) = kind {
            if let Err(e) = Params::resolve(k.name(), &schema(k), &self.parameters) {
                errs.push(control_field("parameters", e));
            }
        }
        let mut sc = match self.scenario.resolve("scenario", None) {
            Ok(s) => Some(s),
            Err(e) => {
                errs.push(e);
                None
            }
        };
        if let Some(sc) = sc.as_mut() {
            let d = self.duration_s.unwrap_or(sc.duration);
            if !(d.is_finite() && d > 0.0) {
                errs.push(FieldError::new(
                    "duration_s",
                    format!("{d} is not a positive duration"),
                ));
            } else if d > limits.max_duration_s {
                errs.push(FieldError::new(
                    "duration_s",
                    format!("{d} s is above the cap of {} s", limits.max_duration_s),
                ));
            } else if self.duration_s.is_some() {
                sc.duration = d;
                if let Some(w) = &mut sc.window {
                    w.end = w.end.min(d);
                    if w.start >= w.end {
                        sc.window = None;
                    }
                }
                if let Err(e) = sc.prepare() {
                    errs.push(control_field("scenario", e));
                }
            }
        }
        let model = match models.prepare(self.model.as_deref(), 0.0) {
            Ok(m) => Some(m),
            Err(e) => {
                errs.push(e);
                None
            }
        };
        let (Some(kind), Some(sc), Some(pm), true) = (kind, sc, model, errs.is_empty()) else {
            return Err(RequestErrors(errs));
        };
        sc.validate_for(&pm.model)
            .map_err(|e| control_field("scenario", e))?;
        let mut ctrl = build(kind, &self.parameters, &pm.model, &pm.stim_init)
            .map_err(|e| control_field("parameters", e))?;
        let (_, out) = simulate_scenario(&pm.model, &sc, ctrl.as_mut(), self.channels.set())
            .map_err(|e| FieldError::new("scenario", format!("simulation failed: {e}")))?;
        Ok(out)
    }
}
