//! The population robustness benchmark of issue 12: calibrate a whole
//! population of random subjects with the default settings and count how
//! many reach the basin of their truth. Shared by the `robustness` example
//! of this crate and `collic bench calibrate`.
//!
//! Subject 0 is a fixed case (PD: issue 12's `k_p 0.4, k_d 0.06, tau
//! 0.09`; reflex: the DiL paper's Table 1), subjects `1..=n` are drawn
//! uniformly (ChaCha8, seed 12) from [`ranges`]:
//!
//! - PD: `k_p` 0.1-1.5, `k_d` 0.01-0.3, `tau` 0.02-0.15 s (issue 12);
//! - reflex: `stim_max` 0.05-0.2 (around the DiL paper's 0.0896),
//!   `delta_eps_lim` 0.005-0.025 (around its 0.0154; below the largest
//!   muscle strain `dil-braking` reaches, about 0.03, so the reflex fires),
//!   `tau` 0.055-0.16 s (activation onsets of 55-99 ms in impacts, VCR/CCR
//!   paper; the DiL fits' 0.103-0.158 s).
//!
//! Each subject: a `dil-braking` trace synthesised at 0.5 ms (written every
//! 1 ms) with Gaussian noise (default 0.3 mm, noise seed 1000 + subject),
//! then [`calibrate`] with [`CalibrationOptions::for_controller`] and the
//! calibration seed (default 1). Success: the final cost within
//! [`SUCCESS_RATIO`] of the cost at the truth. The truth is used only to
//! judge the result, never by the calibration.

use super::options::CalibrationOptions;
use super::pipeline::calibrate;
use super::problem::{free_params, ModelInfo, Problem, DEFAULT_SEARCH_DT};
use super::report::{Evaluations, StageReport};
use super::synth::{synthesise, SynthOptions};
use crate::fit_error::FitError;
use crate::objective::{Case, Metric, Objective, Target};
use crate::quality::Quality;
use crate::request::Models;
use crate::trace::Unit;
use collic_control::{schema, ControllerKind, Scenario};
use collic_model::library::ModelLibrary;
use rand::{Rng, SeedableRng};
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::path::PathBuf;

/// A fit succeeds when its cost is at most this multiple of the cost at
/// the truth.
pub const SUCCESS_RATIO: f64 = 1.10;

/// The scenario of the benchmark.
pub const SCENARIO: &str = "dil-braking";

/// The ranges `(name, lo, hi)` the population of a controller is drawn
/// from (reflex, else PD).
pub fn ranges(kind: ControllerKind) -> Vec<(&'static str, f64, f64)> {
    match kind {
        ControllerKind::Reflex => vec![
            ("stim_max", 0.05, 0.2),
            ("delta_eps_lim", 0.005, 0.025),
            ("tau", 0.055, 0.16),
        ],
        _ => vec![("k_p", 0.1, 1.5), ("k_d", 0.01, 0.3), ("tau", 0.02, 0.15)],
    }
}

/// The truths of subjects `0..=n` (subject 0: the fixed case).
pub fn subjects(kind: ControllerKind, n: usize) -> Vec<Vec<(&'static str, f64)>> {
    let r = ranges(kind);
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(12);
    let mut out = vec![];
    out.push(match kind {
        ControllerKind::Reflex => vec![
            ("stim_max", 0.0896),
            ("delta_eps_lim", 0.0154),
            ("tau", 0.1084),
        ],
        _ => vec![("k_p", 0.4), ("k_d", 0.06), ("tau", 0.09)],
    });
    for _ in 0..n {
        out.push(
            r.iter()
                .map(|(name, lo, hi)| (*name, lo + (hi - lo) * rng.random::<f64>()))
                .collect(),
        );
    }
    out
}

/// Settings of a population run.
#[derive(Debug, Clone, PartialEq)]
pub struct PopulationOptions {
    /// The controller (PD and reflex have populations; others use PD's).
    pub controller: ControllerKind,
    /// Random subjects (besides subject 0).
    pub n: usize,
    /// Gaussian noise of the traces (mm).
    pub noise_mm: f64,
    /// Calibration seed.
    pub seed: u64,
    /// Only these subjects (`None`: all).
    pub only: Option<Vec<usize>>,
    /// Write each subject's trace CSV into this folder
    /// (`<controller>-<subject>.csv`).
    pub traces: Option<PathBuf>,
}

impl PopulationOptions {
    /// The benchmark of issue 12: 30 random subjects, 0.3 mm noise, seed 1.
    pub fn new(controller: ControllerKind) -> PopulationOptions {
        PopulationOptions {
            controller,
            n: 30,
            noise_mm: 0.3,
            seed: 1,
            only: None,
            traces: None,
        }
    }
}

/// The result of one subject.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct SubjectResult {
    /// Subject index (0: the fixed case).
    pub subject: usize,
    /// Free-parameter names.
    pub names: Vec<String>,
    /// The truth.
    pub truth: Vec<f64>,
    /// The fit.
    pub fitted: Vec<f64>,
    /// `100 (fit / truth - 1)` per parameter.
    pub error_percent: Vec<f64>,
    /// Final cost.
    pub cost: f64,
    /// Cost at the truth (what the noise alone gives).
    pub cost_at_truth: f64,
    /// `cost / cost_at_truth`.
    pub ratio: f64,
    /// The cost the trace's noise alone gives by the data's own noise
    /// estimate ([`Objective::noise_cost`]; what the reflex's restart
    /// round compares the fit with).
    #[serde(default)]
    pub noise_cost: Option<f64>,
    /// `ratio <= SUCCESS_RATIO`.
    pub success: bool,
    /// The quality verdict (`good`, `suspect`, `poor`, `none`).
    pub verdict: String,
    /// The quality report.
    pub quality: Option<Quality>,
    /// Every stage's report.
    pub stages: Vec<StageReport>,
    /// Simulation counts.
    pub evaluations: Evaluations,
    /// Process CPU time of the fit (s).
    pub cpu_s: Option<f64>,
    /// Wall time of the fit (s).
    pub wall_s: f64,
    /// One line of the stages' stop reasons.
    pub stops: String,
}

impl SubjectResult {
    /// One line for terminals: truth, fit, errors, cost ratio, verdict,
    /// simulations, CPU and wall time, stop reasons, quality summary.
    pub fn line(&self) -> String {
        let e = &self.evaluations;
        let list = |v: &[f64], f: &dyn Fn(f64) -> String| {
            v.iter().map(|x| f(*x)).collect::<Vec<_>>().join(" ")
        };
        format!(
            "{:>3} {} truth [{}] fit [{}] err% [{}] cost {:.4e} / truth {:.4e} = {:.3} (noise estimate {:.3} x the cost at the truth) {} | sims {} ({} coarse + {} fine) | cpu {:.1} s wall {:.1} s | {} | {}",
            self.subject,
            if self.success { "ok  " } else { "MISS" },
            list(&self.truth, &|v| format!("{v:.4}")),
            list(&self.fitted, &|v| format!("{v:.4}")),
            list(&self.error_percent, &|v| format!("{v:+.2}")),
            self.cost,
            self.cost_at_truth,
            self.ratio,
            self.noise_cost.map(|c| c / self.cost_at_truth).unwrap_or(f64::NAN),
            self.verdict,
            e.total,
            e.pso + e.local_searches + e.space_mapping,
            e.refinement + e.uncertainty,
            self.cpu_s.unwrap_or(f64::NAN),
            self.wall_s,
            self.stops,
            self.quality.as_ref().map(|q| q.summary()).unwrap_or_default(),
        )
    }
}

/// The prepared benchmark: the bundled model settled once, the scenario.
pub struct Population {
    opts: PopulationOptions,
    model: collic_sim::SimModel,
    stim_init: Vec<f64>,
    info: ModelInfo,
    scenario: Scenario,
    primary: String,
    truths: Vec<Vec<(&'static str, f64)>>,
}

impl Population {
    /// Settle the bundled model and draw the subjects.
    pub fn new(opts: PopulationOptions) -> Result<Population, FitError> {
        let models = Models::new(ModelLibrary::bundled());
        let pm = models
            .prepare(None, 0.0)
            .map_err(|e| FitError::input("model", e.to_string()))?;
        let scenario = Scenario::builtin(SCENARIO, &BTreeMap::new())?;
        let primary = scenario
            .output
            .channels
            .first()
            .map(|c| {
                Unit::split(&c.name)
                    .map(|(b, _)| b.to_string())
                    .unwrap_or(c.name.clone())
            })
            .ok_or_else(|| FitError::input("scenario", format!("{SCENARIO} has no channel")))?;
        if let Some(d) = &opts.traces {
            std::fs::create_dir_all(d).map_err(|e| {
                FitError::input(d.display().to_string(), format!("cannot create: {e}"))
            })?;
        }
        Ok(Population {
            truths: subjects(opts.controller, opts.n),
            info: ModelInfo {
                name: pm.name.clone(),
                version: pm.version.clone(),
                path: None,
            },
            model: pm.model.clone(),
            stim_init: pm.stim_init.clone(),
            scenario,
            primary,
            opts,
        })
    }

    /// The subjects selected by the options (indices).
    pub fn selected(&self) -> Vec<usize> {
        (0..self.truths.len())
            .filter(|i| self.opts.only.as_ref().is_none_or(|o| o.contains(i)))
            .collect()
    }

    /// The truth of subject `i`.
    pub fn truth(&self, i: usize) -> Option<&[(&'static str, f64)]> {
        self.truths.get(i).map(|v| v.as_slice())
    }

    /// The calibration problem of subject `i` (its synthesised noisy
    /// trace; written to the traces folder when set) and the truth as a
    /// parameter vector in the problem's order.
    pub fn problem(&self, i: usize) -> Result<(Problem, Vec<f64>), FitError> {
        let kind = self.opts.controller;
        let truth = self
            .truths
            .get(i)
            .ok_or_else(|| FitError::input("subject", format!("no subject {i}")))?;
        let params: BTreeMap<String, f64> =
            truth.iter().map(|(k, v)| (k.to_string(), *v)).collect();
        let trace = synthesise(
            &self.model,
            &self.stim_init,
            kind,
            &params,
            &self.scenario,
            &SynthOptions {
                noise_std: self.opts.noise_mm,
                seed: 1000 + i as u64,
                ..SynthOptions::default()
            },
        )?;
        if let Some(d) = &self.opts.traces {
            trace.save(&d.join(format!("{}-{i:02}.csv", kind.name())))?;
        }
        let window = self
            .scenario
            .window
            .ok_or_else(|| FitError::input("scenario", format!("{SCENARIO} has no window")))?;
        let col = trace
            .columns
            .iter()
            .find(|c| c.base == self.primary)
            .map(|c| c.name())
            .ok_or_else(|| FitError::input("trace", "no primary column"))?;
        let target = Target::from_trace(&self.scenario, &trace, &col, &window, 1.0)?;
        let objective = Objective::new(
            Metric::Mse,
            vec![Case {
                name: format!("subject {i}"),
                scenario: self.scenario.clone(),
                weight: 1.0,
                targets: vec![target],
            }],
        )?;
        let free = free_params(kind, &[], &BTreeMap::new())?;
        let problem = Problem::new(
            self.model.clone(),
            self.info.clone(),
            self.stim_init.clone(),
            kind,
            free,
            BTreeMap::new(),
            objective,
            self.scenario.sim_options().dt,
            Some(DEFAULT_SEARCH_DT),
        )?;
        let specs = schema(kind);
        let x_truth = problem
            .free
            .iter()
            .map(|f| {
                params
                    .get(&f.name)
                    .copied()
                    .or_else(|| specs.iter().find(|s| s.name == f.name).map(|s| s.default))
                    .unwrap_or(f64::NAN)
            })
            .collect();
        Ok((problem, x_truth))
    }

    /// Calibrate subject `i` with the controller's defaults and judge it
    /// against its truth.
    pub fn run_subject(&self, i: usize) -> Result<SubjectResult, FitError> {
        let (problem, x_truth) = self.problem(i)?;
        let floor = problem.cost(&x_truth)?;
        let opts = CalibrationOptions {
            seed: self.opts.seed,
            ..CalibrationOptions::for_controller(self.opts.controller, Metric::Mse)
        };
        let fit = calibrate(&problem, &opts, None, None)?;
        let ratio = fit.cost / floor;
        Ok(SubjectResult {
            subject: i,
            names: fit.fitted.iter().map(|f| f.name.clone()).collect(),
            error_percent: fit
                .fitted
                .iter()
                .zip(&x_truth)
                .map(|(f, t)| 100.0 * (f.value / t - 1.0))
                .collect(),
            fitted: fit.fitted.iter().map(|f| f.value).collect(),
            truth: x_truth,
            cost: fit.cost,
            cost_at_truth: floor,
            ratio,
            noise_cost: problem.objective.noise_cost(),
            success: ratio <= SUCCESS_RATIO,
            verdict: fit
                .quality
                .as_ref()
                .map(|q| q.verdict.name())
                .unwrap_or("none")
                .to_string(),
            stops: fit.stop_summary(),
            quality: fit.quality,
            stages: fit.stages,
            evaluations: fit.evaluations,
            cpu_s: fit.cpu_time_s,
            wall_s: fit.wall_time.total_s,
        })
    }

    /// Run every selected subject, calling `each` after each one.
    pub fn run(
        &self,
        mut each: impl FnMut(&SubjectResult),
    ) -> Result<Vec<SubjectResult>, FitError> {
        let mut out = vec![];
        for i in self.selected() {
            let r = self.run_subject(i)?;
            each(&r);
            out.push(r);
        }
        Ok(out)
    }

    /// The header line of a run.
    pub fn header(&self) -> String {
        format!(
            "{}: {} subjects ({} selected), noise {} mm, calibration seed {}, {} threads",
            self.opts.controller.name(),
            self.truths.len(),
            self.selected().len(),
            self.opts.noise_mm,
            self.opts.seed,
            rayon::current_num_threads()
        )
    }
}

/// Median and largest absolute error of one parameter (%).
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct ErrorStats {
    /// Parameter.
    pub name: String,
    /// Median |error| (%).
    pub median: f64,
    /// Largest |error| (%).
    pub max: f64,
}

/// The summary of a population run.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct Summary {
    /// Controller name.
    pub controller: String,
    /// Subjects run.
    pub subjects: usize,
    /// Subjects within [`SUCCESS_RATIO`] of the cost at the truth.
    pub successes: usize,
    /// Mean `cost / cost_at_truth`.
    pub mean_ratio: f64,
    /// Parameter errors.
    pub errors: Vec<ErrorStats>,
    /// Mean simulations per fit.
    pub mean_simulations: f64,
    /// Mean CPU time per fit (s).
    pub mean_cpu_s: f64,
    /// Total CPU time (s).
    pub total_cpu_s: f64,
    /// Mean wall time per fit (s).
    pub mean_wall_s: f64,
    /// Verdict counts.
    pub verdicts: BTreeMap<String, usize>,
}

/// Summarise the results of a run.
pub fn summarise(controller: ControllerKind, rows: &[SubjectResult]) -> Summary {
    let k = rows.len().max(1) as f64;
    let mean = |f: &dyn Fn(&SubjectResult) -> f64| rows.iter().map(f).sum::<f64>() / k;
    let names: Vec<String> = rows.first().map(|r| r.names.clone()).unwrap_or_default();
    let errors = names
        .iter()
        .enumerate()
        .map(|(j, n)| {
            let mut v: Vec<f64> = rows
                .iter()
                .filter_map(|r| r.error_percent.get(j).map(|e| e.abs()))
                .collect();
            v.sort_by(f64::total_cmp);
            ErrorStats {
                name: n.clone(),
                median: v.get(v.len() / 2).copied().unwrap_or(f64::NAN),
                max: v.last().copied().unwrap_or(f64::NAN),
            }
        })
        .collect();
    let cpu: Vec<f64> = rows.iter().filter_map(|r| r.cpu_s).collect();
    Summary {
        controller: controller.name().to_string(),
        subjects: rows.len(),
        successes: rows.iter().filter(|r| r.success).count(),
        mean_ratio: mean(&|r| r.ratio),
        errors,
        mean_simulations: mean(&|r| r.evaluations.total as f64),
        mean_cpu_s: cpu.iter().sum::<f64>() / cpu.len().max(1) as f64,
        total_cpu_s: cpu.iter().sum(),
        mean_wall_s: mean(&|r| r.wall_s),
        verdicts: rows.iter().fold(BTreeMap::new(), |mut m, r| {
            *m.entry(r.verdict.clone()).or_insert(0) += 1;
            m
        }),
    }
}

impl Summary {
    /// The summary for terminals.
    pub fn lines(&self) -> Vec<String> {
        let mut out = vec![format!(
            "SUMMARY {}: {}/{} = {:.1} % within {:.0} % of the cost at the truth; mean cost/truth {:.3}",
            self.controller,
            self.successes,
            self.subjects,
            100.0 * self.successes as f64 / self.subjects.max(1) as f64,
            100.0 * (SUCCESS_RATIO - 1.0),
            self.mean_ratio
        )];
        for e in &self.errors {
            out.push(format!(
                "  |error| {}: median {:.2} %, max {:.2} %",
                e.name, e.median, e.max
            ));
        }
        out.push(format!(
            "  simulations: mean {:.0}; CPU mean {:.1} s, total {:.0} s; wall mean {:.1} s; verdicts {:?}",
            self.mean_simulations, self.mean_cpu_s, self.total_cpu_s, self.mean_wall_s, self.verdicts
        ));
        out
    }
}
