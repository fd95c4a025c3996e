//! `collic validate nbdl DIR...`: fit every NBDL-format run file of the
//! given folders per controller and compare each fit with the run's
//! population baseline (the mean of the other runs of its folder);
//! `collic validate nbdl-passive DIR...`: fit the population passive
//! properties of the `nbdl` model variant jointly over the runs.
//!
//! # Validation (`nbdl`)
//!
//! Every `*.csv` of every folder is parsed as a run file
//! ([`collic_control::nbdl`]); a file that does not parse is reported with
//! its file, line and column and skipped (exit code 1 at the end). Each run
//! is fitted with each controller by the calibration pipeline of `collic
//! calibrate` (objective `1 - ISO/TS 18571`, mean over head rotation and
//! head x/z relative to T1, 0-250 ms every 1 ms), one fit per run. The
//! baseline of a run is the mean of the *other* runs of the same folder,
//! rated with the same channels, grid and metric; a run alone in its
//! folder has none (printed as such, `null` in the report, and counted
//! apart in the closing line). Printed per run and
//! controller: ISO total and per channel, CORA, the parameters (a `*` marks
//! a value at a bound, followed by why it is there: one simulation with the
//! parameter 1 % of its bound width inside reads `held` when it costs more
//! than 1 % of the fit's cost, `flat` within that, `lower-inside` when it
//! is better; see [`BoundReading`]), simulations, wall time and the baseline;
//! then per folder and controller the means (per channel too, and the
//! at-bound readings), and the closing line
//! `N runs: ISO mean X, mean-of-others Y, beats baseline on K of N, P of Q
//! parameters at a bound` (one fit per run: with several controllers, each
//! run's best by ISO).
//!
//! # Passive properties (`nbdl-passive`)
//!
//! The design values of the impact variant ([`NbdlPassive`]) are fitted
//! once for the population, jointly over all runs, by block-coordinate
//! descent on `J(theta, c_1..c_N) = mean_i J_i(theta, c_i)` (`theta` the
//! passive properties, shared; `c_i` the controller parameters of run `i`):
//!
//! 1. controller step: with `theta` fixed, fit each run's controller
//!    (the same calibration as `collic validate nbdl`);
//! 2. passive step: with every `c_i` fixed, minimise the mean cost over
//!    `theta` (seeded PSO in the passive bounds, then Nelder-Mead from the
//!    best; the incumbent is kept unless beaten);
//!
//! repeated `--rounds` times. The passive step never sees a per-run degree
//! of freedom and the controller step never changes the passive model, so
//! subject-to-subject differences can only go into the controllers, which
//! is what per-subject sets and their clusters are meant to describe. The
//! variant is written with its provenance (runs, objective, seed, command,
//! costs per round).

use crate::fit_cmd::{build_problem, CalibrateArgs};
use anyhow::{bail, Context, Result};
use collic_control::nbdl::{self, HeadPoint, NbdlOptions, RunFile, T1Point};
use collic_control::{ControllerKind, Scenario};
use collic_fit::calibrate::{calibrate, Fidelity, Fit, Problem};
use collic_fit::objective::{Metric, Target, TargetScore};
use collic_fit::optim::{nelder_mead, pso, BatchCost, Bounds, PsoOptions, SwarmSize};
use collic_fit::quality::{bound_probe_point, BoundReading};
use collic_model::variants::{nbdl_with, NbdlPassive};
use collic_model::Model;
use collic_sim::statics::{settle, SettleOptions};
use collic_sim::SimModel;
use serde::Serialize;
use serde_json::json;
use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::time::Instant;

/// Default model of the NBDL validation: the population variant.
pub const DEFAULT_NBDL_MODEL: &str = "hyoid-1.2-nbdl";

/// `collic validate ...`.
#[derive(clap::Subcommand, Debug)]
pub enum ValidateCmd {
    /// Fit every NBDL run file of the folders per controller and compare
    /// with the mean of the other runs of its folder.
    Nbdl(NbdlArgs),
    /// Fit the population passive properties (the `nbdl` model variant)
    /// jointly over the run files of the folders.
    NbdlPassive(PassiveArgs),
}

/// Calibration settings shared by both commands.
#[derive(clap::Args, Debug, Clone)]
pub struct FitSettings {
    /// Seed of every particle swarm.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Particles per generation of the controller fits.
    #[arg(long, default_value_t = 20)]
    pub swarm: usize,
    /// Largest number of PSO generations of the controller fits.
    #[arg(long, default_value_t = 100)]
    pub generations: usize,
    /// RK4 step of the swarm and the local searches (s).
    #[arg(long, default_value_t = 1e-3)]
    pub search_dt: f64,
    /// Largest number of fine-step refinement iterations.
    #[arg(long, default_value_t = 30)]
    pub refine_iterations: usize,
    /// Model head point compared with the measured head: `cg` (head
    /// centre of gravity) or `ao` (between the ear canals).
    #[arg(long, default_value = "cg")]
    pub head: String,
    /// Model T1 point compared with (and driven along) the measured T1:
    /// `ao` (T1 anatomical origin) or `joint` (C7-T1 joint centre).
    #[arg(long, default_value = "ao")]
    pub t1: String,
    /// Only these run numbers (comma separated; default: every file).
    #[arg(long)]
    pub runs: Option<String>,
    /// Initial inclination of each run (thorax, neck and head about the T1
    /// point, forward positive): `auto` estimates it from the run's own
    /// head-T1 kinematics (`collic_control::nbdl::estimate_tilt`), except
    /// that a run whose head x or z displacement fails its accelerometer
    /// check gets the median estimate of its folder's other runs (its own
    /// when no other run passes); a number is degrees for every run.
    #[arg(long, default_value = "auto")]
    pub tilt: String,
}

/// `--tilt`: estimated per run, or fixed (rad).
#[derive(Debug, Clone, Copy, PartialEq)]
enum Tilt {
    Auto,
    Fixed(f64),
}

fn parse_tilt(s: &str) -> Result<Tilt> {
    if s == "auto" {
        return Ok(Tilt::Auto);
    }
    let d: f64 = s
        .parse()
        .ok()
        .filter(|x: &f64| x.is_finite() && x.abs() <= 45.0)
        .with_context(|| format!("--tilt `{s}`: expected auto or degrees within -45..45"))?;
    Ok(Tilt::Fixed(d.to_radians()))
}

/// `collic validate nbdl DIR... [--controller pd,reflex,vcr-ccr] [--model M] [-o report.json] [--plot DIR]`.
#[derive(clap::Args, Debug)]
pub struct NbdlArgs {
    /// Folders of NBDL-format run files (every `*.csv` is a run).
    #[arg(required = true)]
    pub dirs: Vec<PathBuf>,
    /// Controllers, comma separated.
    #[arg(long, default_value = "pd")]
    pub controller: String,
    /// Model file.
    #[arg(long, default_value = DEFAULT_NBDL_MODEL)]
    pub model: PathBuf,
    /// Write the report as JSON here.
    #[arg(short = 'o', long)]
    pub output: Option<PathBuf>,
    /// Write one SVG per run (measured, fitted per controller, baseline) here.
    #[arg(long)]
    pub plot: Option<PathBuf>,
    /// Also store every fit as a parameter set (subject `nbdl-<run>`, with
    /// its ratings, verdict and provenance) in this database (a SQLite
    /// path or a `sqlite:`/`postgres:` URL), for `collic cluster --db`.
    #[arg(long)]
    pub db: Option<String>,
    /// Independent fits per run and controller, seeded `--seed`,
    /// `seed + 1`, ...: the lowest cost is kept, and the report lists every
    /// seed's cost, ISO and at-bound parameters (a many-seed check that a
    /// fit on a bound is the landscape's, not the swarm's).
    #[arg(long, default_value_t = 1, value_parser = clap::value_parser!(u64).range(1..=64))]
    pub seeds: u64,
    /// Calibration settings.
    #[command(flatten)]
    pub fit: FitSettings,
}

/// `collic validate nbdl-passive DIR... -o MODEL`.
#[derive(clap::Args, Debug)]
pub struct PassiveArgs {
    /// Folders of NBDL-format run files (every `*.csv` is a run).
    #[arg(required = true)]
    pub dirs: Vec<PathBuf>,
    /// Base model the variant derives from (via the impact variant).
    #[arg(long, default_value = "models/hyoid-1.2.json")]
    pub base: PathBuf,
    /// Controller of the per-run fits of the alternation.
    #[arg(long, default_value = "pd")]
    pub controller: String,
    /// Rounds of (controller step, passive step).
    #[arg(long, default_value_t = 2)]
    pub rounds: usize,
    /// Particles per generation of the passive swarm.
    #[arg(long, default_value_t = 14)]
    pub passive_swarm: usize,
    /// Largest number of generations of the passive swarm.
    #[arg(long, default_value_t = 20)]
    pub passive_generations: usize,
    /// Nelder-Mead iterations after the passive swarm.
    #[arg(long, default_value_t = 30)]
    pub passive_iterations: usize,
    /// Free passive parameters, comma separated (default: all of
    /// lower_onset, lower_moment_nm, lower_scale_rad, upper_onset,
    /// upper_moment_nm, upper_scale_rad, damping_s); the others keep the
    /// start values.
    #[arg(long)]
    pub free: Option<String>,
    /// Start values `name=value,...` (default: the impact variant's design values).
    #[arg(long)]
    pub start: Option<String>,
    /// Output model file of the variant.
    #[arg(short = 'o', long)]
    pub output: PathBuf,
    /// Write the fit's history (per round: costs, values) as JSON here.
    #[arg(long)]
    pub report: Option<PathBuf>,
    /// Calibration settings of the controller steps.
    #[command(flatten)]
    pub fit: FitSettings,
}

/// Run a `validate` subcommand.
pub fn run(cmd: ValidateCmd) -> Result<ExitCode> {
    match cmd {
        ValidateCmd::Nbdl(a) => run_nbdl(a),
        ValidateCmd::NbdlPassive(a) => run_passive(a),
    }
}

/// One run file of a folder, parsed.
struct Run {
    folder: String,
    path: PathBuf,
    label: String,
    scenario: Scenario,
    /// Initial inclination (rad).
    tilt: f64,
    /// Where [`Run::tilt`] comes from (see [`TiltSource`]).
    tilt_source: TiltSource,
    /// The run file's own accelerometer check of its head channels.
    checks: Vec<nbdl::ChannelCheck>,
}

/// Where a run's initial inclination comes from.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
#[serde(rename_all = "kebab-case")]
enum TiltSource {
    /// `--tilt DEG`.
    Fixed,
    /// `nbdl::estimate_tilt` on the run's own head-T1 displacements.
    Estimate,
    /// The median estimate of the folder's other runs: the run's head x or
    /// z displacement fails its accelerometer check, and
    /// `nbdl::estimate_tilt` reads exactly those displacements.
    FolderMedian,
}

fn point_options(fit: &FitSettings) -> Result<NbdlOptions> {
    Ok(NbdlOptions {
        head: HeadPoint::parse(&fit.head).context("--head")?,
        t1: T1Point::parse(&fit.t1).context("--t1")?,
        ..NbdlOptions::default()
    })
}

fn run_filter(fit: &FitSettings) -> Result<Option<Vec<u32>>> {
    fit.runs
        .as_deref()
        .map(|s| {
            s.split(',')
                .filter(|x| !x.trim().is_empty())
                .map(|x| {
                    x.trim()
                        .parse::<u32>()
                        .with_context(|| format!("--runs: `{x}` is not a run number"))
                })
                .collect()
        })
        .transpose()
}

/// Whether ISO/TS 18571 (the command's objective) can rate every channel
/// of a run's scenario over its window ([`Target::rating_check`]): a record
/// that ends before the head moves cannot be fitted, and is reported as
/// unreadable rather than fitted to a constant cost.
fn ratable(s: &Scenario) -> Result<()> {
    let w = s
        .window
        .ok_or_else(|| anyhow::anyhow!("scenario `{}` has no window", s.name))?;
    for c in &s.output.channels {
        Target::from_reference(s, &c.name, &w, 1.0)?.rating_check(Metric::Iso18571)?;
    }
    Ok(())
}

/// Parse every run file of the folders; errors are printed and counted.
fn load_runs(
    dirs: &[PathBuf],
    opts: &NbdlOptions,
    only: Option<&[u32]>,
    tilt: Tilt,
    v0: [f64; 2],
) -> Result<(Vec<Vec<Run>>, usize)> {
    let mut folders = vec![];
    let mut failed = 0;
    for dir in dirs {
        let files = nbdl::run_files(dir)?;
        if files.is_empty() {
            bail!("{}: no run file (*.csv) in the folder", dir.display());
        }
        let folder = dir
            .file_name()
            .map(|s| s.to_string_lossy().into_owned())
            .unwrap_or_else(|| dir.display().to_string());
        // First every file of the folder with its own inclination estimate
        // and check, then the fallback for runs whose displacements fail
        // the check (it needs the other runs' estimates).
        let mut parsed = vec![];
        for path in files {
            let loaded = RunFile::load(&path).and_then(|r| {
                let checks = nbdl::accelerometer_check(&r);
                let (t, source) = match tilt {
                    Tilt::Auto => (nbdl::estimate_tilt(&r, v0)?, TiltSource::Estimate),
                    Tilt::Fixed(t) => (t, TiltSource::Fixed),
                };
                Ok((r, t, source, checks))
            });
            match loaded {
                Ok(x) => parsed.push((path, x)),
                Err(e) => {
                    eprintln!("error: {e}");
                    failed += 1;
                }
            }
        }
        let trusted: Vec<f64> = parsed
            .iter()
            .filter(|(_, (_, _, s, c))| {
                *s == TiltSource::Estimate && nbdl::displacements_trusted(c)
            })
            .map(|(_, (_, t, _, _))| *t)
            .collect();
        let mut runs = vec![];
        for (path, (r, mut t, mut source, checks)) in parsed {
            if source == TiltSource::Estimate {
                // The rule of `nbdl::auto_tilt`, on the estimates above.
                let pick;
                (t, pick) = nbdl::pick_tilt(t, nbdl::displacements_trusted(&checks), &trusted);
                if pick == nbdl::TiltPick::FolderMedian {
                    source = TiltSource::FolderMedian;
                }
            }
            let o = NbdlOptions {
                tilt: t,
                ..opts.clone()
            };
            match nbdl::scenario(&r, &o)
                .map_err(anyhow::Error::from)
                .and_then(|s| {
                    ratable(&s).with_context(|| path.display().to_string())?;
                    Ok(s)
                }) {
                Ok(scenario) => {
                    let label = nbdl::run_number(&path)
                        .map(|r| r.to_string())
                        .unwrap_or_else(|| {
                            path.file_stem()
                                .map(|s| s.to_string_lossy().into_owned())
                                .unwrap_or_default()
                        });
                    runs.push(Run {
                        folder: folder.clone(),
                        path,
                        label,
                        scenario,
                        tilt: t,
                        tilt_source: source,
                        checks,
                    });
                }
                Err(e) => {
                    eprintln!("error: {e:#}");
                    failed += 1;
                }
            }
        }
        // The baseline uses every readable run of the folder; the filter
        // only selects which runs are fitted.
        if let Some(only) = only {
            runs.iter_mut().for_each(|r| {
                if !only.iter().any(|n| n.to_string() == r.label) {
                    r.label.insert(0, '-');
                }
            });
        }
        folders.push(runs);
    }
    Ok((folders, failed))
}

fn selected(r: &Run) -> bool {
    !r.label.starts_with('-')
}

/// The `collic calibrate` arguments of one run's fit.
fn calibrate_args(
    path: &Path,
    tilt: f64,
    controller: &str,
    model: &Path,
    fit: &FitSettings,
) -> Result<CalibrateArgs> {
    let p = path.display().to_string();
    if p.contains(',') {
        bail!("{p}: a run file path must not contain a comma");
    }
    let free = (controller == "vcr-ccr")
        .then(|| "k_p_vcr,k_i_vcr,k_d_vcr,k_p_ccr,k_i_ccr,k_d_ccr".to_string());
    Ok(CalibrateArgs {
        scenario: vec![format!(
            "nbdl-frontal:file={p},head={},t1={},tilt={:.6}",
            fit.head,
            fit.t1,
            tilt.to_degrees()
        )],
        controller: controller.to_string(),
        trace: vec![],
        trace_weights: None,
        objective: "iso18571".into(),
        window: None,
        channels: None,
        free,
        bounds: vec![],
        set: vec![],
        seed: fit.seed,
        swarm: Some(fit.swarm),
        generations: Some(fit.generations),
        max_evaluations: Some(100_000),
        stall: Some(6),
        tolerance: Some(1e-3),
        refine_iterations: Some(fit.refine_iterations),
        dt: None,
        search_dt: fit.search_dt,
        model: model.to_path_buf(),
        min_stim: 0.0,
        output: PathBuf::from("/dev/null"),
        plot: None,
        checkpoint: None,
        resume: false,
        warm_start: None,
        warm_start_inline: None,
        quiet: true,
    })
}

/// Stimulation holding the neutral neck in the scenario's initial posture
/// (its initial thorax inclination).
fn stim_for(model: &SimModel, scenario: &Scenario) -> Result<Vec<f64>> {
    match nbdl::inclined_stim_init(model, scenario, 0.0)? {
        Some(s) => Ok(s),
        None => Ok(settle(
            model,
            &SettleOptions {
                check_duration: 0.0,
                ..Default::default()
            },
        )?
        .stim_init),
    }
}

/// The parameter set of one run's fit as `collic validate nbdl --db`
/// stores it: the fitted values, the cost, the ratings against the run and
/// its mean-of-others baseline, the verdict, and where it came from.
fn stored_set(
    run: &Run,
    row: &RunReport,
    fit: &Fit,
    a: &NbdlArgs,
) -> collic_store::NewParameterSet {
    let parameters: serde_json::Map<String, serde_json::Value> = fit
        .fitted
        .iter()
        .map(|p| (p.name.clone(), json!(p.value)))
        .collect();
    collic_store::NewParameterSet {
        controller: row.controller.clone(),
        parameters: serde_json::Value::Object(parameters),
        cost: Some(fit.cost),
        ratings: Some(json!({
            "iso18571": row.iso, "cora": row.cora, "channels": row.channels,
            "baseline_iso18571": row.baseline_iso, "beats_baseline": row.beats_baseline,
            "scores": fit.ratings,
        })),
        uncertainty: Some(json!({"fitted": fit.fitted})),
        model_id: fit.model.name.clone(),
        model_version: fit.model.version.clone(),
        seed: i64::try_from(fit.seed).ok(),
        collic_version: env!("CARGO_PKG_VERSION").to_string(),
        provenance: json!({
            "source": "collic validate nbdl",
            "command": std::env::args().collect::<Vec<_>>().join(" "),
            "folder": run.folder, "file": run.path.display().to_string(), "run": run.label,
            "scenario": "nbdl-frontal", "tilt_deg": run.tilt.to_degrees(),
            "head_point": a.fit.head, "t1_point": a.fit.t1,
            "objective": fit.objective, "settings": fit.settings, "stages": fit.stages,
            "evaluations": fit.evaluations,
        }),
        quality: fit.quality.as_ref().map(|q| json!(q)),
    }
}

/// Store `(subject, set)` pairs in the database `db` (created and migrated
/// when new), one import per set.
fn store_sets(db: &str, sets: &[(String, collic_store::NewParameterSet)]) -> Result<()> {
    crate::store_cmd::with_store(db, "storing the parameter sets", async |store| {
        for (subject, set) in sets {
            store.import_parameter_set(Some(subject), set).await?;
        }
        Ok(())
    })?;
    eprintln!("stored {} parameter sets in {db}", sets.len());
    Ok(())
}

/// Build and run one run's calibration (no uncertainty analysis).
fn fit_run(
    path: &Path,
    tilt: f64,
    controller: &str,
    model: &Path,
    fit: &FitSettings,
) -> Result<(Problem, Fit)> {
    let args = calibrate_args(path, tilt, controller, model, fit)?;
    let (problem, mut opts) = build_problem(&args)?;
    opts.hessian_step = 0.0;
    let fit = calibrate(&problem, &opts, None, None)?;
    Ok((problem, fit))
}

/// One seed's fit of a run and controller (`--seeds`).
#[derive(Debug, Clone, Serialize)]
struct SeedFit {
    seed: u64,
    /// Final cost (`1 - ISO`, the objective).
    cost: f64,
    /// ISO/TS 18571, mean over the channels.
    iso: f64,
    /// Names of the parameters at a bound.
    at_bound: Vec<String>,
    simulations: usize,
    wall_s: f64,
}

/// Fit one run with one controller `--seeds` times (seeds `--seed`,
/// `--seed + 1`, ...) and keep the lowest cost (the first on a tie).
fn fit_seeds(run: &Run, controller: &str, a: &NbdlArgs) -> Result<(Problem, Fit, Vec<SeedFit>)> {
    let mut best: Option<(Problem, Fit)> = None;
    let mut seeds = vec![];
    for i in 0..a.seeds.max(1) {
        let settings = FitSettings {
            seed: a.fit.seed.wrapping_add(i),
            ..a.fit.clone()
        };
        let (problem, fit) = fit_run(&run.path, run.tilt, controller, &a.model, &settings)
            .with_context(|| {
                format!(
                    "fitting {} with {controller} (seed {})",
                    run.path.display(),
                    settings.seed
                )
            })?;
        seeds.push(SeedFit {
            seed: settings.seed,
            cost: fit.cost,
            iso: mean(fit.ratings.iter().map(|r| r.iso18571.unwrap_or(0.0))),
            at_bound: fit
                .fitted
                .iter()
                .filter(|p| p.at_bound)
                .map(|p| p.name.clone())
                .collect(),
            simulations: fit.evaluations.total,
            wall_s: fit.wall_time.total_s,
        });
        if best.as_ref().is_none_or(|(_, b)| fit.cost < b.cost) {
            best = Some((problem, fit));
        }
    }
    let (problem, fit) = best.context("--seeds must be at least 1")?;
    Ok((problem, fit, seeds))
}

/// `<folder> <run> <controller>: seeds 1-4: ISO 0.861, 0.860, ... (kept
/// seed 1, spread 0.003); at a bound in every seed: k_p; in some: tau`.
fn seeds_line(r: &RunReport) -> String {
    let s = &r.seed_fits;
    let (Some(first), Some(last)) = (s.first(), s.last()) else {
        return String::new();
    };
    let isos: Vec<String> = s.iter().map(|f| format!("{:.3}", f.iso)).collect();
    let lo = s.iter().map(|f| f.iso).fold(f64::INFINITY, f64::min);
    let hi = s.iter().map(|f| f.iso).fold(f64::NEG_INFINITY, f64::max);
    let kept = s
        .iter()
        .min_by(|a, b| a.cost.total_cmp(&b.cost))
        .map_or(first.seed, |f| f.seed);
    let mut all: Vec<&str> = vec![];
    let mut some: Vec<&str> = vec![];
    for p in &r.parameters {
        let name = p["name"].as_str().unwrap_or("?");
        let n = s
            .iter()
            .filter(|f| f.at_bound.iter().any(|b| b == name))
            .count();
        if n == s.len() {
            all.push(name);
        } else if n > 0 {
            some.push(name);
        }
    }
    let list = |v: &[&str]| {
        if v.is_empty() {
            "none".to_string()
        } else {
            v.join(", ")
        }
    };
    format!(
        "{} {} {}: seeds {}-{}: ISO {} (kept seed {kept}, spread {:.3}); at a bound in every seed: {}; in some: {}",
        r.folder,
        r.run,
        r.controller,
        first.seed,
        last.seed,
        isos.join(", "),
        hi - lo,
        list(&all),
        list(&some)
    )
}

/// Channel score of one run: fit or baseline.
#[derive(Debug, Clone, Serialize)]
struct ChannelScore {
    channel: String,
    iso: Option<f64>,
    cora: Option<f64>,
}

/// One channel's curves of a run: name, grid, measured, fitted, mean of the others.
type Curve = (String, Vec<f64>, Vec<f64>, Vec<f64>, Vec<f64>);

/// One row of the report.
#[derive(Debug, Clone, Serialize)]
struct RunReport {
    folder: String,
    file: String,
    run: String,
    controller: String,
    iso: f64,
    cora: f64,
    channels: Vec<ChannelScore>,
    /// Mean-of-others ISO; `None` for a run alone in its folder (no
    /// baseline, and `baseline_channels` is empty).
    baseline_iso: Option<f64>,
    baseline_cora: Option<f64>,
    baseline_channels: Vec<ChannelScore>,
    beats_baseline: Option<bool>,
    /// Initial inclination of the run (deg).
    tilt_deg: f64,
    /// Where `tilt_deg` comes from: `fixed`, `estimate` or
    /// `folder-median`.
    tilt_source: TiltSource,
    /// The rated (and simulated) window (s): 0-250 ms, or up to the end of
    /// a shorter record.
    window_s: [f64; 2],
    parameters: Vec<serde_json::Value>,
    at_bound: usize,
    /// Peak change of the head-T1 distance over the window (mm; the sample
    /// of largest magnitude of `nbdl::distance_change`), measured and
    /// fitted; `None` without both head x and z channels.
    stretch_mm: Option<Stretch>,
    /// The run file's accelerometer check (`nbdl::accelerometer_check`).
    accelerometer_check: Vec<nbdl::ChannelCheck>,
    /// Simulations and wall time: the totals over `seed_fits`.
    simulations: usize,
    wall_s: f64,
    /// Every seed's fit (`--seeds`; the row reports the lowest cost).
    seed_fits: Vec<SeedFit>,
    #[serde(skip)]
    curves: Vec<Curve>,
}

/// Peak change of the head-T1 distance of a run (mm).
#[derive(Debug, Clone, Copy, Serialize)]
struct Stretch {
    measured: f64,
    fitted: f64,
}

/// `accelerometer check (...): x 0.15 g of 3.1 g, ...`: each channel's
/// residual and acceleration RMS, `INCONSISTENT` where flagged.
fn check_line(checks: &[nbdl::ChannelCheck]) -> String {
    let per: Vec<String> = checks
        .iter()
        .map(|c| {
            let (scale, unit, gap) = if c.channel == "head_roty_deg" {
                (
                    1.0,
                    "rad/s2",
                    format!("{:.1} deg", c.integrated_gap.to_degrees()),
                )
            } else {
                (
                    collic_control::scenario::G,
                    "g",
                    format!("{:.1} mm", c.integrated_gap * 1e3),
                )
            };
            format!(
                "{} {:.2} {unit} of {:.2} {unit}{} (integrated twice: within {gap})",
                short(c.channel),
                c.residual_rms / scale,
                c.signal_rms / scale,
                if c.inconsistent { " INCONSISTENT" } else { "" }
            )
        })
        .collect();
    format!(
        "accelerometer check (RMS of d2(displacement)/dt2 minus acceleration, {:.0}-{:.0} ms): {}",
        nbdl::CHECK_WINDOW_S[0] * 1e3,
        nbdl::CHECK_WINDOW_S[1] * 1e3,
        per.join(", ")
    )
}

/// The sample of largest magnitude.
fn peak(v: &[f64]) -> f64 {
    v.iter()
        .copied()
        .fold(0.0, |p, x| if x.abs() > p.abs() { x } else { p })
}

/// The measured and fitted head-T1 distance change of a run from its x and
/// z curves (mm, relative to their start), the model's initial head-minus-T1
/// vector `v0` (m) and the run's inclination.
fn stretch(curves: &[Curve], v0: [f64; 2], tilt: f64) -> Option<Stretch> {
    let find = |name: &str| curves.iter().find(|c| c.0 == name);
    let (x, z) = (find("head_x_rel_t1_mm")?, find("head_z_rel_t1_mm")?);
    let v0 = [v0[0] * 1e3, v0[1] * 1e3];
    let change = |a: &[f64], b: &[f64]| peak(&nbdl::distance_change(v0, tilt, a, b));
    Some(Stretch {
        measured: change(&x.2, &z.2),
        fitted: change(&x.3, &z.3),
    })
}

fn mean(v: impl IntoIterator<Item = f64>) -> f64 {
    let (s, n) = v
        .into_iter()
        .fold((0.0, 0usize), |(s, n), x| (s + x, n + 1));
    if n == 0 {
        f64::NAN
    } else {
        s / n as f64
    }
}

fn mean_opt(v: &[ChannelScore], f: fn(&ChannelScore) -> Option<f64>) -> f64 {
    // An undefined rating counts as 0 (as the objective's cost does).
    mean(v.iter().map(|c| f(c).unwrap_or(0.0)))
}

/// Baseline scores and curves of run `k` of a folder on the fit's
/// targets; `None` when no other run of the folder has any of them (a run
/// alone in its folder has no mean-of-others baseline).
fn baseline(
    folder: &[Run],
    k: usize,
    targets: &[Target],
) -> Option<(Vec<ChannelScore>, Vec<Vec<f64>>)> {
    let scenarios: Vec<Scenario> = folder.iter().map(|r| r.scenario.clone()).collect();
    let means: Vec<Option<Vec<f64>>> = targets
        .iter()
        .map(|t| nbdl::mean_of_others(&scenarios, k, &t.channel, &t.grid))
        .collect();
    if means.iter().all(Option::is_none) {
        return None;
    }
    let mut scores = vec![];
    let mut curves = vec![];
    for (t, m) in targets.iter().zip(means) {
        let m = m.unwrap_or_else(|| vec![0.0; t.grid.len()]);
        // The references are relative to their initial value already.
        let s = TargetScore::new("baseline", t, &m);
        scores.push(ChannelScore {
            channel: t.channel.clone(),
            iso: s.iso18571,
            cora: s.cora,
        });
        curves.push(m);
    }
    Some((scores, curves))
}

fn run_nbdl(a: NbdlArgs) -> Result<ExitCode> {
    let opts = point_options(&a.fit)?;
    let only = run_filter(&a.fit)?;
    let controllers: Vec<String> = a
        .controller
        .split(',')
        .map(|s| s.trim().to_string())
        .filter(|s| !s.is_empty())
        .collect();
    for c in &controllers {
        c.parse::<ControllerKind>()
            .with_context(|| format!("--controller `{c}`"))?;
    }
    // A model id of the library (bundled + --models) or a model file.
    let (model, _) = crate::inputs::load_model(&a.model)?;
    let tilt = parse_tilt(&a.fit.tilt)?;
    let v0 = nbdl::initial_vector(&SimModel::new(&model)?, &opts)?;
    let (folders, failed) = load_runs(&a.dirs, &opts, only.as_deref(), tilt, v0)?;
    if let Some(dir) = &a.plot {
        std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    }
    let mut rows: Vec<RunReport> = vec![];
    let mut sets: Vec<(String, collic_store::NewParameterSet)> = vec![];
    for folder in &folders {
        for (k, run) in folder.iter().enumerate() {
            if !selected(run) {
                continue;
            }
            if !run.checks.is_empty() {
                println!("{} {}: {}", run.folder, run.label, check_line(&run.checks));
            }
            if run.tilt_source == TiltSource::FolderMedian {
                println!(
                    "{} {}: initial inclination {:.1} deg, the median estimate of the folder's other runs (a head displacement channel fails its accelerometer check)",
                    run.folder,
                    run.label,
                    run.tilt.to_degrees()
                );
            } else if run.tilt_source == TiltSource::Estimate
                && !nbdl::displacements_trusted(&run.checks)
            {
                println!(
                    "{} {}: initial inclination {:.1} deg, its own estimate although a head displacement channel fails its accelerometer check (no other run of the folder passes it)",
                    run.folder,
                    run.label,
                    run.tilt.to_degrees()
                );
            }
            let mut run_rows = vec![];
            for c in &controllers {
                let (problem, fit, seed_fits) = fit_seeds(run, c, &a)?;
                let row = report_row(folder, k, c, &problem, &fit, seed_fits, v0)?;
                println!("{}", row_line(&row));
                if a.seeds > 1 {
                    println!("{}", seeds_line(&row));
                }
                if a.db.is_some() {
                    sets.push((
                        format!("nbdl-{}", run.label),
                        stored_set(run, &row, &fit, &a),
                    ));
                }
                run_rows.push(row);
            }
            if let Some(dir) = &a.plot {
                let path = dir.join(format!("{}_{}.svg", run.folder, run.label));
                std::fs::write(&path, run_svg(run, &run_rows))
                    .with_context(|| format!("writing {}", path.display()))?;
            }
            rows.extend(run_rows);
        }
    }
    let mut summary = vec![];
    for c in &controllers {
        let mine: Vec<&RunReport> = rows.iter().filter(|r| &r.controller == c).collect();
        let mut names: Vec<String> = vec![];
        for r in &mine {
            if !names.contains(&r.folder) {
                names.push(r.folder.clone());
            }
        }
        for f in &names {
            let rs: Vec<&RunReport> = mine.iter().copied().filter(|r| &r.folder == f).collect();
            println!(
                "{f} {c}: {}; {}; {}",
                summary_line(&rs),
                bound_readings(&rs),
                channel_means(&rs)
            );
            summary.push(json!({"folder": f, "controller": c, "summary": summary_json(&rs)}));
        }
        if controllers.len() > 1 {
            println!(
                "all {c}: {}; {}; {}",
                summary_line(&mine),
                bound_readings(&mine),
                channel_means(&mine)
            );
        }
        summary.push(json!({"folder": "all", "controller": c, "summary": summary_json(&mine)}));
    }
    // The closing line: one fit per run (with several controllers, the
    // run's best by ISO).
    let best = best_per_run(&rows);
    if controllers.len() > 1 {
        summary
            .push(json!({"folder": "all", "controller": "best", "summary": summary_json(&best)}));
    }
    println!("{}", summary_line(&best));
    if failed > 0 {
        println!("{failed} run file(s) could not be read (see the errors above)");
    }
    if let Some(db) = &a.db {
        store_sets(db, &sets)?;
    }
    if let Some(out) = &a.output {
        let report = json!({
            "schema": "collic-nbdl-validation/1",
            "collic_version": env!("CARGO_PKG_VERSION"),
            "command": std::env::args().collect::<Vec<_>>().join(" "),
            "model": {"name": model.name, "version": model.version, "path": a.model.display().to_string()},
            "head_point": opts.head.name(),
            "t1_point": opts.t1.name(),
            "initial_head_minus_t1_m": v0,
            "objective": "1 - ISO/TS 18571, mean over head_roty_deg, head_x_rel_t1_mm, head_z_rel_t1_mm, 0-0.25 s every 1 ms",
            "settings": {"seed": a.fit.seed, "seeds": a.seeds, "swarm": a.fit.swarm, "generations": a.fit.generations,
                         "search_dt": a.fit.search_dt, "refine_iterations": a.fit.refine_iterations},
            "runs": rows,
            "summary": summary,
            "unreadable_files": failed,
        });
        if let Some(dir) = out.parent().filter(|d| !d.as_os_str().is_empty()) {
            std::fs::create_dir_all(dir)?;
        }
        std::fs::write(out, serde_json::to_string_pretty(&report)?)
            .with_context(|| format!("writing {}", out.display()))?;
    }
    Ok(if failed > 0 {
        ExitCode::from(1)
    } else {
        ExitCode::SUCCESS
    })
}

/// The report row of run `k` of `folder` fitted with `controller`: `fit`
/// is the kept seed's fit of `problem`, `seed_fits` every seed's (their
/// simulations and wall time are the row's), `v0` the model's initial
/// head-minus-T1 vector.
fn report_row(
    folder: &[Run],
    k: usize,
    controller: &str,
    problem: &Problem,
    fit: &Fit,
    seed_fits: Vec<SeedFit>,
    v0: [f64; 2],
) -> Result<RunReport> {
    let run = folder.get(k).context("no such run in the folder")?;
    let case = problem
        .objective
        .cases
        .first()
        .context("the calibration has no case")?;
    let channels: Vec<ChannelScore> = fit
        .ratings
        .iter()
        .map(|r| ChannelScore {
            channel: r.channel.clone(),
            iso: r.iso18571,
            cora: r.cora,
        })
        .collect();
    let (base, base_curves) = baseline(folder, k, &case.targets).unwrap_or_default();
    let x: Vec<f64> = fit.fitted.iter().map(|p| p.value).collect();
    let sims = problem.signals(&x, Fidelity::Fine)?;
    let mut curves = vec![];
    for (j, t) in case.targets.iter().enumerate() {
        let sim = sims
            .first()
            .and_then(|c| c.get(j))
            .cloned()
            .unwrap_or_default();
        curves.push((
            t.channel.clone(),
            t.grid.clone(),
            t.values.clone(),
            sim,
            base_curves.get(j).cloned().unwrap_or_default(),
        ));
    }
    let iso = mean_opt(&channels, |c| c.iso);
    let has_baseline = !base.is_empty();
    let baseline_iso = has_baseline.then(|| mean_opt(&base, |c| c.iso));
    Ok(RunReport {
        folder: run.folder.clone(),
        file: run.path.display().to_string(),
        run: run.label.clone(),
        controller: controller.to_string(),
        iso,
        cora: mean_opt(&channels, |c| c.cora),
        channels,
        baseline_iso,
        baseline_cora: has_baseline.then(|| mean_opt(&base, |c| c.cora)),
        baseline_channels: base,
        beats_baseline: baseline_iso.map(|b| iso > b),
        tilt_deg: run.tilt.to_degrees(),
        tilt_source: run.tilt_source,
        window_s: run
            .scenario
            .window
            .map_or([0.0, run.scenario.duration], |w| [w.start, w.end]),
        parameters: fit
            .fitted
            .iter()
            .enumerate()
            .map(|(i, p)| {
                let mut v = json!({"name": p.name, "value": p.value, "lo": p.lo, "hi": p.hi, "at_bound": p.at_bound});
                if p.at_bound {
                    v["bound_probe"] = json!(probe_bound(problem, &x, i, (p.lo, p.hi), fit.cost));
                }
                v
            })
            .collect(),
        at_bound: fit.fitted.iter().filter(|p| p.at_bound).count(),
        stretch_mm: stretch(&curves, v0, run.tilt),
        accelerometer_check: run.checks.clone(),
        simulations: seed_fits.iter().map(|s| s.simulations).sum(),
        wall_s: seed_fits.iter().map(|s| s.wall_s).sum(),
        seed_fits,
        curves,
    })
}

/// Why a parameter sits at its bound, read off one simulation with it
/// 1 % of its bound width inside ([`bound_probe_point`], [`BoundReading`]).
#[derive(Debug, Clone, Serialize)]
struct BoundProbe {
    /// The probed value.
    inside: f64,
    /// The fit's cost (`1 - ISO`).
    cost: f64,
    /// Cost there minus the fit's cost (+0.004 is 0.004 of ISO lost).
    cost_change: f64,
    /// `held`, `flat` or `lower-inside`: [`BoundReading::of`] the change.
    reading: BoundReading,
}

/// Probe parameter `i` of `x` (at a bound of `(lo, hi)`; fit cost
/// `cost`); `None` when the probe simulation fails.
fn probe_bound(
    problem: &Problem,
    x: &[f64],
    i: usize,
    (lo, hi): (f64, f64),
    cost: f64,
) -> Option<BoundProbe> {
    let inside = bound_probe_point(*x.get(i)?, lo, hi);
    let mut y = x.to_vec();
    y[i] = inside;
    let cost_change = problem.cost(&y).ok()? - cost;
    cost_change.is_finite().then(|| BoundProbe {
        inside,
        cost,
        cost_change,
        reading: BoundReading::of(cost_change, cost),
    })
}

/// Counts of the at-bound readings of `rs`: `{"held": 3, "flat": 2}`
/// (`unprobed` where the probe simulation failed).
fn reading_counts(rs: &[&RunReport]) -> std::collections::BTreeMap<String, usize> {
    let mut n = std::collections::BTreeMap::new();
    for p in rs.iter().flat_map(|r| &r.parameters) {
        if p["at_bound"].as_bool() == Some(true) {
            let r = p["bound_probe"]["reading"].as_str().unwrap_or("unprobed");
            *n.entry(r.to_string()).or_insert(0) += 1;
        }
    }
    n
}

/// `at a bound: 3 held, 2 flat` (or `at a bound: none`).
fn bound_readings(rs: &[&RunReport]) -> String {
    let n = reading_counts(rs);
    if n.is_empty() {
        return "at a bound: none".into();
    }
    let parts: Vec<String> = n.iter().map(|(k, v)| format!("{v} {k}")).collect();
    format!("at a bound: {}", parts.join(", "))
}

fn short(channel: &str) -> &str {
    match channel {
        "head_roty_deg" => "rot",
        "head_x_rel_t1_mm" => "x",
        "head_z_rel_t1_mm" => "z",
        c => c,
    }
}

fn fmt_opt(v: Option<f64>) -> String {
    v.map(|x| format!("{x:.3}")).unwrap_or_else(|| "n/a".into())
}

fn row_line(r: &RunReport) -> String {
    let per: Vec<String> = r
        .channels
        .iter()
        .map(|c| format!("{} {}", short(&c.channel), fmt_opt(c.iso)))
        .collect();
    let base: Vec<String> = r
        .baseline_channels
        .iter()
        .map(|c| format!("{} {}", short(&c.channel), fmt_opt(c.iso)))
        .collect();
    let params: Vec<String> = r
        .parameters
        .iter()
        .map(|p| {
            let mark = match p["bound_probe"]["reading"].as_str() {
                Some(r) => format!(
                    "* ({r} {:+.4})",
                    p["bound_probe"]["cost_change"].as_f64().unwrap_or(f64::NAN)
                ),
                None if p["at_bound"].as_bool() == Some(true) => "*".to_string(),
                None => String::new(),
            };
            format!(
                "{} {:.4}{mark}",
                p["name"].as_str().unwrap_or("?"),
                p["value"].as_f64().unwrap_or(f64::NAN),
            )
        })
        .collect();
    let stretch = r
        .stretch_mm
        .map(|s| {
            format!(
                " | head-T1 distance change: measured {:+.0} mm, fitted {:+.0} mm",
                s.measured, s.fitted
            )
        })
        .unwrap_or_default();
    let base = match r.baseline_iso {
        Some(b) => format!(
            "mean-of-others {b:.3} ({}){}",
            base.join(", "),
            if r.beats_baseline == Some(true) {
                ", beaten"
            } else {
                ", NOT beaten"
            }
        ),
        None => "no mean-of-others baseline (no other run in the folder)".to_string(),
    };
    // A record shorter than the format's window is rated on what it has.
    let window = if r.window_s[1] < nbdl::WINDOW_END_S - 1e-9 {
        format!(
            ", window {:.0}-{:.0} ms: the record ends there",
            r.window_s[0] * 1e3,
            r.window_s[1] * 1e3
        )
    } else {
        String::new()
    };
    format!(
        "{} {} {} (tilt {:.1} deg{window}): ISO {:.3} ({}), CORA {:.3} | {base} | {} | {} sims, {:.1} s{stretch}",
        r.folder,
        r.run,
        r.controller,
        r.tilt_deg,
        r.iso,
        per.join(", "),
        r.cora,
        params.join(", "),
        r.simulations,
        r.wall_s
    )
}

fn summary_json(rs: &[&RunReport]) -> serde_json::Value {
    let mut per = serde_json::Map::new();
    if let Some(first) = rs.first() {
        for (j, c) in first.channels.iter().enumerate() {
            let m = mean(
                rs.iter()
                    .map(|r| r.channels.get(j).and_then(|c| c.iso).unwrap_or(0.0)),
            );
            let b = baseline_channel_mean(rs, j);
            per.insert(
                c.channel.clone(),
                json!({"iso_mean": m, "baseline_iso_mean": b}),
            );
        }
    }
    json!({
        "runs": rs.len(),
        "iso_mean": mean(rs.iter().map(|r| r.iso)),
        "cora_mean": mean(rs.iter().map(|r| r.cora)),
        "baseline_iso_mean": baseline_mean(rs),
        "runs_with_baseline": rs.iter().filter(|r| r.baseline_iso.is_some()).count(),
        "beats_baseline": rs.iter().filter(|r| r.beats_baseline == Some(true)).count(),
        "parameters": rs.iter().map(|r| r.parameters.len()).sum::<usize>(),
        "at_bound": rs.iter().map(|r| r.at_bound).sum::<usize>(),
        "at_bound_readings": reading_counts(rs),
        "channels": per,
        "simulations_mean": mean(rs.iter().map(|r| r.simulations as f64)),
        "wall_s_mean": mean(rs.iter().map(|r| r.wall_s)),
        "stretch_mm_mean": stretch_means(rs).map(|(m, f)| json!({"measured": m, "fitted": f})),
    })
}

/// Per run (in report order), the row of its best controller by ISO.
fn best_per_run(rows: &[RunReport]) -> Vec<&RunReport> {
    let mut best: Vec<&RunReport> = vec![];
    for r in rows {
        match best.iter_mut().find(|b| b.file == r.file) {
            Some(b) if r.iso > b.iso => *b = r,
            Some(_) => {}
            None => best.push(r),
        }
    }
    best
}

/// Mean mean-of-others ISO over the runs that have a baseline (`None`
/// when none has).
fn baseline_mean(rs: &[&RunReport]) -> Option<f64> {
    let v: Vec<f64> = rs.iter().filter_map(|r| r.baseline_iso).collect();
    (!v.is_empty()).then(|| mean(v))
}

/// Mean mean-of-others ISO of channel `j` over the runs that have a
/// baseline (an undefined rating counts as 0, as in [`mean_opt`]).
fn baseline_channel_mean(rs: &[&RunReport], j: usize) -> Option<f64> {
    let v: Vec<f64> = rs
        .iter()
        .filter(|r| r.baseline_iso.is_some())
        .map(|r| {
            r.baseline_channels
                .get(j)
                .and_then(|c| c.iso)
                .unwrap_or(0.0)
        })
        .collect();
    (!v.is_empty()).then(|| mean(v))
}

/// `N runs: ISO mean X, mean-of-others Y, beats baseline on K of N, P of Q
/// parameters at a bound`; runs alone in their folder have no baseline and
/// are left out of `Y` and of the `of N` (`K of M (N - M alone in their
/// folder)`); with no run, `0 runs: nothing was fitted`.
fn summary_line(rs: &[&RunReport]) -> String {
    let n = rs.len();
    if n == 0 {
        return "0 runs: nothing was fitted".into();
    }
    let with = rs.iter().filter(|r| r.baseline_iso.is_some()).count();
    let of = if with == n {
        format!("{n}")
    } else {
        format!("{with} ({} alone in their folder)", n - with)
    };
    format!(
        "{n} runs: ISO mean {:.3}, mean-of-others {}, beats baseline on {} of {of}, {} of {} parameters at a bound",
        mean(rs.iter().map(|r| r.iso)),
        fmt_opt(baseline_mean(rs)),
        rs.iter().filter(|r| r.beats_baseline == Some(true)).count(),
        rs.iter().map(|r| r.at_bound).sum::<usize>(),
        rs.iter().map(|r| r.parameters.len()).sum::<usize>(),
    )
}

/// Per-channel ISO means (fit, and mean-of-others baseline), CORA mean,
/// mean simulations and wall time.
fn channel_means(rs: &[&RunReport]) -> String {
    let per: Vec<String> = rs
        .first()
        .map(|f| {
            f.channels
                .iter()
                .enumerate()
                .map(|(j, c)| {
                    let fit = mean(
                        rs.iter()
                            .map(|r| r.channels.get(j).and_then(|c| c.iso).unwrap_or(0.0)),
                    );
                    format!(
                        "{} {fit:.3} (others {})",
                        short(&c.channel),
                        fmt_opt(baseline_channel_mean(rs, j))
                    )
                })
                .collect()
        })
        .unwrap_or_default();
    let stretch = stretch_means(rs)
        .map(|(m, f)| format!("; head-T1 distance change {m:+.0} mm measured, {f:+.0} mm fitted"))
        .unwrap_or_default();
    format!(
        "channels {}; CORA {:.3}; {:.0} sims, {:.1} s per fit{stretch}",
        per.join(", "),
        mean(rs.iter().map(|r| r.cora)),
        mean(rs.iter().map(|r| r.simulations as f64)),
        mean(rs.iter().map(|r| r.wall_s)),
    )
}

/// Mean peak head-T1 distance change (mm): measured, fitted (runs that have one).
fn stretch_means(rs: &[&RunReport]) -> Option<(f64, f64)> {
    let s: Vec<Stretch> = rs.iter().filter_map(|r| r.stretch_mm).collect();
    (!s.is_empty()).then(|| {
        (
            mean(s.iter().map(|s| s.measured)),
            mean(s.iter().map(|s| s.fitted)),
        )
    })
}

fn esc(s: &str) -> String {
    s.replace('&', "&amp;")
        .replace('<', "&lt;")
        .replace('>', "&gt;")
}

/// One SVG per run: a panel per channel with the measurement (black), the
/// fit of each controller (colours) and the mean of the other runs (grey,
/// dashed).
fn run_svg(run: &Run, rows: &[RunReport]) -> String {
    const COLOURS: [&str; 4] = ["#d62728", "#1f77b4", "#2ca02c", "#9467bd"];
    let (pw, ph, top) = (360.0, 240.0, 40.0);
    let n = rows.first().map(|r| r.curves.len()).unwrap_or(0);
    let w = pw * n as f64 + 20.0;
    let h = ph + top + 40.0;
    let mut body = format!(
        "<text x=\"10\" y=\"20\" font-size=\"14\">{} run {}: measured (black), fitted ({}), mean of the other runs (grey, dashed)</text>\n",
        esc(&run.folder),
        esc(&run.label),
        rows.iter()
            .enumerate()
            .map(|(i, r)| format!("{} {} ISO {:.3}", r.controller, COLOURS[i % 4], r.iso))
            .collect::<Vec<_>>()
            .join(", ")
    );
    for j in 0..n {
        let x0 = 10.0 + pw * j as f64 + 40.0;
        let (iw, ih) = (pw - 60.0, ph - 40.0);
        let y0 = top + 10.0;
        let Some(first) = rows.first() else { break };
        let (name, grid, meas, _, base) = &first.curves[j];
        let mut all: Vec<f64> = meas.iter().chain(base.iter()).copied().collect();
        for r in rows {
            all.extend(r.curves[j].3.iter().copied());
        }
        let lo = all.iter().cloned().fold(f64::INFINITY, f64::min);
        let hi = all.iter().cloned().fold(f64::NEG_INFINITY, f64::max);
        let (lo, hi) = if hi > lo {
            (lo, hi)
        } else {
            (lo - 1.0, lo + 1.0)
        };
        let (t0, t1) = (
            grid.first().copied().unwrap_or(0.0),
            grid.last().copied().unwrap_or(1.0),
        );
        let px = |t: f64| x0 + (t - t0) / (t1 - t0).max(1e-12) * iw;
        let py = |v: f64| y0 + ih - (v - lo) / (hi - lo) * ih;
        let line = |v: &[f64], style: &str| -> String {
            let pts: Vec<String> = grid
                .iter()
                .zip(v)
                .map(|(t, y)| format!("{:.1},{:.1}", px(*t), py(*y)))
                .collect();
            format!(
                "<polyline fill=\"none\" {style} points=\"{}\"/>\n",
                pts.join(" ")
            )
        };
        body += &format!(
            "<rect x=\"{x0}\" y=\"{y0}\" width=\"{iw}\" height=\"{ih}\" fill=\"none\" stroke=\"#999\"/>\n\
             <text x=\"{x0}\" y=\"{}\" font-size=\"12\">{} (s)</text>\n\
             <text x=\"{}\" y=\"{}\" font-size=\"10\" text-anchor=\"end\">{hi:.0}</text>\n\
             <text x=\"{}\" y=\"{}\" font-size=\"10\" text-anchor=\"end\">{lo:.0}</text>\n\
             <text x=\"{}\" y=\"{}\" font-size=\"10\" text-anchor=\"end\">{t1:.2}</text>\n",
            y0 + ih + 28.0,
            esc(name),
            x0 - 4.0,
            y0 + 10.0,
            x0 - 4.0,
            y0 + ih,
            x0 + iw,
            y0 + ih + 14.0,
        );
        body += &line(
            base,
            "stroke=\"#999\" stroke-dasharray=\"5,4\" stroke-width=\"1.5\"",
        );
        body += &line(meas, "stroke=\"#000\" stroke-width=\"2\"");
        for (i, r) in rows.iter().enumerate() {
            body += &line(
                &r.curves[j].3,
                &format!("stroke=\"{}\" stroke-width=\"1.5\"", COLOURS[i % 4]),
            );
        }
    }
    format!(
        "<svg xmlns=\"http://www.w3.org/2000/svg\" width=\"{w}\" height=\"{h}\" viewBox=\"0 0 {w} {h}\">\n\
         <rect width=\"100%\" height=\"100%\" fill=\"white\"/>\n{body}</svg>\n"
    )
}

// ---------------------------------------------------------------- passive

/// The passive step's cost: mean over runs of the run's cost with its
/// controller parameters fixed, at the search step.
struct PassiveCost<'a> {
    base: &'a Model,
    free: &'a [usize],
    start: &'a [f64],
    runs: &'a [(Problem, Vec<f64>)],
    dt: f64,
    evaluations: AtomicUsize,
    cancel: AtomicBool,
}

impl PassiveCost<'_> {
    fn full(&self, x: &[f64]) -> Vec<f64> {
        let mut v = self.start.to_vec();
        for (k, &i) in self.free.iter().enumerate() {
            v[i] = x[k];
        }
        v
    }

    /// Mean cost over the runs of passive values `v` (all parameters).
    fn eval(&self, v: &[f64]) -> Result<f64> {
        let p = NbdlPassive::from_slice(v)?;
        let m = nbdl_with(self.base, &p, &[])?;
        let sm = SimModel::new(&m)?;
        let mut total = 0.0;
        for (pr, x) in self.runs {
            let case = pr.objective.cases.first().context("no case")?;
            let stim = stim_for(&sm, &case.scenario)?;
            let q = Problem::new(
                sm.clone(),
                pr.model_info.clone(),
                stim,
                pr.controller,
                pr.free.clone(),
                pr.fixed.clone(),
                pr.objective.clone(),
                self.dt,
                Some(self.dt),
            )?;
            total += q.cost(x)?;
        }
        Ok(total / self.runs.len() as f64)
    }
}

impl BatchCost for PassiveCost<'_> {
    fn costs(&self, xs: &[Vec<f64>]) -> Vec<Option<f64>> {
        let threads = std::thread::available_parallelism()
            .map(|n| n.get())
            .unwrap_or(1)
            .min(xs.len().max(1));
        let next = AtomicUsize::new(0);
        let mut out: Vec<Option<f64>> = vec![None; xs.len()];
        let results: Vec<Vec<(usize, Option<f64>)>> = std::thread::scope(|s| {
            let handles: Vec<_> = (0..threads)
                .map(|_| {
                    s.spawn(|| {
                        let mut mine = vec![];
                        loop {
                            let i = next.fetch_add(1, Ordering::Relaxed);
                            if i >= xs.len() {
                                break;
                            }
                            let c = self.eval(&self.full(&xs[i])).ok();
                            mine.push((i, c));
                        }
                        mine
                    })
                })
                .collect();
            handles
                .into_iter()
                .map(|h| h.join().unwrap_or_default())
                .collect()
        });
        for (i, c) in results.into_iter().flatten() {
            out[i] = c;
        }
        self.evaluations.fetch_add(xs.len(), Ordering::Relaxed);
        out
    }
    fn evaluations(&self) -> usize {
        self.evaluations.load(Ordering::Relaxed)
    }
    fn cancelled(&self) -> bool {
        self.cancel.load(Ordering::Relaxed)
    }
}

fn parse_start(s: Option<&str>) -> Result<Vec<f64>> {
    let mut v = NbdlPassive::design().to_vec();
    if let Some(s) = s {
        for kv in s.split(',').filter(|x| !x.trim().is_empty()) {
            let (k, x) = crate::fit_cmd::parse_assignment(kv, "--start")?;
            let i = NbdlPassive::NAMES
                .iter()
                .position(|n| *n == k)
                .with_context(|| {
                    format!(
                        "--start: unknown passive parameter `{k}` (expected {})",
                        NbdlPassive::NAMES.join(", ")
                    )
                })?;
            v[i] = x;
        }
    }
    NbdlPassive::from_slice(&v)?;
    Ok(v)
}

fn run_passive(a: PassiveArgs) -> Result<ExitCode> {
    let t_start = Instant::now();
    let opts = point_options(&a.fit)?;
    let only = run_filter(&a.fit)?;
    let kind: ControllerKind = a.controller.parse().context("--controller")?;
    if a.rounds == 0 {
        bail!("--rounds must be at least 1");
    }
    let base = Model::load(&a.base).with_context(|| format!("loading {}", a.base.display()))?;
    let tilt = parse_tilt(&a.fit.tilt)?;
    // The passive properties do not move the neutral geometry: the
    // inclinations are estimated once, on the design variant.
    let design = nbdl_with(&base, &NbdlPassive::design(), &[])?;
    let v0 = nbdl::initial_vector(&SimModel::new(&design)?, &opts)?;
    let (folders, failed) = load_runs(&a.dirs, &opts, only.as_deref(), tilt, v0)?;
    if failed > 0 {
        bail!("{failed} run file(s) could not be read (see the errors above)");
    }
    let runs: Vec<&Run> = folders.iter().flatten().filter(|r| selected(r)).collect();
    if runs.is_empty() {
        bail!("no runs to fit");
    }
    let free: Vec<usize> = match &a.free {
        None => (0..NbdlPassive::NAMES.len()).collect(),
        Some(s) => s
            .split(',')
            .filter(|x| !x.trim().is_empty())
            .map(|n| {
                NbdlPassive::NAMES
                    .iter()
                    .position(|x| *x == n.trim())
                    .with_context(|| {
                        format!(
                            "--free: unknown passive parameter `{n}` (expected {})",
                            NbdlPassive::NAMES.join(", ")
                        )
                    })
            })
            .collect::<Result<_>>()?,
    };
    let mut theta = parse_start(a.start.as_deref())?;
    let tmp = tempfile::tempdir()?;
    let mut history = vec![];
    let run_names: Vec<String> = runs
        .iter()
        .map(|r| format!("{}/{}", r.folder, r.label))
        .collect();
    for round in 1..=a.rounds {
        // Controller step.
        let m = nbdl_with(&base, &NbdlPassive::from_slice(&theta)?, &[])?;
        let path = tmp.path().join(format!("round{round}.json"));
        m.save(&path)?;
        let mut fixed_runs = vec![];
        let mut costs = vec![];
        for r in &runs {
            let (problem, fit) = fit_run(&r.path, r.tilt, &a.controller, &path, &a.fit)
                .with_context(|| format!("fitting {}", r.path.display()))?;
            eprintln!(
                "round {round} controller step: {}/{} cost {:.4} ({})",
                r.folder,
                r.label,
                fit.cost,
                fit.fitted
                    .iter()
                    .map(|p| format!("{} {:.4}", p.name, p.value))
                    .collect::<Vec<_>>()
                    .join(", ")
            );
            costs.push(fit.cost);
            let x: Vec<f64> = fit.fitted.iter().map(|p| p.value).collect();
            fixed_runs.push((problem, x));
        }
        let controller_cost = mean(costs.iter().copied());
        // Passive step.
        let f = PassiveCost {
            base: &base,
            free: &free,
            start: &theta,
            runs: &fixed_runs,
            dt: a.fit.search_dt,
            evaluations: AtomicUsize::new(0),
            cancel: AtomicBool::new(false),
        };
        let names: Vec<String> = free
            .iter()
            .map(|&i| NbdlPassive::NAMES[i].to_string())
            .collect();
        let bounds = Bounds::new(
            free.iter().map(|&i| NbdlPassive::BOUNDS[i].0).collect(),
            free.iter().map(|&i| NbdlPassive::BOUNDS[i].1).collect(),
            &names,
        )?;
        let x_now: Vec<f64> = free.iter().map(|&i| theta[i]).collect();
        let c_now = f.costs(std::slice::from_ref(&x_now))[0].unwrap_or(f64::INFINITY);
        let popts = PsoOptions {
            swarm: SwarmSize::new(a.passive_swarm)?,
            max_generations: a.passive_generations,
            stall_generations: 5,
            ..PsoOptions::default()
        };
        let seed = a.fit.seed.wrapping_add(1000 * round as u64);
        let res = pso(&f, &bounds, &popts, seed, Instant::now(), None)?;
        let (x0, c0) = if res.best_cost < c_now {
            (res.best.clone(), res.best_cost)
        } else {
            (x_now.clone(), c_now)
        };
        let step = vec![0.08; free.len()];
        let nm = nelder_mead(
            &f,
            &bounds,
            &x0,
            c0,
            &step,
            1e-3,
            a.passive_iterations,
            0.0,
            Instant::now(),
        );
        let (x_best, c_best) = if nm.best_cost < c0 {
            (nm.best.clone(), nm.best_cost)
        } else {
            (x0, c0)
        };
        let evaluations = f.evaluations();
        for (k, &i) in free.iter().enumerate() {
            theta[i] = x_best[k];
        }
        eprintln!(
            "round {round} passive step: cost {c_now:.4} -> {c_best:.4} (PSO {:.4}, {} evaluations); {}",
            res.best_cost,
            evaluations,
            NbdlPassive::NAMES.iter().zip(&theta).map(|(n, v)| format!("{n} {v:.4}")).collect::<Vec<_>>().join(", ")
        );
        history.push(json!({
            "round": round,
            "controller_step_cost_mean": controller_cost,
            "controller_step_costs": costs,
            "passive_cost_before": c_now,
            "passive_cost_after": c_best,
            "passive_evaluations": evaluations,
            "passive": NbdlPassive::NAMES.iter().zip(&theta).map(|(n, v)| (n.to_string(), json!(v))).collect::<serde_json::Map<_, _>>(),
        }));
    }
    let command = std::env::args().collect::<Vec<_>>().join(" ");
    let p = NbdlPassive::from_slice(&theta)?;
    let notes = vec![
        format!("NBDL passive fit: runs {}.", run_names.join(", ")),
        format!(
            "Objective: mean over the runs of 1 - ISO/TS 18571 (mean of head_roty_deg, head_x_rel_t1_mm, head_z_rel_t1_mm; 0-0.25 s every 1 ms), head point {}, T1 point {}; per-run {} controllers, {} rounds of block-coordinate descent (controller fits, then PSO {}x{} + Nelder-Mead {} on the passive values at a {} s step); free: {}.",
            opts.head.name(), opts.t1.name(), a.controller, a.rounds, a.passive_swarm, a.passive_generations,
            a.passive_iterations, a.fit.search_dt,
            free.iter().map(|&i| NbdlPassive::NAMES[i]).collect::<Vec<_>>().join(", ")
        ),
        format!(
            "Initial inclination per run: {} (runs: {}).",
            if a.fit.tilt == "auto" {
                "estimated from the run's head-T1 kinematics (collic_control::nbdl::estimate_tilt)".to_string()
            } else {
                format!("{} deg for every run", a.fit.tilt)
            },
            runs.iter()
                .map(|r| {
                    let median = if r.tilt_source == TiltSource::FolderMedian {
                        " (folder median)"
                    } else {
                        ""
                    };
                    format!("{} {:.1} deg{median}", r.label, r.tilt.to_degrees())
                })
                .collect::<Vec<_>>()
                .join(", ")
        ),
        format!("Seed {}; command: {command}", a.fit.seed),
        format!(
            "Costs per round (controller step mean -> passive step): {}.",
            history
                .iter()
                .map(|h| format!(
                    "{:.4} -> {:.4}",
                    h["controller_step_cost_mean"].as_f64().unwrap_or(f64::NAN),
                    h["passive_cost_after"].as_f64().unwrap_or(f64::NAN)
                ))
                .collect::<Vec<_>>()
                .join("; ")
        ),
    ];
    let m = nbdl_with(&base, &p, &notes)?;
    SimModel::new(&m).context("compiling the variant")?;
    m.save(&a.output)
        .with_context(|| format!("writing {}", a.output.display()))?;
    if let Some(rp) = &a.report {
        let doc = json!({
            "schema": "collic-nbdl-passive/1",
            "collic_version": env!("CARGO_PKG_VERSION"),
            "command": command,
            "runs": run_names,
            "controller": a.controller,
            "seed": a.fit.seed,
            "rounds": history,
            "passive": p,
            "wall_s": t_start.elapsed().as_secs_f64(),
        });
        std::fs::write(rp, serde_json::to_string_pretty(&doc)?)
            .with_context(|| format!("writing {}", rp.display()))?;
    }
    println!(
        "wrote {} ({}); {}",
        a.output.display(),
        kind.name(),
        NbdlPassive::NAMES
            .iter()
            .zip(&theta)
            .map(|(n, v)| format!("{n} = {v:.5}"))
            .collect::<Vec<_>>()
            .join(", ")
    );
    Ok(ExitCode::SUCCESS)
}
