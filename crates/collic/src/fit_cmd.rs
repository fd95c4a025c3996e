//! `collic calibrate`, `collic synth` and `collic rate iso18571`.
//! `calibrate` turns its flags into a [`CalibrationRequest`] (trace files
//! read into memory) and builds the problem with
//! [`CalibrationRequest::problem`], exactly as the service does with a JSON
//! body.
//!
//! Exit codes: 0 success; 1 `rate` with failed cases; errors are returned
//! as `anyhow::Error` (the binary prints them and exits with 2).

use crate::inputs::{prepare_model, resolve_model, scenario_spec, DEFAULT_MODEL};
use anyhow::{bail, Context, Result};
use collic_control::ControllerKind;
use collic_fit::calibrate::{
    synthesise, CalibrationOptions, Fit, Problem, SynthOptions, DEFAULT_SEARCH_DT,
};
use collic_fit::optim::Progress;
use collic_fit::rating::iso18571::run_cases;
use collic_fit::request::{
    CalibrationRequest, Models, ObjectiveSpec, OptimiserSettings, RequestLimits, Scenarios,
    TraceSpec, WindowSpec,
};
use indicatif::{ProgressBar, ProgressStyle};
use std::collections::BTreeMap;
use std::io::IsTerminal;
use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::sync::atomic::AtomicBool;

/// `collic calibrate`: fit a controller's parameters to measured traces.
#[derive(clap::Args, Debug, Clone)]
pub struct CalibrateArgs {
    /// Scenario: a built-in name with optional parameters
    /// (`nbdl-frontal:set=15g,run=1636`) or a scenario JSON file. Give one for all
    /// traces, or one per trace (multi-trace objective); without traces,
    /// one case per scenario compared with the scenario's own references.
    #[arg(long, required = true)]
    pub scenario: Vec<String>,
    /// Controller name (`pd`, `reflex`, `vcr-ccr`, ...).
    #[arg(long)]
    pub controller: String,
    /// Trace CSV (units in the column names); repeat for several experiments.
    #[arg(long)]
    pub trace: Vec<PathBuf>,
    /// Weight of each trace (comma separated, one per trace; default 1).
    #[arg(long)]
    pub trace_weights: Option<String>,
    /// Objective: `mse`, `iso18571` or `cora` (rating objectives cost 1 - rating).
    #[arg(long, default_value = "mse")]
    pub objective: String,
    /// Evaluation window `start,end[,step]` in s (default: the scenario's).
    #[arg(long)]
    pub window: Option<String>,
    /// Channels to compare, `name[=weight],...` (trace column or scenario
    /// channel names), or `all`. Default: the scenario's primary (first)
    /// channel when the trace has it; with scenario references, all of them.
    #[arg(long)]
    pub channels: Option<String>,
    /// Free parameters, comma separated (default: the controller's shared ones).
    #[arg(long)]
    pub free: Option<String>,
    /// Bounds overrides `name=lo:hi` (repeatable; default: the schema's).
    #[arg(long)]
    pub bounds: Vec<String>,
    /// Fixed parameter values `name=value` (repeatable).
    #[arg(long = "set")]
    pub set: Vec<String>,
    /// Seed of the particle swarm.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Particles per generation (default 20).
    #[arg(long)]
    pub swarm: Option<usize>,
    /// Largest number of PSO generations (default 25 for least squares,
    /// 45 for the reflex, 100 otherwise).
    #[arg(long)]
    pub generations: Option<usize>,
    /// PSO evaluation budget (default 100000).
    #[arg(long)]
    pub max_evaluations: Option<usize>,
    /// Stop the PSO after this many generations without relative improvement
    /// above `--tolerance` (0: never; default 5 for least squares, 12 for
    /// the reflex, 6 otherwise).
    #[arg(long)]
    pub stall: Option<usize>,
    /// Relative improvement below which a PSO generation counts as stalled (default 1e-3).
    #[arg(long)]
    pub tolerance: Option<f64>,
    /// Largest number of fine-step refinement iterations (0: none;
    /// default 15 with least squares, 30 otherwise).
    #[arg(long)]
    pub refine_iterations: Option<usize>,
    /// RK4 step of the refinement and the reported cost (s); default: the
    /// scenario's (0.5 ms).
    #[arg(long)]
    pub dt: Option<f64>,
    /// RK4 step of the PSO runs (s).
    #[arg(long, default_value_t = DEFAULT_SEARCH_DT)]
    pub search_dt: f64,
    /// Model file.
    #[arg(long, default_value = DEFAULT_MODEL)]
    pub model: PathBuf,
    /// Co-contraction floor of Stim_init.
    #[arg(long, default_value_t = 0.0)]
    pub min_stim: f64,
    /// Output fit JSON.
    #[arg(short = 'o', long)]
    pub output: PathBuf,
    /// Folder for SVG plots (fit, convergence, swarm spread).
    #[arg(long)]
    pub plot: Option<PathBuf>,
    /// No progress output.
    #[arg(long)]
    pub quiet: bool,
    /// Write a checkpoint (CBOR, `collic-checkpoint/1`) to this file after
    /// every swarm generation and when the swarm ends.
    #[arg(long)]
    pub checkpoint: Option<PathBuf>,
    /// Resume from the `--checkpoint` file when it exists (it must be of the
    /// same problem, options and seed; the result is the uninterrupted one).
    #[arg(long, requires = "checkpoint")]
    pub resume: bool,
    /// Warm-start the swarm from this JSON file: `{"points": [{"k_p": 0.4,
    /// ...}], "spread": {"k_p": 0.05}, "samples": 10}` (e.g. an earlier fit of
    /// the same subject).
    #[arg(long)]
    pub warm_start: Option<PathBuf>,
    /// A warm start given in code (the service's resolved `warm_start`).
    #[arg(skip)]
    pub warm_start_inline: Option<collic_fit::calibrate::WarmStart>,
}

/// Checkpoints into a file (written to a temporary file, then renamed).
struct FileSink(PathBuf);

impl collic_fit::checkpoint::CheckpointSink for FileSink {
    fn save(&self, stage: &str, _evaluations: usize, bytes: &[u8]) {
        let tmp = self.0.with_extension("tmp");
        let done = std::fs::write(&tmp, bytes).and_then(|()| std::fs::rename(&tmp, &self.0));
        if let Err(e) = done {
            eprintln!(
                "checkpoint ({stage}) not written to {}: {e}",
                self.0.display()
            );
        }
    }
}

/// `collic synth`: synthesise a trace from a scenario, a controller and parameters.
#[derive(clap::Args, Debug, Clone)]
pub struct SynthArgs {
    /// Scenario (built-in name with optional `:k=v,...`, or JSON file).
    #[arg(long)]
    pub scenario: String,
    /// Controller name.
    #[arg(long)]
    pub controller: String,
    /// Controller parameters `name=value` (repeatable; others default).
    #[arg(long = "set")]
    pub set: Vec<String>,
    /// Gaussian noise std, in each column's unit.
    #[arg(long, default_value_t = 0.0)]
    pub noise_std: f64,
    /// Noise seed.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Sampling interval of the trace (s).
    #[arg(long, default_value_t = 1e-3)]
    pub sample_dt: f64,
    /// RK4 step (s); default: the scenario's (0.5 ms).
    #[arg(long)]
    pub dt: Option<f64>,
    /// Unit of length columns (m, cm, mm).
    #[arg(long, default_value = "mm")]
    pub length_unit: String,
    /// Unit of angle columns (deg, rad).
    #[arg(long, default_value = "deg")]
    pub angle_unit: String,
    /// Model file.
    #[arg(long, default_value = DEFAULT_MODEL)]
    pub model: PathBuf,
    /// Co-contraction floor of Stim_init.
    #[arg(long, default_value_t = 0.0)]
    pub min_stim: f64,
    /// Output trace CSV.
    #[arg(short = 'o', long)]
    pub output: PathBuf,
}

/// Metrics `collic rate` can check against reference vectors.
#[derive(clap::ValueEnum, Debug, Clone, Copy, PartialEq, Eq)]
pub enum RateMetric {
    /// ISO/TS 18571.
    Iso18571,
}

/// `collic rate iso18571 --cases FILE`: run a reference-vector file.
#[derive(clap::Args, Debug, Clone)]
pub struct RateArgs {
    /// Which rating.
    #[arg(value_enum)]
    pub metric: RateMetric,
    /// Reference-vector file (format of shared/reference/iso18571/cases.json).
    #[arg(long)]
    pub cases: PathBuf,
}

/// Run `rate`: one line per case with its largest deviation, then
/// `N passed, M failed`; exit code 1 when any case failed.
pub fn run_rate(args: RateArgs) -> Result<ExitCode> {
    match args.metric {
        RateMetric::Iso18571 => {
            let report = run_cases(&args.cases)?;
            println!("{report}");
            Ok(if report.all_passed() {
                ExitCode::SUCCESS
            } else {
                ExitCode::from(1)
            })
        }
    }
}

/// Parse one `name=value` (a finite value; errors name `what` and the item).
pub fn parse_assignment(s: &str, what: &str) -> Result<(String, f64)> {
    collic_control::request::parse_assignment(s)
        .map(|(k, x)| (k.to_string(), x))
        .map_err(|e| anyhow::anyhow!("{what} {e}"))
}

/// The request field's flag, for error messages.
fn flag_of(field: &str) -> &'static str {
    let head = field.split('/').next().unwrap_or(field);
    match (head, field) {
        (_, "optimiser/swarm_size") => "--swarm",
        (_, "optimiser/generations") => "--generations",
        (_, "optimiser/dt") => "--dt",
        (_, "optimiser/search_dt") => "--search-dt",
        (_, "optimiser/tolerance") => "--tolerance",
        ("window", _) => "--window",
        ("channels", _) | ("weights", _) => "--channels",
        ("bounds", _) => "--bounds",
        ("fixed", _) => "--set",
        ("free", _) => "--free",
        ("scenario", _) => "--scenario",
        ("controller", _) => "--controller",
        ("objective", _) => "--objective",
        ("model", _) => "--model",
        ("min_stim", _) => "--min-stim",
        ("trace", _) | ("traces", _) => "--trace",
        _ => "--swarm/--generations",
    }
}

/// Parse `start,end[,step]` (s).
pub fn parse_window(s: &str) -> Result<WindowSpec> {
    let v: Vec<f64> = s
        .split(',')
        .map(|x| x.trim().parse::<f64>())
        .collect::<Result<_, _>>()
        .with_context(|| format!("--window `{s}`: expected start,end[,step] in s"))?;
    match v.as_slice() {
        [a, b] => Ok(WindowSpec {
            start_s: *a,
            end_s: *b,
            step_s: None,
        }),
        [a, b, c] => Ok(WindowSpec {
            start_s: *a,
            end_s: *b,
            step_s: Some(*c),
        }),
        _ => bail!("--window `{s}`: expected start,end[,step] in s"),
    }
}

fn parse_list(s: &str) -> Vec<String> {
    s.split(',')
        .map(|x| x.trim().to_string())
        .filter(|x| !x.is_empty())
        .collect()
}

/// The calibration request of the flags, the trace files' bytes (read
/// here, in flag order) and the models (`--model` added when it is a file).
pub fn request_of(args: &CalibrateArgs) -> Result<(CalibrationRequest, Vec<Vec<u8>>, Models)> {
    let (library, model_id) = resolve_model(&args.model)?;
    // An NBDL run without `tilt` starts at its estimated inclination, which
    // needs the model's initial head-T1 vector.
    let run_file =
        |s: &str| s.starts_with("nbdl-frontal:") || s.to_ascii_lowercase().ends_with(".csv");
    let sim = if args.scenario.iter().any(|s| run_file(s)) {
        let m = library
            .load(&model_id)
            .with_context(|| format!("--model {}", args.model.display()))?;
        Some(
            collic_sim::SimModel::new(&m)
                .with_context(|| format!("--model {}: compiling", args.model.display()))?,
        )
    } else {
        None
    };
    let scenario = args
        .scenario
        .iter()
        .map(|s| {
            scenario_spec(s, &BTreeMap::new(), sim.as_ref())
                .with_context(|| format!("--scenario {s}"))
        })
        .collect::<Result<Vec<_>>>()?;
    let (channels, weights) = match &args.channels {
        None => (None, None),
        Some(s) => {
            let mut names = vec![];
            let mut weights = vec![];
            for x in s.split(',').filter(|x| !x.trim().is_empty()) {
                match x.split_once('=') {
                    Some(_) => {
                        let (k, v) = parse_assignment(x, "--channels")?;
                        names.push(k);
                        weights.push(v);
                    }
                    None => {
                        names.push(x.trim().to_string());
                        weights.push(1.0);
                    }
                }
            }
            (Some(names), Some(weights))
        }
    };
    let trace_weights: Option<Vec<f64>> = match &args.trace_weights {
        None => None,
        Some(s) => {
            let w: Vec<f64> = s
                .split(',')
                .map(|x| x.trim().parse::<f64>())
                .collect::<Result<_, _>>()
                .with_context(|| format!("--trace-weights `{s}`"))?;
            if w.len() != args.trace.len() {
                bail!(
                    "--trace-weights: {} weights for {} traces",
                    w.len(),
                    args.trace.len()
                );
            }
            Some(w)
        }
    };
    let mut traces = vec![];
    let mut bytes = vec![];
    for (k, path) in args.trace.iter().enumerate() {
        bytes.push(
            std::fs::read(path)
                .with_context(|| format!("--trace {}: cannot read", path.display()))?,
        );
        traces.push(TraceSpec {
            name: Some(path.display().to_string()),
            weight: trace_weights.as_ref().map(|w| w[k]),
            ..TraceSpec::default()
        });
    }
    let mut bounds = BTreeMap::new();
    for b in &args.bounds {
        let bad = || format!("--bounds `{b}`: expected name=lo:hi");
        let (k, v) = b.split_once('=').with_context(bad)?;
        let (lo, hi) = v.split_once(':').with_context(bad)?;
        let lo: f64 = lo.trim().parse().with_context(bad)?;
        let hi: f64 = hi.trim().parse().with_context(bad)?;
        bounds.insert(k.trim().to_string(), [lo, hi]);
    }
    let mut fixed = BTreeMap::new();
    for s in &args.set {
        let (k, v) = parse_assignment(s, "--set")?;
        fixed.insert(k, v);
    }
    let default_settings = OptimiserSettings::default();
    let request = CalibrationRequest {
        subject: None,
        controller: args.controller.clone(),
        scenario: Scenarios(scenario),
        model: Some(model_id),
        objective: ObjectiveSpec::Name(args.objective.clone()),
        window: args.window.as_deref().map(parse_window).transpose()?,
        channels,
        weights,
        free: args.free.as_deref().map(parse_list),
        bounds,
        fixed,
        optimiser: OptimiserSettings {
            swarm_size: args.swarm.unwrap_or(default_settings.swarm_size),
            generations: args.generations,
            max_evaluations: args
                .max_evaluations
                .unwrap_or(default_settings.max_evaluations),
            stall: args.stall,
            tolerance: args.tolerance.unwrap_or(default_settings.tolerance),
            refine: true,
            refine_iterations: args.refine_iterations,
            dt: args.dt,
            search_dt: args.search_dt,
        },
        seed: args.seed,
        min_stim: args.min_stim,
        trace: None,
        traces,
        warm_start: match (&args.warm_start_inline, &args.warm_start) {
            (Some(w), _) => Some(w.clone()),
            (None, Some(path)) => {
                let text = std::fs::read_to_string(path)
                    .with_context(|| format!("--warm-start {}", path.display()))?;
                Some(serde_json::from_str(&text).with_context(|| {
                    format!("--warm-start {}: not a warm start", path.display())
                })?)
            }
            (None, None) => None,
        },
    };
    Ok((request, bytes, Models::new(library)))
}

/// Build the calibration problem and options from the arguments (through
/// the request, as the service does).
pub fn build_problem(args: &CalibrateArgs) -> Result<(Problem, CalibrationOptions)> {
    let (request, bytes, models) = request_of(args)?;
    let refs: Vec<Option<&[u8]>> = bytes.iter().map(|b| Some(b.as_slice())).collect();
    let p = request
        .problem(&refs, &models, &RequestLimits::default())
        .map_err(|e| {
            let lines: Vec<String> =
                e.0.iter()
                    .map(|f| format!("{} ({}): {}", flag_of(&f.field), f.field, f.reason))
                    .collect();
            anyhow::anyhow!("{}", lines.join("\n"))
        })?;
    Ok((p.problem, p.options))
}

/// Run `calibrate`: build the problem, fit with a progress line on a
/// terminal, write the fit JSON (and SVG plots with `--plot`), print a summary.
pub fn run_calibrate(args: CalibrateArgs) -> Result<ExitCode> {
    let (problem, opts) = build_problem(&args)?;
    // An NBDL run's scenario: its source, inclination and named points.
    if !args.quiet {
        for c in problem
            .objective
            .cases
            .iter()
            .filter(|c| c.scenario.name == "nbdl-frontal")
        {
            eprintln!("{}: {}", c.name, c.scenario.description);
        }
    }
    // An inclined NBDL start (`nbdl-frontal:...,tilt=DEG`) is held by the
    // stimulation settled for it: `CalibrationRequest::problem` applies it.
    let names: Vec<String> = problem.free.iter().map(|f| f.name.clone()).collect();
    let line = |p: &Progress<'_>| {
        let params: Vec<String> = names
            .iter()
            .zip(p.best_params)
            .map(|(n, v)| format!("{n}={v:.4}"))
            .collect();
        format!(
            "{:>5} sims | best {:.5e} | {}",
            p.evaluations,
            p.best_cost,
            params.join(" ")
        )
    };
    // A progress bar on a terminal; one plain line per report otherwise
    // (logs, pipes); nothing with --quiet.
    let tty = std::io::stderr().is_terminal();
    let bar = (!args.quiet && tty).then(|| {
        let b = ProgressBar::new(opts.pso.max_generations as u64);
        let style = ProgressStyle::with_template(
            "{spinner} {prefix:>6} [{bar:24}] {pos:>3}/{len:3} {msg} [{elapsed}]",
        )
        .map(|s| s.progress_chars("=> "))
        .unwrap_or_else(|_| ProgressStyle::default_bar());
        b.set_style(style);
        b.set_prefix("pso");
        b.enable_steady_tick(std::time::Duration::from_millis(200));
        b
    });
    let report = |p: &Progress<'_>| match &bar {
        Some(b) => {
            if b.prefix() != p.phase {
                b.set_prefix(p.phase.to_string());
                let len = match p.phase {
                    "pso" => opts.pso.max_generations,
                    "refine" => opts.refine.max_iterations,
                    _ => opts.starts.max(opts.fine_starts).max(1),
                };
                b.set_length(len as u64);
            }
            b.set_position(p.generation as u64);
            b.set_message(line(p));
        }
        None => eprintln!(
            "{} {} | {} | {:.1} s",
            p.phase,
            p.generation,
            line(p),
            p.elapsed_s
        ),
    };
    let cancel = AtomicBool::new(false);
    let cp = match &args.checkpoint {
        None => None,
        Some(path) => {
            let resume = if args.resume && path.exists() {
                let bytes = std::fs::read(path)
                    .with_context(|| format!("reading checkpoint {}", path.display()))?;
                let c = collic_fit::checkpoint::Checkpoint::from_bytes(&bytes)
                    .with_context(|| format!("checkpoint {}", path.display()))?;
                if !args.quiet {
                    eprintln!(
                        "resuming from {} (stage {}, generation {}, {} evaluations)",
                        path.display(),
                        c.stage.name(),
                        c.generation,
                        c.total_evaluations()
                    );
                }
                Some(c)
            } else {
                None
            };
            Some(collic_fit::checkpoint::Checkpointing {
                resume,
                sink: Some(std::sync::Arc::new(FileSink(path.clone()))),
            })
        }
    };
    let fit = collic_fit::calibrate::calibrate_checkpointed(
        &problem,
        &opts,
        Some(&cancel),
        if args.quiet { None } else { Some(&report) },
        cp.as_ref(),
    )?;
    if let Some(b) = &bar {
        b.finish_and_clear();
    }
    write_fit(&fit, &args.output)?;
    if let Some(dir) = &args.plot {
        crate::fit_plot::write_plots(&problem, &fit, dir)?;
    }
    if !args.quiet {
        println!("{}", fit.summary());
    }
    Ok(ExitCode::SUCCESS)
}

/// Write a fit as pretty JSON.
pub fn write_fit(fit: &Fit, path: &Path) -> Result<()> {
    if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    }
    let text = serde_json::to_string_pretty(fit).context("serialising the fit")?;
    std::fs::write(path, text).with_context(|| format!("writing {}", path.display()))
}

/// Run `synth`: simulate and write a trace CSV.
pub fn run_synth(args: SynthArgs) -> Result<ExitCode> {
    let kind: ControllerKind = args.controller.parse()?;
    let sc = scenario_spec(&args.scenario, &BTreeMap::new(), None)?
        .resolve("--scenario", None)
        .map_err(|e| anyhow::anyhow!("--scenario {}: {}", args.scenario, e.reason))?;
    let mut params = BTreeMap::new();
    for s in &args.set {
        let (k, v) = parse_assignment(s, "--set")?;
        params.insert(k, v);
    }
    let (_models, pm, _) = prepare_model(&args.model, args.min_stim)?;
    let (sm, stim_init) = (&pm.model, &pm.stim_init);
    let sim = args.dt.map(|dt| collic_sim::SimOptions {
        dt,
        ..sc.sim_options()
    });
    let trace = synthesise(
        sm,
        stim_init,
        kind,
        &params,
        &sc,
        &SynthOptions {
            dt: args.sample_dt,
            length_unit: args.length_unit.clone(),
            angle_unit: args.angle_unit.clone(),
            noise_std: args.noise_std,
            seed: args.seed,
            sim,
        },
    )?;
    trace.save(&args.output)?;
    Ok(ExitCode::SUCCESS)
}

#[cfg(test)]
#[path = "fit_cmd_tests.rs"]
mod tests;
