//! Inputs of the commands: the one way to a model (`--model`: a bundled
//! id, a file, or a model of `--models DIR` / `COLLIC_MODELS`), the one way to
//! a scenario (`--scenario`), and CSV tables.

use anyhow::{bail, Context, Result};
use collic_control::request::{Models, PreparedModel, ScenarioSpec};
use collic_control::scenario::{Scenario, BUILTINS};
use collic_control::{ParamSpec, Params};
use collic_model::library::{ModelLibrary, DEFAULT_MODEL_ID};
use collic_model::Model;
use collic_sim::SimModel;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::Arc;

/// Default model: the id of a bundled model (a file path also works).
pub const DEFAULT_MODEL: &str = DEFAULT_MODEL_ID;

/// The models the commands know: the bundled ones, plus the `*.json` files
/// of `$COLLIC_MODELS` and of `dir` (`--models DIR`), which add to them.
pub fn model_library(dir: Option<&Path>) -> Result<ModelLibrary> {
    let mut lib = ModelLibrary::bundled();
    let env = std::env::var_os("COLLIC_MODELS").map(PathBuf::from);
    for d in env.iter().map(PathBuf::as_path).chain(dir) {
        let skipped = lib
            .add_dir(d)
            .with_context(|| format!("models folder {} (--models / COLLIC_MODELS)", d.display()))?;
        for (file, why) in skipped {
            eprintln!(
                "warning: models folder {}: skipped {file}: {why}",
                d.display()
            );
        }
    }
    Ok(lib)
}

/// `--model`: a model id of [`model_library`] or a model file; returns the
/// library (with the file added under its stem) and the id.
pub fn resolve_model(spec: &Path) -> Result<(ModelLibrary, String)> {
    let mut lib = model_library(None)?;
    let text = spec.to_string_lossy().to_string();
    if lib.source(&text).is_some() {
        return Ok((lib, text));
    }
    if spec.is_file() {
        let id = lib
            .add_file(spec)
            .with_context(|| format!("--model {}", spec.display()))?;
        return Ok((lib, id));
    }
    bail!(
        "--model {}: neither a model id ({}) nor a model file",
        spec.display(),
        lib.ids().join(", ")
    )
}

/// Load and compile a model (`--model`: id or file).
pub fn load_model(spec: &Path) -> Result<(Model, SimModel)> {
    let (lib, id) = resolve_model(spec)?;
    let m = lib
        .load(&id)
        .with_context(|| format!("--model {}", spec.display()))?;
    let s = SimModel::new(&m).with_context(|| format!("--model {}: compiling", spec.display()))?;
    Ok((m, s))
}

/// The compiled and settled model (`--model`: id or file, Stim_init with
/// co-contraction floor `min_stim`), and the [`Models`] it came from.
pub fn prepare_model(spec: &Path, min_stim: f64) -> Result<(Models, Arc<PreparedModel>, String)> {
    let (lib, id) = resolve_model(spec)?;
    let models = Models::new(lib);
    let pm = models
        .prepare(Some(&id), min_stim)
        .map_err(|e| anyhow::anyhow!("--model {}: {}", spec.display(), e.reason))?;
    Ok((models, pm, id))
}

/// `--scenario`: a built-in name (`nbdl-frontal:run=1636` or with `params`),
/// a `.json` / `.toml` scenario file or an NBDL-format `.csv` run; `params`
/// may set `duration` for files. `model`, the model a calibration fits on,
/// makes an `nbdl-frontal:` spec without `tilt` start at the run's
/// estimated inclination (`collic_control::nbdl::from_spec`).
pub fn scenario_spec(
    spec: &str,
    params: &BTreeMap<String, f64>,
    model: Option<&SimModel>,
) -> Result<ScenarioSpec> {
    let name = spec.split(':').next().unwrap_or(spec);
    // `nbdl-frontal:set=8g,run=N` / `file=PATH` (text options): the run file's own scenario.
    if let Some(rest) = spec.strip_prefix("nbdl-frontal:") {
        if !rest.trim().is_empty() {
            let mut sc = collic_control::nbdl::from_spec(rest, model)
                .with_context(|| format!("--scenario `{spec}`"))?;
            if let Some(d) = params.get("duration") {
                sc.duration = *d;
                sc.prepare()?;
            }
            return Ok(ScenarioSpec::Loaded(Box::new(sc)));
        }
    }
    if BUILTINS.contains(&name) {
        let mut text = spec.to_string();
        if !params.is_empty() {
            let kv: Vec<String> = params.iter().map(|(k, v)| format!("{k}={v}")).collect();
            text = format!(
                "{text}{}{}",
                if spec.contains(':') { "," } else { ":" },
                kv.join(",")
            );
        }
        return Ok(ScenarioSpec::Builtin(text));
    }
    let path = Path::new(spec);
    let ext = path
        .extension()
        .and_then(|e| e.to_str())
        .map(str::to_ascii_lowercase);
    let mut sc = match ext.as_deref() {
        Some("json") | Some("toml") => Scenario::load(path)?,
        Some("csv") => collic_control::nbdl::from_file(path, model)?,
        _ => bail!(
            "`{spec}`: not a built-in scenario ({}) nor a .json, .toml or .csv scenario file",
            BUILTINS.join(", ")
        ),
    };
    let specs = [ParamSpec::new(
        "duration",
        "s",
        sc.duration,
        1e-3,
        600.0,
        "simulated time",
    )];
    let p = Params::resolve(&sc.name, &specs, params)?;
    if params.contains_key("duration") {
        sc.duration = p.get("duration");
        if let Some(w) = &mut sc.window {
            w.end = w.end.min(sc.duration);
            if w.start >= w.end {
                sc.window = None;
            }
        }
        sc.prepare()?;
    }
    Ok(ScenarioSpec::Loaded(Box::new(sc)))
}

/// The scenario of [`scenario_spec`].
pub fn load_scenario(spec: &str, params: &BTreeMap<String, f64>) -> Result<Scenario> {
    scenario_spec(spec, params, None)?
        .resolve("--scenario", None)
        .map_err(|e| anyhow::anyhow!("{}", e.reason))
}

/// Read a CSV into header and rows, with field-naming errors.
pub fn read_csv(path: &Path) -> Result<(Vec<String>, Vec<Vec<f64>>)> {
    let text =
        std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
    let mut lines = text.lines().filter(|l| !l.trim().is_empty());
    let header: Vec<String> = lines
        .next()
        .with_context(|| format!("{}: empty file", path.display()))?
        .split(',')
        .map(|s| s.trim().to_string())
        .collect();
    let mut rows = vec![];
    for (i, l) in lines.enumerate() {
        let mut row = vec![];
        for (j, f) in l.split(',').enumerate() {
            let v: f64 = f.trim().parse().map_err(|_| {
                anyhow::anyhow!(
                    "{} line {}, column `{}`: `{}` is not a number",
                    path.display(),
                    i + 2,
                    header.get(j).map(String::as_str).unwrap_or("?"),
                    f.trim()
                )
            })?;
            row.push(v);
        }
        if row.len() != header.len() {
            bail!(
                "{} line {}: {} values, the header has {}",
                path.display(),
                i + 2,
                row.len(),
                header.len()
            );
        }
        rows.push(row);
    }
    Ok((header, rows))
}

/// `Stim_init` of a compiled model: [`collic_sim::statics::settle`] without
/// the check run.
pub fn stim_init(model: &SimModel) -> Result<Vec<f64>> {
    let s = collic_sim::statics::settle(
        model,
        &collic_sim::statics::SettleOptions {
            check_duration: 0.0,
            ..collic_sim::statics::SettleOptions::default()
        },
    )
    .context("settling (Stim_init)")?;
    Ok(s.stim_init)
}
