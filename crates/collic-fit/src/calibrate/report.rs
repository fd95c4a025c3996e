//! The result of a calibration: [`Fit`] (the `fit.json` content) and its parts.

use super::options::CalibrationOptions;
use super::problem::ModelInfo;
use crate::objective::TargetScore;
use crate::optim::{Generation, RefineStep, Stop, StopReason};
use crate::quality::Quality;
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;

/// A fitted parameter.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FittedParam {
    /// Name.
    pub name: String,
    /// Unit.
    pub unit: String,
    /// Fitted value.
    pub value: f64,
    /// Lower bound.
    pub lo: f64,
    /// Upper bound.
    pub hi: f64,
    /// Within [`AT_BOUND_FRACTION`](super::AT_BOUND_FRACTION)
    /// (0.1 %) of the bound width from a bound.
    pub at_bound: bool,
    /// Approximate standard error (null when the Hessian is not positive definite).
    pub std_error: Option<f64>,
    /// d cost / d parameter at the optimum (finite differences).
    pub gradient: f64,
    /// Cost increase for a 1 % change of the value (`0.5 H_ii (0.01 x_i)^2`, cost units).
    pub cost_increase_1pct: f64,
    /// For a value at a bound: the cost change predicted for moving it
    /// 1 % of its bound width inside (`g d + 0.5 H_ii d^2`, cost units),
    /// which says why it is there (see [`crate::quality`]); absent off the
    /// bounds and without an uncertainty analysis.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub bound_cost_change: Option<f64>,
}

/// The uncertainty analysis at the optimum.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Uncertainty {
    /// How the numbers were obtained.
    pub method: String,
    /// Finite-difference Hessian of the cost (physical units).
    pub hessian: Vec<Vec<f64>>,
    /// Where the stencil was centred (moved inside the bounds when the
    /// optimum is closer than one step to a bound).
    pub centre: Vec<f64>,
    /// Compared grid points `m`.
    pub points: usize,
    /// Residual variance `m J / (m - p)` (trace units squared for MSE).
    pub residual_variance: f64,
    /// Parameter covariance `2 J H^-1 / (m - p)` (null if H is not positive definite).
    pub covariance: Option<Vec<Vec<f64>>>,
    /// Correlation matrix (null if H is not positive definite).
    pub correlation: Option<Vec<Vec<f64>>>,
    /// Evaluations used.
    pub evaluations: usize,
}

/// Evaluation counts per phase.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Evaluations {
    /// Particle swarm (search step).
    pub pso: usize,
    /// Multi-start local searches (search step).
    pub local_searches: usize,
    /// Corrected search-step evaluations of the output space mapping.
    pub space_mapping: usize,
    /// Refinement (gradients and line searches, fine step, including the
    /// re-evaluation of the best particle).
    pub refinement: usize,
    /// Hessian and final scoring.
    pub uncertainty: usize,
    /// All.
    pub total: usize,
    /// Diverged (penalised) simulations.
    pub diverged: usize,
}

/// Wall times per phase (s).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct WallTime {
    /// Particle swarm.
    pub pso_s: f64,
    /// Refinement.
    pub refinement_s: f64,
    /// Uncertainty and scoring.
    pub uncertainty_s: f64,
    /// All.
    pub total_s: f64,
}

/// Full optimisation history.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FitHistory {
    /// Every PSO generation (every particle).
    pub generations: Vec<Generation>,
    /// Every iteration of each multi-start local search (search step).
    pub local_searches: Vec<Vec<RefineStep>>,
    /// Every iteration of each output-space-mapping pass (corrected search step).
    pub space_mapping: Vec<Vec<RefineStep>>,
    /// Every refinement iteration (fine step).
    pub refinement: Vec<RefineStep>,
}

/// One stage of the pipeline and why it stopped (issue 16, "why it
/// stopped"): for a stage of several parallel searches (`multi_start`,
/// `fine`) the stop of the one whose result was kept.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct StageReport {
    /// `swarm`, `delay_slices`, `multi_start`, `space_mapping`, `fine` or `restart`.
    pub stage: String,
    /// The argmin solver (its `Solver::name`), or a description.
    pub solver: String,
    /// Why it stopped (coarse category).
    pub reason: StopReason,
    /// Why it stopped (detail).
    pub stop: Stop,
    /// Searches run in the stage (1 for the swarm).
    pub searches: usize,
    /// Iterations (generations) of the kept search.
    pub iterations: usize,
    /// Simulations of the whole stage.
    pub evaluations: usize,
    /// Best cost after the stage (at the stage's fidelity).
    pub best_cost: f64,
    /// Resumed from a checkpoint (issue 16): the evaluations (all
    /// stages) the checkpoint had when this stage continued from it.
    /// With `reason` [`StopReason::ResumedFrom`] the whole stage came from
    /// the checkpoint; otherwise it was continued from there to `stop`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub resumed_from: Option<usize>,
}

impl StageReport {
    /// A stage report (`reason` from `stop`).
    pub fn new(
        stage: &str,
        solver: &str,
        stop: Stop,
        searches: usize,
        iterations: usize,
        evaluations: usize,
        best_cost: f64,
    ) -> StageReport {
        StageReport {
            stage: stage.into(),
            solver: solver.into(),
            reason: stop.reason(),
            stop,
            searches,
            iterations,
            evaluations,
            best_cost,
            resumed_from: None,
        }
    }

    /// Marks the stage as resumed from a checkpoint taken after
    /// `evaluations` simulations; `whole`: the stage was entirely done by
    /// the earlier attempt (`reason` becomes `resumed_from`).
    pub fn resumed(mut self, evaluations: usize, whole: bool) -> StageReport {
        self.resumed_from = Some(evaluations);
        if whole {
            self.reason = StopReason::ResumedFrom;
        }
        self
    }
}

/// The result of a calibration (the `fit.json` content).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Fit {
    /// `collic-fit` version that produced it.
    pub crate_version: String,
    /// Model used.
    pub model: ModelInfo,
    /// Controller name.
    pub controller: String,
    /// Every controller parameter passed (free fitted + fixed).
    pub parameters: BTreeMap<String, f64>,
    /// Free parameters with uncertainty.
    pub fitted: Vec<FittedParam>,
    /// Objective metric.
    pub objective: String,
    /// Final cost (MSE in trace units squared, or 1 - rating).
    pub cost: f64,
    /// Best PSO cost (before refinement, at the search step).
    pub pso_cost: f64,
    /// The fine-step cost where the fine refinement started (after the
    /// local searches and the space mapping).
    pub pso_cost_fine: Option<f64>,
    /// Every target scored with every metric at the optimum.
    pub ratings: Vec<TargetScore>,
    /// Uncertainty analysis (null when skipped or cancelled).
    pub uncertainty: Option<Uncertainty>,
    /// Evaluation counts.
    pub evaluations: Evaluations,
    /// Wall time.
    pub wall_time: WallTime,
    /// Seed.
    pub seed: u64,
    /// Optimiser settings.
    pub settings: CalibrationOptions,
    /// RK4 step of the refinement and the reported cost (s).
    pub sim_dt: f64,
    /// RK4 step of the particle swarm (s).
    pub search_dt: f64,
    /// Why the PSO stopped.
    pub pso_stop: Stop,
    /// Why the refinement stopped.
    pub refine_stop: Stop,
    /// Whether the run was cancelled (the result is the best so far).
    pub cancelled: bool,
    /// Worker threads used (rayon's pool: the cores the evaluations ran on).
    pub threads: usize,
    /// Why each stage stopped, in pipeline order.
    #[serde(default)]
    pub stages: Vec<StageReport>,
    /// How good the fit is, judged from the data (not from any truth).
    #[serde(default)]
    pub quality: Option<Quality>,
    /// CPU time of the whole process during the calibration (s; user +
    /// system, all threads), when the platform reports it.
    #[serde(default)]
    pub cpu_time_s: Option<f64>,
    /// Optimisation history.
    pub history: FitHistory,
}

impl Fit {
    /// A few lines for terminals: cost, simulations, CPU time and cores,
    /// every fitted parameter, every target's scores, why each stage
    /// stopped and the quality verdict.
    pub fn summary(&self) -> String {
        let mut s = format!(
            "{} on {}: cost {:.6e} ({}) after {} simulations ({} swarm + {} multi-start + {} refinement + {} uncertainty) in {:.2} s{} on {} cores\n",
            self.controller,
            self.model.name,
            self.cost,
            self.objective,
            self.evaluations.total,
            self.evaluations.pso,
            self.evaluations.local_searches + self.evaluations.space_mapping,
            self.evaluations.refinement,
            self.evaluations.uncertainty,
            self.wall_time.total_s,
            self.cpu_time_s
                .map(|c| format!(" ({c:.1} s CPU)"))
                .unwrap_or_default(),
            self.threads
        );
        for p in &self.fitted {
            s += &format!(
                "  {:<16} {:>12.6} {:<4} +- {:<12} [{} .. {}]{}\n",
                p.name,
                p.value,
                p.unit,
                p.std_error
                    .map(|e| format!("{e:.3e}"))
                    .unwrap_or_else(|| "n/a".into()),
                p.lo,
                p.hi,
                if p.at_bound { "  AT BOUND" } else { "" }
            );
        }
        for r in &self.ratings {
            s += &format!(
                "  {} {}: rmse {:.4} {}, ISO 18571 {}, CORA {}\n",
                r.case,
                r.channel,
                r.rmse,
                r.unit,
                r.iso18571
                    .map(|v| format!("{v:.3}"))
                    .unwrap_or("n/a".into()),
                r.cora.map(|v| format!("{v:.3}")).unwrap_or("n/a".into())
            );
        }
        if !self.stages.is_empty() {
            s += &format!("  stopped: {}\n", self.stop_summary());
        }
        if let Some(q) = &self.quality {
            s += &format!("  quality: {}\n", q.summary());
        }
        s.trim_end().to_string()
    }

    /// Why each stage stopped, one line: `swarm stagnation, multi_start
    /// tolerance, fine tolerance`.
    pub fn stop_summary(&self) -> String {
        self.stages
            .iter()
            .map(|st| format!("{} {}", st.stage, st.reason.name()))
            .collect::<Vec<_>>()
            .join(", ")
    }

    /// The stop reason of every stage as a small JSON-friendly list
    /// (`[{stage, reason, stop}]`), for job records.
    pub fn stop_reasons(&self) -> Vec<(String, StopReason, Stop)> {
        self.stages
            .iter()
            .map(|st| (st.stage.clone(), st.reason, st.stop))
            .collect()
    }
}
