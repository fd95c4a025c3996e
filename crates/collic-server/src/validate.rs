//! Checks of the calibration request envelope and the trace, done by the
//! service before anything is queued (the runner's own `validate` follows).

use serde_json::{Map, Value};

use crate::error::ApiError;
use crate::runner::{Catalog, FieldError};
use collic_store::TraceFormat;

/// Caps enforced on every request.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Limits {
    /// Request body limit in bytes (413 beyond).
    pub body_limit: usize,
    /// Largest optimiser swarm (422 beyond).
    pub max_swarm: u64,
    /// Most optimiser generations (422 beyond).
    pub max_generations: u64,
    /// Most samples (rows) in a trace (413 beyond).
    pub max_trace_samples: usize,
    /// Most occupants in one fleet export (422 beyond).
    pub max_fleet_size: usize,
}

impl Default for Limits {
    fn default() -> Self {
        Self {
            body_limit: 32 * 1024 * 1024,
            max_swarm: 200,
            max_generations: 1000,
            max_trace_samples: 200_000,
            max_fleet_size: 100_000,
        }
    }
}

/// Unit suffixes a CSV column may carry (SI, as in collic's channel names).
/// Also the engineering units of collic-fit's trace format (`_mm`, `_cm`,
/// `_ms`, `_mm_s`, `_mm_s2`).
pub const UNIT_SUFFIXES: &[&str] = &[
    "_s", "_m", "_rad", "_deg", "_m_s", "_rad_s", "_deg_s", "_m_s2", "_rad_s2", "_deg_s2", "_n",
    "_nm", "_g", "_1", "_mm", "_cm", "_ms", "_mm_s", "_mm_s2",
];

/// What the service learnt from a CSV trace.
#[derive(Debug, Clone, PartialEq)]
pub struct CsvSummary {
    /// Column names, in order (`time_s` among them).
    pub columns: Vec<String>,
    /// Number of samples.
    pub rows: usize,
    /// First time (s).
    pub t_start: f64,
    /// Last time (s).
    pub t_end: f64,
}

/// Checks a CSV trace: UTF-8, header of unit-suffixed names including
/// `time_s`, rows of finite numbers, strictly increasing time, length cap.
pub fn parse_csv(bytes: &[u8], limits: &Limits) -> Result<CsvSummary, ApiError> {
    let bad = |reason: String| ApiError::invalid(vec![FieldError::new("trace", reason)]);
    let text =
        std::str::from_utf8(bytes).map_err(|e| bad(format!("CSV is not UTF-8 text ({e})")))?;
    let text = text.strip_prefix('\u{feff}').unwrap_or(text);
    let mut lines = text
        .lines()
        .enumerate()
        .filter(|(_, l)| !l.trim().is_empty() && !l.trim_start().starts_with('#'));
    let (_, header) = lines.next().ok_or_else(|| bad("CSV is empty".into()))?;
    let columns: Vec<String> = header.split(',').map(|c| c.trim().to_string()).collect();
    let mut seen = std::collections::HashSet::new();
    for name in &columns {
        if name.is_empty() {
            return Err(bad("CSV header has an empty column name".into()));
        }
        if !seen.insert(name.as_str()) {
            return Err(bad(format!("CSV header repeats column {name:?}")));
        }
        if name.parse::<f64>().is_ok() {
            return Err(bad("CSV has no header row (first line is numeric)".into()));
        }
        if !UNIT_SUFFIXES.iter().any(|s| name.ends_with(s)) {
            return Err(bad(format!(
                "column {name:?} has no recognised SI unit suffix (one of {})",
                UNIT_SUFFIXES.join(", ")
            )));
        }
    }
    let (time_col, time_scale) = match columns.iter().position(|c| c == "time_s") {
        Some(i) => (i, 1.0),
        None => (
            columns.iter().position(|c| c == "time_ms").ok_or_else(|| {
                bad("CSV needs a time column named time_s (seconds) or time_ms".into())
            })?,
            1e-3,
        ),
    };
    let mut rows = 0usize;
    let mut t_start = f64::NAN;
    let mut t_prev = f64::NEG_INFINITY;
    for (index, line) in lines {
        rows += 1;
        if rows > limits.max_trace_samples {
            return Err(ApiError::too_large(
                "trace",
                format!(
                    "more than {} samples (COLLIC_MAX_TRACE_SAMPLES)",
                    limits.max_trace_samples
                ),
            ));
        }
        let fields: Vec<&str> = line.split(',').collect();
        if fields.len() != columns.len() {
            return Err(bad(format!(
                "line {}: {} fields, header has {}",
                index + 1,
                fields.len(),
                columns.len()
            )));
        }
        for (col, field) in fields.iter().enumerate() {
            let v: f64 = field.trim().parse().map_err(|_| {
                bad(format!(
                    "line {}, column {}: {:?} is not a number",
                    index + 1,
                    columns[col],
                    field.trim()
                ))
            })?;
            if !v.is_finite() {
                return Err(bad(format!(
                    "line {}, column {}: value is not finite",
                    index + 1,
                    columns[col]
                )));
            }
            if col == time_col {
                let v = v * time_scale;
                if v <= t_prev {
                    return Err(bad(format!(
                        "line {}: {} must increase strictly",
                        index + 1,
                        columns[time_col]
                    )));
                }
                if rows == 1 {
                    t_start = v;
                }
                t_prev = v;
            }
        }
    }
    if rows < 2 {
        return Err(bad("CSV needs at least two samples".into()));
    }
    Ok(CsvSummary {
        columns,
        rows,
        t_start,
        t_end: t_prev,
    })
}

/// Checks the outline of a C3D file (header block, parameter section pointer).
pub fn check_c3d(bytes: &[u8]) -> Result<(), ApiError> {
    if bytes.len() < 512 || bytes[1] != 0x50 || bytes[0] < 2 {
        return Err(ApiError::invalid(vec![FieldError::new(
            "trace",
            "not a C3D file (no 512-byte header with key 0x50)",
        )]));
    }
    Ok(())
}

/// The parts of a config the service needs itself.
#[derive(Debug, Clone, PartialEq)]
pub struct ConfigInfo {
    /// Subject id.
    pub subject: String,
    /// Controller name.
    pub controller: String,
    /// Trace format named in `trace.format` (CSV when absent).
    pub trace_format: TraceFormat,
}

fn number(errors: &mut Vec<FieldError>, field: &str, v: &Value) -> Option<f64> {
    match v.as_f64() {
        Some(x) if x.is_finite() => Some(x),
        _ => {
            errors.push(FieldError::new(field, "must be a finite number"));
            None
        }
    }
}

fn uint(
    errors: &mut Vec<FieldError>,
    field: &str,
    v: &Value,
    min: u64,
    max: u64,
    cap_name: &str,
) -> Option<u64> {
    match v.as_u64() {
        Some(x) if x < min => {
            errors.push(FieldError::new(field, format!("must be at least {min}")));
            None
        }
        Some(x) if x > max => {
            errors.push(FieldError::new(
                field,
                format!("must be at most {max} ({cap_name})"),
            ));
            None
        }
        Some(x) => Some(x),
        None => {
            errors.push(FieldError::new(field, "must be a non-negative integer"));
            None
        }
    }
}

/// Whether `s` is a valid subject id: 1-64 of `[A-Za-z0-9_.-]`, starting alphanumeric.
pub fn valid_id(s: &str) -> bool {
    !s.is_empty()
        && s.len() <= 64
        && s.chars().next().is_some_and(|c| c.is_ascii_alphanumeric())
        && s.chars()
            .all(|c| c.is_ascii_alphanumeric() || matches!(c, '_' | '.' | '-'))
}

fn known(list: &[&str]) -> String {
    list.join(", ")
}

/// Checks the config envelope (see `CalibrationConfig` in `api/openapi.yaml`)
/// against the catalog and the caps. `csv` is the trace summary when the trace
/// is CSV, for the window and channel checks.
pub fn check_config(
    config: &Value,
    catalog: &Catalog,
    limits: &Limits,
    csv: Option<&CsvSummary>,
) -> Result<ConfigInfo, Vec<FieldError>> {
    let mut errors = Vec::new();
    let Some(obj) = config.as_object() else {
        return Err(vec![FieldError::new("config", "must be a JSON object")]);
    };
    let subject = match obj.get("subject") {
        Some(Value::String(s)) if valid_id(s) => Some(s.clone()),
        Some(Value::String(_)) => {
            errors.push(FieldError::new(
                "subject",
                "must be 1-64 characters of A-Z a-z 0-9 _ . - starting alphanumeric",
            ));
            None
        }
        Some(_) => {
            errors.push(FieldError::new("subject", "must be a string"));
            None
        }
        None => {
            errors.push(FieldError::new("subject", "is required"));
            None
        }
    };
    let controller_names: Vec<&str> = catalog
        .controllers
        .iter()
        .map(|c| c.name.as_str())
        .collect();
    let controller = match obj.get("controller") {
        Some(Value::String(s))
            if controller_names.is_empty() || controller_names.contains(&s.as_str()) =>
        {
            Some(s.clone())
        }
        Some(Value::String(s)) => {
            errors.push(FieldError::new(
                "controller",
                format!(
                    "unknown controller {s:?} (known: {})",
                    known(&controller_names)
                ),
            ));
            None
        }
        Some(_) => {
            errors.push(FieldError::new("controller", "must be a string"));
            None
        }
        None => {
            errors.push(FieldError::new("controller", "is required"));
            None
        }
    };
    if let Some(model) = obj.get("model") {
        let names: Vec<&str> = catalog.models.iter().map(|m| m.id.as_str()).collect();
        match model {
            Value::String(s) if names.is_empty() || names.contains(&s.as_str()) => {}
            Value::String(s) => errors.push(FieldError::new(
                "model",
                format!("unknown model {s:?} (known: {})", known(&names)),
            )),
            _ => errors.push(FieldError::new("model", "must be a model id string")),
        }
    }
    if let Some(scenario) = obj.get("scenario") {
        let names: Vec<&str> = catalog.scenarios.iter().map(|s| s.name.as_str()).collect();
        match scenario {
            Value::String(s) if names.is_empty() || names.contains(&s.as_str()) => {}
            Value::String(s) => errors.push(FieldError::new(
                "scenario",
                format!("unknown scenario {s:?} (known: {})", known(&names)),
            )),
            Value::Object(_) => {}
            _ => errors.push(FieldError::new(
                "scenario",
                "must be a built-in scenario name or an inline scenario object",
            )),
        }
    }
    if let Some(objective) = obj.get("objective") {
        let kind = match objective {
            Value::String(s) => Some(s.as_str()),
            Value::Object(o) => o.get("kind").and_then(Value::as_str),
            _ => None,
        };
        match kind {
            Some("mse" | "iso18571" | "cora") => {}
            Some(k) => errors.push(FieldError::new(
                "objective",
                format!("unknown objective {k:?} (known: mse, iso18571, cora)"),
            )),
            None => errors.push(FieldError::new(
                "objective",
                "must be \"mse\", \"iso18571\", \"cora\" or an object with kind",
            )),
        }
    }
    if let Some(window) = obj.get("window") {
        check_window(&mut errors, window, csv);
    }
    let channels = obj
        .get("channels")
        .map(|c| check_channels(&mut errors, c, csv));
    if let Some(weights) = obj.get("weights") {
        match weights.as_array() {
            Some(ws) => {
                for (i, w) in ws.iter().enumerate() {
                    if let Some(x) = number(&mut errors, &format!("weights/{i}"), w) {
                        if x < 0.0 {
                            errors.push(FieldError::new(
                                format!("weights/{i}"),
                                "must not be negative",
                            ));
                        }
                    }
                }
                match &channels {
                    Some(Some(n)) if *n != ws.len() => errors.push(FieldError::new(
                        "weights",
                        format!("has {} entries, channels has {n}", ws.len()),
                    )),
                    None => errors.push(FieldError::new("weights", "needs channels")),
                    _ => {}
                }
            }
            None => errors.push(FieldError::new("weights", "must be an array of numbers")),
        }
    }
    if let Some(bounds) = obj.get("bounds") {
        let params: Option<Vec<&str>> = controller.as_deref().and_then(|c| {
            catalog
                .controllers
                .iter()
                .find(|x| x.name == c)
                .map(|x| x.parameters.iter().map(|p| p.name.as_str()).collect())
        });
        check_bounds(&mut errors, bounds, params.as_deref());
    }
    if let Some(opt) = obj.get("optimiser") {
        match opt.as_object() {
            Some(o) => {
                if let Some(v) = o.get("swarm_size") {
                    uint(
                        &mut errors,
                        "optimiser/swarm_size",
                        v,
                        1,
                        limits.max_swarm,
                        "COLLIC_MAX_SWARM",
                    );
                }
                if let Some(v) = o.get("generations") {
                    uint(
                        &mut errors,
                        "optimiser/generations",
                        v,
                        1,
                        limits.max_generations,
                        "COLLIC_MAX_GENERATIONS",
                    );
                }
                if let Some(v) = o.get("refine") {
                    if !v.is_boolean() {
                        errors.push(FieldError::new("optimiser/refine", "must be a boolean"));
                    }
                }
            }
            None => errors.push(FieldError::new("optimiser", "must be an object")),
        }
    }
    if let Some(seed) = obj.get("seed") {
        if seed.as_u64().is_none() {
            errors.push(FieldError::new("seed", "must be a non-negative integer"));
        }
    }
    let trace_format = match obj.get("trace") {
        None => TraceFormat::Csv,
        Some(Value::Object(t)) => check_trace_spec(&mut errors, t),
        Some(_) => {
            errors.push(FieldError::new("trace", "must be an object"));
            TraceFormat::Csv
        }
    };
    match (subject, controller) {
        (Some(subject), Some(controller)) if errors.is_empty() => Ok(ConfigInfo {
            subject,
            controller,
            trace_format,
        }),
        _ => Err(errors),
    }
}

fn check_window(errors: &mut Vec<FieldError>, window: &Value, csv: Option<&CsvSummary>) {
    let Some(w) = window.as_object() else {
        errors.push(FieldError::new(
            "window",
            "must be an object {start_s, end_s}",
        ));
        return;
    };
    for key in w.keys() {
        if key != "start_s" && key != "end_s" && key != "step_s" {
            errors.push(FieldError::new(
                format!("window/{key}"),
                "unknown field (times are in seconds: start_s, end_s, step_s)",
            ));
        }
    }
    let start = w
        .get("start_s")
        .map(|v| number(errors, "window/start_s", v));
    let end = w.get("end_s").map(|v| number(errors, "window/end_s", v));
    if let Some(step) = w.get("step_s") {
        if let Some(s) = number(errors, "window/step_s", step) {
            if s <= 0.0 {
                errors.push(FieldError::new("window/step_s", "must be positive"));
            }
        }
    }
    let (Some(Some(start)), Some(Some(end))) = (start, end) else {
        if w.get("start_s").is_none() || w.get("end_s").is_none() {
            errors.push(FieldError::new("window", "needs start_s and end_s"));
        }
        return;
    };
    if start < 0.0 {
        errors.push(FieldError::new("window/start_s", "must not be negative"));
    }
    if end <= start {
        errors.push(FieldError::new(
            "window/end_s",
            "must be greater than window/start_s",
        ));
    }
    if let Some(csv) = csv {
        let tol = 1e-9;
        if start < csv.t_start - tol || end > csv.t_end + tol {
            errors.push(FieldError::new(
                "window",
                format!(
                    "[{start}, {end}] s is outside the trace ({} .. {} s)",
                    csv.t_start, csv.t_end
                ),
            ));
        }
    }
}

fn check_channels(
    errors: &mut Vec<FieldError>,
    channels: &Value,
    csv: Option<&CsvSummary>,
) -> Option<usize> {
    let Some(list) = channels.as_array() else {
        errors.push(FieldError::new(
            "channels",
            "must be an array of channel names",
        ));
        return None;
    };
    if list.is_empty() {
        errors.push(FieldError::new("channels", "must not be empty"));
    }
    for (i, c) in list.iter().enumerate() {
        match c.as_str() {
            Some(name) if !name.is_empty() => {
                if let Some(csv) = csv {
                    if !csv.columns.iter().any(|col| col == name) {
                        errors.push(FieldError::new(
                            format!("channels/{i}"),
                            format!(
                                "{name:?} is not a column of the trace ({})",
                                csv.columns.join(", ")
                            ),
                        ));
                    }
                }
            }
            _ => errors.push(FieldError::new(
                format!("channels/{i}"),
                "must be a non-empty string",
            )),
        }
    }
    Some(list.len())
}

fn check_bounds(errors: &mut Vec<FieldError>, bounds: &Value, params: Option<&[&str]>) {
    let Some(map) = bounds.as_object() else {
        errors.push(FieldError::new(
            "bounds",
            "must be an object name -> [lower, upper]",
        ));
        return;
    };
    for (name, pair) in map {
        let field = format!("bounds/{name}");
        if let Some(params) = params {
            if !params.is_empty() && !params.contains(&name.as_str()) {
                errors.push(FieldError::new(
                    &field,
                    format!("not a parameter of this controller ({})", params.join(", ")),
                ));
                continue;
            }
        }
        match pair.as_array().map(Vec::as_slice) {
            Some([lo, hi]) => {
                let lo = number(errors, &format!("{field}/0"), lo);
                let hi = number(errors, &format!("{field}/1"), hi);
                if let (Some(lo), Some(hi)) = (lo, hi) {
                    if lo >= hi {
                        errors.push(FieldError::new(
                            &field,
                            format!("lower {lo} must be below upper {hi}"),
                        ));
                    }
                }
            }
            _ => errors.push(FieldError::new(&field, "must be [lower, upper]")),
        }
    }
}

fn check_trace_spec(errors: &mut Vec<FieldError>, t: &Map<String, Value>) -> TraceFormat {
    let format = match t.get("format") {
        None => TraceFormat::Csv,
        Some(Value::String(s)) => match s.as_str() {
            "csv" => TraceFormat::Csv,
            "c3d" => TraceFormat::C3d,
            other => {
                errors.push(FieldError::new(
                    "trace/format",
                    format!("unknown format {other:?} (csv, c3d)"),
                ));
                TraceFormat::Csv
            }
        },
        Some(_) => {
            errors.push(FieldError::new(
                "trace/format",
                "must be \"csv\" or \"c3d\"",
            ));
            TraceFormat::Csv
        }
    };
    if format == TraceFormat::C3d {
        for key in ["head_marker", "platform_marker"] {
            match t.get(key) {
                Some(Value::String(s)) if !s.is_empty() => {}
                _ => errors.push(FieldError::new(
                    format!("trace/{key}"),
                    "is required for a C3D trace (marker label)",
                )),
            }
        }
        match t.get("axis").and_then(Value::as_str) {
            Some("x" | "y" | "z") => {}
            _ => errors.push(FieldError::new(
                "trace/axis",
                "is required for a C3D trace: \"x\", \"y\" or \"z\"",
            )),
        }
    }
    if let Some(c) = t.get("content") {
        if !c.is_string() {
            errors.push(FieldError::new("trace/content", "must be the CSV text"));
        }
    }
    format
}
