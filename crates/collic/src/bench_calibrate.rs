//! `collic bench calibrate`: the population robustness benchmark of issue
//! 12 ([`collic_fit::calibrate::population`], the same as the `robustness`
//! example of collic-fit): calibrate every subject of a controller's
//! population with the default settings, print one line per subject and
//! the summary (fraction within 10 % of the cost at the truth, parameter
//! errors, simulations, CPU time, verdicts).

use anyhow::{Context, Result};
use collic_control::ControllerKind;
use collic_fit::calibrate::population::{summarise, Population, PopulationOptions};
use serde_json::json;
use std::path::PathBuf;
use std::process::ExitCode;

/// The controllers with a population.
#[derive(clap::ValueEnum, Clone, Copy, Debug, PartialEq, Eq)]
pub enum PopulationController {
    /// Muscle-length PD (`k_p`, `k_d`, `tau`).
    Pd,
    /// On/off stretch reflex (`stim_max`, `delta_eps_lim`, `tau`).
    Reflex,
}

/// Arguments of `collic bench calibrate`.
#[derive(clap::Args, Debug)]
pub struct CalibrateBenchArgs {
    /// Controller whose population is calibrated.
    #[arg(long, value_enum, default_value = "pd")]
    controller: PopulationController,
    /// Random subjects besides the fixed subject 0.
    #[arg(long, default_value_t = 30)]
    n: usize,
    /// Only these subjects (comma-separated indices).
    #[arg(long, value_delimiter = ',')]
    only: Option<Vec<usize>>,
    /// Gaussian noise of the synthesised traces (mm).
    #[arg(long, default_value_t = 0.3)]
    noise: f64,
    /// Calibration seed.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Write every subject's result and the summary as JSON here.
    #[arg(long)]
    json: Option<PathBuf>,
    /// Write the subjects' trace CSVs into this folder.
    #[arg(long)]
    traces: Option<PathBuf>,
}

/// Run the benchmark; exit code 0 when every selected subject ran (the
/// success fraction is reported, not enforced).
pub fn run(a: CalibrateBenchArgs) -> Result<ExitCode> {
    anyhow::ensure!(
        a.noise.is_finite() && a.noise >= 0.0,
        "--noise: must be a finite number >= 0, found {}",
        a.noise
    );
    let kind = match a.controller {
        PopulationController::Pd => ControllerKind::Pd,
        PopulationController::Reflex => ControllerKind::Reflex,
    };
    if let Some(only) = &a.only {
        if let Some(i) = only.iter().find(|i| **i > a.n) {
            anyhow::bail!("--only: subject {i} does not exist (subjects 0..={})", a.n);
        }
    }
    let opts = PopulationOptions {
        controller: kind,
        n: a.n,
        noise_mm: a.noise,
        seed: a.seed,
        only: a.only.clone(),
        traces: a.traces.clone(),
    };
    let pop = Population::new(opts).context("preparing the population")?;
    println!("{}", pop.header());
    let rows = pop
        .run(|r| println!("{}", r.line()))
        .context("calibrating the population")?;
    let summary = summarise(kind, &rows);
    for l in summary.lines() {
        println!("{l}");
    }
    if let Some(p) = &a.json {
        std::fs::write(
            p,
            serde_json::to_string_pretty(&json!({
                "controller": kind.name(),
                "noise_mm": a.noise,
                "seed": a.seed,
                "subjects": rows,
                "summary": summary,
            }))?,
        )
        .with_context(|| format!("--json {}: cannot write", p.display()))?;
    }
    Ok(ExitCode::SUCCESS)
}
