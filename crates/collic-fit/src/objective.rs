//! Calibration objectives: a scalar cost of a simulated response against
//! measured targets, over one or more channels of one or more experiments.
//!
//! - [`Metric::Mse`]: mean squared error of a channel over a window grid
//!   (the DiL paper's `J`: head x in platform coordinates, 1.2-2.2 s every
//!   0.01 s), in the trace's units squared;
//! - [`Metric::Iso18571`] and [`Metric::Cora`]: `1 - rating` (0 = identical);
//! - weights per channel ([`Target::weight`]) and per experiment
//!   ([`Case::weight`]): the total is `sum w_case w_target cost / sum
//!   w_case w_target`.
//!
//! A [`Target`] holds the measured values already resampled onto its grid
//! ([`Target::from_trace`]); the simulated channel is computed from a
//! [`collic_sim::Response`] with the scenario's measured-channel definition
//! (linear combination of simulator channels, optionally relative to the
//! first row), converted into the trace's unit and linearly interpolated
//! onto the same grid.

use crate::fit_error::FitError;
use crate::rating::{cora, iso18571};
use crate::trace::{interp, Trace, Unit};
use collic_control::scenario::{MeasuredChannel, Window};
use collic_control::Scenario;
use collic_sim::Response;
use serde::{Deserialize, Serialize};

/// Which comparison a [`Target`] uses.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Metric {
    /// Mean squared error (trace units squared).
    Mse,
    /// `1 - ISO/TS 18571 total rating`.
    Iso18571,
    /// `1 - CORA total rating` (PDB CORAplus parameters).
    Cora,
}

impl Metric {
    /// CLI name.
    pub fn name(self) -> &'static str {
        match self {
            Metric::Mse => "mse",
            Metric::Iso18571 => "iso18571",
            Metric::Cora => "cora",
        }
    }

    /// Parse a CLI name.
    pub fn parse(s: &str) -> Result<Metric, FitError> {
        match s {
            "mse" => Ok(Metric::Mse),
            "iso18571" | "iso" => Ok(Metric::Iso18571),
            "cora" => Ok(Metric::Cora),
            _ => Err(FitError::input(
                "objective",
                format!("unknown objective `{s}`; expected mse, iso18571 or cora"),
            )),
        }
    }

    /// The finite cost given to a diverged simulation: far above any real
    /// cost (rating costs are at most 1; MSE costs in the unit of the trace).
    pub fn default_penalty(self) -> f64 {
        match self {
            Metric::Mse => 1e12,
            Metric::Iso18571 | Metric::Cora => 10.0,
        }
    }
}

/// One measured channel to match, on its time grid.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Target {
    /// Scenario measured-channel name (e.g. `head_dx_platform_m`).
    pub channel: String,
    /// Trace column it is compared with (e.g. `head_dx_platform_mm`), or
    /// `reference` for the scenario's built-in measured reference.
    pub column: String,
    /// Unit of `values` and of the MSE (squared).
    pub unit: String,
    /// Weight in the total.
    pub weight: f64,
    /// Grid times (s), uniform.
    pub grid: Vec<f64>,
    /// Grid step (s).
    pub step: f64,
    /// Measured values on the grid, in `unit`.
    pub values: Vec<f64>,
    /// Factor converting the scenario channel's unit into `unit`.
    pub scale: f64,
    /// Noise standard deviation of the measured samples in the window
    /// (in `unit`), estimated from their high-frequency content
    /// ([`crate::quality::noise_std`]); `None` when there are too few.
    #[serde(default)]
    pub noise_std: Option<f64>,
}

fn channel_unit(c: &MeasuredChannel) -> Option<Unit> {
    Unit::from_suffix(&c.unit).or_else(|| Unit::split(&c.name).map(|(_, u)| u))
}

fn channel_base(c: &MeasuredChannel) -> &str {
    Unit::split(&c.name).map(|(b, _)| b).unwrap_or(&c.name)
}

/// Noise estimate of the raw samples `(t, v)` inside the window.
fn window_noise(t: &[f64], v: &[f64], w: &Window) -> Option<f64> {
    let inside: Vec<f64> = t
        .iter()
        .zip(v)
        .filter(|(t, _)| **t >= w.start - 1e-9 && **t <= w.end + 1e-9)
        .map(|(_, v)| *v)
        .collect();
    crate::quality::noise_std(&inside)
}

/// Check a window and return its grid.
pub fn window_grid(w: &Window, field: &str) -> Result<Vec<f64>, FitError> {
    if !(w.start.is_finite() && w.end.is_finite() && w.step.is_finite()) {
        return Err(FitError::input(field, "window values must be finite"));
    }
    if !(w.start >= 0.0 && w.end > w.start) {
        return Err(FitError::input(
            field,
            format!("need 0 <= start < end, found {} .. {}", w.start, w.end),
        ));
    }
    if w.step.is_nan() || w.step <= 0.0 || (w.end - w.start) / w.step > 1e6 {
        return Err(FitError::input(
            field,
            format!("step {} must be > 0 and give at most 1e6 points", w.step),
        ));
    }
    let g = w.times();
    if g.len() < 3 {
        return Err(FitError::input(
            field,
            format!("only {} grid points; at least 3 are needed", g.len()),
        ));
    }
    Ok(g)
}

impl Target {
    /// The scenario's measured channel matching a trace column: same name
    /// without the unit suffix, or the same full name.
    pub fn from_trace(
        scenario: &Scenario,
        trace: &Trace,
        column: &str,
        window: &Window,
        weight: f64,
    ) -> Result<Target, FitError> {
        let col = trace.column(column).ok_or_else(|| {
            FitError::input(
                format!("{}: column `{column}`", trace.source),
                format!(
                    "not in the trace; it has {}",
                    trace
                        .columns
                        .iter()
                        .map(|c| c.name())
                        .collect::<Vec<_>>()
                        .join(", ")
                ),
            )
        })?;
        let mc = scenario
            .output
            .channels
            .iter()
            .find(|c| channel_base(c) == col.base || c.name == col.base)
            .ok_or_else(|| {
                FitError::input(
                    format!("{}: column `{}`", trace.source, col.name()),
                    format!(
                        "scenario `{}` has no matching measured channel; it has {}",
                        scenario.name,
                        scenario
                            .output
                            .channels
                            .iter()
                            .map(|c| c.name.as_str())
                            .collect::<Vec<_>>()
                            .join(", ")
                    ),
                )
            })?;
        let su = channel_unit(mc).ok_or_else(|| {
            FitError::input(
                format!("scenario `{}`: channel `{}`", scenario.name, mc.name),
                format!("unknown unit `{}`", mc.unit),
            )
        })?;
        let scale = su.factor_to(col.unit).ok_or_else(|| {
            FitError::input(
                format!("{}: column `{}`", trace.source, col.name()),
                format!(
                    "unit `{}` cannot be converted from the scenario channel's `{}`",
                    col.unit.suffix, su.suffix
                ),
            )
        })?;
        let grid = window_grid(window, "window")?;
        let values = trace.resample(col, &grid)?;
        check_weight(weight, &col.name())?;
        Ok(Target {
            channel: mc.name.clone(),
            column: col.name(),
            unit: col.unit.suffix.to_string(),
            weight,
            grid,
            step: window.step,
            values,
            scale,
            noise_std: window_noise(&trace.time, &col.values, window),
        })
    }

    /// The scenario's own measured reference of channel `channel` (e.g. the
    /// NBDL runs), in the channel's unit.
    pub fn from_reference(
        scenario: &Scenario,
        channel: &str,
        window: &Window,
        weight: f64,
    ) -> Result<Target, FitError> {
        let mc = scenario
            .output
            .channels
            .iter()
            .find(|c| c.name == channel || channel_base(c) == channel)
            .ok_or_else(|| {
                FitError::input(
                    format!("scenario `{}`: channel `{channel}`", scenario.name),
                    "not a measured channel of this scenario",
                )
            })?;
        let r = mc.reference.as_ref().ok_or_else(|| {
            FitError::input(
                format!("scenario `{}`: channel `{}`", scenario.name, mc.name),
                "has no measured reference; pass a trace",
            )
        })?;
        let col = crate::trace::TraceColumn {
            base: channel_base(mc).to_string(),
            unit: channel_unit(mc).ok_or_else(|| {
                FitError::input(
                    format!("scenario `{}`: channel `{}`", scenario.name, mc.name),
                    format!("unknown unit `{}`", mc.unit),
                )
            })?,
            values: r.v.clone(),
        };
        let unit = col.unit.suffix.to_string();
        let trace = Trace::new(
            &format!("scenario `{}` reference", scenario.name),
            r.t.clone(),
            vec![col],
        )?;
        let grid = window_grid(window, "window")?;
        let values = trace.resample(&trace.columns[0], &grid)?;
        check_weight(weight, channel)?;
        Ok(Target {
            channel: mc.name.clone(),
            column: "reference".into(),
            unit,
            weight,
            grid,
            step: window.step,
            values,
            scale: 1.0,
            noise_std: window_noise(&trace.time, &trace.columns[0].values, window),
        })
    }

    /// The simulated channel on the grid, in the trace's unit.
    pub fn simulated(&self, scenario: &Scenario, resp: &Response) -> Result<Vec<f64>, FitError> {
        let mc = scenario
            .output
            .channels
            .iter()
            .find(|c| c.name == self.channel)
            .ok_or_else(|| {
                FitError::input(
                    format!("measured channel `{}`", self.channel),
                    "not in the scenario",
                )
            })?;
        let rows = resp.rows();
        if rows < 2 {
            return Err(FitError::input("response", "fewer than 2 rows"));
        }
        let ti = resp
            .index("time_s")
            .ok_or_else(|| FitError::input("response", "no time_s channel"))?;
        let mut idx = Vec::with_capacity(mc.terms.len());
        for t in &mc.terms {
            let i = resp.index(&t.channel).ok_or_else(|| {
                FitError::input(
                    format!("{}: channel `{}`", mc.name, t.channel),
                    "not recorded in the response",
                )
            })?;
            idx.push((i, t.scale));
        }
        let value = |r: usize| -> f64 { idx.iter().map(|&(i, s)| s * resp.get(r, i)).sum() };
        let first = if mc.relative_to_initial {
            value(0)
        } else {
            0.0
        };
        let t_last = resp.get(rows - 1, ti);
        let mut out = Vec::with_capacity(self.grid.len());
        let mut r = 0;
        for &t in &self.grid {
            if t > t_last + 1e-9 {
                return Err(FitError::input(
                    format!("measured channel `{}`", self.channel),
                    format!("grid time {t} s is beyond the simulated {t_last} s"),
                ));
            }
            while r + 2 < rows && resp.get(r + 1, ti) < t {
                r += 1;
            }
            let (t0, t1) = (resp.get(r, ti), resp.get(r + 1, ti));
            let f = ((t - t0) / (t1 - t0)).clamp(0.0, 1.0);
            let v = value(r) + f * (value(r + 1) - value(r));
            out.push(self.scale * (v - first));
        }
        Ok(out)
    }

    /// Whether `metric` can rate this target at all: a rating objective
    /// (ISO/TS 18571, CORA) rates the measured values against themselves
    /// and must get a number. A channel that does not move over the window
    /// (a record that ends before the motion, a constant column) has no
    /// rating, so every simulation would cost 1 and the search would return
    /// its first point. Mean squared error is always defined.
    pub fn rating_check(&self, metric: Metric) -> Result<(), FitError> {
        let why = match metric {
            Metric::Mse => return Ok(()),
            Metric::Iso18571 => iso18571::rate(&self.values, &self.values, self.step)
                .err()
                .map(|e| e.to_string()),
            Metric::Cora => cora::rate(
                &self.values,
                &self.values,
                self.step,
                &cora::CoraParams::pdb(),
            )
            .err()
            .map(|e| e.to_string()),
        };
        match why {
            None => Ok(()),
            Some(why) => {
                let (a, b) = (
                    self.grid.first().copied().unwrap_or(0.0),
                    self.grid.last().copied().unwrap_or(0.0),
                );
                let span = self
                    .values
                    .iter()
                    .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), v| {
                        (lo.min(*v), hi.max(*v))
                    });
                Err(FitError::input(
                    format!("channel `{}`", self.column_or_channel()),
                    format!(
                        "{} cannot rate it over the window {a:.4}-{b:.4} s ({} samples, values {:.4e} to {:.4e} {}): {why}; \
                         the rating needs a channel that moves over the window: give a record or window \
                         that covers the motion, choose other channels, or use the mse objective",
                        metric.name(),
                        self.values.len(),
                        span.0,
                        span.1,
                        self.unit
                    ),
                ))
            }
        }
    }

    fn column_or_channel(&self) -> &str {
        if self.column == "reference" {
            &self.channel
        } else {
            &self.column
        }
    }

    /// Cost of `sim` (on the grid) under `metric`.
    pub fn cost(&self, metric: Metric, sim: &[f64]) -> f64 {
        match metric {
            Metric::Mse => mse(&self.values, sim),
            Metric::Iso18571 => match iso18571::rate(&self.values, sim, self.step) {
                Ok(r) if r.total.is_finite() => 1.0 - r.total,
                _ => 1.0,
            },
            Metric::Cora => {
                match cora::rate(&self.values, sim, self.step, &cora::CoraParams::pdb()) {
                    Ok(r) if r.total.is_finite() => 1.0 - r.total,
                    _ => 1.0,
                }
            }
        }
    }
}

fn check_weight(w: f64, what: &str) -> Result<(), FitError> {
    if w.is_finite() && w > 0.0 {
        Ok(())
    } else {
        Err(FitError::input(
            format!("weight of `{what}`"),
            format!("must be a finite number > 0, found {w}"),
        ))
    }
}

/// Mean squared difference.
pub fn mse(a: &[f64], b: &[f64]) -> f64 {
    let n = a.len().min(b.len()).max(1);
    a.iter().zip(b).map(|(x, y)| (x - y) * (x - y)).sum::<f64>() / n as f64
}

/// Simulated signals per case, per target, per grid point.
pub type Signals = Vec<Vec<Vec<f64>>>;

/// One experiment: a scenario and the targets measured in it.
#[derive(Debug, Clone)]
pub struct Case {
    /// Label (trace file name or scenario name).
    pub name: String,
    /// The scenario (thorax motion, measured-channel definitions).
    pub scenario: Scenario,
    /// Weight in the total.
    pub weight: f64,
    /// Channels to match.
    pub targets: Vec<Target>,
}

impl Case {
    /// Latest grid time of any target (s): how long to simulate.
    pub fn t_end(&self) -> f64 {
        self.targets
            .iter()
            .filter_map(|t| t.grid.last().copied())
            .fold(0.0, f64::max)
    }
}

/// Per-target scores at one parameter vector.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TargetScore {
    /// Case label.
    pub case: String,
    /// Scenario channel.
    pub channel: String,
    /// Trace column.
    pub column: String,
    /// Unit of the trace column.
    pub unit: String,
    /// Number of grid points.
    pub points: usize,
    /// Mean squared error (unit squared).
    pub mse: f64,
    /// Root mean squared error (unit).
    pub rmse: f64,
    /// ISO/TS 18571 total rating (None when undefined for these signals).
    pub iso18571: Option<f64>,
    /// CORA total rating (None when undefined).
    pub cora: Option<f64>,
}

impl TargetScore {
    /// Score `sim` against `target` with every metric.
    pub fn new(case: &str, target: &Target, sim: &[f64]) -> TargetScore {
        let m = mse(&target.values, sim);
        TargetScore {
            case: case.to_string(),
            channel: target.channel.clone(),
            column: target.column.clone(),
            unit: target.unit.clone(),
            points: target.grid.len(),
            mse: m,
            rmse: m.sqrt(),
            iso18571: iso18571::rate(&target.values, sim, target.step)
                .ok()
                .map(|r| r.total),
            cora: cora::rate(&target.values, sim, target.step, &cora::CoraParams::pdb())
                .ok()
                .map(|r| r.total),
        }
    }
}

/// A weighted multi-channel, multi-experiment objective.
#[derive(Debug, Clone)]
pub struct Objective {
    /// Comparison used for every target.
    pub metric: Metric,
    /// Experiments.
    pub cases: Vec<Case>,
    /// Cost of a diverged simulation (finite).
    pub penalty: f64,
}

impl Objective {
    /// Check the objective: at least one case and target, positive weights.
    pub fn new(metric: Metric, cases: Vec<Case>) -> Result<Objective, FitError> {
        if cases.is_empty() {
            return Err(FitError::input("objective", "no experiment (case) given"));
        }
        for c in &cases {
            if c.targets.is_empty() {
                return Err(FitError::input(
                    format!("case `{}`", c.name),
                    "no channel to compare",
                ));
            }
            check_weight(c.weight, &c.name)?;
        }
        Ok(Objective {
            metric,
            penalty: metric.default_penalty(),
            cases,
        })
    }

    /// Sum of all weights.
    pub fn total_weight(&self) -> f64 {
        self.cases
            .iter()
            .map(|c| c.weight * c.targets.iter().map(|t| t.weight).sum::<f64>())
            .sum()
    }

    /// Total number of compared grid points.
    pub fn points(&self) -> usize {
        self.cases
            .iter()
            .flat_map(|c| c.targets.iter().map(|t| t.grid.len()))
            .sum()
    }

    /// Cost of one response per case (in case order); the penalty when
    /// a channel cannot be computed.
    pub fn cost(&self, responses: &[&Response]) -> f64 {
        self.cost_corrected(responses, None)
    }

    /// [`Objective::cost`] with an additive correction of every simulated
    /// signal (`corrections[case][target][grid point]`, e.g. the
    /// fine-minus-coarse difference of output space mapping).
    pub fn cost_corrected(&self, responses: &[&Response], corrections: Option<&Signals>) -> f64 {
        let mut acc = 0.0;
        for (k, (c, r)) in self.cases.iter().zip(responses).enumerate() {
            for (j, t) in c.targets.iter().enumerate() {
                let cost = match t.simulated(&c.scenario, r) {
                    Ok(mut sim) if sim.iter().all(|x| x.is_finite()) => {
                        if let Some(corr) = corrections.and_then(|cr| cr.get(k)?.get(j)) {
                            sim.iter_mut().zip(corr).for_each(|(s, d)| *s += d);
                        }
                        t.cost(self.metric, &sim)
                    }
                    _ => self.penalty,
                };
                acc += c.weight * t.weight * cost;
            }
        }
        let total = acc / self.total_weight();
        if total.is_finite() {
            total.min(self.penalty)
        } else {
            self.penalty
        }
    }

    /// The weighted residual vector of an MSE objective: per case, target
    /// and grid point `sqrt(w_case w_target / (W n_target)) (sim - measured)`
    /// (`W` the total weight, `n_target` its grid points), so that its sum
    /// of squares is [`Objective::cost_corrected`]. A target that cannot be
    /// computed (or is not finite) contributes `sqrt(penalty / m)` per point
    /// (`m` = [`Objective::points`]), so a failed run's squares sum to the
    /// penalty. Meaningful for [`Metric::Mse`] only.
    pub fn residuals(&self, responses: &[&Response], corrections: Option<&Signals>) -> Vec<f64> {
        let m = self.points().max(1) as f64;
        let fail = (self.penalty / m).sqrt();
        let w_total = self.total_weight();
        let mut out = Vec::with_capacity(self.points());
        for (k, (c, r)) in self.cases.iter().zip(responses).enumerate() {
            for (j, t) in c.targets.iter().enumerate() {
                let n = t.values.len();
                match t.simulated(&c.scenario, r) {
                    Ok(mut sim) if sim.iter().all(|x| x.is_finite()) && sim.len() == n => {
                        if let Some(corr) = corrections.and_then(|cr| cr.get(k)?.get(j)) {
                            sim.iter_mut().zip(corr).for_each(|(s, d)| *s += d);
                        }
                        let w = (c.weight * t.weight / (w_total * n.max(1) as f64)).sqrt();
                        out.extend(sim.iter().zip(&t.values).map(|(s, v)| w * (s - v)));
                    }
                    _ => out.extend(std::iter::repeat_n(fail, n)),
                }
            }
        }
        out
    }

    /// The residual vector of a failed evaluation (squares summing to the penalty).
    pub fn failed_residuals(&self) -> Vec<f64> {
        let m = self.points().max(1);
        vec![(self.penalty / m as f64).sqrt(); m]
    }

    /// The MSE cost that pure measurement noise gives: the weighted mean
    /// of every target's noise variance (`noise_std^2`, from
    /// [`Target::noise_std`]); `None` when a target has no estimate.
    pub fn noise_cost(&self) -> Option<f64> {
        let mut acc = 0.0;
        for c in &self.cases {
            for t in &c.targets {
                let s = t.noise_std?;
                acc += c.weight * t.weight * s * s;
            }
        }
        Some(acc / self.total_weight())
    }

    /// Cost of already simulated target signals ([`Objective::signals`]).
    pub fn cost_of_signals(&self, signals: &Signals) -> f64 {
        let mut acc = 0.0;
        for (c, sc) in self.cases.iter().zip(signals) {
            for (t, sim) in c.targets.iter().zip(sc) {
                let cost = if sim.iter().all(|x| x.is_finite()) {
                    t.cost(self.metric, sim)
                } else {
                    self.penalty
                };
                acc += c.weight * t.weight * cost;
            }
        }
        let total = acc / self.total_weight();
        if total.is_finite() {
            total.min(self.penalty)
        } else {
            self.penalty
        }
    }

    /// The simulated signal of every target on its grid.
    pub fn signals(&self, responses: &[&Response]) -> Result<Signals, FitError> {
        self.cases
            .iter()
            .zip(responses)
            .map(|(c, r)| {
                c.targets
                    .iter()
                    .map(|t| t.simulated(&c.scenario, r))
                    .collect()
            })
            .collect()
    }

    /// Scores of every target (all metrics).
    pub fn scores(&self, responses: &[&Response]) -> Result<Vec<TargetScore>, FitError> {
        let mut out = vec![];
        for (c, r) in self.cases.iter().zip(responses) {
            for t in &c.targets {
                let sim = t.simulated(&c.scenario, r)?;
                out.push(TargetScore::new(&c.name, t, &sim));
            }
        }
        Ok(out)
    }
}

/// Interpolate a simulated channel (by name) at times `grid`, for
/// synthesising traces.
pub(crate) fn sample_channel(
    resp: &Response,
    values: &[f64],
    grid: &[f64],
) -> Result<Vec<f64>, FitError> {
    let t = resp
        .channel("time_s")
        .ok_or_else(|| FitError::input("response", "no time_s channel"))?;
    let last = t.last().copied().unwrap_or(0.0);
    grid.iter()
        .map(|&g| {
            if g > last + 1e-9 || g < -1e-9 {
                Err(FitError::input(
                    "trace grid",
                    format!("t = {g} s is outside the simulated 0 .. {last} s"),
                ))
            } else {
                Ok(interp(&t, values, g))
            }
        })
        .collect()
}
