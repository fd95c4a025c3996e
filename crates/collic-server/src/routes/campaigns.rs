//! `/campaigns`: many traces x controllers at once, one calibration job
//! per trace and controller (issue 16).
//!
//! `POST /campaigns` (multipart/form-data): a `manifest` part (JSON, or a
//! `manifest.json` at the root of the archive), trace files as `files`
//! parts and/or one `archive` part (`.zip`, `.tar.gz`, `.tgz`, `.tar`).
//! Every file is checked at once: a file that cannot be read as a trace
//! (bad CSV, not a C3D) gets a job that is failed from the start with a
//! reason naming the file, and the others are queued; problems with the
//! request itself (manifest, names, limits, unknown controllers, nested
//! archives, path traversal) are a 4xx problem naming the problem, and
//! nothing is stored. Nothing is ever written outside the store.
//!
//! `GET /campaigns/{id}`: counts by status, overall progress, every job
//! with its file and progress, failures with their reasons, and once every
//! job has ended the cluster runs over the campaign's parameter sets (one
//! per controller) when the manifest asked for them.

use std::collections::BTreeMap;

use axum::extract::{FromRequest, Multipart, Path, Query, Request, State};
use axum::http::{header, HeaderMap, HeaderValue, StatusCode};
use axum::response::IntoResponse;
use axum::Json;
use serde::Deserialize;
use serde_json::{json, Map, Value};

use super::campaign_files::{add_file, unpack, ArchiveKind, UploadedFile, MAX_FILES};
use crate::error::ApiError;
use crate::http::*;
use crate::runner::{FieldError, TraceInput};
use crate::validate::valid_id;
use crate::{log, rfc3339, AppState};
use collic_cluster::{dataset_from_sets, Config, KChoice, Method, Normalise, Parameter, SetValues};
use collic_store::{
    CampaignJob, JobStatus, NewCampaign, NewCampaignJob, NewClusterRun, NewTrace, TraceFormat,
};

/// Most controllers in one campaign.
const MAX_CONTROLLERS: usize = 10;

const MANIFEST_KEYS: &[&str] = &[
    "name",
    "controllers",
    "config",
    "controller_config",
    "files",
    "cluster",
];
const FILE_KEYS: &[&str] = &["file", "subject", "trace"];
const CLUSTER_KEYS: &[&str] = &["k", "k_min", "k_max", "method", "normalise", "seed"];

fn err(field: impl Into<String>, reason: impl Into<String>) -> FieldError {
    FieldError::new(field, reason)
}

/// Reads the multipart body: the manifest and the files.
async fn read_upload(
    state: &AppState,
    req: Request,
) -> ApiResult<(Option<Value>, Vec<UploadedFile>)> {
    let mut multipart = Multipart::from_request(req, state)
        .await
        .map_err(|e| ApiError::bad_field("body", e.body_text()))?;
    let mut manifest = None;
    let mut files: Vec<UploadedFile> = vec![];
    let mut archives = 0;
    // Unpacked bytes allowed in all: four request bodies (zip bombs stop there).
    let max_unpacked = 4 * state.inner.limits.body_limit as u64;
    loop {
        let field = match multipart.next_field().await {
            Ok(Some(f)) => f,
            Ok(None) => break,
            Err(e) => return Err(multipart_error(e)),
        };
        let name = field.name().unwrap_or("").to_string();
        match name.as_str() {
            "manifest" => {
                let bytes = field.bytes().await.map_err(multipart_error)?;
                manifest = Some(parse_json(&bytes, "manifest")?);
            }
            "archive" => {
                archives += 1;
                if archives > 1 {
                    return Err(ApiError::bad_field(
                        "archive",
                        "give at most one archive part",
                    ));
                }
                let fname = field.file_name().unwrap_or("").to_string();
                let bytes = field.bytes().await.map_err(multipart_error)?;
                let kind = ArchiveKind::detect(&fname, &bytes).ok_or_else(|| {
                    ApiError::invalid(vec![err(
                        "archive",
                        format!("{fname:?} is not a .zip, .tar.gz, .tgz or .tar archive"),
                    )])
                })?;
                let unpacked = unpack(kind, &bytes, max_unpacked)?;
                for f in unpacked {
                    if f.name == "manifest.json" {
                        if manifest.is_some() {
                            return Err(ApiError::invalid(vec![err(
                                "archive/manifest.json",
                                "the manifest is given twice (part and archive member)",
                            )]));
                        }
                        manifest = Some(parse_json(&f.bytes, "archive/manifest.json")?);
                        continue;
                    }
                    if files.iter().any(|g| g.name == f.name) {
                        return Err(ApiError::invalid(vec![err(
                            format!("archive/{}", f.name),
                            "appears twice",
                        )]));
                    }
                    if files.len() >= MAX_FILES {
                        return Err(ApiError::invalid(vec![err(
                            "archive",
                            format!("more than {MAX_FILES} files (the campaign limit)"),
                        )]));
                    }
                    files.push(f);
                }
            }
            "files" | "file" => {
                let fname = field.file_name().map(str::to_string).ok_or_else(|| {
                    ApiError::bad_field("files", "every files part needs a filename")
                })?;
                let bytes = field.bytes().await.map_err(multipart_error)?;
                add_file(&mut files, &fname, bytes.to_vec())?;
            }
            other => {
                return Err(ApiError::bad_field(
                    "body",
                    format!(
                        "unexpected multipart part {other:?} (expected manifest, files, archive)"
                    ),
                ))
            }
        }
    }
    Ok((manifest, files))
}

fn multipart_error(e: axum::extract::multipart::MultipartError) -> ApiError {
    if e.status() == StatusCode::PAYLOAD_TOO_LARGE {
        ApiError::too_large("body", e.body_text())
    } else {
        ApiError::bad_field(
            "body",
            format!("malformed multipart body: {}", e.body_text()),
        )
    }
}

/// One manifest entry.
struct Entry {
    file: String,
    subject: String,
    trace: Map<String, Value>,
}

/// The checked manifest.
struct Manifest {
    name: Option<String>,
    controllers: Vec<String>,
    config: Map<String, Value>,
    controller_config: BTreeMap<String, Map<String, Value>>,
    entries: Vec<Entry>,
    cluster: Option<Value>,
}

fn parse_cluster(errors: &mut Vec<FieldError>, v: &Value) -> Option<Value> {
    let obj = match v {
        Value::Null | Value::Bool(false) => return None,
        Value::Bool(true) => Map::new(),
        Value::Object(m) => m.clone(),
        _ => {
            errors.push(err(
                "cluster",
                "must be true, false, null or an object {k, k_min, k_max, method, normalise, seed}",
            ));
            return None;
        }
    };
    for k in obj.keys() {
        if !CLUSTER_KEYS.contains(&k.as_str()) {
            errors.push(err(
                format!("cluster/{k}"),
                format!("unknown field (known: {})", CLUSTER_KEYS.join(", ")),
            ));
        }
    }
    let count =
        |errors: &mut Vec<FieldError>, key: &str, min: u64, max: u64, d: u64| match obj.get(key) {
            None | Some(Value::Null) => d,
            Some(x) => match x.as_u64() {
                Some(n) if (min..=max).contains(&n) => n,
                _ => {
                    errors.push(err(
                        format!("cluster/{key}"),
                        format!("must be an integer in {min}..={max}"),
                    ));
                    d
                }
            },
        };
    let k_min = count(errors, "k_min", 2, 50, 2);
    let k_max = count(errors, "k_max", 2, 50, 8);
    if k_min > k_max {
        errors.push(err("cluster/k_max", "must be at least k_min"));
    }
    let seed = count(errors, "seed", 0, u64::MAX, 1);
    let k = match obj.get("k") {
        None | Some(Value::Null) => json!("auto"),
        Some(Value::String(s)) if s == "auto" => json!("auto"),
        Some(v) => match v.as_u64() {
            Some(n) if (1..=1000).contains(&n) => json!(n),
            _ => {
                errors.push(err("cluster/k", "must be \"auto\" or an integer >= 1"));
                json!("auto")
            }
        },
    };
    let method = match obj.get("method") {
        None | Some(Value::Null) => "kmeans".to_string(),
        Some(Value::String(s)) if Method::parse(s).is_some() => s.clone(),
        Some(_) => {
            errors.push(err("cluster/method", "must be \"kmeans\" or \"gmm\""));
            "kmeans".into()
        }
    };
    let normalise = match obj.get("normalise") {
        None | Some(Value::Null) => "bounds".to_string(),
        Some(Value::String(s)) if Normalise::parse(s).is_some() => s.clone(),
        Some(_) => {
            errors.push(err("cluster/normalise", "must be \"bounds\" or \"zscore\""));
            "bounds".into()
        }
    };
    Some(json!({
        "k": k, "k_min": k_min, "k_max": k_max, "method": method,
        "normalise": normalise, "seed": seed,
    }))
}

fn parse_manifest(state: &AppState, doc: &Value) -> Result<Manifest, Vec<FieldError>> {
    let mut errors = vec![];
    let Some(obj) = doc.as_object() else {
        return Err(vec![err("manifest", "must be a JSON object")]);
    };
    for k in obj.keys() {
        if !MANIFEST_KEYS.contains(&k.as_str()) {
            errors.push(err(
                format!("manifest/{k}"),
                format!("unknown field (known: {})", MANIFEST_KEYS.join(", ")),
            ));
        }
    }
    let name = match obj.get("name") {
        None | Some(Value::Null) => None,
        Some(Value::String(s)) if s.len() <= 200 => Some(s.clone()),
        Some(_) => {
            errors.push(err(
                "manifest/name",
                "must be a string of at most 200 characters",
            ));
            None
        }
    };
    let catalog = &state.inner.catalog;
    let known: Vec<&str> = catalog
        .controllers
        .iter()
        .map(|c| c.name.as_str())
        .collect();
    let mut controllers = vec![];
    match obj.get("controllers") {
        Some(Value::Array(a)) if !a.is_empty() && a.len() <= MAX_CONTROLLERS => {
            for (i, c) in a.iter().enumerate() {
                match c.as_str() {
                    Some(s) if !known.is_empty() && !known.contains(&s) => errors.push(err(
                        format!("manifest/controllers/{i}"),
                        format!("unknown controller {s:?} (known: {})", known.join(", ")),
                    )),
                    Some(s) if controllers.iter().any(|x: &String| x == s) => errors.push(err(
                        format!("manifest/controllers/{i}"),
                        format!("controller {s:?} is listed twice"),
                    )),
                    Some(s) => controllers.push(s.to_string()),
                    None => errors.push(err(
                        format!("manifest/controllers/{i}"),
                        "must be a controller name",
                    )),
                }
            }
        }
        Some(Value::Array(_)) => errors.push(err(
            "manifest/controllers",
            format!("must list 1..={MAX_CONTROLLERS} controllers"),
        )),
        None | Some(Value::Null) => errors.push(err("manifest/controllers", "is required")),
        Some(_) => errors.push(err("manifest/controllers", "must be an array of names")),
    }
    let config = match obj.get("config") {
        None | Some(Value::Null) => Map::new(),
        Some(Value::Object(m)) => m.clone(),
        Some(_) => {
            errors.push(err(
                "manifest/config",
                "must be an object (the job template)",
            ));
            Map::new()
        }
    };
    for k in ["subject", "controller", "traces"] {
        if config.contains_key(k) {
            errors.push(err(
                format!("manifest/config/{k}"),
                "is set per file and controller by the campaign (files[].subject, controllers)",
            ));
        }
    }
    if config
        .get("trace")
        .and_then(Value::as_object)
        .is_some_and(|t| t.contains_key("content"))
    {
        errors.push(err(
            "manifest/config/trace/content",
            "the traces are the campaign's files",
        ));
    }
    let mut controller_config = BTreeMap::new();
    match obj.get("controller_config") {
        None | Some(Value::Null) => {}
        Some(Value::Object(m)) => {
            for (c, v) in m {
                if !controllers.contains(c) {
                    errors.push(err(
                        format!("manifest/controller_config/{c}"),
                        "names a controller not in controllers",
                    ));
                }
                match v.as_object() {
                    Some(o) => {
                        for k in ["subject", "controller", "trace", "traces"] {
                            if o.contains_key(k) {
                                errors.push(err(
                                    format!("manifest/controller_config/{c}/{k}"),
                                    "is set by the campaign",
                                ));
                            }
                        }
                        controller_config.insert(c.clone(), o.clone());
                    }
                    None => errors.push(err(
                        format!("manifest/controller_config/{c}"),
                        "must be an object merged over config",
                    )),
                }
            }
        }
        Some(_) => errors.push(err(
            "manifest/controller_config",
            "must be an object: controller -> config fields",
        )),
    }
    let mut entries = vec![];
    let mut push_entry = |errors: &mut Vec<FieldError>,
                          field: String,
                          file: Option<&str>,
                          subject: Option<&Value>,
                          trace: Option<&Value>| {
        let file = match file.map(super::campaign_files::check_name) {
            Some(Ok(f)) => f,
            Some(Err(reason)) => {
                errors.push(err(format!("{field}/file"), reason));
                return;
            }
            None => {
                errors.push(err(format!("{field}/file"), "is required (a file name)"));
                return;
            }
        };
        let subject = match subject {
            Some(Value::String(s)) if valid_id(s) => s.clone(),
            _ => {
                errors.push(err(
                    format!("{field}/subject"),
                    "must be 1-64 characters of A-Z a-z 0-9 _ . - starting alphanumeric",
                ));
                return;
            }
        };
        let trace = match trace {
            None | Some(Value::Null) => Map::new(),
            Some(Value::Object(m)) if !m.contains_key("content") => m.clone(),
            Some(_) => {
                errors.push(err(
                    format!("{field}/trace"),
                    "must be an object of trace settings (format, head_marker, ...) without content",
                ));
                return;
            }
        };
        entries.push(Entry {
            file,
            subject,
            trace,
        });
    };
    match obj.get("files") {
        Some(Value::Array(a)) if a.len() > MAX_FILES => errors.push(err(
            "manifest/files",
            format!(
                "{} entries exceed the campaign limit of {MAX_FILES}",
                a.len()
            ),
        )),
        Some(Value::Object(m)) if m.len() > MAX_FILES => errors.push(err(
            "manifest/files",
            format!(
                "{} entries exceed the campaign limit of {MAX_FILES}",
                m.len()
            ),
        )),
        Some(Value::Array(a)) if !a.is_empty() => {
            for (i, e) in a.iter().enumerate() {
                let field = format!("manifest/files/{i}");
                match e.as_object() {
                    Some(o) => {
                        for k in o.keys() {
                            if !FILE_KEYS.contains(&k.as_str()) {
                                errors.push(err(
                                    format!("{field}/{k}"),
                                    format!("unknown field (known: {})", FILE_KEYS.join(", ")),
                                ));
                            }
                        }
                        push_entry(
                            &mut errors,
                            field,
                            o.get("file").and_then(Value::as_str),
                            o.get("subject"),
                            o.get("trace"),
                        );
                    }
                    None => errors.push(err(field, "must be {file, subject[, trace]}")),
                }
            }
        }
        Some(Value::Object(m)) if !m.is_empty() => {
            for (f, s) in m {
                push_entry(
                    &mut errors,
                    format!("manifest/files/{f}"),
                    Some(f),
                    Some(s),
                    None,
                );
            }
        }
        None | Some(Value::Null) => errors.push(err("manifest/files", "is required")),
        Some(_) => errors.push(err(
            "manifest/files",
            "must list at least one file: [{file, subject}] or {file: subject}",
        )),
    }
    let mut seen = std::collections::HashSet::new();
    for e in &entries {
        if !seen.insert(e.file.clone()) {
            errors.push(err(
                format!("manifest/files/{}", e.file),
                "the file is listed twice",
            ));
        }
    }
    let cluster = obj
        .get("cluster")
        .and_then(|v| parse_cluster(&mut errors, v));
    if errors.is_empty() {
        Ok(Manifest {
            name,
            controllers,
            config,
            controller_config,
            entries,
            cluster,
        })
    } else {
        Err(errors)
    }
}

/// What a file is, read at POST time.
struct FileCheck {
    format: TraceFormat,
    /// `csv`, `nbdl` (a CSV with the NBDL run columns) or `c3d`.
    kind: &'static str,
    /// Why the file cannot be a trace (its jobs fail at once).
    problem: Option<String>,
}

fn check_file(state: &AppState, name: &str, bytes: &[u8], trace: &Map<String, Value>) -> FileCheck {
    let lower = name.to_ascii_lowercase();
    let declared = trace.get("format").and_then(Value::as_str);
    let c3d = declared == Some("c3d") || (declared.is_none() && lower.ends_with(".c3d"));
    if c3d {
        // C3D content is read by the runner's validation (per job).
        let problem = (bytes.len() < 512).then(|| "not a C3D file (shorter than one block)".into());
        return FileCheck {
            format: TraceFormat::C3d,
            kind: "c3d",
            problem,
        };
    }
    if state.inner.runner.is_run_file(bytes) {
        // The runner's check of the job (`validate`, below) parses the
        // whole file with the run-file parser and names line and column.
        return FileCheck {
            format: TraceFormat::Csv,
            kind: "nbdl",
            problem: None,
        };
    }
    match csv_syntax(bytes, state.inner.limits.max_trace_samples) {
        Ok(()) => FileCheck {
            format: TraceFormat::Csv,
            kind: "csv",
            problem: None,
        },
        Err(e) => FileCheck {
            format: TraceFormat::Csv,
            kind: "csv",
            problem: Some(e),
        },
    }
}

/// An NBDL run file is its own scenario: the job's scenario becomes
/// `nbdl-frontal` (built from the uploaded file by the runner, as for an
/// NBDL run posted to `/calibrations`). A template scenario
/// `nbdl-frontal:options` is kept with its options; any other template
/// scenario is replaced, and its `window` and `channels` (which belong to
/// that scenario) are dropped.
fn nbdl_scenario(cfg: &mut Map<String, Value>) {
    let own = cfg
        .get("scenario")
        .and_then(Value::as_str)
        .is_some_and(|s| s == "nbdl-frontal" || s.starts_with("nbdl-frontal:"));
    if !own {
        cfg.insert("scenario".into(), json!("nbdl-frontal"));
        cfg.remove("window");
        cfg.remove("channels");
        cfg.remove("weights");
    }
}

fn merge(base: &mut Map<String, Value>, over: &Map<String, Value>) {
    for (k, v) in over {
        base.insert(k.clone(), v.clone());
    }
}

/// `POST /campaigns`.
pub(super) async fn create_campaign(
    State(state): State<AppState>,
    headers: HeaderMap,
    req: Request,
) -> ApiResult {
    match content_type(&headers).as_str() {
        "multipart/form-data" => {}
        "" => {
            return Err(ApiError::unsupported_media(
                "Content-Type must be multipart/form-data (parts manifest, files, archive)",
            ))
        }
        other => {
            return Err(ApiError::unsupported_media(format!(
                "Content-Type {other} is not supported; use multipart/form-data (parts manifest, files, archive)"
            )))
        }
    }
    let (manifest, files) = read_upload(&state, req).await?;
    let manifest = manifest.ok_or_else(|| {
        ApiError::invalid(vec![err(
            "manifest",
            "is missing: send a manifest part (JSON) or a manifest.json at the root of the archive",
        )])
    })?;
    if files.is_empty() {
        return Err(ApiError::invalid(vec![err(
            "files",
            "no trace files: send files parts or an archive",
        )]));
    }
    let mut m = parse_manifest(&state, &manifest).map_err(ApiError::invalid)?;
    {
        let mut template = Value::Object(std::mem::take(&mut m.config));
        resolve_warm_start(&state, &mut template)
            .await
            .map_err(|mut e| {
                for f in &mut e.errors {
                    f.field = format!("manifest/config/{}", f.field);
                }
                e
            })?;
        m.config = match template {
            Value::Object(o) => o,
            _ => Map::new(),
        };
    }
    let manifest_echo = manifest.clone();
    // Every manifest entry names an uploaded file and every file is named.
    let mut errors = vec![];
    for e in &m.entries {
        if !files.iter().any(|f| f.name == e.file) {
            errors.push(err(
                format!("manifest/files/{}", e.file),
                format!("names {:?}, which is not in the upload", e.file),
            ));
        }
    }
    for f in &files {
        if !m.entries.iter().any(|e| e.file == f.name) {
            errors.push(err(
                format!("files/{}", f.name),
                "is not named by the manifest (map it to a subject)",
            ));
        }
    }
    if !errors.is_empty() {
        return Err(ApiError::invalid(errors));
    }

    // Check every file and every job config; off the async runtime (the
    // runner's checks may parse traces).
    let state_c = state.clone();
    let built = tokio::task::spawn_blocking(move || build_jobs(&state_c, &m, &files))
        .await
        .map_err(ApiError::internal)??;
    let (campaign, listing, submit_failures) = built;
    let stored = state.store().create_campaign(&campaign).await?;
    state.inner.work.notify();
    let url = format!("/campaigns/{}", stored.id);
    let queued = campaign.jobs.iter().filter(|j| j.failed.is_none()).count();
    let body = json!({
        "id": stored.id,
        "url": url,
        "jobs": campaign.jobs.len(),
        "queued": queued,
        "failed_at_submit": submit_failures,
        "files": listing,
        "manifest": manifest_echo,
    });
    let mut response = (StatusCode::ACCEPTED, Json(body)).into_response();
    if let Ok(v) = HeaderValue::from_str(&url) {
        response.headers_mut().insert(header::LOCATION, v);
    }
    Ok(response)
}

type Built = (NewCampaign, Vec<Value>, Vec<Value>);

fn build_jobs(state: &AppState, m: &Manifest, files: &[UploadedFile]) -> ApiResult<Built> {
    let limits = &state.inner.limits;
    let mut jobs = vec![];
    let mut listing = vec![];
    let mut failures = vec![];
    // (job index, errors) of config checks that failed for a readable file
    let mut config_errors: Vec<(String, Vec<FieldError>)> = vec![];
    let mut readable_jobs = 0usize;
    for e in &m.entries {
        let Some(f) = files.iter().find(|f| f.name == e.file) else {
            continue;
        };
        let mut trace_spec = m
            .config
            .get("trace")
            .and_then(Value::as_object)
            .cloned()
            .unwrap_or_default();
        merge(&mut trace_spec, &e.trace);
        let check = check_file(state, &e.file, &f.bytes, &trace_spec);
        trace_spec.insert("format".into(), json!(check.format.as_str()));
        listing.push(json!({
            "file": e.file,
            "subject": e.subject,
            "format": check.kind,
            "bytes": f.bytes.len(),
            "problem": check.problem,
        }));
        for c in &m.controllers {
            let mut cfg = m.config.clone();
            if let Some(over) = m.controller_config.get(c) {
                merge(&mut cfg, over);
            }
            if check.kind == "nbdl" {
                nbdl_scenario(&mut cfg);
            }
            cfg.insert("subject".into(), json!(e.subject));
            cfg.insert("controller".into(), json!(c));
            cfg.insert("trace".into(), Value::Object(trace_spec.clone()));
            let config = Value::Object(cfg);
            let failed = match &check.problem {
                Some(p) => Some(json!({
                    "code": "bad_file",
                    "message": format!("file {}: {p}", e.file),
                    "file": e.file,
                })),
                None => {
                    readable_jobs += 1;
                    // The same request and trace checks the worker runs.
                    let checked = state.inner.runner.validate(
                        &config,
                        &TraceInput {
                            format: check.format,
                            bytes: &f.bytes,
                        },
                        limits,
                    );
                    match checked {
                        Ok(()) => None,
                        Err(errs) => {
                            let reason = errs
                                .iter()
                                .map(|x| format!("{}: {}", x.field, x.reason))
                                .collect::<Vec<_>>()
                                .join("; ");
                            config_errors.push((format!("{} x {c}", e.file), errs.clone()));
                            Some(json!({
                                "code": "invalid",
                                "message": format!("file {} with controller {c}: {reason}", e.file),
                                "file": e.file,
                                "errors": errs,
                            }))
                        }
                    }
                }
            };
            if let Some(f) = &failed {
                failures.push(json!({
                    "file": e.file, "subject": e.subject, "controller": c,
                    "reason": f["message"],
                }));
            }
            jobs.push(NewCampaignJob {
                file: e.file.clone(),
                subject_id: e.subject.clone(),
                trace: NewTrace {
                    format: check.format,
                    filename: Some(e.file.clone()),
                    raw: f.bytes.clone(),
                },
                controller: c.clone(),
                config,
                failed,
            });
        }
    }
    // A config problem every readable file shares is the request's problem.
    if readable_jobs > 0 && config_errors.len() == readable_jobs {
        let (_, first) = &config_errors[0];
        return Err(ApiError::invalid(
            first
                .iter()
                .map(|x| err(format!("manifest/config/{}", x.field), x.reason.clone()))
                .collect(),
        ));
    }
    Ok((
        NewCampaign {
            name: m.name.clone(),
            controllers: m.controllers.clone(),
            config: Value::Object(m.config.clone()),
            files: Value::from(listing.clone()),
            cluster: m.cluster.clone(),
            jobs,
            max_attempts: state.inner.max_attempts,
        },
        listing,
        failures,
    ))
}

#[derive(Deserialize)]
pub(super) struct ListCampaigns {
    limit: Option<i64>,
    offset: Option<i64>,
}

/// `GET /campaigns`.
pub(super) async fn list_campaigns(
    State(state): State<AppState>,
    q: Result<Query<ListCampaigns>, axum::extract::rejection::QueryRejection>,
) -> ApiResult {
    let q = query(q)?;
    let (limit, offset) = page_bounds(q.limit, q.offset)?;
    let page = state.store().list_campaigns(limit, offset).await?;
    let ids: Vec<String> = page.items.iter().map(|c| c.id.clone()).collect();
    let by_campaign = state.store().campaign_status_counts(&ids).await?;
    let items: Vec<Value> = page
        .items
        .iter()
        .map(|c| {
            // Every status, 0 when none of its jobs has it (as GET /campaigns/{id}).
            let mut counts: BTreeMap<&str, i64> =
                JobStatus::ALL.iter().map(|s| (s.as_str(), 0)).collect();
            for (status, n) in by_campaign.get(&c.id).into_iter().flatten() {
                if let Some(slot) = counts.get_mut(status.as_str()) {
                    *slot += n;
                }
            }
            let jobs: i64 = counts.values().sum();
            let finished: i64 = JobStatus::ALL
                .iter()
                .filter(|s| s.is_final())
                .map(|s| counts[s.as_str()])
                .sum();
            json!({
                "id": c.id,
                "url": format!("/campaigns/{}", c.id),
                "name": c.name,
                "controllers": c.controllers,
                "files": c.files.as_array().map(Vec::len).unwrap_or(0),
                "jobs": jobs,
                "finished": finished,
                "counts": counts,
                "cluster_state": c.cluster_state,
                "created_at": rfc3339(c.created_at),
            })
        })
        .collect();
    Ok(Json(
        json!({"items": items, "total": page.total, "limit": page.limit, "offset": page.offset}),
    )
    .into_response())
}

fn fraction(j: &CampaignJob) -> f64 {
    if j.job.status.is_final() {
        return 1.0;
    }
    let Some(p) = j.job.progress.as_ref() else {
        return 0.0;
    };
    if let Some(f) = p.get("fraction").and_then(Value::as_f64) {
        if f.is_finite() {
            return f.clamp(0.0, 1.0);
        }
    }
    // Without a runner's fraction: the swarm's share of its generations
    // (counted as 80 % of the fit), 90 % once the local stages run.
    match p.get("phase").and_then(Value::as_str) {
        Some("pso") => {
            let g = p.get("generation").and_then(Value::as_f64).unwrap_or(0.0);
            let n = j
                .job
                .config
                .pointer("/optimiser/generations")
                .and_then(Value::as_f64)
                .unwrap_or(100.0)
                .max(1.0);
            (0.8 * (g + 1.0) / n).clamp(0.0, 0.8)
        }
        Some(_) => 0.9,
        None => 0.0,
    }
}

/// `GET /campaigns/{id}`.
pub(super) async fn get_campaign(
    State(state): State<AppState>,
    Path(id): Path<String>,
) -> ApiResult {
    check_id("campaign", &id)?;
    settle(&state, &id).await;
    let campaign = state.store().campaign(&id).await?;
    let jobs = state.store().campaign_jobs(&id).await?;
    let mut counts: BTreeMap<&str, i64> = JobStatus::ALL.iter().map(|s| (s.as_str(), 0)).collect();
    for j in &jobs {
        *counts.entry(j.job.status.as_str()).or_default() += 1;
    }
    let total = jobs.len();
    let finished = jobs.iter().filter(|j| j.job.status.is_final()).count();
    let progress = if total == 0 {
        1.0
    } else {
        jobs.iter().map(fraction).sum::<f64>() / total as f64
    };
    let job_views: Vec<Value> = jobs
        .iter()
        .map(|j| {
            let p = j.job.progress.as_ref();
            json!({
                "id": j.job.id,
                "url": format!("/calibrations/{}", j.job.id),
                "file": j.file,
                "subject": j.subject_id,
                "controller": j.controller,
                "status": j.job.status.as_str(),
                "attempts": j.job.attempts,
                "fraction": fraction(j),
                "phase": p.and_then(|p| p.get("phase")).cloned(),
                "best_cost": p.and_then(|p| p.get("best_cost")).cloned(),
                "evaluations": p.and_then(|p| p.get("evaluations")).cloned(),
                "parameter_set_id": j.job.parameter_set_id,
                "error": j.job.error,
            })
        })
        .collect();
    let failures: Vec<Value> = jobs
        .iter()
        .filter(|j| matches!(j.job.status, JobStatus::Failed | JobStatus::Cancelled))
        .map(|j| {
            let e = j.job.error.as_ref();
            let message = e
                .and_then(|e| e.get("message"))
                .and_then(Value::as_str)
                .unwrap_or(if j.job.status == JobStatus::Cancelled {
                    "cancelled"
                } else {
                    "failed"
                });
            let reason = if message.contains(&j.file) {
                message.to_string()
            } else {
                format!("file {}: {message}", j.file)
            };
            json!({
                "job_id": j.job.id,
                "file": j.file,
                "subject": j.subject_id,
                "controller": j.controller,
                "status": j.job.status.as_str(),
                "code": e.and_then(|e| e.get("code")).cloned(),
                "reason": reason,
            })
        })
        .collect();
    let started = jobs.iter().any(|j| j.job.started_at.is_some());
    let status = if finished == total {
        "done"
    } else if started {
        "running"
    } else {
        "queued"
    };
    Ok(Json(json!({
        "id": campaign.id,
        "url": format!("/campaigns/{}", campaign.id),
        "name": campaign.name,
        "status": status,
        "controllers": campaign.controllers,
        "created_at": rfc3339(campaign.created_at),
        "total": total,
        "finished": finished,
        "counts": counts,
        "progress": progress,
        "jobs": job_views,
        "failures": failures,
        "files": campaign.files,
        "cluster": {
            "state": campaign.cluster_state,
            "settings": campaign.cluster,
            "runs": campaign.cluster_result,
        },
    }))
    .into_response())
}

/// After a job of a campaign ended (worker) or on a read: once every job
/// has ended, runs the campaign's cluster runs (one per controller) if the
/// manifest asked for them; exactly one process does (a claim in the store).
/// Errors are logged: the campaign's jobs are unaffected.
pub(crate) async fn settle(state: &AppState, campaign_id: &str) {
    if let Err(e) = try_settle(state, campaign_id).await {
        log(&format!("campaign {campaign_id}: cluster run: {e}"));
    }
}

/// [`settle`] for the campaign of a job, if it has one.
pub(crate) async fn settle_job(state: &AppState, job_id: &str) {
    match state.store().campaign_of_job(job_id).await {
        Ok(Some(c)) => settle(state, &c).await,
        Ok(None) => {}
        Err(e) => log(&format!("job {job_id}: campaign lookup: {e}")),
    }
}

async fn try_settle(state: &AppState, campaign_id: &str) -> Result<(), String> {
    let store = state.store();
    let campaign = store
        .campaign(campaign_id)
        .await
        .map_err(|e| e.to_string())?;
    if campaign.cluster_state != "pending" && campaign.cluster_state != "running" {
        return Ok(());
    }
    let jobs = store
        .campaign_jobs(campaign_id)
        .await
        .map_err(|e| e.to_string())?;
    if !jobs.iter().all(|j| j.job.status.is_final()) {
        return Ok(());
    }
    if !store
        .claim_campaign_clusters(campaign_id)
        .await
        .map_err(|e| e.to_string())?
    {
        return Ok(());
    }
    let settings = campaign.cluster.clone().unwrap_or_else(|| json!({}));
    let k_min = settings["k_min"].as_u64().unwrap_or(2) as usize;
    let k_max = settings["k_max"].as_u64().unwrap_or(8) as usize;
    let config = Config {
        k: match settings["k"].as_u64() {
            Some(n) => KChoice::Fixed(n as usize),
            None => KChoice::Auto {
                min: k_min,
                max: k_max,
            },
        },
        method: settings["method"]
            .as_str()
            .and_then(Method::parse)
            .unwrap_or(Method::Kmeans),
        normalise: settings["normalise"]
            .as_str()
            .and_then(Normalise::parse)
            .unwrap_or(Normalise::Bounds),
        seed: settings["seed"].as_u64().unwrap_or(1),
    };
    let mut runs = Map::new();
    let controllers: Vec<String> = campaign
        .controllers
        .as_array()
        .into_iter()
        .flatten()
        .filter_map(|c| c.as_str().map(str::to_string))
        .collect();
    for c in controllers {
        let entry = match cluster_one(state, campaign_id, &c, &config, &settings).await {
            Ok(v) => v,
            Err(reason) => json!({"error": reason}),
        };
        runs.insert(c, entry);
    }
    store
        .finish_campaign_clusters(campaign_id, &Value::Object(runs))
        .await
        .map_err(|e| e.to_string())
}

async fn cluster_one(
    state: &AppState,
    campaign_id: &str,
    controller: &str,
    config: &Config,
    settings: &Value,
) -> Result<Value, String> {
    let info = state
        .inner
        .catalog
        .controllers
        .iter()
        .find(|c| c.name == controller)
        .ok_or_else(|| format!("controller {controller:?} is not in the catalog"))?;
    let parameters: Vec<Parameter> = info
        .parameters
        .iter()
        .map(|p| Parameter::new(&p.name, &p.unit, p.lower, p.upper))
        .collect();
    let sets = state
        .store()
        .campaign_parameter_sets(campaign_id, controller)
        .await
        .map_err(|e| e.to_string())?;
    let stored: Vec<SetValues> = sets
        .iter()
        .map(|s| SetValues {
            pset_id: s.id.clone(),
            subject_id: s.subject_id.clone(),
            model_id: s.model_id.clone(),
            model_version: s.model_version.clone(),
            values: s
                .parameters
                .as_object()
                .into_iter()
                .flatten()
                .filter_map(|(k, v)| v.as_f64().map(|x| (k.clone(), x)))
                .collect(),
        })
        .collect();
    let (data, skipped) = dataset_from_sets(controller, &parameters, &stored);
    if data.points.is_empty() || data.parameters.is_empty() {
        return Err(format!(
            "no parameter sets of controller {controller:?} with its parameters to cluster"
        ));
    }
    let mut input: Vec<&str> = data.points.iter().map(|p| p.pset_id.as_str()).collect();
    input.sort_unstable();
    let view = json!({
        "controller": controller, "campaign_id": campaign_id, "k": settings["k"],
        "k_min": settings["k_min"], "k_max": settings["k_max"], "method": settings["method"],
        "normalise": settings["normalise"], "seed": settings["seed"],
        "input_sets": input, "skipped_sets": skipped,
    });
    let n = data.points.len();
    let config = *config;
    let result = tokio::task::spawn_blocking(move || collic_cluster::cluster(&data, &config))
        .await
        .map_err(|e| e.to_string())?
        .map_err(|e| e.to_string())?;
    let result = serde_json::to_value(&result).map_err(|e| e.to_string())?;
    let run = state
        .store()
        .insert_cluster_run(&NewClusterRun {
            controller: controller.to_string(),
            config: view,
            result: result.clone(),
        })
        .await
        .map_err(|e| e.to_string())?;
    Ok(json!({
        "cluster_run_id": run.id,
        "url": format!("/clusters/{}", run.id),
        "n_sets": n,
        "k": result["k"],
        "silhouette": result["silhouette"],
        "parameters": result["parameters"],
        "points": result["points"],
        "clusters": result["clusters"],
    }))
}

/// Resolves a config's `warm_start` references into points (issue 16
/// item 3) before it is queued: `{"parameter_set": id}` becomes that set's
/// values, `{"cluster_run": id, "cluster": k}` the cluster's centroid with
/// its spread (standard deviations; `samples` points drawn around it,
/// default 5), `{"points": [...]}` stays. `spread` / `samples` /
/// `full_search` may be given with any of them. Unknown ids are a 422
/// naming the field.
pub(crate) async fn resolve_warm_start(state: &AppState, config: &mut Value) -> ApiResult<()> {
    let Some(w) = config.get("warm_start").cloned() else {
        return Ok(());
    };
    if w.is_null() {
        return Ok(());
    }
    let Some(obj) = w.as_object() else {
        return Err(ApiError::invalid(vec![err(
            "warm_start",
            "must be {parameter_set}, {cluster_run, cluster} or {points}",
        )]));
    };
    const KEYS: &[&str] = &[
        "parameter_set",
        "cluster_run",
        "cluster",
        "points",
        "spread",
        "samples",
        "full_search",
    ];
    for k in obj.keys() {
        if !KEYS.contains(&k.as_str()) {
            return Err(ApiError::invalid(vec![err(
                format!("warm_start/{k}"),
                format!("unknown field (known: {})", KEYS.join(", ")),
            )]));
        }
    }
    let mut points: Vec<Value> = match obj.get("points") {
        None | Some(Value::Null) => vec![],
        Some(Value::Array(a)) if a.iter().all(Value::is_object) && a.len() <= 1000 => a.clone(),
        Some(_) => {
            return Err(ApiError::invalid(vec![err(
                "warm_start/points",
                "must be at most 1000 objects {parameter: value}",
            )]))
        }
    };
    let mut spread = obj.get("spread").cloned().unwrap_or_else(|| json!({}));
    let mut samples = obj.get("samples").and_then(Value::as_u64);
    if let Some(id) = obj.get("parameter_set") {
        let id = id.as_str().unwrap_or("");
        let set = match state.store().parameter_set(id).await {
            Ok(s) => s,
            Err(collic_store::StoreError::NotFound { .. }) => {
                return Err(ApiError::invalid(vec![err(
                    "warm_start/parameter_set",
                    format!("no parameter set {id:?}"),
                )]))
            }
            Err(e) => return Err(e.into()),
        };
        points.insert(0, set.parameters.clone());
    }
    if let Some(id) = obj.get("cluster_run") {
        let id = id.as_str().unwrap_or("");
        let run = match state.store().cluster_run(id).await {
            Ok(r) => r,
            Err(collic_store::StoreError::NotFound { .. }) => {
                return Err(ApiError::invalid(vec![err(
                    "warm_start/cluster_run",
                    format!("no cluster run {id:?}"),
                )]))
            }
            Err(e) => return Err(e.into()),
        };
        let k = obj.get("cluster").and_then(Value::as_u64).unwrap_or(0) as usize;
        let cluster = run
            .result
            .as_ref()
            .and_then(|r| r["clusters"].as_array())
            .and_then(|c| c.iter().find(|c| c["index"].as_u64() == Some(k as u64)))
            .ok_or_else(|| {
                ApiError::invalid(vec![err(
                    "warm_start/cluster",
                    format!("cluster run {id} has no cluster {k}"),
                )])
            })?;
        points.insert(0, cluster["centroid"].clone());
        if spread.as_object().is_none_or(|m| m.is_empty()) {
            let mut m = Map::new();
            for (name, s) in cluster["spread"].as_object().into_iter().flatten() {
                if let Some(std) = s["std"].as_f64() {
                    m.insert(name.clone(), json!(std));
                }
            }
            spread = Value::Object(m);
        }
        samples = samples.or(Some(5));
    }
    if points.is_empty() {
        return Err(ApiError::invalid(vec![err(
            "warm_start",
            "gives no point: parameter_set, cluster_run or points",
        )]));
    }
    let full_search = match obj.get("full_search") {
        None | Some(Value::Null) => false,
        Some(Value::Bool(b)) => *b,
        Some(_) => {
            return Err(ApiError::invalid(vec![err(
                "warm_start/full_search",
                "must be true or false",
            )]))
        }
    };
    config["warm_start"] = json!({
        "points": points,
        "spread": spread,
        "samples": samples.unwrap_or(0).min(1000),
        "full_search": full_search,
    });
    Ok(())
}

/// The syntax check of a CSV trace (UTF-8, a header, every data row as
/// wide as the header and numeric, at most `max_rows` rows); the content
/// is the runner's to judge. Errors name the line.
fn csv_syntax(bytes: &[u8], max_rows: usize) -> Result<(), String> {
    let text = std::str::from_utf8(bytes).map_err(|e| format!("not UTF-8 text ({e})"))?;
    let mut lines = text
        .lines()
        .enumerate()
        .filter(|(_, l)| !l.trim().is_empty() && !l.trim_start().starts_with('#'));
    let (_, header) = lines.next().ok_or("no header line")?;
    let columns: Vec<String> = header
        .trim_start_matches('\u{feff}')
        .split(',')
        .map(|c| c.trim().to_string())
        .collect();
    let mut rows = 0usize;
    for (i, line) in lines {
        let fields: Vec<&str> = line.split(',').collect();
        if fields.len() != columns.len() {
            return Err(format!(
                "line {}: {} fields, the header has {}",
                i + 1,
                fields.len(),
                columns.len()
            ));
        }
        if let Some((k, f)) = fields
            .iter()
            .enumerate()
            .find(|(_, f)| f.trim().parse::<f64>().is_err())
        {
            return Err(format!(
                "line {}, column {}: `{}` is not a number",
                i + 1,
                columns[k],
                f.trim()
            ));
        }
        rows += 1;
        if rows > max_rows {
            return Err(format!("more than {max_rows} samples"));
        }
    }
    if rows == 0 {
        return Err("no data rows".into());
    }
    Ok(())
}
