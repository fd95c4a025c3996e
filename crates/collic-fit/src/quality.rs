//! How good a fit is, judged from the data and the fit alone (never from a
//! known truth): the [`Quality`] verdict `good` / `suspect` / `poor` with
//! its reasons, stored with every parameter set.
//!
//! # The checks
//!
//! | check | suspect | poor |
//! |---|---|---|
//! | residual rms of each target against the trace's noise estimate ([`noise_std`]) | ratio above [`RATIO_SUSPECT`] | above [`RATIO_POOR`] |
//! | a fitted parameter on a bound | yes | |
//! | identifiability: a pair correlated beyond [`MAX_CORRELATION`], the correlation matrix's condition above [`MAX_CONDITION`], a standard error above [`MAX_REL_ERROR`] of the bound width, or a Hessian that is not positive definite | yes | |
//! | convergence: the last search stopped on its iteration or evaluation limit while a residual is above [`CONVERGED_RATIO`] x its noise | yes | |
//! | another, distinct parameter set fitted within [`ALTERNATIVE_COST`] of the best cost | yes | |
//! | the run was cancelled | | yes |
//!
//! The verdict is the worst of the findings. The ratio compares the fit's
//! residual with what noise alone leaves (`rms / noise`, about 1 at the
//! right optimum). The noise estimate is floored ([`residual_floor`]) by
//! the larger of the polish level (the residual at which a noise-free fit
//! counts as exact, `sqrt(polish_tolerance)` times the target's rms) and
//! the resolution floor [`RESOLUTION`] times the target's rms: a
//! noise-free trace has a noise estimate of about 0, and without a floor
//! any residual at all, even the step-wise switching of the on/off reflex
//! near its truth, would read as many times the noise. So a noise-free
//! trace fitted to within a fraction of a percent of its size is `good`. A
//! fit in a wrong basin leaves a residual several times the noise: the
//! PD corner basin of issue 12 (cost 1.56 mm^2 at 0.3 mm noise) has a ratio
//! above 4. The noise estimate reads the measured samples' high-frequency
//! content, so a trace that was low-pass filtered before upload has an
//! underestimated noise and ratios above 1 even at the right optimum.

use crate::objective::Objective;
use serde::{Deserialize, Serialize};

/// Residual rms above this multiple of the noise makes a fit `suspect`
/// (its cost is 2.25 times what noise alone gives).
pub const RATIO_SUSPECT: f64 = 1.5;
/// Residual rms above this multiple of the noise makes a fit `poor`.
pub const RATIO_POOR: f64 = 5.0;
/// Resolution floor of the noise estimate, as a fraction of the target's
/// rms: no fit is asked to explain a trace better than 0.2 % of its own
/// size. For the `dil-braking` head x (rms about 25 mm) that is 0.05 mm,
/// six times below the 0.3 mm noise of the population benchmark and below
/// what optical motion capture resolves, so a noisy trace is judged
/// against its own noise as before; a noise-free trace (noise estimate
/// about 0) is judged against 0.05 mm, which an exact-law reflex fit that
/// reached its truth meets (its cost jumps as switching instants move
/// from one integrator stage to the next).
pub const RESOLUTION: f64 = 2e-3;
/// How far inside its bound a value at a bound is probed, as a fraction
/// of the bound width: 1 %.
pub const BOUND_PROBE_FRACTION: f64 = 0.01;
/// A probe [`BOUND_PROBE_FRACTION`] inside whose cost differs from the
/// fit's by more than this fraction of the fit's cost reads `held` (rise)
/// or `lower-inside` (fall), within it `flat`: 1 %.
pub const BOUND_FLAT_FRACTION: f64 = 0.01;

/// Why a value sits at its bound, from the cost one
/// [`BOUND_PROBE_FRACTION`] of the bound width inside.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum BoundReading {
    /// The cost rises inside: the data pull the value beyond the bound
    /// (or it compensates for something the model lacks).
    Held,
    /// The cost hardly changes: the bound does not shape the fit, and the
    /// value is not identified there.
    Flat,
    /// The cost falls inside: the search stopped on the bound short of
    /// its optimum.
    LowerInside,
}

impl BoundReading {
    /// Read a probe's `cost_change` against the fit's `cost` (see
    /// [`BOUND_FLAT_FRACTION`]).
    pub fn of(cost_change: f64, cost: f64) -> BoundReading {
        let tol = BOUND_FLAT_FRACTION * cost.abs();
        if cost_change > tol {
            BoundReading::Held
        } else if cost_change < -tol {
            BoundReading::LowerInside
        } else {
            BoundReading::Flat
        }
    }
}

/// Where a value at a bound is probed: [`BOUND_PROBE_FRACTION`] of the
/// bound width inside from the nearer of `lo` and `hi`.
pub fn bound_probe_point(value: f64, lo: f64, hi: f64) -> f64 {
    let step = BOUND_PROBE_FRACTION * (hi - lo);
    if value - lo <= hi - value {
        value + step
    } else {
        value - step
    }
}

/// Correlation of two parameters beyond which they count as not
/// separately identifiable.
pub const MAX_CORRELATION: f64 = 0.99;
/// Largest acceptable condition number of the parameters' correlation matrix.
pub const MAX_CONDITION: f64 = 1e4;
/// Largest acceptable standard error, as a fraction of the bound width.
pub const MAX_REL_ERROR: f64 = 0.25;
/// A search that stopped on its iteration or evaluation limit is not
/// flagged when every target's residual is within this multiple of its
/// noise: more iterations cannot take the fit meaningfully below what the
/// noise leaves (the reflex's fine simplex, for one, always ends on its
/// iteration limit).
pub const CONVERGED_RATIO: f64 = 1.1;
/// A distinct parameter set whose cost is within this fraction of the
/// best makes the optimum non-unique.
pub const ALTERNATIVE_COST: f64 = 0.05;

/// The verdict.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Verdict {
    /// Every check passed.
    Good,
    /// Usable with care: see the reasons.
    Suspect,
    /// Do not use (e.g. excluded from clusters).
    Poor,
}

impl Verdict {
    /// `good`, `suspect` or `poor`.
    pub fn name(self) -> &'static str {
        match self {
            Verdict::Good => "good",
            Verdict::Suspect => "suspect",
            Verdict::Poor => "poor",
        }
    }

    /// Parse `good`, `suspect` or `poor`.
    pub fn parse(s: &str) -> Option<Verdict> {
        match s {
            "good" => Some(Verdict::Good),
            "suspect" => Some(Verdict::Suspect),
            "poor" => Some(Verdict::Poor),
            _ => None,
        }
    }
}

/// One finding.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Finding {
    /// Machine-readable kind: `residual`, `at_bound`, `correlation`,
    /// `condition`, `std_error`, `hessian`, `convergence`, `alternative`,
    /// `cancelled`, `no_noise_estimate`.
    pub code: String,
    /// What it makes the fit (`good` for notes).
    pub severity: Verdict,
    /// For people.
    pub message: String,
}

/// Residual against noise for one target.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TargetResidual {
    /// Case name.
    pub case: String,
    /// Channel.
    pub channel: String,
    /// Unit of the numbers below.
    pub unit: String,
    /// Residual rms of the fit.
    pub rms: f64,
    /// Noise estimate of the measured samples (null when too few).
    pub noise_std: Option<f64>,
    /// `rms / max(noise, residual_floor)` (null without a noise estimate).
    pub ratio: Option<f64>,
}

/// The quality verdict of a fit with its evidence.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Quality {
    /// The verdict (the worst finding).
    pub verdict: Verdict,
    /// Every finding (problems first).
    pub reasons: Vec<Finding>,
    /// Residual against noise per target.
    pub residuals: Vec<TargetResidual>,
    /// Condition number of the parameters' correlation matrix (null when
    /// not available).
    pub condition: Option<f64>,
}

impl Quality {
    /// One line for terminals and lists: `good`, or the verdict with its
    /// problems (`suspect: residual 4.4 x the noise (head_dx_platform_mm);
    /// k_d on its lower bound`).
    pub fn summary(&self) -> String {
        let problems: Vec<&str> = self
            .reasons
            .iter()
            .filter(|r| r.severity > Verdict::Good)
            .map(|r| r.message.as_str())
            .collect();
        if problems.is_empty() {
            self.verdict.name().to_string()
        } else {
            format!("{}: {}", self.verdict.name(), problems.join("; "))
        }
    }
}

/// Robust noise standard deviation of uniformly sampled data from its
/// high-frequency content: `1.4826 median |D_k v| / sqrt(c_k)` for the
/// second (`c = 6`) and third (`c = 20`) differences (each exact for white
/// noise and blind to polynomial trends of lower order); the smaller of
/// the two (smooth signal content only adds to either). `None` with fewer
/// than 8 samples or non-finite values.
pub fn noise_std(v: &[f64]) -> Option<f64> {
    if v.len() < 8 || v.iter().any(|x| !x.is_finite()) {
        return None;
    }
    let mad = |d: Vec<f64>, c: f64| -> f64 {
        let mut a: Vec<f64> = d.into_iter().map(f64::abs).collect();
        a.sort_by(f64::total_cmp);
        let n = a.len();
        let med = if n % 2 == 1 {
            a[n / 2]
        } else {
            0.5 * (a[n / 2 - 1] + a[n / 2])
        };
        1.4826 * med / c.sqrt()
    };
    let d2: Vec<f64> = v.windows(3).map(|w| w[0] - 2.0 * w[1] + w[2]).collect();
    let d3: Vec<f64> = v
        .windows(4)
        .map(|w| w[3] - 3.0 * w[2] + 3.0 * w[1] - w[0])
        .collect();
    Some(mad(d2, 6.0).min(mad(d3, 20.0)))
}

/// The floor of a target's noise estimate in the residual check: the
/// larger of `sqrt(polish_tolerance)` and [`RESOLUTION`] times the rms of
/// the measured values (0 for an empty target).
pub fn residual_floor(values: &[f64], polish_tolerance: f64) -> f64 {
    if values.is_empty() {
        return 0.0;
    }
    let ms = values.iter().map(|v| v * v).sum::<f64>() / values.len() as f64;
    let ms = if ms.is_finite() { ms } else { 0.0 };
    (polish_tolerance.max(0.0).sqrt()).max(RESOLUTION) * ms.sqrt()
}

/// What [`assess`] reads about a finished fit.
#[derive(Debug, Clone, Copy)]
pub struct Evidence<'a> {
    /// Free-parameter names, values, bounds and at-bound flags.
    pub params: &'a [(String, f64, f64, f64, bool)],
    /// Standard errors (physical units), when computed.
    pub std_errors: Option<&'a [Option<f64>]>,
    /// Correlation matrix, when the Hessian was positive definite.
    pub correlation: Option<&'a [Vec<f64>]>,
    /// Whether an uncertainty analysis ran (so a missing correlation
    /// means a Hessian that is not positive definite).
    pub uncertainty_ran: bool,
    /// Per parameter (as `params`), the cost change predicted for moving a
    /// value at a bound [`BOUND_PROBE_FRACTION`] of its bound width inside
    /// (`None` off the bounds or without the analysis; may be empty).
    pub bound_changes: &'a [Option<f64>],
    /// Residual rms per target in objective order (case, channel, unit, rms).
    pub rms: &'a [(String, String, String, f64)],
    /// The last search's stop (did it converge?).
    pub final_stop: crate::optim::Stop,
    /// Whether the run was cancelled.
    pub cancelled: bool,
    /// Polish tolerance of the options (relative mean square).
    pub polish_tolerance: f64,
    /// Other fine results (parameters, cost), distinct from the best.
    pub alternatives: &'a [(Vec<f64>, f64)],
    /// The best cost.
    pub cost: f64,
}

fn sev_of_ratio(r: f64) -> Verdict {
    if r > RATIO_POOR {
        Verdict::Poor
    } else if r > RATIO_SUSPECT {
        Verdict::Suspect
    } else {
        Verdict::Good
    }
}

/// Judge a fit (see the module docs).
pub fn assess(objective: &Objective, e: &Evidence<'_>) -> Quality {
    let mut reasons: Vec<Finding> = vec![];
    let mut add = |code: &str, severity: Verdict, message: String| {
        reasons.push(Finding {
            code: code.into(),
            severity,
            message,
        })
    };
    // Residual against the noise of each target.
    let targets: Vec<&crate::objective::Target> = objective
        .cases
        .iter()
        .flat_map(|c| c.targets.iter())
        .collect();
    let mut residuals = vec![];
    let mut missing = vec![];
    for (k, (case, channel, unit, rms)) in e.rms.iter().enumerate() {
        let t = targets.get(k);
        let noise = t.and_then(|t| t.noise_std);
        let floor = t
            .map(|t| residual_floor(&t.values, e.polish_tolerance))
            .unwrap_or(0.0);
        // A measured channel that is 0 throughout has neither noise nor a
        // floor: nothing to judge its residual against.
        let ratio = noise
            .map(|n| n.max(floor))
            .filter(|s| *s >= f64::MIN_POSITIVE)
            .map(|s| rms / s);
        match ratio {
            Some(r) => {
                let sev = sev_of_ratio(r);
                if sev > Verdict::Good {
                    let n = noise.unwrap_or(0.0);
                    let against = if floor > n {
                        format!("the residual floor {floor:.3} {unit} (the trace's noise estimate is only {n:.3} {unit})")
                    } else {
                        format!("the trace's noise estimate {n:.3} {unit}")
                    };
                    add(
                        "residual",
                        sev,
                        format!(
                            "residual {rms:.3} {unit} rms is {r:.1} x {against} ({channel}): the fit does not explain the data down to its noise (a wrong basin, or a controller that cannot follow the data)",
                        ),
                    );
                }
            }
            None => missing.push(channel.clone()),
        }
        residuals.push(TargetResidual {
            case: case.clone(),
            channel: channel.clone(),
            unit: unit.clone(),
            rms: *rms,
            noise_std: noise,
            ratio,
        });
    }
    if !missing.is_empty() {
        add(
            "no_noise_estimate",
            Verdict::Good,
            format!(
                "no noise estimate for {} (too few samples, or a measured channel that is 0 throughout): residual not judged",
                missing.join(", ")
            ),
        );
    }
    // Bounds.
    for (k, (name, value, lo, hi, at)) in e.params.iter().enumerate() {
        if *at {
            let which = if (value - lo).abs() <= (hi - value).abs() {
                format!("lower bound {lo}")
            } else {
                format!("upper bound {hi}")
            };
            let change = e.bound_changes.get(k).copied().flatten();
            let why = match change.map(|c| (c, BoundReading::of(c, e.cost))) {
                None => "the optimum may lie outside the bounds, or the parameter compensates for something the model lacks".to_string(),
                Some((c, r)) => {
                    let probe = format!(
                        "1 % of the bound width inside, the cost would go from {:.3e} to {:.3e}",
                        e.cost,
                        e.cost + c
                    );
                    match r {
                        BoundReading::Held => format!("held there ({probe}): the data pull it to the bound or beyond, or it compensates for something the model lacks"),
                        BoundReading::Flat => format!("flat there ({probe}): the bound does not shape the fit, and the value is not identified near it"),
                        BoundReading::LowerInside => format!("lower inside ({probe}): the search stopped on the bound short of its optimum"),
                    }
                }
            };
            add(
                "at_bound",
                Verdict::Suspect,
                format!("{name} is on its {which}: {why}"),
            );
        }
    }
    // Identifiability.
    let names: Vec<&str> = e.params.iter().map(|p| p.0.as_str()).collect();
    let mut condition = None;
    match e.correlation {
        Some(c) => {
            for (i, row) in c.iter().enumerate() {
                for (j, &r) in row.iter().enumerate().skip(i + 1) {
                    if r.abs() > MAX_CORRELATION {
                        add(
                            "correlation",
                            Verdict::Suspect,
                            format!(
                                "{} and {} are correlated {r:+.3}: not separately identifiable from these data",
                                names.get(i).unwrap_or(&"?"),
                                names.get(j).unwrap_or(&"?")
                            ),
                        );
                    }
                }
            }
            let ev = crate::optim::symmetric_eigenvalues(c);
            if let (Some(lo), Some(hi)) = (ev.first(), ev.last()) {
                let k = if *lo > 0.0 { hi / lo } else { f64::INFINITY };
                condition = Some(k);
                if k > MAX_CONDITION {
                    add(
                        "condition",
                        Verdict::Suspect,
                        format!("the parameters' correlation matrix has condition {k:.2e}: some combination of them is not identifiable"),
                    );
                }
            }
        }
        None if e.uncertainty_ran => add(
            "hessian",
            Verdict::Suspect,
            "the Hessian at the optimum is not positive definite: a flat direction (unidentified parameter) or not a minimum".into(),
        ),
        None => {}
    }
    if let Some(se) = e.std_errors {
        for ((name, _, lo, hi, _), s) in e.params.iter().zip(se) {
            if let Some(s) = s {
                if *s > MAX_REL_ERROR * (hi - lo) {
                    add(
                        "std_error",
                        Verdict::Suspect,
                        format!("{name} has a standard error of {s:.3e}, over {:.0} % of its bound width: poorly determined", 100.0 * MAX_REL_ERROR),
                    );
                }
            }
        }
    }
    // Convergence (moot once the residual is down to the noise).
    use crate::optim::StopReason;
    let at_noise = !residuals.is_empty()
        && residuals
            .iter()
            .all(|r| r.ratio.is_some_and(|x| x <= CONVERGED_RATIO));
    match e.final_stop.reason() {
        StopReason::Iterations | StopReason::Budget if !at_noise => add(
            "convergence",
            Verdict::Suspect,
            format!(
                "the last search stopped on its {} before converging",
                if e.final_stop.reason() == StopReason::Budget {
                    "evaluation budget"
                } else {
                    "iteration limit"
                }
            ),
        ),
        _ => {}
    }
    if e.cancelled {
        add(
            "cancelled",
            Verdict::Poor,
            "the calibration was cancelled: this is the best point so far".into(),
        );
    }
    // Uniqueness.
    for (x, c) in e.alternatives {
        if *c <= e.cost * (1.0 + ALTERNATIVE_COST) {
            let desc: Vec<String> = names
                .iter()
                .zip(x)
                .map(|(n, v)| format!("{n} {v:.4}"))
                .collect();
            add(
                "alternative",
                Verdict::Suspect,
                format!(
                    "a distinct parameter set ({}) fits about as well (cost {c:.4e} vs {:.4e}): the optimum is not unique",
                    desc.join(", "),
                    e.cost
                ),
            );
            break;
        }
    }
    reasons.sort_by_key(|r| std::cmp::Reverse(r.severity));
    let verdict = reasons
        .iter()
        .map(|r| r.severity)
        .max()
        .unwrap_or(Verdict::Good);
    Quality {
        verdict,
        reasons,
        residuals,
        condition,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    #[test]
    fn noise_estimate_of_white_noise_on_a_smooth_signal() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
        let n = 1001;
        for sigma in [0.3, 0.05] {
            let v: Vec<f64> = (0..n)
                .map(|k| {
                    let t = k as f64 * 1e-3;
                    30.0 * (3.0 * t).sin()
                        + 5.0 * t * t
                        + sigma * crate::trace::standard_normal(&mut rng)
                })
                .collect();
            let s = noise_std(&v).unwrap();
            assert!((s / sigma - 1.0).abs() < 0.1, "{s} vs {sigma}");
        }
        // noise-free: far below any measurement noise
        let v: Vec<f64> = (0..n)
            .map(|k| 30.0 * (3.0 * k as f64 * 1e-3).sin())
            .collect();
        assert!(noise_std(&v).unwrap() < 1e-6);
        assert!(noise_std(&v[..5]).is_none());
    }

    /// One `dil-braking` head-x target with a 0.3 mm noise estimate.
    fn objective() -> Objective {
        use crate::objective::{Case, Metric, Target};
        let scenario =
            collic_control::Scenario::builtin("dil-braking", &Default::default()).unwrap();
        let grid: Vec<f64> = (0..101).map(|k| 1.2 + 0.01 * k as f64).collect();
        let target = Target {
            channel: "head_dx_platform_m".into(),
            column: "head_dx_platform_mm".into(),
            unit: "mm".into(),
            weight: 1.0,
            values: grid.iter().map(|t| 20.0 * t).collect(),
            grid,
            step: 0.01,
            scale: 1000.0,
            noise_std: Some(0.3),
        };
        let case = Case {
            name: "t".into(),
            scenario,
            weight: 1.0,
            targets: vec![target],
        };
        Objective::new(Metric::Mse, vec![case]).unwrap()
    }

    /// What a converged fit with no uncertainty analysis and no
    /// alternatives gives [`assess`].
    fn evidence<'a>(
        params: &'a [(String, f64, f64, f64, bool)],
        rms: &'a [(String, String, String, f64)],
        final_stop: crate::optim::Stop,
        cost: f64,
    ) -> Evidence<'a> {
        Evidence {
            params,
            std_errors: None,
            correlation: None,
            uncertainty_ran: false,
            bound_changes: &[],
            rms,
            final_stop,
            cancelled: false,
            polish_tolerance: 1e-7,
            alternatives: &[],
            cost,
        }
    }

    #[test]
    fn a_value_at_a_bound_says_whether_the_bound_holds_it() {
        use crate::optim::Stop;
        let o = objective();
        let params = [
            ("k_p".to_string(), 0.4, 0.0, 5.0, false),
            ("k_d".to_string(), 2.0, 0.0, 2.0, true),
        ];
        let finding = |change: Option<f64>| {
            let r = [("t".into(), "head_dx_platform_m".into(), "mm".into(), 0.3)];
            let q = assess(
                &o,
                &Evidence {
                    bound_changes: &[None, change],
                    ..evidence(&params, &r, Stop::FunctionTolerance, 0.09)
                },
            );
            assert_eq!(q.verdict, Verdict::Suspect, "{q:?}");
            let f: Vec<&Finding> = q.reasons.iter().filter(|f| f.code == "at_bound").collect();
            assert_eq!(f.len(), 1, "{q:?}");
            f[0].message.clone()
        };
        let held = finding(Some(0.009));
        assert!(
            held.starts_with("k_d is on its upper bound 2: held there")
                && held.contains("the cost would go from 9.000e-2 to 9.900e-2"),
            "{held}"
        );
        let flat = finding(Some(0.0005));
        assert!(
            flat.contains("flat there") && flat.contains("to 9.050e-2"),
            "{flat}"
        );
        let lower = finding(Some(-0.0045));
        assert!(
            lower.contains("lower inside") && lower.contains("to 8.550e-2"),
            "{lower}"
        );
        let unknown = finding(None);
        assert!(
            unknown.contains("the optimum may lie outside the bounds"),
            "{unknown}"
        );
        assert_eq!(BoundReading::of(0.00089, 0.09), BoundReading::Flat);
        assert_eq!(BoundReading::of(0.00091, 0.09), BoundReading::Held);
        assert_eq!(BoundReading::of(-0.00091, 0.09), BoundReading::LowerInside);
        assert!((bound_probe_point(2.0, 0.0, 2.0) - 1.98).abs() < 1e-12);
        assert!((bound_probe_point(0.0, 0.0, 0.3) - 0.003).abs() < 1e-12);
    }

    /// A measured channel that is 0 throughout (noise estimate 0, floor 0)
    /// is not judged against a zero noise (the ratio used to be the rms
    /// divided by 1e-300, printed as a 300-digit number).
    #[test]
    fn a_channel_that_is_zero_throughout_has_no_residual_ratio() {
        use crate::optim::Stop;
        let mut o = objective();
        let t = &mut o.cases[0].targets[0];
        t.values.iter_mut().for_each(|v| *v = 0.0);
        t.noise_std = Some(0.0);
        let params = [("k_p".to_string(), 0.4, 0.0, 5.0, false)];
        let r = [("t".into(), "head_dx_platform_m".into(), "mm".into(), 0.01)];
        let q = assess(&o, &evidence(&params, &r, Stop::FunctionTolerance, 1e-4));
        assert!(q.reasons.iter().all(|f| f.code != "residual"), "{q:?}");
        assert!(
            q.reasons
                .iter()
                .any(|f| f.code == "no_noise_estimate" && f.message.contains("0 throughout")),
            "{q:?}"
        );
        assert_eq!(q.residuals[0].ratio, None, "{q:?}");
    }

    #[test]
    fn an_iteration_limit_matters_only_above_the_noise() {
        use crate::optim::Stop;
        let o = objective();
        let params = [("k_p".to_string(), 0.4, 0.0, 5.0, false)];
        let verdict = |rms: f64, stop: Stop| {
            let r = [("t".into(), "head_dx_platform_m".into(), "mm".into(), rms)];
            assess(&o, &evidence(&params, &r, stop, rms * rms))
        };
        // at the noise: converged or not, good
        assert_eq!(verdict(0.3, Stop::FunctionTolerance).verdict, Verdict::Good);
        assert_eq!(verdict(0.31, Stop::MaxGenerations).verdict, Verdict::Good);
        // above it (ratio 1.33, below the residual's own bar): the limit is flagged
        let q = verdict(0.4, Stop::MaxGenerations);
        assert_eq!(q.verdict, Verdict::Suspect, "{q:?}");
        assert!(q.reasons.iter().any(|r| r.code == "convergence"));
        assert_eq!(verdict(0.4, Stop::Gradient).verdict, Verdict::Good);
        // far above: poor whatever the stop
        assert_eq!(verdict(2.0, Stop::Stagnation).verdict, Verdict::Poor);
    }

    #[test]
    fn a_noise_free_trace_is_judged_against_the_resolution_floor() {
        use crate::optim::Stop;
        let mut o = objective();
        o.cases[0].targets[0].noise_std = Some(1e-9);
        let values = o.cases[0].targets[0].values.clone();
        let floor = residual_floor(&values, 1e-7);
        let ms = values.iter().map(|v| v * v).sum::<f64>() / values.len() as f64;
        assert!(
            (floor / (RESOLUTION * ms.sqrt()) - 1.0).abs() < 1e-12,
            "{floor}"
        );
        let params = [("k_p".to_string(), 0.4, 0.0, 5.0, false)];
        let verdict = |rms: f64| {
            let r = [("t".into(), "head_dx_platform_m".into(), "mm".into(), rms)];
            assess(&o, &evidence(&params, &r, Stop::MaxGenerations, rms * rms))
        };
        // a residual at the floor: good (and the iteration limit is moot)
        let q = verdict(floor);
        assert_eq!(q.verdict, Verdict::Good, "{q:?}");
        assert!((q.residuals[0].ratio.unwrap() - 1.0).abs() < 1e-9);
        // well above it: not good, however small the noise estimate
        assert_eq!(verdict(3.0 * floor).verdict, Verdict::Suspect);
        assert_eq!(verdict(10.0 * floor).verdict, Verdict::Poor);
        // an empty target has no floor
        assert_eq!(residual_floor(&[], 1e-7), 0.0);
    }
}
