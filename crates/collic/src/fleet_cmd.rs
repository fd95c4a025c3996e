//! `collic fleet simulate` (a whole fleet of occupants in one scenario, in
//! parallel) and `collic simulate --occupant FILE` (one occupant).
//!
//! A fleet is a `format=collic` archive of `collic-occupant/1` files, a
//! `collic-fleet/2` JSON export, a folder of occupant files, or one
//! occupant file. Every occupant is simulated with the scenario's options
//! (controller built from its parameters, `Stim_init` of the model settled
//! once); the peak kinematics of each go to `DIR/peaks.csv`, the statistics
//! and provenance to `DIR/summary.json` (`collic-fleet-sim/1`) and the spread
//! of peak head flexion to `DIR/peak_head_flexion.svg`. With `--db` the
//! summary is also stored (`GET /fleet-simulations`, the dashboard's
//! Clusters page). A diverging occupant is reported (time and reason) and
//! counted, not fatal for the others.

use std::fmt::Write as _;
use std::io::IsTerminal;
use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::time::Instant;

use crate::control_cmd::parse_params;
use crate::inputs::{load_scenario, stim_init};
use anyhow::{bail, Context, Result};
use clap::{Args, Subcommand};
use collic_cluster::formats::read_occupants;
use collic_cluster::{percentile, OccupantFile};
use collic_control::scenario::channels_for;
use collic_control::{build, schema, ControllerKind, Params, Scenario};
use collic_sim::{simulate, ChannelSet, Response, SimModel};
use indicatif::{ProgressBar, ProgressStyle};
use rayon::prelude::*;
use serde_json::{json, Value};

/// Schema tag of the fleet-simulation summary.
pub const FLEET_SIM_SCHEMA: &str = "collic-fleet-sim/1";

/// `collic fleet ...`.
#[derive(Subcommand, Debug)]
pub enum FleetCmd {
    /// Simulate every occupant of a fleet in one scenario (parallel) and
    /// write their peak kinematics (peaks.csv, summary.json, peak_head_flexion.svg).
    Simulate(FleetSimulateArgs),
}

/// Arguments of `collic fleet simulate`.
#[derive(Args, Debug)]
pub struct FleetSimulateArgs {
    /// The fleet: a `format=collic` zip, a `collic-fleet/2` JSON export, a
    /// folder of `collic-occupant/1` files, or one occupant file.
    pub fleet: PathBuf,
    /// Scenario: a built-in name (dil-braking, ...) or a scenario file.
    #[arg(long)]
    pub scenario: String,
    /// Scenario parameter `NAME=VALUE` (repeatable).
    #[arg(long = "scenario-param", value_name = "NAME=VALUE")]
    pub scenario_param: Vec<String>,
    /// Model file (default: models/<model_id>.json of the occupants).
    #[arg(long)]
    pub model: Option<PathBuf>,
    /// Output folder.
    #[arg(short, long)]
    pub output: PathBuf,
    /// Also store the summary in this collic database (path or postgres:// URL).
    #[arg(long)]
    pub db: Option<String>,
    /// Worker threads (default: every core).
    #[arg(long)]
    pub threads: Option<usize>,
    /// Only the first N occupants.
    #[arg(long)]
    pub limit: Option<usize>,
    /// No progress bar.
    #[arg(long)]
    pub quiet: bool,
}

/// Runs `collic fleet ...`.
pub fn run(cmd: FleetCmd) -> Result<ExitCode> {
    match cmd {
        FleetCmd::Simulate(a) => simulate_fleet(&a),
    }
}

/// The occupants of `path` (see [`FleetSimulateArgs::fleet`]).
pub fn load_fleet(path: &Path) -> Result<Vec<OccupantFile>> {
    let name = path.display().to_string();
    if path.is_dir() {
        let mut files: Vec<PathBuf> = std::fs::read_dir(path)
            .with_context(|| format!("{name}: reading the folder"))?
            .filter_map(|e| e.ok().map(|e| e.path()))
            .filter(|p| p.extension().is_some_and(|x| x == "json"))
            .collect();
        let sub = path.join("occupants");
        if files.is_empty() && sub.is_dir() {
            return load_fleet(&sub);
        }
        files.sort();
        let mut out = Vec::with_capacity(files.len());
        for f in &files {
            let text =
                std::fs::read_to_string(f).with_context(|| format!("{}: reading", f.display()))?;
            out.push(
                OccupantFile::parse(&text, &f.display().to_string())
                    .map_err(|e| anyhow::anyhow!("{e}"))?,
            );
        }
        if out.is_empty() {
            bail!("{name}: no occupant files (*.json) in the folder");
        }
        return Ok(out);
    }
    let bytes = std::fs::read(path).with_context(|| format!("{name}: reading"))?;
    read_occupants(&bytes, &name).map_err(|e| anyhow::anyhow!("{e}"))
}

/// The model file for occupants of `model_id`: `explicit`, else
/// `models/<model_id>.json`; checked to be that model.
fn resolve_model(
    explicit: Option<&Path>,
    model_id: &str,
    what: &str,
) -> Result<(PathBuf, SimModel)> {
    // The occupant's model id from the model library (bundled models, plus
    // `--models` / `COLLIC_MODELS`), or an explicit id or file.
    let spec = explicit.map_or_else(|| PathBuf::from(model_id), Path::to_path_buf);
    let (m, sm) = crate::inputs::load_model(&spec)
        .with_context(|| format!("the {what} is for model `{model_id}`"))?;
    if m.name != model_id {
        bail!(
            "--model {}: is model `{}`, but the {what} is for model `{model_id}`",
            spec.display(),
            m.name
        );
    }
    Ok((spec, sm))
}

fn controller_of(occupants: &[OccupantFile], what: &str) -> Result<ControllerKind> {
    let first = &occupants[0];
    if let Some(o) = occupants
        .iter()
        .find(|o| o.controller != first.controller || o.model_id != first.model_id)
    {
        bail!(
            "{what}: occupant {} is `{}` on `{}`, occupant {} `{}` on `{}`; a fleet has one controller and model",
            first.occupant, first.controller, first.model_id, o.occupant, o.controller, o.model_id
        );
    }
    let kind: ControllerKind = first
        .controller
        .parse()
        .map_err(|e| anyhow::anyhow!("{what}: controller: {e}"))?;
    for o in occupants {
        Params::resolve(kind.name(), &schema(kind), &o.parameters)
            .with_context(|| format!("{what}: occupant {}: parameters", o.occupant))?;
    }
    Ok(kind)
}

/// `collic simulate --occupant FILE --scenario S`: the occupant's
/// controller and parameters through the ordinary `simulate --scenario`
/// path (same outputs, same checks).
pub fn simulate_occupant(
    file: &Path,
    mut args: crate::control_cmd::SimulateArgs,
    model_given: bool,
) -> Result<ExitCode> {
    let what = format!("--occupant {}", file.display());
    let occupants = load_fleet(file).with_context(|| what.clone())?;
    if occupants.len() != 1 {
        bail!(
            "{what}: holds {} occupants; use `collic fleet simulate` for a fleet",
            occupants.len()
        );
    }
    let o = &occupants[0];
    controller_of(&occupants, &what)?;
    let (path, _) = resolve_model(
        model_given.then_some(args.model.as_path()),
        &o.model_id,
        "occupant",
    )?;
    args.model = path;
    args.controller = o.controller.clone();
    args.param = o
        .parameters
        .iter()
        .map(|(k, v)| format!("{k}={v}"))
        .collect();
    crate::control_cmd::run_simulate(&args)
}

/// Peak quantities of one response: name, unit, value.
fn peaks(sc: &Scenario, resp: &Response) -> Result<Vec<(String, &'static str, f64)>> {
    let col = |n: &str| {
        resp.channel(n)
            .with_context(|| format!("channel {n} not recorded"))
    };
    let t = col("time_s")?;
    let flex = col("head_flexion_rel_t1_deg")?;
    let (imax, fmax) =
        flex.iter()
            .copied()
            .enumerate()
            .fold(
                (0, f64::NEG_INFINITY),
                |b, (i, v)| if v > b.1 { (i, v) } else { b },
            );
    let ext = flex
        .iter()
        .copied()
        .fold(f64::NEG_INFINITY, |m, v| m.max(-v));
    let absmax = |v: &[f64]| v.iter().fold(0.0f64, |m, x| m.max(x.abs()));
    let x = col("head_x_rel_t1_m")?;
    let wz = col("head_wz_rel_t1_rad_s")?;
    let (ax, ay, az) = (
        col("head_ax_m_s2")?,
        col("head_ay_m_s2")?,
        col("head_az_m_s2")?,
    );
    let acc = (0..ax.len())
        .map(|i| (ax[i] * ax[i] + ay[i] * ay[i] + az[i] * az[i]).sqrt())
        .fold(0.0, f64::max);
    let mut out = vec![
        ("peak_head_flexion".into(), "deg", fmax),
        (
            "t_peak_head_flexion".into(),
            "s",
            t.get(imax).copied().unwrap_or(f64::NAN),
        ),
        ("peak_head_extension".into(), "deg", ext),
        ("peak_abs_head_x_rel_t1".into(), "mm", 1e3 * absmax(&x)),
        (
            "peak_abs_head_wz_rel_t1".into(),
            "deg/s",
            absmax(&wz).to_degrees(),
        ),
        ("peak_head_acceleration".into(), "m/s2", acc),
    ];
    for c in &sc.output.channels {
        let v = sc.measure(&c.name, resp)?;
        let (stem, unit) = split_unit(&c.name);
        out.push((format!("peak_abs_{stem}"), unit, absmax(&v)));
    }
    Ok(out)
}

/// A channel name's unit suffix (`head_dx_platform_mm` -> `head_dx_platform`, `mm`).
fn split_unit(name: &str) -> (&str, &'static str) {
    const UNITS: [(&str, &str); 10] = [
        ("_rad_s2", "rad/s2"),
        ("_m_s2", "m/s2"),
        ("_rad_s", "rad/s"),
        ("_deg_s", "deg/s"),
        ("_m_s", "m/s"),
        ("_deg", "deg"),
        ("_rad", "rad"),
        ("_mm", "mm"),
        ("_m", "m"),
        ("_g", "g"),
    ];
    UNITS
        .iter()
        .find_map(|(suffix, unit)| name.strip_suffix(suffix).map(|stem| (stem, *unit)))
        .unwrap_or((name, "1"))
}

struct OccupantRun {
    status: String,
    peaks: Vec<(String, &'static str, f64)>,
}

fn run_one(
    o: &OccupantFile,
    kind: ControllerKind,
    model: &SimModel,
    si: &[f64],
    sc: &Scenario,
) -> OccupantRun {
    let result = (|| -> Result<Vec<(String, &'static str, f64)>> {
        let mut ctrl = build(kind, &o.parameters, model, si)?;
        let mut opts = sc.sim_options();
        opts.channels = channels_for(sc, ChannelSet::minimal());
        let resp = simulate(model, &sc.motion, ctrl.as_mut(), &opts)?;
        peaks(sc, &resp)
    })();
    match result {
        Ok(peaks) => OccupantRun {
            status: "ok".into(),
            peaks,
        },
        Err(e) => OccupantRun {
            status: format!("{e:#}").replace(['\n', ','], " "),
            peaks: Vec::new(),
        },
    }
}

/// `min, p05, p25, p50, p75, p95, max, mean` of the finite values (`None` if none).
fn stats(values: &[f64]) -> Option<[f64; 8]> {
    let mut v: Vec<f64> = values.iter().copied().filter(|x| x.is_finite()).collect();
    if v.is_empty() {
        return None;
    }
    v.sort_by(f64::total_cmp);
    let mean = v.iter().sum::<f64>() / v.len() as f64;
    Some([
        v[0],
        percentile(&v, 5.0),
        percentile(&v, 25.0),
        percentile(&v, 50.0),
        percentile(&v, 75.0),
        percentile(&v, 95.0),
        v[v.len() - 1],
        mean,
    ])
}

/// SVG of the spread of `values` (deg): histogram, the 5/25/50/75/95 %
/// percentiles as a box below it, and one tick per occupant.
pub fn spread_svg(values: &[f64], title: &str, xlabel: &str) -> Result<String> {
    use plotters::prelude::*;
    let Some(s) = stats(values) else {
        bail!("no finite values to plot");
    };
    let (lo, hi) = if s[6] > s[0] {
        let pad = 0.05 * (s[6] - s[0]);
        (s[0] - pad, s[6] + pad)
    } else {
        (s[0] - 1.0, s[0] + 1.0)
    };
    let bins = 20usize;
    let width = (hi - lo) / bins as f64;
    let mut counts = vec![0usize; bins];
    for v in values.iter().filter(|v| v.is_finite()) {
        let b = (((v - lo) / width) as usize).min(bins - 1);
        counts[b] += 1;
    }
    let top = counts.iter().copied().max().unwrap_or(1) as f64;
    let mut svg = String::new();
    {
        let root = SVGBackend::with_string(&mut svg, (720, 420)).into_drawing_area();
        let draw = |r: Result<(), String>| r.map_err(|e| anyhow::anyhow!("plot: {e}"));
        draw(root.fill(&WHITE).map_err(|e| e.to_string()))?;
        let mut chart = ChartBuilder::on(&root)
            .caption(title, ("sans-serif", 18))
            .margin(12)
            .x_label_area_size(40)
            .y_label_area_size(56)
            .build_cartesian_2d(lo..hi, -0.28 * top..top * 1.08)
            .map_err(|e| anyhow::anyhow!("plot: {e}"))?;
        chart
            .configure_mesh()
            .x_desc(xlabel)
            .y_desc("occupants")
            .y_label_formatter(&|y| {
                if *y >= 0.0 {
                    format!("{y:.0}")
                } else {
                    String::new()
                }
            })
            .draw()
            .map_err(|e| anyhow::anyhow!("plot: {e}"))?;
        let blue = RGBColor(31, 119, 180);
        chart
            .draw_series(counts.iter().enumerate().map(|(i, &c)| {
                let x0 = lo + i as f64 * width;
                Rectangle::new([(x0, 0.0), (x0 + width, c as f64)], blue.mix(0.6).filled())
            }))
            .map_err(|e| anyhow::anyhow!("plot: {e}"))?;
        let (yb0, yb1) = (-0.2 * top, -0.08 * top);
        let ym = 0.5 * (yb0 + yb1);
        let black = BLACK.stroke_width(1);
        let mut lines = vec![
            vec![(s[1], ym), (s[2], ym)],
            vec![(s[4], ym), (s[5], ym)],
            vec![(s[3], yb0), (s[3], yb1)],
            vec![(s[1], yb0 * 0.9), (s[1], yb1 * 1.1)],
            vec![(s[5], yb0 * 0.9), (s[5], yb1 * 1.1)],
        ];
        lines.extend(
            values
                .iter()
                .filter(|v| v.is_finite())
                .map(|&v| vec![(v, -0.27 * top), (v, -0.23 * top)]),
        );
        chart
            .draw_series(std::iter::once(Rectangle::new(
                [(s[2], yb0), (s[4], yb1)],
                black,
            )))
            .map_err(|e| anyhow::anyhow!("plot: {e}"))?;
        chart
            .draw_series(lines.into_iter().map(|l| PathElement::new(l, black)))
            .map_err(|e| anyhow::anyhow!("plot: {e}"))?;
        root.present().map_err(|e| anyhow::anyhow!("plot: {e}"))?;
    }
    Ok(svg)
}

fn simulate_fleet(a: &FleetSimulateArgs) -> Result<ExitCode> {
    let what = a.fleet.display().to_string();
    let mut occupants = load_fleet(&a.fleet)?;
    if let Some(n) = a.limit {
        if n == 0 {
            bail!("--limit: must be at least 1");
        }
        occupants.truncate(n);
    }
    let kind = controller_of(&occupants, &what)?;
    let sc_params = parse_params(&a.scenario_param, "--scenario-param")?;
    let sc = load_scenario(&a.scenario, &sc_params).context("--scenario")?;
    let (model_path, model) = resolve_model(a.model.as_deref(), &occupants[0].model_id, "fleet")?;
    sc.validate_for(&model)
        .with_context(|| format!("scenario `{}`", sc.name))?;
    if let Some(0) = a.threads {
        bail!("--threads: must be at least 1");
    }
    std::fs::create_dir_all(&a.output)
        .with_context(|| format!("--output {}: creating the folder", a.output.display()))?;
    let si = stim_init(&model)?;
    let bar = (!a.quiet && std::io::stderr().is_terminal()).then(|| {
        let b = ProgressBar::new(occupants.len() as u64);
        let style = ProgressStyle::with_template(
            "{spinner} occupants [{bar:30}] {pos:>5}/{len:5} {per_sec} eta {eta} [{elapsed}]",
        )
        .map(|s| s.progress_chars("=> "))
        .unwrap_or_else(|_| ProgressStyle::default_bar());
        b.set_style(style);
        b.enable_steady_tick(std::time::Duration::from_millis(200));
        b
    });
    let pool = {
        let mut b = rayon::ThreadPoolBuilder::new();
        if let Some(n) = a.threads {
            b = b.num_threads(n);
        }
        b.build().context("--threads: building the thread pool")?
    };
    let t0 = Instant::now();
    let runs: Vec<OccupantRun> = pool.install(|| {
        occupants
            .par_iter()
            .map(|o| {
                let r = run_one(o, kind, &model, &si, &sc);
                if let Some(b) = &bar {
                    b.inc(1);
                }
                r
            })
            .collect()
    });
    let wall = t0.elapsed().as_secs_f64();
    if let Some(b) = &bar {
        b.finish_and_clear();
    }
    let threads = pool.current_num_threads();
    let rate = occupants.len() as f64 / wall.max(1e-9);

    // Metric names and units from the first successful run.
    let metrics: Vec<(String, &'static str)> = runs
        .iter()
        .find(|r| !r.peaks.is_empty())
        .map(|r| r.peaks.iter().map(|(n, u, _)| (n.clone(), *u)).collect())
        .unwrap_or_default();
    let value = |r: &OccupantRun, name: &str| {
        r.peaks
            .iter()
            .find(|(n, _, _)| n == name)
            .map_or(f64::NAN, |p| p.2)
    };
    let first = &occupants[0].provenance;
    let provenance = json!({
        "cluster_run": first.cluster_run,
        "sampling": first.sampling,
        "support": first.support,
        "fleet_seed": first.fleet_seed,
        "fleet_size": first.fleet_size,
        "fleet_file": what,
        "fleet_collic_version": first.collic_version,
        "collic_version": env!("CARGO_PKG_VERSION"),
        "model_file": model_path.display().to_string(),
        "model_version": occupants[0].model_version,
    });
    let mut csv = String::new();
    let _ = writeln!(
        csv,
        "# {FLEET_SIM_SCHEMA} collic {}: scenario {}, controller {}, model {}",
        env!("CARGO_PKG_VERSION"),
        sc.name,
        kind.name(),
        occupants[0].model_id
    );
    let _ = writeln!(
        csv,
        "# fleet {what}: cluster run {}, sampling {} {} seed {}",
        first.cluster_run.as_deref().unwrap_or("(not stored)"),
        first.sampling,
        first.support,
        first.fleet_seed
    );
    csv.push_str("occupant,cluster,status");
    for (n, u) in &metrics {
        let _ = write!(csv, ",{n}[{u}]");
    }
    csv.push('\n');
    let mut rows = Vec::with_capacity(runs.len());
    for (o, r) in occupants.iter().zip(&runs) {
        let _ = write!(csv, "{},{},{}", o.occupant, o.provenance.cluster, r.status);
        let mut pk = serde_json::Map::new();
        for (n, _) in &metrics {
            let v = value(r, n);
            let _ = write!(csv, ",{v}");
            pk.insert(
                n.clone(),
                if v.is_finite() { json!(v) } else { Value::Null },
            );
        }
        csv.push('\n');
        rows.push(json!({"occupant": o.occupant, "cluster": o.provenance.cluster, "status": r.status, "peaks": pk}));
    }
    let metric_stats: Vec<Value> = metrics
        .iter()
        .map(|(n, u)| {
            let vals: Vec<f64> = runs.iter().map(|r| value(r, n)).collect();
            let mut m = json!({"name": n, "unit": u});
            let keys = ["min", "p05", "p25", "p50", "p75", "p95", "max", "mean"];
            match stats(&vals) {
                Some(s) => keys.iter().zip(s).for_each(|(k, v)| m[*k] = json!(v)),
                None => keys.iter().for_each(|k| m[*k] = Value::Null),
            }
            m
        })
        .collect();
    let failed: Vec<&Value> = rows.iter().filter(|r| r["status"] != "ok").collect();
    let summary = json!({
        "schema": FLEET_SIM_SCHEMA,
        "scenario": sc.name,
        "controller": kind.name(),
        "model_id": occupants[0].model_id,
        "provenance": provenance,
        "n_occupants": occupants.len(),
        "n_failed": failed.len(),
        "threads": threads,
        "wall_s": wall,
        "occupants_per_s": rate,
        "metrics": metric_stats,
        "occupants": rows,
    });
    let write = |name: &str, text: &str| -> Result<()> {
        let p = a.output.join(name);
        std::fs::write(&p, text).with_context(|| format!("writing {}", p.display()))
    };
    write("peaks.csv", &csv)?;
    write("summary.json", &serde_json::to_string_pretty(&summary)?)?;
    let flex: Vec<f64> = runs.iter().map(|r| value(r, "peak_head_flexion")).collect();
    let plotted = if flex.iter().any(|v| v.is_finite()) {
        let title = format!(
            "{}: peak head flexion of {} occupants ({})",
            sc.name,
            flex.iter().filter(|v| v.is_finite()).count(),
            kind.name()
        );
        write(
            "peak_head_flexion.svg",
            &spread_svg(&flex, &title, "peak head flexion relative to T1 (deg)")?,
        )?;
        true
    } else {
        false
    };
    if let Some(db) = &a.db {
        let stored =
            crate::store_cmd::with_store(db, "storing the fleet simulation", async |store| {
                store
                    .insert_fleet_simulation(&collic_store::NewFleetSimulation {
                        cluster_run_id: first.cluster_run.clone(),
                        controller: kind.name().to_string(),
                        scenario: sc.name.clone(),
                        n_occupants: occupants.len() as i64,
                        summary: summary.clone(),
                    })
                    .await
            })?;
        eprintln!("stored as fleet simulation {} in {db}", stored.id);
    }
    let p = metric_stats
        .iter()
        .find(|m| m["name"] == "peak_head_flexion")
        .cloned()
        .unwrap_or(Value::Null);
    eprintln!(
        "{} occupants of {} in {}: {:.2} s wall on {threads} threads, {rate:.1} occupants/s; peak head flexion p05 {} / p50 {} / p95 {} deg; {} failed -> {}{}",
        occupants.len(),
        kind.name(),
        sc.name,
        wall,
        fmt_opt(&p["p05"]),
        fmt_opt(&p["p50"]),
        fmt_opt(&p["p95"]),
        failed.len(),
        a.output.display(),
        if plotted { " (peaks.csv, summary.json, peak_head_flexion.svg)" } else { " (peaks.csv, summary.json)" }
    );
    for f in failed.iter().take(5) {
        eprintln!(
            "  occupant {}: {}",
            f["occupant"],
            f["status"].as_str().unwrap_or("")
        );
    }
    Ok(if failed.is_empty() {
        ExitCode::SUCCESS
    } else {
        ExitCode::from(1)
    })
}

fn fmt_opt(v: &Value) -> String {
    v.as_f64().map_or_else(|| "-".into(), |x| format!("{x:.2}"))
}
