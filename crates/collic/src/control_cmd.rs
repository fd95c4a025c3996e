//! Command-line front ends for the `collic` binary: clap argument structs
//! and `run_*` functions returning an exit code. The binary mounts them as
//! `collic controllers` ([`ControllersArgs`], [`run_controllers`]),
//! `collic run` / `collic simulate --scenario` ([`SimulateArgs`],
//! [`run_simulate`]) and `collic analyze freq` ([`AnalyzeFreqArgs`],
//! [`run_analyze_freq`]). Every field is public, so the binary may also
//! fill the structs from its own arguments.
//!
//! Errors are `anyhow` errors whose message names the offending argument
//! or field (unknown controller, parameter or scenario, a value out of its
//! range, a bad scenario file); nothing here panics on user input.

use crate::control_plot::{self as plot, BodeCurve};
use anyhow::{bail, Context, Result};
use collic_control::analysis::{
    self, load_reference, FreqSpec, FrequencyPoint, InputQuantity, Reference,
};
use collic_control::scenario::{self, Scenario};
use collic_control::{build, build_table, registry, schema, ControllerKind, Params};
use collic_sim::{ChannelSet, Controller};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::ExitCode;

use crate::inputs::{load_scenario, prepare_model, DEFAULT_MODEL};
use collic_control::request::simulate_scenario;

/// Arguments of `collic controllers`.
#[derive(Debug, Clone, Default, clap::Args)]
pub struct ControllersArgs {
    /// Print JSON (an array of controllers with their parameter schemas).
    #[arg(long)]
    pub json: bool,
}

/// Every controller with its parameters as JSON.
pub fn controllers_json() -> serde_json::Value {
    serde_json::Value::Array(
        registry()
            .into_iter()
            .map(|(k, specs)| {
                serde_json::json!({
                    "name": k.name(),
                    "summary": k.summary(),
                    "parameters": specs,
                })
            })
            .collect(),
    )
}

/// Every controller with its parameters as text: per controller a
/// `name - summary` line, then one line per parameter (name, unit,
/// default, `[min, max]`, description; per-group overrides show the shared
/// parameter they default to).
pub fn controllers_text() -> String {
    let reg = registry();
    let default_of = |p: &collic_control::ParamSpec| match &p.inherits {
        Some(parent) => format!("= {parent}"),
        None => format!("{}", p.default),
    };
    let specs = || reg.iter().flat_map(|(_, v)| v.iter());
    let wn = specs().map(|p| p.name.len()).max().unwrap_or(4).max(4);
    let wu = specs().map(|p| p.unit.len()).max().unwrap_or(4).max(4);
    let wd = specs()
        .map(|p| default_of(p).len())
        .max()
        .unwrap_or(7)
        .max(7);
    let wr = specs()
        .map(|p| format!("[{}, {}]", p.min, p.max).len())
        .max()
        .unwrap_or(5)
        .max(5);
    let mut s = String::new();
    for (k, specs) in &reg {
        s += &format!("{} - {}\n", k.name(), k.summary());
        if specs.is_empty() {
            s += "    (no parameters)\n";
            s.push('\n');
            continue;
        }
        s += &format!(
            "    {:<wn$}  {:<wu$}  {:<wd$}  {:<wr$}  description\n",
            "name", "unit", "default", "range"
        );
        for p in specs {
            s += &format!(
                "    {:<wn$}  {:<wu$}  {:<wd$}  {:<wr$}  {}\n",
                p.name,
                p.unit,
                default_of(p),
                format!("[{}, {}]", p.min, p.max),
                p.description
            );
        }
        s.push('\n');
    }
    s
}

/// `collic controllers`: list every controller with its parameters (name,
/// unit, default, min, max, description), as text or `--json`.
pub fn run_controllers(args: &ControllersArgs) -> Result<ExitCode> {
    if args.json {
        println!("{}", serde_json::to_string_pretty(&controllers_json())?);
    } else {
        print!("{}", controllers_text());
    }
    Ok(ExitCode::SUCCESS)
}

/// Which simulator channels `simulate` records.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, clap::ValueEnum)]
pub enum ChannelsArg {
    /// Coordinates and head kinematics.
    Minimal,
    /// Plus thorax and per-muscle channels.
    #[default]
    Default,
    /// Everything, including all coordinates, energies and markers.
    All,
}

impl ChannelsArg {
    /// The channel set.
    pub fn set(self) -> ChannelSet {
        match self {
            ChannelsArg::Minimal => ChannelSet::minimal(),
            ChannelsArg::Default => ChannelSet::default(),
            ChannelsArg::All => ChannelSet::all(),
        }
    }
}

/// Arguments of `collic run` (or `collic simulate --scenario`).
#[derive(Debug, Clone, clap::Args)]
pub struct SimulateArgs {
    /// Scenario: a built-in name (dil-braking, jari-rear-3.6g,
    /// keshner-multisine, nbdl-frontal, lateral-pulse), a scenario file
    /// (.json or .toml) or an NBDL-format CSV (.csv).
    #[arg(long)]
    pub scenario: String,
    /// Scenario parameter NAME=VALUE, repeatable (built-ins: see their
    /// schema, e.g. duration=10, peak_g=6; files: duration only).
    #[arg(long = "scenario-param", value_name = "NAME=VALUE")]
    pub scenario_param: Vec<String>,
    /// Controller: reflex, pd, pid-ccr, vcr-ccr, mma, cma, oma, passive, table.
    #[arg(long)]
    pub controller: String,
    /// Controller parameter NAME=VALUE, repeatable (`collic controllers` lists them).
    #[arg(long = "param", value_name = "NAME=VALUE")]
    pub param: Vec<String>,
    /// Excitation time table (CSV, `time_s` then muscle or group columns)
    /// for `--controller table`.
    #[arg(long)]
    pub excitation_table: Option<PathBuf>,
    /// Model file.
    #[arg(long, default_value = DEFAULT_MODEL)]
    pub model: PathBuf,
    /// Channel set to record.
    #[arg(long, value_enum, default_value_t = ChannelsArg::Default)]
    pub channels: ChannelsArg,
    /// Output file: .csv or .json (every recorded channel, then the
    /// scenario's measured channels as `scenario_<name>`).
    #[arg(short, long)]
    pub output: PathBuf,
    /// Also draw head kinematics and mean activation to this .svg file.
    #[arg(long)]
    pub plot: Option<PathBuf>,
}

/// Parse `NAME=VALUE` pairs (repeatable; each may also be a
/// comma-separated list) into a map; `what` names the flag in errors.
pub fn parse_params(items: &[String], what: &str) -> Result<BTreeMap<String, f64>> {
    collic_control::request::parse_assignments(&items.join(","), what)
        .map_err(|e| anyhow::anyhow!("{} {}", e.field, e.reason))
}

fn parse_controller(name: &str) -> Result<ControllerKind> {
    name.parse::<ControllerKind>()
        .map_err(|e| anyhow::anyhow!("--controller: {e}"))
}

fn output_kind(path: &Path) -> Result<&'static str> {
    match path
        .extension()
        .and_then(|e| e.to_str())
        .map(str::to_ascii_lowercase)
        .as_deref()
    {
        Some("csv") => Ok("csv"),
        Some("json") => Ok("json"),
        _ => bail!("--output {}: use a .csv or .json file name", path.display()),
    }
}

fn write_text(path: &Path, text: &str) -> Result<()> {
    if let Some(dir) = path.parent() {
        if !dir.as_os_str().is_empty() {
            std::fs::create_dir_all(dir)
                .with_context(|| format!("creating folder {}", dir.display()))?;
        }
    }
    std::fs::write(path, text).with_context(|| format!("writing {}", path.display()))
}

/// `collic run`: simulate any scenario with any controller, write every
/// channel (CSV or JSON) and optionally an SVG of head kinematics and mean
/// activation. `Stim_init` comes from [`settle`]. Prints a summary line
/// to stderr.
pub fn run_simulate(args: &SimulateArgs) -> Result<ExitCode> {
    let kind = parse_controller(&args.controller)?;
    let params = parse_params(&args.param, "--param")?;
    let sc_params = parse_params(&args.scenario_param, "--scenario-param")?;
    // Validate everything cheap before settling and simulating.
    Params::resolve(kind.name(), &schema(kind), &params).context("--param")?;
    let fmt = output_kind(&args.output)?;
    if let Some(p) = &args.plot {
        plot::check_svg_path(p)?;
    }
    if args.excitation_table.is_some() && kind != ControllerKind::Table {
        bail!("--excitation-table: only with --controller table");
    }
    let sc = load_scenario(&args.scenario, &sc_params).context("--scenario")?;
    let (_models, pm, _) = prepare_model(&args.model, 0.0)?;
    let (model, si) = (&pm.model, &pm.stim_init);
    sc.validate_for(model)
        .with_context(|| format!("scenario `{}`", sc.name))?;
    let mut ctrl: Box<dyn Controller + Send> = match &args.excitation_table {
        Some(path) => {
            if !params.is_empty() {
                bail!("--param: `table` with --excitation-table takes no parameters");
            }
            let text = std::fs::read_to_string(path)
                .with_context(|| format!("--excitation-table {}: reading", path.display()))?;
            Box::new(
                build_table(&text, model, si)
                    .with_context(|| format!("--excitation-table {}", path.display()))?,
            )
        }
        None => build(kind, &params, model, si)?,
    };
    let t0 = std::time::Instant::now();
    let (resp, out) = simulate_scenario(model, &sc, ctrl.as_mut(), args.channels.set())
        .with_context(|| format!("simulating `{}` with `{}`", sc.name, kind.name()))?;
    let wall = t0.elapsed().as_secs_f64();
    let text = if fmt == "json" {
        serde_json::to_string(&out.to_json())?
    } else {
        out.to_csv()
    };
    write_text(&args.output, &text)?;
    if let Some(p) = &args.plot {
        let title = format!(
            "{} / {}{}",
            sc.name,
            kind.name(),
            if params.is_empty() {
                String::new()
            } else {
                format!(
                    " ({})",
                    params
                        .iter()
                        .map(|(k, v)| format!("{k}={v}"))
                        .collect::<Vec<_>>()
                        .join(", ")
                )
            }
        );
        plot::kinematics_svg(&resp, p, &title)?;
    }
    eprintln!(
        "{} with {}: {} s simulated in {:.0} ms; {} rows x {} channels -> {}{}",
        sc.name,
        kind.name(),
        sc.duration,
        wall * 1e3,
        out.rows(),
        out.names.len(),
        args.output.display(),
        args.plot
            .as_ref()
            .map(|p| format!(", plot -> {}", p.display()))
            .unwrap_or_default()
    );
    Ok(ExitCode::SUCCESS)
}

/// Input quantity of `analyze freq` (clap form of [`InputQuantity`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, clap::ValueEnum)]
pub enum InputQuantityArg {
    /// Gain per unit input displacement (deg/m for the defaults).
    #[default]
    Displacement,
    /// Per unit input velocity (deg/(m/s)).
    Velocity,
    /// Per unit input acceleration (deg/(m/s^2)).
    Acceleration,
}

impl From<InputQuantityArg> for InputQuantity {
    fn from(q: InputQuantityArg) -> Self {
        match q {
            InputQuantityArg::Displacement => InputQuantity::Displacement,
            InputQuantityArg::Velocity => InputQuantity::Velocity,
            InputQuantityArg::Acceleration => InputQuantity::Acceleration,
        }
    }
}

/// Arguments of `collic analyze freq`.
#[derive(Debug, Clone, clap::Args)]
pub struct AnalyzeFreqArgs {
    /// Multisine scenario: built-in name or .json/.toml file.
    #[arg(long, default_value = "keshner-multisine")]
    pub scenario: String,
    /// Scenario parameter NAME=VALUE, repeatable (e.g. duration=15).
    #[arg(long = "scenario-param", value_name = "NAME=VALUE")]
    pub scenario_param: Vec<String>,
    /// Controller (must have a `ccr` parameter unless --ccr is empty).
    #[arg(long, default_value = "pid-ccr")]
    pub controller: String,
    /// Controller parameter NAME=VALUE, repeatable.
    #[arg(long = "param", value_name = "NAME=VALUE")]
    pub param: Vec<String>,
    /// Co-contraction ratios (fractions 0-1), one run each; an empty value
    /// (`--ccr=`) runs the controller once with its parameters as given.
    #[arg(long, value_delimiter = ',', default_value = "0,0.2")]
    pub ccr: Vec<String>,
    /// Output channel: a measured channel of the scenario or a simulator channel.
    #[arg(long, default_value = "head_flexion_deg")]
    pub output_channel: String,
    /// Input channel: a measured channel of the scenario or a simulator channel.
    #[arg(long, default_value = "t1_x_m")]
    pub input_channel: String,
    /// Express gains per unit input displacement, velocity or acceleration.
    #[arg(long, value_enum, default_value_t = InputQuantityArg::Displacement)]
    pub input_quantity: InputQuantityArg,
    /// Excitation frequencies (Hz, comma separated); default: the scenario's multisine.
    #[arg(long, value_delimiter = ',')]
    pub frequencies: Vec<f64>,
    /// Steady-state window START,END (s); default: the scenario's window.
    #[arg(long, value_delimiter = ',', allow_hyphen_values = true)]
    pub window: Vec<f64>,
    /// Model file.
    #[arg(long, default_value = DEFAULT_MODEL)]
    pub model: PathBuf,
    /// Folder of the digitised Happee 2017 data (default:
    /// $COLLIC_SHARED/data/happee2017-b1ec-digitized, COLLIC_SHARED defaulting to ../shared).
    #[arg(long)]
    pub reference_dir: Option<PathBuf>,
    /// Write the table (one row per CCR and frequency) as CSV here.
    #[arg(short, long)]
    pub output: Option<PathBuf>,
    /// Write a Bode plot (.svg) here.
    #[arg(long)]
    pub plot: Option<PathBuf>,
    /// Print the table as JSON instead of text.
    #[arg(long)]
    pub json: bool,
}

/// One analysed run of `analyze freq`.
#[derive(Debug, Clone, serde::Serialize)]
pub struct FreqRun {
    /// CCR of the run (None: the parameters as given).
    pub ccr: Option<f64>,
    /// Legend label.
    pub label: String,
    /// The response (gains per the requested input quantity).
    pub points: Vec<FrequencyPoint>,
    /// Fit quality of the output (R^2).
    pub output_r_squared: f64,
    /// Fit quality of the input (R^2).
    pub input_r_squared: f64,
}

/// Result of [`analyze_freq`].
#[derive(Debug, Clone, serde::Serialize)]
pub struct FreqReport {
    /// Scenario name.
    pub scenario: String,
    /// Controller name.
    pub controller: String,
    /// Output channel.
    pub output: String,
    /// Input channel.
    pub input: String,
    /// Gain unit, e.g. `deg/m`.
    pub gain_unit: String,
    /// Steady-state window (s).
    pub window: (f64, f64),
    /// The runs.
    pub runs: Vec<FreqRun>,
    /// Reference data, if found.
    pub reference: Option<Reference>,
    /// Why there is no reference, if there is none.
    pub reference_note: Option<String>,
}

fn unit_of(sc: &Scenario, name: &str) -> String {
    if let Some(c) = sc.output.channels.iter().find(|c| c.name == name) {
        return c.unit.clone();
    }
    for (suffix, unit) in [
        ("_deg", "deg"),
        ("_rad_s2", "rad/s^2"),
        ("_rad_s", "rad/s"),
        ("_rad", "rad"),
        ("_m_s2", "m/s^2"),
        ("_m_s", "m/s"),
        ("_mm", "mm"),
        ("_m", "m"),
    ] {
        if name.ends_with(suffix) {
            return unit.into();
        }
    }
    "1".into()
}

fn gain_unit(out_unit: &str, in_unit: &str, q: InputQuantity) -> String {
    match q {
        InputQuantity::Displacement => format!("{out_unit}/{in_unit}"),
        InputQuantity::Velocity => format!("{out_unit}/({in_unit}/s)"),
        InputQuantity::Acceleration => format!("{out_unit}/({in_unit}/s^2)"),
    }
}

/// Run the frequency analysis of `args` (no printing): one simulation per
/// CCR value, the sine fit, and the reference data when found.
pub fn analyze_freq(args: &AnalyzeFreqArgs) -> Result<FreqReport> {
    let kind = parse_controller(&args.controller)?;
    let params = parse_params(&args.param, "--param")?;
    let sc_params = parse_params(&args.scenario_param, "--scenario-param")?;
    let specs = schema(kind);
    Params::resolve(kind.name(), &specs, &params).context("--param")?;
    let mut ccrs: Vec<Option<f64>> = vec![];
    for c in args.ccr.iter().map(|s| s.trim()).filter(|s| !s.is_empty()) {
        let x: f64 = c
            .parse()
            .map_err(|_| anyhow::anyhow!("--ccr: `{c}` is not a number"))?;
        ccrs.push(Some(x));
    }
    if ccrs.is_empty() {
        ccrs.push(None);
    } else {
        if !specs.iter().any(|s| s.name == "ccr") {
            bail!(
                "--ccr: controller `{}` has no `ccr` parameter (use pid-ccr, or --ccr= to run once)",
                kind.name()
            );
        }
        if params.contains_key("ccr") {
            bail!("--param ccr: give co-contraction ratios with --ccr instead");
        }
        for c in ccrs.iter().flatten() {
            let mut p = params.clone();
            p.insert("ccr".into(), *c);
            Params::resolve(kind.name(), &specs, &p).map_err(|e| anyhow::anyhow!("--ccr: {e}"))?;
        }
    }
    if let Some(p) = &args.output {
        if !p
            .extension()
            .and_then(|e| e.to_str())
            .is_some_and(|e| e.eq_ignore_ascii_case("csv"))
        {
            bail!(
                "--output {}: the table is written as CSV; use a .csv file name",
                p.display()
            );
        }
    }
    if let Some(p) = &args.plot {
        plot::check_svg_path(p)?;
    }
    let sc = load_scenario(&args.scenario, &sc_params).context("--scenario")?;
    let mut spec = if args.frequencies.is_empty() {
        FreqSpec::for_scenario(&sc).context("--frequencies")?
    } else {
        FreqSpec {
            output: String::new(),
            input: String::new(),
            frequencies: args.frequencies.clone(),
            window: sc
                .window
                .map(|w| (w.start, w.end))
                .unwrap_or((0.5 * sc.duration, sc.duration)),
        }
    };
    spec.output = args.output_channel.clone();
    spec.input = args.input_channel.clone();
    if !args.window.is_empty() {
        if args.window.len() != 2 {
            bail!("--window: expected START,END");
        }
        spec.window = (args.window[0], args.window[1]);
    }
    let (w0, w1) = spec.window;
    if !(w0.is_finite() && w1.is_finite() && w0 >= 0.0 && w0 < w1 && w1 <= sc.duration + 1e-9) {
        bail!(
            "--window: need 0 <= START < END <= duration ({} s), found {w0},{w1}",
            sc.duration
        );
    }
    let (_models, pm, _) = prepare_model(&args.model, 0.0)?;
    let (model, si) = (&pm.model, &pm.stim_init);
    sc.validate_for(model)
        .with_context(|| format!("scenario `{}`", sc.name))?;
    let q: InputQuantity = args.input_quantity.into();
    let mut runs = vec![];
    for ccr in &ccrs {
        let mut p = params.clone();
        if let Some(c) = ccr {
            p.insert("ccr".into(), *c);
        }
        let r = analysis::scenario_response(model, si, &sc, kind, &p, &spec).with_context(
            || match ccr {
                Some(c) => format!("{} with {} at CCR {c}", sc.name, kind.name()),
                None => format!("{} with {}", sc.name, kind.name()),
            },
        )?;
        runs.push(FreqRun {
            ccr: *ccr,
            label: match ccr {
                Some(c) => format!("{} CCR {:.0}%", kind.name(), c * 100.0),
                None => kind.name().to_string(),
            },
            points: r.points.iter().map(|p| p.relative_to(q)).collect(),
            output_r_squared: r.output.r_squared,
            input_r_squared: r.input.r_squared,
        });
    }
    let dir = args
        .reference_dir
        .clone()
        .unwrap_or_else(|| scenario::shared_dir().join(analysis::HAPPEE_DIR));
    let (reference, reference_note) = match load_reference(&dir) {
        Ok(r) => (Some(r), None),
        Err(e) => (None, Some(format!("no reference data: {e}"))),
    };
    Ok(FreqReport {
        scenario: sc.name.clone(),
        controller: kind.name().into(),
        output: spec.output.clone(),
        input: spec.input.clone(),
        gain_unit: gain_unit(&unit_of(&sc, &spec.output), &unit_of(&sc, &spec.input), q),
        window: spec.window,
        runs,
        reference,
        reference_note,
    })
}

impl FreqReport {
    /// The table as text: one row per frequency, gain and phase per run,
    /// the reference interpolated where its frequency range covers the row.
    pub fn text(&self) -> String {
        let mut s = format!(
            "{}: {} / {} with {}, window {}-{} s; gain in {}, phase in deg (+ = output leads)\n",
            self.scenario,
            self.output,
            self.input,
            self.controller,
            self.window.0,
            self.window.1,
            self.gain_unit
        );
        s += &format!("{:>8}", "f (Hz)");
        for r in &self.runs {
            s += &format!(" | {:>21}", r.label);
        }
        if self.reference.is_some() {
            s += &format!(" | {:>21}", "Happee B1EC");
        }
        s.push('\n');
        s += &format!("{:>8}", "");
        for _ in &self.runs {
            s += &format!(" | {:>10} {:>10}", "gain", "phase");
        }
        if self.reference.is_some() {
            s += &format!(" | {:>10} {:>10}", "gain", "phase");
        }
        s.push('\n');
        let n = self.runs.first().map(|r| r.points.len()).unwrap_or(0);
        for k in 0..n {
            let f = self.runs[0].points[k].frequency;
            s += &format!("{f:>8.3}");
            for r in &self.runs {
                let p = &r.points[k];
                s += &format!(" | {:>10.4} {:>10.1}", p.gain, p.phase_deg);
            }
            if let Some(rf) = &self.reference {
                match (rf.gain.at(f), rf.phase_deg.at(f)) {
                    (Some(g), Some(p)) => s += &format!(" | {g:>10.1} {p:>10.1}"),
                    (Some(g), None) => s += &format!(" | {g:>10.1} {:>10}", "-"),
                    (None, Some(p)) => s += &format!(" | {:>10} {p:>10.1}", "-"),
                    (None, None) => s += &format!(" | {:>10} {:>10}", "-", "-"),
                }
            }
            s.push('\n');
        }
        for r in &self.runs {
            s += &format!(
                "{}: fit R^2 input {:.6}, output {:.4}\n",
                r.label, r.input_r_squared, r.output_r_squared
            );
        }
        if self.runs.len() >= 2 {
            let (a, b) = (&self.runs[0], &self.runs[self.runs.len() - 1]);
            let change = |k: usize| (b.points[k].gain / a.points[k].gain - 1.0) * 100.0;
            let all: Vec<String> = (0..a.points.len().min(b.points.len()))
                .map(|k| format!("{:+.0}%", change(k)))
                .collect();
            s += &format!(
                "gain change {} vs {} per frequency: {}\n",
                b.label,
                a.label,
                all.join(" ")
            );
            match a
                .points
                .windows(2)
                .position(|w| w[0].phase_deg > -90.0 && w[1].phase_deg <= -90.0)
            {
                Some(k) => {
                    s += &format!(
                        "{}: phase passes -90 deg (resonance) between {} and {} Hz; there {} changes the gain by {:+.0}% and {:+.0}%\n",
                        a.label,
                        a.points[k].frequency,
                        a.points[k + 1].frequency,
                        b.label,
                        change(k),
                        change(k + 1)
                    )
                }
                None => {
                    s += &format!(
                        "{}: phase does not pass -90 deg within the excitation band\n",
                        a.label
                    )
                }
            }
        }
        match (&self.reference, &self.reference_note) {
            (Some(r), _) => {
                let (lo, hi) = r.gain.range().unwrap_or((f64::NAN, f64::NAN));
                s += &format!(
                    "reference: {}, {lo:.2}-{hi:.2} Hz, interpolated in log f at the frequencies it covers; \
                     a rough plausibility check only: a seat (not torso-fixed) multisine, gain unit not stated \
                     (deg/m = (deg/s^2)/(m/s^2) is the plausible one)\n",
                    r.label
                );
            }
            (None, Some(n)) => s += &format!("{n}\n"),
            _ => {}
        }
        s
    }

    /// The table as CSV: `label,ccr,frequency_hz,gain,phase_deg,
    /// input_amplitude,output_amplitude,reference_gain,reference_phase_deg`.
    pub fn csv(&self) -> String {
        let mut s = format!(
            "label,ccr,frequency_hz,gain_{},phase_deg,input_amplitude,output_amplitude,reference_gain,reference_phase_deg\n",
            self.gain_unit
                .replace('/', "_per_")
                .replace(['(', ')'], "")
                .replace('^', "")
        );
        for r in &self.runs {
            for p in &r.points {
                let (rg, rp) = match &self.reference {
                    Some(rf) => (rf.gain.at(p.frequency), rf.phase_deg.at(p.frequency)),
                    None => (None, None),
                };
                let opt = |x: Option<f64>| x.map(|v| v.to_string()).unwrap_or_default();
                s += &format!(
                    "{},{},{},{},{},{},{},{},{}\n",
                    r.label,
                    opt(r.ccr),
                    p.frequency,
                    p.gain,
                    p.phase_deg,
                    p.input_amplitude,
                    p.output_amplitude,
                    opt(rg),
                    opt(rp)
                );
            }
        }
        s
    }
}

/// `collic analyze freq`: head-in-space gain and phase per excitation
/// frequency relative to the trunk input, for each CCR; prints the table
/// (with the digitised Happee 2017 points alongside where the frequencies
/// overlap), writes it as CSV with `-o` and a Bode plot with `--plot`.
pub fn run_analyze_freq(args: &AnalyzeFreqArgs) -> Result<ExitCode> {
    let rep = analyze_freq(args)?;
    if args.json {
        println!("{}", serde_json::to_string_pretty(&rep)?);
    } else {
        print!("{}", rep.text());
    }
    if let Some(p) = &args.output {
        write_text(p, &rep.csv())?;
        eprintln!("table -> {}", p.display());
    }
    if let Some(p) = &args.plot {
        let curves: Vec<BodeCurve> = rep
            .runs
            .iter()
            .map(|r| BodeCurve {
                label: r.label.clone(),
                points: r.points.clone(),
            })
            .collect();
        plot::bode_svg(
            &curves,
            rep.reference.as_ref(),
            p,
            &format!("{}: {} / {}", rep.scenario, rep.output, rep.input),
            &format!("gain ({})", rep.gain_unit),
        )?;
        eprintln!("Bode plot -> {}", p.display());
    }
    Ok(ExitCode::SUCCESS)
}

#[cfg(test)]
#[path = "control_cmd_tests.rs"]
mod tests;
