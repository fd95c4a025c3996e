//! `collic bench`: wall time and steps per second, single-threaded, best of
//! `--repeat` runs, of
//! (a) a 2.5 s braking scenario (thorax x-acceleration
//! `-8 sin^2(pi (t - 0.5) / 1.0)` m/s^2 for 0.5-1.5 s, gravity, all muscles at
//! `Stim_init + 0.05`, activation dynamics on) and
//! (b) the OpenSim `thorax_braking` fixture (0.5 s, activation 0.05),
//! each with the convergence table (error vs step) and the largest RK4 step
//! whose result stays within 1e-3 rad of the reference (a: a tight Dopri5
//! run; b: the OpenSim CSV);
//! (pd) one PD `dil-braking` fit evaluation at the search step (2.2 s, RK4
//! 5 ms, the DiL paper's Table 1 gains, the controller built per run as the
//! fit does);
//! (order) the convergence order of that PD run (error vs step against a
//! fine RK4 reference);
//! (controllers) the overhead of every controller on the 3 s `dil-braking`
//! run (RK4 0.5 ms, minimal channels, default parameters) relative to
//! constant excitation, best of `--repeat` runs each (CPU time of this
//! thread, so other processes on the machine count less than in wall time);
//! (mujoco) MuJoCo on the same anatomy (`$COLLIC_SHARED/reference/mujoco-hyoid`,
//! its own `bench.py`), when a Python with the `mujoco` package is found
//! (`--python`, `$COLLIC_PYTHON`, else `python3`); the ratio at dt 5 ms.

use crate::inputs::{load_model, read_csv, DEFAULT_MODEL};
use anyhow::{Context, Result};
use collic_control::{ControllerKind, Scenario};
use collic_sim::statics::{settle, SettleOptions};
use collic_sim::{
    ActivationDynamics, ChannelSet, ConstantExcitation, Controller, Integrator, Quantity, Response,
    SimModel, SimOptions, Simulator, ThoraxMotion,
};
use serde_json::json;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::time::Instant;

/// The benchmark cases of `collic bench`.
#[derive(clap::ValueEnum, Clone, Copy, Debug, PartialEq, Eq)]
pub enum Case {
    /// (a) 2.5 s braking, convergence table and timing per step.
    Braking,
    /// (b) the OpenSim thorax_braking fixture.
    Fixture,
    /// One PD dil-braking fit evaluation at the search step.
    Pd,
    /// Convergence order of the PD dil-braking run.
    Order,
    /// Controller overhead on the 3 s dil-braking run, per controller.
    Controllers,
    /// MuJoCo on the same anatomy (needs Python with `mujoco`).
    Mujoco,
}

/// Arguments of `collic bench`.
#[derive(clap::Args)]
#[command(args_conflicts_with_subcommands = true)]
pub struct BenchArgs {
    /// `collic bench calibrate`: the calibration population benchmark
    /// (without a subcommand: the simulation benchmarks below).
    #[command(subcommand)]
    command: Option<BenchCmd>,
    /// Model file.
    #[arg(long, default_value = DEFAULT_MODEL)]
    model: PathBuf,
    /// Folder of the OpenSim fixtures (default `$COLLIC_SHARED/reference/opensim-hyoid`).
    #[arg(long)]
    fixtures: Option<PathBuf>,
    /// Timed repetitions (the best, i.e. shortest, is reported).
    #[arg(long, default_value_t = 7)]
    repeat: usize,
    /// Cases to run (comma-separated).
    #[arg(
        long,
        value_enum,
        value_delimiter = ',',
        default_value = "braking,fixture,pd,order,controllers,mujoco"
    )]
    cases: Vec<Case>,
    /// Python interpreter with the `mujoco` package (default: `$COLLIC_PYTHON`, else `python3`).
    #[arg(long)]
    python: Option<PathBuf>,
    /// Accuracy criterion (rad).
    #[arg(long, default_value_t = 1e-3)]
    tolerance: f64,
    /// Print one JSON object instead of text.
    #[arg(long)]
    json: bool,
}

/// Subcommands of `collic bench`.
#[derive(clap::Subcommand)]
pub enum BenchCmd {
    /// Population robustness of the calibration (issue 12): fit every
    /// subject of a PD or reflex population with the defaults.
    Calibrate(crate::bench_calibrate::CalibrateBenchArgs),
}

const STEPS_MS: [f64; 10] = [0.125, 0.25, 0.5, 1.0, 2.0, 2.5, 4.0, 5.0, 10.0, 20.0];

fn q_error(m: &SimModel, a: &Response, b_get: &dyn Fn(usize, &str) -> Option<f64>) -> f64 {
    let mut e: f64 = 0.0;
    for r in 0..a.rows() {
        for n in &m.q_names {
            if let (Some(i), Some(v)) = (a.index(&format!("q_{n}_rad")), b_get(r, n)) {
                e = e.max((a.get(r, i) - v).abs());
            }
        }
    }
    e
}

struct Timed {
    dt: f64,
    error: f64,
    wall_s: f64,
    /// Best CPU time of this thread over the same runs (s).
    cpu_s: f64,
    steps: usize,
    evaluations: usize,
}

/// Best wall time and best thread CPU time of `repeat` runs after one
/// warm-up run, with the steps and evaluations of a run.
fn time_run(
    sim: &mut Simulator,
    ctrl: &mut dyn Controller,
    repeat: usize,
) -> Result<(f64, f64, usize, usize)> {
    sim.run(ctrl)?; // warm-up
    let (mut best, mut cpu) = (f64::INFINITY, f64::INFINITY);
    for _ in 0..repeat.max(1) {
        let (t0, c0) = (Instant::now(), thread_cpu_s());
        sim.run(ctrl)?;
        best = best.min(t0.elapsed().as_secs_f64());
        cpu = cpu.min(thread_cpu_s() - c0);
    }
    Ok((best, cpu, sim.stats.steps, sim.stats.evaluations))
}

fn scan(
    sm: &SimModel,
    motion: &ThoraxMotion,
    base: &SimOptions,
    u: &[f64],
    reference: &dyn Fn(&Response) -> f64,
    repeat: usize,
) -> Result<Vec<Timed>> {
    let mut out = vec![];
    for &ms in &STEPS_MS {
        let opts = SimOptions {
            dt: ms * 1e-3,
            integrator: Integrator::Rk4,
            ..base.clone()
        };
        let mut sim = Simulator::new(sm, opts)?;
        sim.set_motion(motion)?;
        let mut ctrl = ConstantExcitation { u: u.to_vec() };
        let err = match sim.run(&mut ctrl) {
            Ok(r) => reference(r),
            Err(_) => f64::INFINITY,
        };
        let (wall, cpu, steps, evals) = if err.is_finite() {
            time_run(&mut sim, &mut ctrl, repeat)?
        } else {
            (f64::NAN, f64::NAN, 0, 0)
        };
        out.push(Timed {
            dt: ms * 1e-3,
            error: err,
            wall_s: wall,
            cpu_s: cpu,
            steps,
            evaluations: evals,
        });
    }
    Ok(out)
}

/// The accurate run with the fewest steps (steps are also capped by the
/// output interval, so the nominal `dt` can exceed the step actually taken).
fn pick(rows: &[Timed], tol: f64) -> Option<&Timed> {
    rows.iter()
        .filter(|r| r.error <= tol && r.steps > 0)
        .min_by(|a, b| a.steps.cmp(&b.steps).then(a.dt.total_cmp(&b.dt)))
}

fn row_json(r: &Timed) -> serde_json::Value {
    json!({"dt_s": r.dt, "max_error_rad": r.error, "wall_s": r.wall_s, "thread_cpu_s": r.cpu_s, "steps": r.steps,
           "evaluations": r.evaluations, "steps_per_s": r.steps as f64 / r.wall_s})
}

fn duration_of(rows: &[Timed]) -> f64 {
    rows.first().map(|r| r.dt * r.steps as f64).unwrap_or(0.0)
}

/// Run the benchmarks.
/// DiL calibration paper, Table 1: the PD gains and delay of the benchmark.
const PD_PARAMS: [(&str, f64); 3] = [("k_p", 0.448), ("k_d", 0.05), ("tau", 0.1032)];
/// Steps of the PD convergence table (ms) and its reference step.
const ORDER_STEPS_MS: [f64; 5] = [10.0, 5.0, 2.5, 1.25, 0.625];
const ORDER_REFERENCE_MS: f64 = 10.0 / 256.0;

/// The PD dil-braking run as a fit evaluates it at the search step: the
/// scenario's first 2.2 s (its window ends there), outputs every 5 ms (the
/// window's 10 ms step capped by the step), minimal channels.
fn pd_options(dt: f64, output_interval: f64) -> SimOptions {
    SimOptions {
        duration: 2.2,
        dt,
        output_interval,
        channels: ChannelSet::minimal(),
        ..SimOptions::default()
    }
}

struct PdCase {
    scenario: Scenario,
    params: BTreeMap<String, f64>,
    stim_init: Vec<f64>,
}

impl PdCase {
    fn new(sm: &SimModel) -> Result<PdCase> {
        let scenario = Scenario::builtin("dil-braking", &BTreeMap::new())?;
        let s = settle(
            sm,
            &SettleOptions {
                check_duration: 0.0,
                ..Default::default()
            },
        )?;
        Ok(PdCase {
            scenario,
            params: PD_PARAMS.iter().map(|(k, v)| (k.to_string(), *v)).collect(),
            stim_init: s.stim_init,
        })
    }

    fn controller(&self, sm: &SimModel) -> Result<Box<dyn Controller + Send>> {
        Ok(collic_control::build(
            ControllerKind::Pd,
            &self.params,
            sm,
            &self.stim_init,
        )?)
    }

    fn simulator<'m>(&self, sm: &'m SimModel, opts: SimOptions) -> Result<Simulator<'m>> {
        let mut sim = Simulator::new(sm, opts)?;
        sim.set_motion(&self.scenario.motion)?;
        Ok(sim)
    }
}

/// (pd): best wall time of one fit evaluation (controller built per run).
fn pd_timing(sm: &SimModel, case: &PdCase, repeat: usize) -> Result<Timed> {
    let mut sim = case.simulator(sm, pd_options(5e-3, 5e-3))?;
    let (mut best, mut cpu) = (f64::INFINITY, f64::INFINITY);
    for _ in 0..repeat.max(1) + 1 {
        let (t0, c0) = (Instant::now(), thread_cpu_s());
        let mut c = case.controller(sm)?;
        sim.run(c.as_mut())?;
        best = best.min(t0.elapsed().as_secs_f64());
        cpu = cpu.min(thread_cpu_s() - c0);
    }
    Ok(Timed {
        dt: 5e-3,
        error: f64::NAN,
        wall_s: best,
        cpu_s: cpu,
        steps: sim.stats.steps,
        evaluations: sim.stats.evaluations,
    })
}

/// One row of the convergence-order table.
struct OrderRow {
    dt: f64,
    q_error: f64,
    head_x_error: f64,
    order: Option<f64>,
}

/// (order): the PD run at each step of [`ORDER_STEPS_MS`] against a fine RK4
/// reference, errors on a 10 ms grid over the whole 2.2 s.
fn pd_order(sm: &SimModel, case: &PdCase) -> Result<Vec<OrderRow>> {
    let run = |ms: f64| -> Result<Response> {
        let mut sim = case.simulator(sm, pd_options(ms * 1e-3, 1e-2))?;
        let mut c = case.controller(sm)?;
        sim.run(c.as_mut())?;
        Ok(sim.take_response())
    };
    let reference = run(ORDER_REFERENCE_MS)?;
    let hx = "head_x_rel_t1_m";
    let mut rows: Vec<OrderRow> = vec![];
    for &ms in &ORDER_STEPS_MS {
        let r = run(ms)?;
        let q_error = q_error(sm, &r, &|row, n| {
            reference
                .index(&format!("q_{n}_rad"))
                .filter(|_| row < reference.rows())
                .map(|i| reference.get(row, i))
        });
        let (a, b) = (
            r.channel(hx).unwrap_or_default(),
            reference.channel(hx).unwrap_or_default(),
        );
        let head_x_error = a
            .iter()
            .zip(&b)
            .map(|(x, y)| (x - y).abs())
            .fold(0.0, f64::max);
        let order = rows
            .last()
            .map(|p: &OrderRow| (p.q_error / q_error).ln() / (p.dt / (ms * 1e-3)).ln());
        rows.push(OrderRow {
            dt: ms * 1e-3,
            q_error,
            head_x_error,
            order,
        });
    }
    Ok(rows)
}

/// CPU time (user + system) of the calling thread (s), from
/// `CLOCK_THREAD_CPUTIME_ID`; wall time where there is no such clock.
fn thread_cpu_s() -> f64 {
    #[cfg(unix)]
    {
        let mut ts = libc::timespec {
            tv_sec: 0,
            tv_nsec: 0,
        };
        // SAFETY: `ts` is a valid, writable timespec for the call.
        if unsafe { libc::clock_gettime(libc::CLOCK_THREAD_CPUTIME_ID, &mut ts) } == 0 {
            return ts.tv_sec as f64 + ts.tv_nsec as f64 * 1e-9;
        }
    }
    static START: std::sync::OnceLock<Instant> = std::sync::OnceLock::new();
    START.get_or_init(Instant::now).elapsed().as_secs_f64()
}

/// One controller's row of the overhead table.
struct OverheadRow {
    name: String,
    wall_s: f64,
    cpu_s: f64,
    evaluations: usize,
}

/// (controllers): every controller (default parameters) on the 3 s
/// dil-braking run at the scenario's step, best wall time and best thread
/// CPU time of `repeat` runs each after one warm-up run; the first row is
/// constant excitation at `Stim_init`.
fn controller_overhead(sm: &SimModel, case: &PdCase, repeat: usize) -> Result<Vec<OverheadRow>> {
    let mut o = case.scenario.sim_options();
    o.channels = ChannelSet::minimal();
    let mut sim = Simulator::new(sm, o)?;
    sim.set_motion(&case.scenario.motion)?;
    let mut time = |name: String, c: &mut dyn Controller| -> Result<OverheadRow> {
        sim.run(c)?; // warm-up
        let (mut wall, mut cpu) = (f64::INFINITY, f64::INFINITY);
        for _ in 0..repeat.max(1) {
            let (t0, c0) = (Instant::now(), thread_cpu_s());
            sim.run(c)?;
            wall = wall.min(t0.elapsed().as_secs_f64());
            cpu = cpu.min(thread_cpu_s() - c0);
        }
        Ok(OverheadRow {
            name,
            wall_s: wall,
            cpu_s: cpu,
            evaluations: sim.stats.evaluations,
        })
    };
    let mut rows = vec![time(
        "constant".into(),
        &mut ConstantExcitation {
            u: case.stim_init.clone(),
        },
    )?];
    for kind in ControllerKind::ALL {
        let mut c = collic_control::build(kind, &BTreeMap::new(), sm, &case.stim_init)?;
        rows.push(time(kind.to_string(), c.as_mut())?);
    }
    Ok(rows)
}

/// One line of MuJoCo's `bench.py`.
struct MujocoRow {
    version: String,
    dt: f64,
    steps: usize,
    wall_s: f64,
}

/// (mujoco): run the peer's own script with `python`; `Err` says why not.
fn mujoco(python: &Path, dir: &Path) -> Result<Vec<MujocoRow>, String> {
    let script = dir.join("bench.py");
    let xml = dir.join("neck6d_cvt3.xml");
    if !script.exists() || !xml.exists() {
        return Err(format!("{} not found", script.display()));
    }
    let probe = std::process::Command::new(python)
        .args(["-c", "import mujoco"])
        .output()
        .map_err(|e| format!("cannot run {}: {e}", python.display()))?;
    if !probe.status.success() {
        return Err(format!(
            "{} cannot import mujoco (set --python or COLLIC_PYTHON to a Python with `pip install mujoco`)",
            python.display()
        ));
    }
    let out = std::process::Command::new(python)
        .arg(&script)
        .arg(&xml)
        .output()
        .map_err(|e| format!("cannot run {}: {e}", script.display()))?;
    if !out.status.success() {
        return Err(format!(
            "bench.py failed: {}",
            String::from_utf8_lossy(&out.stderr).trim()
        ));
    }
    let text = String::from_utf8_lossy(&out.stdout);
    let rows: Vec<MujocoRow> = text
        .lines()
        .filter_map(|l| {
            let field = |k: &str| {
                l.split_whitespace()
                    .find_map(|w| w.strip_prefix(k).map(str::to_string))
            };
            Some(MujocoRow {
                version: l.split_whitespace().nth(1)?.to_string(),
                dt: field("dt=")?.parse().ok()?,
                steps: field("steps=")?.parse().ok()?,
                wall_s: field("best_wall_s=")?.parse().ok()?,
            })
        })
        .collect();
    if rows.is_empty() {
        return Err(format!("no result lines in bench.py output: {text}"));
    }
    Ok(rows)
}

/// Run the benchmarks.
pub fn run(a: BenchArgs) -> Result<ExitCode> {
    if let Some(BenchCmd::Calibrate(c)) = a.command {
        return crate::bench_calibrate::run(c);
    }
    let (_, sm) = load_model(&a.model)?;
    let on = |c: Case| a.cases.contains(&c);
    let shared =
        PathBuf::from(std::env::var("COLLIC_SHARED").unwrap_or_else(|_| "../shared".into()));
    let mut report = serde_json::Map::new();
    report.insert("model".into(), json!(sm.name));
    report.insert("threads".into(), json!(1));
    report.insert("timing".into(), json!(format!("best of {}", a.repeat)));
    report.insert("collic_version".into(), json!(env!("CARGO_PKG_VERSION")));
    let mut lines: Vec<String> = vec![];
    let print_rows = |lines: &mut Vec<String>, title: &str, rows: &[Timed]| {
        lines.push(title.to_string());
        lines.push(format!(
            "  {:>8} {:>14} {:>11} {:>10} {:>8} {:>14}",
            "dt (ms)", "max |dq| (rad)", "wall (ms)", "CPU (ms)", "steps", "steps/s"
        ));
        for r in rows {
            lines.push(format!(
                "  {:>8.3} {:>14.3e} {:>11.3} {:>10.3} {:>8} {:>14.0}",
                r.dt * 1e3,
                r.error,
                r.wall_s * 1e3,
                r.cpu_s * 1e3,
                r.steps,
                r.steps as f64 / r.wall_s
            ));
        }
        if let Some(b) = pick(rows, a.tolerance) {
            lines.push(format!(
                "  => largest step within {:.0e} rad: {} steps ({:.3} ms each), {:.2} ms wall ({:.2} ms thread CPU), error {:.2e} rad",
                a.tolerance,
                b.steps,
                duration_of(rows) / b.steps as f64 * 1e3,
                b.wall_s * 1e3,
                b.cpu_s * 1e3,
                b.error
            ));
        }
    };

    // (a) braking scenario.
    let mut braking_5ms = None;
    if on(Case::Braking) {
        let s = settle(
            &sm,
            &SettleOptions {
                check_duration: 0.0,
                ..Default::default()
            },
        )?;
        let u: Vec<f64> = s.stim_init.iter().map(|x| (x + 0.05).min(1.0)).collect();
        let motion_a = ThoraxMotion::braking_pulse(8.0, 0.5, 1.0);
        let base_a = SimOptions {
            dense_output: true,
            duration: 2.5,
            output_interval: 1e-2,
            channels: ChannelSet::minimal(),
            initial_activation: u.clone(),
            ..SimOptions::default()
        };
        let ref_opts = SimOptions {
            integrator: Integrator::Dopri5 {
                rtol: 1e-11,
                atol: 1e-13,
                max_dt: 1e-3,
            },
            dt: 1e-4,
            ..base_a.clone()
        };
        let mut ref_sim = Simulator::new(&sm, ref_opts)?;
        ref_sim.set_motion(&motion_a)?;
        let mut ctrl = ConstantExcitation { u: u.clone() };
        ref_sim.run(&mut ctrl)?;
        let reference_a = ref_sim.take_response();
        let err_a = |r: &Response| {
            q_error(&sm, r, &|row, n| {
                reference_a
                    .index(&format!("q_{n}_rad"))
                    .filter(|_| row < reference_a.rows())
                    .map(|i| reference_a.get(row, i))
            })
        };
        let rows_a = scan(&sm, &motion_a, &base_a, &u, &err_a, a.repeat)?;
        let best_a = pick(&rows_a, a.tolerance);
        braking_5ms = rows_a
            .iter()
            .find(|r| (r.dt - 5e-3).abs() < 1e-12)
            .map(|r| r.wall_s);
        report.insert(
            "a_braking".into(),
            json!({
                "case": "2.5 s, spine_tx a = -8 sin^2(pi (t-0.5)/1.0) m/s^2 on 0.5-1.5 s, gravity, Stim_init + 0.05, activation dynamics 10/40 ms, RK4",
                "reference": "Dopri5 rtol 1e-11",
                "convergence": rows_a.iter().map(row_json).collect::<Vec<_>>(),
                "chosen": best_a.map(row_json),
            }),
        );
        print_rows(
            &mut lines,
            "(a) 2.5 s braking, Stim_init + 0.05, activation dynamics, single thread (reference: Dopri5 rtol 1e-11)",
            &rows_a,
        );
    }

    // (b) OpenSim thorax_braking fixture.
    if on(Case::Fixture) {
        let dir = a
            .fixtures
            .clone()
            .unwrap_or_else(|| shared.join("reference/opensim-hyoid"));
        let sidecar = dir.join("thorax_braking.json");
        if sidecar.exists() {
            let fx: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&sidecar)?)
                .context("thorax_braking.json")?;
            let (h, rows) = read_csv(&dir.join("thorax_braking.csv"))?;
            let motion_b = ThoraxMotion::braking_pulse(10.0, 0.0, 0.2).with_sin2(
                "gndpitch",
                0.05,
                0.0,
                0.2,
                Quantity::Displacement,
            );
            let base_b = SimOptions {
                dense_output: true,
                duration: 0.5,
                output_interval: 1e-3,
                channels: ChannelSet::minimal(),
                activation: ActivationDynamics {
                    enabled: false,
                    ..Default::default()
                },
                ..SimOptions::default()
            };
            let col: Vec<(String, usize)> = sm
                .q_names
                .iter()
                .filter_map(|n| h.iter().position(|c| c == n).map(|i| (n.clone(), i)))
                .collect();
            let err_b = |r: &Response| {
                q_error(&sm, r, &|row, n| {
                    col.iter()
                        .find(|(c, _)| c == n)
                        .and_then(|(_, i)| rows.get(row).map(|x| x[*i]))
                })
            };
            let ub = vec![0.05; sm.nm()];
            let rows_b = scan(&sm, &motion_b, &base_b, &ub, &err_b, a.repeat)?;
            let best_b = pick(&rows_b, a.tolerance);
            let opensim = fx["wall_clock"]["manager_integrate_total_s"].as_f64();
            report.insert(
                "b_thorax_braking".into(),
                json!({
                    "case": "OpenSim fixture thorax_braking: 0.5 s, activation 0.05, spine_tx and gndpitch sin^2 pulses, RK4",
                    "reference": "OpenSim 4.6 CSV",
                    "convergence": rows_b.iter().map(row_json).collect::<Vec<_>>(),
                    "chosen": best_b.map(row_json),
                    "opensim_wall_s": opensim,
                }),
            );
            print_rows(
                &mut lines,
                "(b) OpenSim thorax_braking fixture, 0.5 s, activation 0.05, single thread (reference: OpenSim CSV)",
                &rows_b,
            );
            if let Some(o) = opensim {
                lines.push(format!(
                    "  OpenSim 4.6 Manager.integrate on the same case: {o:.2} s (fixture sidecar)"
                ));
            }
        } else {
            lines.push(format!(
                "(b) SKIP: {} not found (set COLLIC_SHARED or --fixtures)",
                sidecar.display()
            ));
        }
    }

    // (pd) and (order): the PD dil-braking run.
    if on(Case::Pd) || on(Case::Order) || on(Case::Controllers) {
        let case = PdCase::new(&sm)?;
        if on(Case::Pd) {
            let t = pd_timing(&sm, &case, a.repeat)?;
            report.insert(
                "pd_fit_run".into(),
                json!({
                    "case": "dil-braking, PD k_p 0.448, k_d 0.05, tau 0.1032 s (DiL Table 1), 2.2 s, RK4 5 ms, outputs every 5 ms, controller built per run",
                    "wall_s": t.wall_s, "thread_cpu_s": t.cpu_s, "steps": t.steps, "evaluations": t.evaluations,
                }),
            );
            lines.push(format!(
                "(pd) PD dil-braking fit evaluation at the search step (2.2 s, RK4 5 ms, DiL Table 1 gains): {:.2} ms wall ({:.2} ms thread CPU), {} steps, {} evaluations",
                t.wall_s * 1e3,
                t.cpu_s * 1e3,
                t.steps,
                t.evaluations
            ));
        }
        if on(Case::Order) {
            let rows = pd_order(&sm, &case)?;
            report.insert(
                "pd_order".into(),
                json!({
                    "case": "the PD dil-braking run, 2.2 s, errors on a 10 ms grid",
                    "reference_dt_s": ORDER_REFERENCE_MS * 1e-3,
                    "rows": rows.iter().map(|r| json!({"dt_s": r.dt, "max_error_q_rad": r.q_error,
                        "max_error_head_x_m": r.head_x_error, "observed_order": r.order})).collect::<Vec<_>>(),
                }),
            );
            lines.push(format!(
                "(order) PD dil-braking run, error vs step (reference: RK4 at {:.4} ms)",
                ORDER_REFERENCE_MS
            ));
            lines.push(format!(
                "  {:>8} {:>14} {:>16} {:>8}",
                "dt (ms)", "max |dq| (rad)", "max |dhead_x| (m)", "order"
            ));
            for r in &rows {
                lines.push(format!(
                    "  {:>8.3} {:>14.3e} {:>16.3e} {:>8}",
                    r.dt * 1e3,
                    r.q_error,
                    r.head_x_error,
                    r.order.map(|p| format!("{p:.2}")).unwrap_or_default()
                ));
            }
        }
        if on(Case::Controllers) {
            let rows = controller_overhead(&sm, &case, a.repeat)?;
            let base = &rows[0];
            report.insert(
                "controller_overhead".into(),
                json!({
                    "case": "dil-braking 3 s, RK4 0.5 ms, minimal channels, default parameters; best of --repeat after a warm-up",
                    "rows": rows.iter().map(|r| json!({"controller": r.name, "wall_s": r.wall_s,
                        "thread_cpu_s": r.cpu_s, "evaluations": r.evaluations,
                        "overhead_wall": r.wall_s / base.wall_s - 1.0,
                        "overhead_cpu": r.cpu_s / base.cpu_s - 1.0})).collect::<Vec<_>>(),
                }),
            );
            lines.push(
                "(controllers) dil-braking 3 s, RK4 0.5 ms, default parameters: overhead vs constant excitation"
                    .to_string(),
            );
            lines.push(format!(
                "  {:<10} {:>11} {:>9} {:>13} {:>9} {:>12}",
                "controller", "wall (ms)", "wall +%", "thread CPU ms", "CPU +%", "evaluations"
            ));
            for r in &rows {
                lines.push(format!(
                    "  {:<10} {:>11.2} {:>+9.1} {:>13.0} {:>+9.1} {:>12}",
                    r.name,
                    r.wall_s * 1e3,
                    (r.wall_s / base.wall_s - 1.0) * 100.0,
                    r.cpu_s * 1e3,
                    (r.cpu_s / base.cpu_s - 1.0) * 100.0,
                    r.evaluations
                ));
            }
        }
    }

    // (mujoco): the peer simulator on the same anatomy.
    if on(Case::Mujoco) {
        let python = a
            .python
            .clone()
            .or_else(|| std::env::var_os("COLLIC_PYTHON").map(PathBuf::from))
            .unwrap_or_else(|| PathBuf::from("python3"));
        match mujoco(&python, &shared.join("reference/mujoco-hyoid")) {
            Ok(rows) => {
                lines.push(format!(
                    "(mujoco) MuJoCo {} on the MyoConverter HYOID (Euler, thorax fixed, control 0.05, 2.5 s, best of 3):",
                    rows[0].version
                ));
                for r in &rows {
                    lines.push(format!(
                        "  dt {:.1} ms: {:.2} ms wall, {} steps",
                        r.dt * 1e3,
                        r.wall_s * 1e3,
                        r.steps
                    ));
                }
                let at5 = rows.iter().find(|r| (r.dt - 5e-3).abs() < 1e-12);
                let ratio = match (at5, braking_5ms) {
                    (Some(m), Some(c)) => {
                        lines.push(format!(
                            "  => at dt 5 ms: collic (a) {:.2} ms, MuJoCo {:.2} ms: collic {:.2}x faster",
                            c * 1e3,
                            m.wall_s * 1e3,
                            m.wall_s / c
                        ));
                        Some(m.wall_s / c)
                    }
                    _ => None,
                };
                report.insert(
                    "mujoco".into(),
                    json!({
                        "version": rows[0].version,
                        "case": "MyoConverter Neck6D, Euler, thorax fixed, control 0.05, 2.5 s, best of 3 (shared bench.py)",
                        "rows": rows.iter().map(|r| json!({"dt_s": r.dt, "steps": r.steps, "wall_s": r.wall_s})).collect::<Vec<_>>(),
                        "speedup_collic_at_5ms": ratio,
                    }),
                );
            }
            Err(why) => {
                lines.push(format!("(mujoco) SKIP: {why}"));
                report.insert("mujoco".into(), json!({ "skipped": why }));
            }
        }
    }

    if a.json {
        println!(
            "{}",
            serde_json::to_string_pretty(&serde_json::Value::Object(report))?
        );
    } else {
        for l in lines {
            println!("{l}");
        }
    }
    Ok(ExitCode::SUCCESS)
}
