//! Subcommands of the `collic` binary.

use crate::bench;
use crate::inputs::{load_model, read_csv, DEFAULT_MODEL};
use anyhow::{bail, Context, Result};
use clap::{Parser, Subcommand, ValueEnum};
use collic_model::osim::{import_file, ImportOptions};
use collic_model::Model;
use collic_sim::statics::{moment_capacity, muscle_effects, settle, SettleOptions};
use collic_sim::{
    simulate, ChannelSet, ConstantExcitation, Controller, Integrator, Quantity, Signal, SimModel,
    SimOptions, TableExcitation, ThoraxMotion,
};
use std::path::{Path, PathBuf};
use std::process::ExitCode;

#[derive(Parser)]
#[command(
    name = "collic",
    version,
    about = "Calibrate neck-muscle controllers of a head-neck model against volunteer motion data"
)]
struct Cli {
    #[command(subcommand)]
    cmd: Cmd,
}

#[derive(Subcommand)]
enum Cmd {
    /// Model files: import from OpenSim, inspect, muscle effects, variants.
    Model {
        #[command(subcommand)]
        cmd: ModelCmd,
    },
    /// Run one forward simulation and write its channels.
    Simulate(SimulateArgs),
    /// Compute Stim_init (the settling stimulation) and check it holds the head.
    Settle {
        /// Model file.
        #[arg(long, default_value = DEFAULT_MODEL)]
        model: PathBuf,
        /// Lower bound (co-contraction floor) of every stimulation.
        #[arg(long, default_value_t = 0.0)]
        min_stim: f64,
        /// Write the stimulation vector as JSON here.
        #[arg(short, long)]
        output: Option<PathBuf>,
    },
    /// Verify the simulator against reference results.
    Verify {
        #[command(subcommand)]
        cmd: VerifyCmd,
    },
    /// Benchmarks: the braking scenario and the OpenSim thorax-braking fixture.
    Bench(bench::BenchArgs),
    /// Run the calibration service (HTTP API + job workers, SQLite by default;
    /// `--db postgres://...` and `--workers 0` for an API in front of `collic worker`s).
    Serve(ServeCmd),
    /// Run calibration jobs from a shared database, no HTTP (scale-out worker:
    /// `collic worker --db postgres://... [--workers N]`).
    Worker(WorkerCmd),
    /// Calibrate a controller against a measured trace (PSO + bounded refinement).
    Calibrate(Box<crate::fit_cmd::CalibrateArgs>),
    /// Synthesise a trace from a scenario, controller and parameters (optional noise).
    Synth(crate::fit_cmd::SynthArgs),
    /// Rate signals: `rate iso18571 --cases FILE` checks the ISO/TS 18571 implementation.
    Rate(crate::fit_cmd::RateArgs),
    /// List every controller with its parameters (name, unit, default, bounds).
    Controllers(crate::control_cmd::ControllersArgs),
    /// Cluster the stored parameter sets of a controller; optionally sample a fleet.
    Cluster(crate::cluster_cmd::ClusterArgs),
    /// Fleets of occupants: `fleet simulate FLEET --scenario S -o DIR`.
    Fleet {
        #[command(subcommand)]
        cmd: crate::fleet_cmd::FleetCmd,
    },
    /// Validate against real volunteers: `validate nbdl DIR...` fits every NBDL run file.
    Validate {
        #[command(subcommand)]
        cmd: crate::validate_cmd::ValidateCmd,
    },
    /// Campaigns through a running service: `submit` many traces x controllers, `status`.
    Campaign(crate::campaign_cmd::CampaignArgs),
    /// Analyses of simulated responses.
    Analyze {
        #[command(subcommand)]
        cmd: AnalyzeCmd,
    },
    /// The demo job: settle the bundled model, run a braking pulse (out/demo.csv), then calibrate PD to a demo trace through the service on SQLite (out/collic.db).
    Demo {
        /// Output folder.
        #[arg(long, default_value = "out")]
        out: PathBuf,
    },
}

/// `collic serve`: the service's flags plus the models it serves.
#[derive(clap::Args)]
struct ServeCmd {
    #[command(flatten)]
    serve: collic_server::ServeArgs,
    /// Folder of extra model files (`<id>.json`), added to the bundled models.
    #[arg(long, env = "COLLIC_MODELS")]
    models: Option<PathBuf>,
}

/// `collic worker`: the worker's flags plus the models it runs.
#[derive(clap::Args)]
struct WorkerCmd {
    #[command(flatten)]
    worker: collic_server::WorkerArgs,
    /// Folder of extra model files (`<id>.json`), added to the bundled models.
    #[arg(long, env = "COLLIC_MODELS")]
    models: Option<PathBuf>,
}

/// The service's runner over the bundled models plus `dir`; logs what it
/// serves and refuses to start without a model.
fn fit_runner(dir: Option<&Path>) -> Result<std::sync::Arc<crate::runner::FitRunner>> {
    let lib = crate::inputs::model_library(dir)?;
    if lib.is_empty() {
        bail!("no model to serve (the bundled models are missing and --models adds none)");
    }
    let runner = crate::runner::FitRunner::new(lib);
    let catalog = collic_server::JobRunner::catalog(&runner);
    let names = |v: Vec<String>| v.join(", ");
    eprintln!(
        "[collic] models: {}; scenarios: {}; controllers: {}",
        names(
            catalog
                .models
                .iter()
                .map(|m| format!("{} ({})", m.id, m.version))
                .collect()
        ),
        names(catalog.scenarios.iter().map(|s| s.name.clone()).collect()),
        names(catalog.controllers.iter().map(|c| c.name.clone()).collect()),
    );
    if catalog.models.is_empty() {
        bail!("no model to serve: none of the models loads");
    }
    Ok(std::sync::Arc::new(runner))
}

#[derive(Subcommand)]
enum AnalyzeCmd {
    /// Head-in-space gain and phase per excitation frequency of a multisine
    /// scenario (default keshner-multisine), for each CCR; table and Bode plot.
    Freq(crate::control_cmd::AnalyzeFreqArgs),
}

#[derive(Subcommand)]
enum VerifyCmd {
    /// Run every OpenSim reference fixture in DIR through collic; one line per
    /// case, then `N passed, M failed`; exit 1 on any failure.
    Opensim {
        /// Folder in the format of shared/reference/opensim-hyoid.
        dir: PathBuf,
    },
}

#[derive(Subcommand)]
enum ModelCmd {
    /// Import an OpenSim 4 .osim file into collic's JSON model format.
    Import {
        /// The .osim file.
        file: PathBuf,
        /// Output JSON file.
        #[arg(short, long)]
        output: PathBuf,
        /// Model name (default: the output file stem).
        #[arg(long)]
        name: Option<String>,
        /// Citation to record.
        #[arg(long)]
        citation: Option<String>,
        /// Licence to record.
        #[arg(long)]
        license: Option<String>,
        /// Model version to record.
        #[arg(long)]
        version: Option<String>,
    },
    /// Bodies, degrees of freedom, muscles, masses.
    Info {
        /// Model file.
        #[arg(default_value = DEFAULT_MODEL)]
        model: PathBuf,
        /// Print JSON instead of text.
        #[arg(long)]
        json: bool,
    },
    /// Muscle effect database at neutral (locked joints) and moment capacity.
    Effects {
        /// Model file.
        #[arg(default_value = DEFAULT_MODEL)]
        model: PathBuf,
        /// Activation of the effect database.
        #[arg(long, default_value_t = 0.5)]
        activation: f64,
        /// Print JSON instead of text.
        #[arg(long)]
        json: bool,
    },
    /// Derive a documented variant of a model.
    Variant {
        /// Which variant.
        #[arg(value_enum)]
        kind: VariantKind,
        /// Base model file.
        base: PathBuf,
        /// Output file.
        #[arg(short, long)]
        output: PathBuf,
    },
}

#[derive(Clone, Copy, ValueEnum)]
enum VariantKind {
    /// Realistic vertebral inertias and end-of-range stiffening for impacts.
    Impact,
}

#[derive(Clone, Copy, ValueEnum, PartialEq)]
enum Channels {
    /// Coordinates and head kinematics.
    Minimal,
    /// Plus thorax and per-muscle channels.
    Default,
    /// Everything, including all coordinates, energies and markers.
    All,
}

#[derive(Clone, Copy, ValueEnum)]
enum IntegratorArg {
    /// Fixed-step 4th-order Runge-Kutta.
    Rk4,
    /// Adaptive Dormand-Prince 5(4).
    Dopri5,
}

/// Arguments of `collic simulate`. With `--scenario` the run is defined by a
/// scenario (built-in name or .json/.toml file) and a controller with named
/// parameters; without it, by the low-level flags (pulses, thorax CSV,
/// constant or tabulated excitation).
#[derive(clap::Args)]
pub struct SimulateArgs {
    /// Scenario: built-in name (`collic controllers` lists controllers;
    /// built-ins: dil-braking, jari-rear-3.6g, keshner-multisine, nbdl-frontal,
    /// lateral-pulse) or a .json/.toml/NBDL-format .csv file.
    #[arg(long)]
    scenario: Option<String>,
    /// Scenario parameter `NAME=VALUE` (repeatable).
    #[arg(
        long = "scenario-param",
        value_name = "NAME=VALUE",
        requires = "scenario"
    )]
    scenario_param: Vec<String>,
    /// Controller (with --scenario): reflex, pd, pid-ccr, vcr-ccr, mma, cma, oma, passive, table.
    #[arg(long, requires = "scenario")]
    controller: Option<String>,
    /// An occupant file (`collic-occupant/1`, from a `format=collic` fleet
    /// export): its model, controller and parameters (with --scenario).
    #[arg(long, requires = "scenario", conflicts_with_all = ["controller", "param"])]
    occupant: Option<PathBuf>,
    /// Controller parameter `NAME=VALUE` (repeatable or comma-separated).
    #[arg(long = "param", value_name = "NAME=VALUE", requires = "scenario")]
    param: Vec<String>,
    /// SVG plot of head kinematics and mean activation (with --scenario).
    #[arg(long, requires = "scenario")]
    plot: Option<PathBuf>,
    /// Model file.
    #[arg(long, default_value = DEFAULT_MODEL)]
    model: PathBuf,
    /// Duration (s).
    #[arg(long, default_value_t = 1.0)]
    duration: f64,
    /// Step (s): RK4 step or Dopri5 initial step.
    #[arg(long, default_value_t = 5e-4)]
    dt: f64,
    /// Integrator.
    #[arg(long, value_enum, default_value_t = IntegratorArg::Rk4)]
    integrator: IntegratorArg,
    /// Dopri5 relative tolerance.
    #[arg(long, default_value_t = 1e-8)]
    rtol: f64,
    /// Output interval (s).
    #[arg(long, default_value_t = 1e-3)]
    output_interval: f64,
    /// Constant excitation of every muscle (default: Stim_init).
    #[arg(long)]
    excitation: Option<f64>,
    /// Add this to Stim_init for every muscle (ignored with --excitation).
    #[arg(long, default_value_t = 0.0)]
    stim_offset: f64,
    /// Excitation time table: CSV with `time_s` and one column per muscle (by name) or one `all` column.
    #[arg(long)]
    excitation_table: Option<PathBuf>,
    /// Thorax motion CSV: `time_s` plus columns `<coord>_m`/`<coord>_rad` (displacement) or
    /// `<coord>_m_s2`/`<coord>_rad_s2` (acceleration) for thorax coordinates.
    #[arg(long)]
    thorax: Option<PathBuf>,
    /// A sin^2 pulse `COORD:AMPLITUDE:START:DURATION:acc|disp` (repeatable).
    #[arg(long)]
    pulse: Vec<String>,
    /// Turn activation dynamics off (activation = excitation).
    #[arg(long)]
    no_activation_dynamics: bool,
    /// Turn gravity off.
    #[arg(long)]
    no_gravity: bool,
    /// Initial independent coordinate `NAME=VALUE` (rad), repeatable.
    #[arg(long = "init")]
    init: Vec<String>,
    /// Channel set.
    #[arg(long, value_enum, default_value_t = Channels::Default)]
    channels: Channels,
    /// Output file: `.csv` or `.json`.
    #[arg(short, long)]
    output: PathBuf,
}

/// Entry point.
pub fn main() -> ExitCode {
    let cli = Cli::parse();
    match run(cli) {
        Ok(code) => code,
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::from(2)
        }
    }
}

fn run(cli: Cli) -> Result<ExitCode> {
    match cli.cmd {
        Cmd::Verify {
            cmd: VerifyCmd::Opensim { dir },
        } => {
            let results = collic_sim::verify::verify_dir(&dir, &Default::default())?;
            let mut pass = 0;
            for r in &results {
                println!("{}", r.line());
                if r.passed() {
                    pass += 1;
                }
            }
            let fail = results.len() - pass;
            println!("{pass} passed, {fail} failed");
            Ok(if fail == 0 {
                ExitCode::SUCCESS
            } else {
                ExitCode::from(1)
            })
        }
        Cmd::Model { cmd } => model_cmd(cmd),
        Cmd::Simulate(a) => {
            simulate_cmd(a)?;
            Ok(ExitCode::SUCCESS)
        }
        Cmd::Settle {
            model,
            min_stim,
            output,
        } => {
            let (_, sm) = load_model(&model)?;
            let s = settle(
                &sm,
                &SettleOptions {
                    min_stim,
                    ..Default::default()
                },
            )?;
            let mean = s.stim_init.iter().sum::<f64>() / s.stim_init.len() as f64;
            let max = s.stim_init.iter().cloned().fold(0.0, f64::max);
            println!(
                "Stim_init: mean {mean:.4}, max {max:.4}, equilibrium residual {:.2e} N m, {} Newton iterations",
                s.residual, s.iterations
            );
            if let (Some(w), Some(p)) = (s.check_max_rotation_deg, s.check_passed) {
                println!(
                    "check: head rotation relative to T1 over 2 s stays within {w:.4} deg: {}",
                    if p {
                        "PASS (<= 1 deg)"
                    } else {
                        "FAIL (> 1 deg)"
                    }
                );
            }
            if let Some(o) = output {
                let names: Vec<&str> = sm.muscles.iter().map(|m| m.name.as_str()).collect();
                let j = serde_json::json!({"muscles": names, "stim_init": s.stim_init, "residual_nm": s.residual,
                    "check_max_rotation_deg": s.check_max_rotation_deg, "check_passed": s.check_passed});
                std::fs::write(&o, serde_json::to_string_pretty(&j)?)?;
            }
            Ok(if s.check_passed == Some(false) {
                ExitCode::from(1)
            } else {
                ExitCode::SUCCESS
            })
        }
        Cmd::Bench(a) => bench::run(a),
        Cmd::Serve(a) => {
            let runner = fit_runner(a.models.as_deref())?;
            collic_server::run_serve(a.serve, runner)?;
            Ok(ExitCode::SUCCESS)
        }
        Cmd::Worker(a) => {
            let runner = fit_runner(a.models.as_deref())?;
            collic_server::run_worker(a.worker, runner)?;
            Ok(ExitCode::SUCCESS)
        }
        Cmd::Calibrate(a) => crate::fit_cmd::run_calibrate(*a),
        Cmd::Synth(a) => crate::fit_cmd::run_synth(a),
        Cmd::Rate(a) => crate::fit_cmd::run_rate(a),
        Cmd::Controllers(a) => crate::control_cmd::run_controllers(&a),
        Cmd::Cluster(a) => crate::cluster_cmd::run(a),
        Cmd::Fleet { cmd } => crate::fleet_cmd::run(cmd),
        Cmd::Validate { cmd } => crate::validate_cmd::run(cmd),
        Cmd::Campaign(a) => crate::campaign_cmd::run(a),
        Cmd::Analyze {
            cmd: AnalyzeCmd::Freq(a),
        } => crate::control_cmd::run_analyze_freq(&a),
        Cmd::Demo { out } => {
            demo(&out)?;
            Ok(ExitCode::SUCCESS)
        }
    }
}

fn model_cmd(cmd: ModelCmd) -> Result<ExitCode> {
    match cmd {
        ModelCmd::Import {
            file,
            output,
            name,
            citation,
            license,
            version,
        } => {
            let name =
                name.or_else(|| output.file_stem().map(|s| s.to_string_lossy().into_owned()));
            let mut m = import_file(
                &file,
                &ImportOptions {
                    name,
                    citation,
                    license,
                },
            )?;
            if let Some(v) = version {
                m.version = v;
            }
            for ig in &m.ignored {
                eprintln!("note: left out {}: {}", ig.path, ig.reason);
            }
            m.save(&output)?;
            println!(
                "wrote {}: {} bodies, {} joints, {} coordinates, {} couplers, {} bushings, {} muscles, {} groups, {} sensors",
                output.display(), m.bodies.len(), m.joints.len(), m.coordinates.len(), m.couplers.len(),
                m.bushings.len(), m.muscles.len(), m.groups.len(), m.sensors.len()
            );
        }
        ModelCmd::Info { model, json } => {
            let (m, sm) = load_model(&model)?;
            let bodies: Vec<serde_json::Value> = m
                .bodies
                .iter()
                .map(|b| serde_json::json!({"name": b.name, "mass_kg": b.mass, "inertia_kg_m2": b.inertia}))
                .collect();
            let info = serde_json::json!({
                "name": m.name, "version": m.version, "citation": m.provenance.citation,
                "license": m.provenance.license,
                "bodies": bodies, "moving_bodies": sm.bodies.iter().map(|b| &b.name).collect::<Vec<_>>(),
                "dofs": sm.q_names, "prescribed": sm.p_names, "muscles": sm.nm(),
                "neck_and_head_mass_kg": sm.neck_mass(),
                "groups": m.groups.iter().map(|g| serde_json::json!({"name": g.name, "members": g.members.len()})).collect::<Vec<_>>(),
                "bushings": m.bushings.len(), "end_of_range": m.bushings.iter().any(|b| b.end_of_range.is_some()),
            });
            if json {
                println!("{}", serde_json::to_string_pretty(&info)?);
            } else {
                println!("model {} (version {})", m.name, m.version);
                println!("  citation: {}", m.provenance.citation);
                println!("  licence:  {}", m.provenance.license);
                println!("  bodies ({}):", m.bodies.len());
                for b in &m.bodies {
                    println!(
                        "    {:<10} {:>8.4} kg  I = ({:.3e}, {:.3e}, {:.3e}) kg m^2",
                        b.name, b.mass, b.inertia[0], b.inertia[1], b.inertia[2]
                    );
                }
                println!(
                    "  degrees of freedom ({}): {}",
                    sm.nq(),
                    sm.q_names.join(", ")
                );
                println!(
                    "  prescribed thorax coordinates ({}): {}",
                    sm.np(),
                    sm.p_names.join(", ")
                );
                println!("  moving mass (C1..C7 + head): {:.3} kg", sm.neck_mass());
                println!(
                    "  muscles: {}, groups: {}, bushings: {}{}",
                    sm.nm(),
                    m.groups.len(),
                    m.bushings.len(),
                    if m.bushings.iter().any(|b| b.end_of_range.is_some()) {
                        " (with end-of-range stiffening)"
                    } else {
                        ""
                    }
                );
                for g in &m.groups {
                    println!("    group {:<16} {} muscles", g.name, g.members.len());
                }
            }
        }
        ModelCmd::Effects {
            model,
            activation,
            json,
        } => {
            let (_, sm) = load_model(&model)?;
            let e = muscle_effects(&sm, &[], activation)?;
            let cap = moment_capacity(&sm, &[])?;
            if json {
                println!(
                    "{}",
                    serde_json::to_string_pretty(
                        &serde_json::json!({"effects": e, "capacity": cap})
                    )?
                );
            } else {
                println!(
                    "muscle effect database: active generalised moments (N m) at activation {activation}, neutral posture, locked joints"
                );
                print!("{:<24}", "muscle");
                for c in &e.coordinates {
                    print!("{c:>10}");
                }
                println!();
                for (i, n) in e.muscles.iter().enumerate() {
                    print!("{n:<24}");
                    for v in &e.moments[i] {
                        print!("{v:>10.3}");
                    }
                    println!();
                }
                println!("\nmoment-generating capacity at full activation (N m), neutral posture:");
                println!(
                    "{:<10}{:>12}{:>12}   (pitch: + extension / - flexion; roll: + right bend; yaw: + left turn)",
                    "coord", "positive", "negative"
                );
                for c in &cap {
                    println!(
                        "{:<10}{:>12.2}{:>12.2}",
                        c.coordinate, c.positive, c.negative
                    );
                }
            }
        }
        ModelCmd::Variant { kind, base, output } => {
            let m = Model::load(&base).with_context(|| format!("loading {}", base.display()))?;
            let v = match kind {
                VariantKind::Impact => collic_model::variants::impact(&m)?,
            };
            SimModel::new(&v).context("compiling the variant")?;
            v.save(&output)?;
            println!("wrote {} ({})", output.display(), v.description);
        }
    }
    Ok(ExitCode::SUCCESS)
}

/// Parse `COORD:AMP:START:DUR:acc|disp`.
fn parse_pulse(s: &str) -> Result<(String, Signal)> {
    let p: Vec<&str> = s.split(':').collect();
    if p.len() != 5 {
        bail!("--pulse `{s}`: expected COORD:AMPLITUDE:START:DURATION:acc|disp");
    }
    let num = |i: usize, what: &str| -> Result<f64> {
        p[i].parse::<f64>()
            .ok()
            .filter(|x| x.is_finite())
            .with_context(|| format!("--pulse `{s}`: {what} `{}` is not a number", p[i]))
    };
    let quantity = match p[4] {
        "acc" => Quantity::Acceleration,
        "disp" => Quantity::Displacement,
        o => bail!("--pulse `{s}`: kind must be acc or disp, found `{o}`"),
    };
    Ok((
        p[0].to_string(),
        Signal::Sin2Pulse {
            amplitude: num(1, "amplitude")?,
            start: num(2, "start")?,
            duration: num(3, "duration")?,
            quantity,
        },
    ))
}

fn thorax_from_csv(path: &Path, sm: &SimModel) -> Result<ThoraxMotion> {
    let (h, rows) = read_csv(path)?;
    let ti = h
        .iter()
        .position(|c| c == "time_s")
        .with_context(|| format!("{}: column `time_s` missing", path.display()))?;
    let t: Vec<f64> = rows.iter().map(|r| r[ti]).collect();
    let mut motion = ThoraxMotion::fixed();
    for (ci, name) in h.iter().enumerate() {
        if ci == ti {
            continue;
        }
        let (coord, q) = if let Some(c) = name
            .strip_suffix("_m_s2")
            .or_else(|| name.strip_suffix("_rad_s2"))
        {
            (c, Quantity::Acceleration)
        } else if let Some(c) = name
            .strip_suffix("_m")
            .or_else(|| name.strip_suffix("_rad"))
        {
            (c, Quantity::Displacement)
        } else {
            bail!(
                "{}: column `{name}` must end in _m, _rad, _m_s2 or _rad_s2",
                path.display()
            );
        };
        if sm.p_index(coord).is_none() {
            bail!(
                "{}: column `{name}`: `{coord}` is not a thorax coordinate ({})",
                path.display(),
                sm.p_names.join(", ")
            );
        }
        let v: Vec<f64> = rows.iter().map(|r| r[ci]).collect();
        motion = motion.with(
            coord,
            Signal::samples(
                &format!("{}:{name}", path.display()),
                t.clone(),
                v,
                q,
                [0.0; 2],
            )?,
        );
    }
    Ok(motion)
}

fn table_from_csv(path: &Path, sm: &SimModel) -> Result<TableExcitation> {
    let (h, rows) = read_csv(path)?;
    let ti = h
        .iter()
        .position(|c| c == "time_s")
        .with_context(|| format!("{}: column `time_s` missing", path.display()))?;
    let all = h.iter().position(|c| c == "all");
    let cols: Vec<Option<usize>> = sm
        .muscles
        .iter()
        .map(|m| h.iter().position(|c| c == &m.name))
        .collect();
    if all.is_none() && cols.iter().any(|c| c.is_none()) {
        let missing: Vec<&str> = sm
            .muscles
            .iter()
            .zip(&cols)
            .filter(|(_, c)| c.is_none())
            .map(|(m, _)| m.name.as_str())
            .take(5)
            .collect();
        bail!(
            "{}: needs an `all` column or one column per muscle; missing e.g. {}",
            path.display(),
            missing.join(", ")
        );
    }
    Ok(TableExcitation {
        t: rows.iter().map(|r| r[ti]).collect(),
        rows: rows
            .iter()
            .map(|r| {
                cols.iter()
                    .map(|c| match (c, all) {
                        (Some(i), _) => r[*i],
                        (None, Some(a)) => r[a],
                        (None, None) => 0.0,
                    })
                    .collect()
            })
            .collect(),
    })
}

fn simulate_cmd(a: SimulateArgs) -> Result<()> {
    if let Some(scenario) = a.scenario.clone() {
        let args = crate::control_cmd::SimulateArgs {
            scenario,
            scenario_param: a.scenario_param.clone(),
            controller: a.controller.clone().unwrap_or_else(|| "passive".into()),
            param: a.param.clone(),
            excitation_table: a.excitation_table.clone(),
            model: a.model.clone(),
            channels: match a.channels {
                Channels::Minimal => crate::control_cmd::ChannelsArg::Minimal,
                Channels::Default => crate::control_cmd::ChannelsArg::Default,
                Channels::All => crate::control_cmd::ChannelsArg::All,
            },
            output: a.output.clone(),
            plot: a.plot.clone(),
        };
        if let Some(file) = &a.occupant {
            let given = a.model != Path::new(DEFAULT_MODEL);
            crate::fleet_cmd::simulate_occupant(file, args, given)?;
            return Ok(());
        }
        crate::control_cmd::run_simulate(&args)?;
        return Ok(());
    }
    let (_, sm) = load_model(&a.model)?;
    let mut motion = match &a.thorax {
        Some(p) => thorax_from_csv(p, &sm)?,
        None => ThoraxMotion::fixed(),
    };
    for p in &a.pulse {
        let (c, s) = parse_pulse(p)?;
        motion = motion.with(&c, s);
    }
    let mut initial_q = vec![];
    if !a.init.is_empty() {
        initial_q = vec![0.0; sm.nq()];
        for kv in &a.init {
            let (k, v) = kv
                .split_once('=')
                .with_context(|| format!("--init `{kv}`: expected NAME=VALUE"))?;
            let i = sm.q_index(k).with_context(|| {
                format!(
                    "--init `{kv}`: `{k}` is not a coordinate ({})",
                    sm.q_names.join(", ")
                )
            })?;
            initial_q[i] = v
                .parse()
                .with_context(|| format!("--init `{kv}`: `{v}` is not a number"))?;
        }
    }
    let mut ctrl: Box<dyn Controller> = if let Some(t) = &a.excitation_table {
        Box::new(table_from_csv(t, &sm)?)
    } else if let Some(u) = a.excitation {
        Box::new(ConstantExcitation::uniform(sm.nm(), u))
    } else {
        let s = settle(
            &sm,
            &SettleOptions {
                check_duration: 0.0,
                ..Default::default()
            },
        )?;
        Box::new(ConstantExcitation {
            u: s.stim_init
                .iter()
                .map(|x| (x + a.stim_offset).clamp(0.0, 1.0))
                .collect(),
        })
    };
    let opts = SimOptions {
        duration: a.duration,
        dt: a.dt,
        integrator: match a.integrator {
            IntegratorArg::Rk4 => Integrator::Rk4,
            IntegratorArg::Dopri5 => Integrator::Dopri5 {
                rtol: a.rtol,
                atol: a.rtol * 1e-2,
                max_dt: a.output_interval,
            },
        },
        output_interval: a.output_interval,
        activation: collic_sim::ActivationDynamics {
            enabled: !a.no_activation_dynamics,
            ..Default::default()
        },
        gravity: !a.no_gravity,
        initial_q,
        channels: match a.channels {
            Channels::Minimal => ChannelSet::minimal(),
            Channels::Default => ChannelSet::default(),
            Channels::All => ChannelSet::all(),
        },
        ..SimOptions::default()
    };
    let t0 = std::time::Instant::now();
    let resp = simulate(&sm, &motion, ctrl.as_mut(), &opts)?;
    let wall = t0.elapsed().as_secs_f64();
    write_response(&resp, &a.output)?;
    eprintln!(
        "simulated {} s in {:.1} ms: {} rows x {} channels -> {}",
        a.duration,
        wall * 1e3,
        resp.rows(),
        resp.names.len(),
        a.output.display()
    );
    Ok(())
}

/// Write a response as CSV or JSON by extension.
pub fn write_response(resp: &collic_sim::Response, path: &Path) -> Result<()> {
    if let Some(dir) = path.parent() {
        if !dir.as_os_str().is_empty() {
            std::fs::create_dir_all(dir)?;
        }
    }
    let text = match path.extension().and_then(|e| e.to_str()) {
        Some("json") => serde_json::to_string(&resp.to_json())?,
        Some("csv") => resp.to_csv(),
        _ => bail!("output {}: use a .csv or .json file name", path.display()),
    };
    std::fs::write(path, text).with_context(|| format!("writing {}", path.display()))
}

fn demo(out: &Path) -> Result<()> {
    let (_, sm) = load_model(Path::new(DEFAULT_MODEL))?;
    let s = settle(&sm, &SettleOptions::default())?;
    println!(
        "1. settling: Stim_init mean {:.4}; head stays within {:.3} deg over 2 s ({})",
        s.stim_init.iter().sum::<f64>() / s.stim_init.len() as f64,
        s.check_max_rotation_deg.unwrap_or(f64::NAN),
        if s.check_passed == Some(true) {
            "PASS"
        } else {
            "FAIL"
        }
    );
    let motion = ThoraxMotion::braking_pulse(8.0, 0.5, 1.0);
    let mut ctrl = ConstantExcitation {
        u: s.stim_init.iter().map(|x| (x + 0.05).min(1.0)).collect(),
    };
    let opts = SimOptions {
        duration: 2.5,
        ..SimOptions::default()
    };
    let t0 = std::time::Instant::now();
    let resp = simulate(&sm, &motion, &mut ctrl, &opts)?;
    let wall = t0.elapsed().as_secs_f64();
    let path = out.join("demo.csv");
    write_response(&resp, &path)?;
    let flex = resp.channel("head_flexion_rel_t1_deg").unwrap_or_default();
    let peak = flex.iter().cloned().fold(f64::MIN, f64::max);
    println!(
        "2. braking pulse (-8 m/s^2 sin^2, 0.5-1.5 s), Stim_init + 0.05: peak head flexion relative to T1 {peak:.2} deg; 2.5 s simulated in {:.1} ms; wrote {} ({} channels)",
        wall * 1e3,
        path.display(),
        resp.names.len()
    );
    // 3. A demo trace: DiL braking, PD with the paper's Table 1 values, 0.5 mm noise.
    let trace = out.join("demo-trace.csv");
    crate::fit_cmd::run_synth(crate::fit_cmd::SynthArgs {
        scenario: "dil-braking".into(),
        controller: "pd".into(),
        set: vec!["k_p=0.448".into(), "k_d=0.05".into(), "tau=0.1032".into()],
        noise_std: 0.5,
        seed: 7,
        sample_dt: 1e-3,
        dt: None,
        length_unit: "mm".into(),
        angle_unit: "deg".into(),
        model: PathBuf::from(DEFAULT_MODEL),
        min_stim: 0.0,
        output: trace.clone(),
    })?;
    println!(
        "3. demo trace (DiL braking, PD k_p 0.448, k_d 0.05, tau 0.1032, 0.5 mm noise): {}",
        trace.display()
    );
    // 4. Calibrate it through the service on the embedded SQLite store.
    let db = out.join("collic.db");
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()?;
    let result = rt.block_on(async {
        let mut cfg = collic_server::ServerConfig::with_db(&db);
        cfg.bind = "127.0.0.1:0".parse()?;
        let runner = fit_runner(None)?;
        let server = collic_server::Server::bind(&cfg, runner).await?;
        let addr = server.local_addr()?;
        let (stop_tx, stop_rx) = tokio::sync::oneshot::channel::<()>();
        let task = tokio::spawn(server.run_until(async {
            let _ = stop_rx.await;
        }));
        let body = serde_json::json!({
            "subject": "demo", "controller": "pd", "scenario": "dil-braking", "objective": "mse", "seed": 1,
            "trace": {"format": "csv", "content": std::fs::read_to_string(&trace)?},
        });
        let addr_s = addr.to_string();
        let job = tokio::task::spawn_blocking(move || -> Result<serde_json::Value> {
            let (code, b) = crate::http::request(&addr_s, "POST", "/calibrations", &body.to_string())?;
            if code != 202 {
                bail!("POST /calibrations answered {code}: {b}");
            }
            let id = serde_json::from_str::<serde_json::Value>(&b)?["id"]
                .as_str()
                .context("job id")?
                .to_string();
            println!("4. calibration job {id} queued on http://{addr_s} (SQLite store)");
            let t0 = std::time::Instant::now();
            loop {
                let (_, b) = crate::http::request(&addr_s, "GET", &format!("/calibrations/{id}"), "")?;
                let j: serde_json::Value = serde_json::from_str(&b)?;
                match j["status"].as_str() {
                    Some("queued") | Some("running") => {}
                    _ => return Ok(j),
                }
                if t0.elapsed().as_secs() > 900 {
                    bail!("the demo calibration did not finish in 15 minutes");
                }
                std::thread::sleep(std::time::Duration::from_millis(500));
            }
        })
        .await??;
        let _ = stop_tx.send(());
        task.await??;
        Ok::<_, anyhow::Error>(job)
    })?;
    if result["status"] != "succeeded" {
        bail!(
            "the demo calibration ended {}: {}",
            result["status"],
            result["error"]
        );
    }
    let r = &result["result"];
    let wall = r["provenance"]["wall_time"]["total_s"]
        .as_f64()
        .unwrap_or(f64::NAN);
    let evals = r["provenance"]["evaluations"]["total"]
        .as_u64()
        .unwrap_or(0);
    println!(
        "5. fitted: k_p {:.4}, k_d {:.4}, tau {:.4} s (truth 0.448, 0.05, 0.1032); MSE {:.4} mm^2; {evals} simulations in {wall:.1} s; stored as parameter set {} in {}",
        r["parameters"]["k_p"].as_f64().unwrap_or(f64::NAN),
        r["parameters"]["k_d"].as_f64().unwrap_or(f64::NAN),
        r["parameters"]["tau"].as_f64().unwrap_or(f64::NAN),
        r["cost"].as_f64().unwrap_or(f64::NAN),
        r["id"].as_str().unwrap_or("?"),
        db.display()
    );
    std::fs::write(
        out.join("demo-fit.json"),
        serde_json::to_string_pretty(&result)?,
    )?;
    Ok(())
}
