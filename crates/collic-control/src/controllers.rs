//! The controllers of the three papers, each a [`collic_sim::Controller`].
//!
//! All delayed signals come from [`Sensors`]' history (cubic interpolation
//! at any step size); strain is relative to the muscle-tendon length at
//! the start of the run, as in the DiL paper. Excitations are clamped to
//! `[0, 1]` here (the simulator clamps again). No controller allocates in
//! `excite`. The simulator calls `excite` at every integrator stage, so
//! nothing advances there: the PID integrals are controller states
//! ([`Controller::states`]) that the simulator integrates with the model.

use crate::anatomy::{Anatomy, EffectDb, Recruitment, Role};
use collic_sim::{Controller, Sensors, SimError, SimModel};

fn check_len(what: &str, n: usize, model: &SimModel) -> Result<(), SimError> {
    if n != model.nm() {
        return Err(SimError::Input(format!(
            "{what}: built for {n} muscles, the model has {}",
            model.nm()
        )));
    }
    Ok(())
}

/// Angular rates `[x, y, z]` reordered to the angle order `[z, x, y]`
/// (head-relative: in the T1 frame; head in space: in ground). The z
/// component is exactly the rate of the first Z-X-Y angle; x and y are the
/// rates of the other two for small angles.
#[inline]
fn zxy(w: [f64; 3]) -> [f64; 3] {
    [w[2], w[0], w[1]]
}

/// Most muscles read per delayed pass of [`Reflex`] and [`Pd`] (their stack
/// buffers; the HYOID's 72 muscles at one delay are one pass).
const DELAY_RUN: usize = 128;

/// `(first, end)` of the runs of equal delays in `tau[..n]`, each at most
/// [`DELAY_RUN`] long (one stencil look-up per run).
fn delay_runs(tau: &[f64], n: usize) -> impl Iterator<Item = (usize, usize)> + '_ {
    let mut i = 0;
    std::iter::from_fn(move || {
        if i >= n {
            return None;
        }
        let (first, t0) = (i, tau[i]);
        let rest = &tau[first + 1..n.min(first + DELAY_RUN)];
        i += 1 + rest.iter().take_while(|&&x| x == t0).count();
        Some((first, i))
    })
}

collic_sim::dispatch! {
/// `u[i] += a v[i]` over the common length, compiled for x86-64-v3 and
/// baseline (bit-identical: no fused multiply-add).
fn add_scaled(u: &mut [f64], a: f64, v: &[f64]) {
    for (ui, ci) in u.iter_mut().zip(v) {
        *ui += a * ci;
    }
}
}

collic_sim::dispatch! {
/// `u[i] = clamp(u[i], 0, 1)`, compiled for x86-64-v3 and baseline.
fn clamp_unit(u: &mut [f64]) {
    for ui in u.iter_mut() {
        *ui = ui.clamp(0.0, 1.0);
    }
}
}

/// Muscle-length stretch reflex (DiL calibration paper, eq. 1):
/// `Stim_i = Stim_max,i if eps_i(t - tau_i) > delta_eps_lim,i else Stim_init,i`,
/// `eps_i = (l_i(t - tau_i) - l_0,i) / l_0,i`.
#[derive(Debug, Clone)]
pub struct Reflex {
    /// Stim_init per muscle.
    pub stim_init: Vec<f64>,
    /// Stim_max per muscle.
    pub stim_max: Vec<f64>,
    /// Strain threshold per muscle.
    pub delta_eps_lim: Vec<f64>,
    /// Delay per muscle (s).
    pub tau: Vec<f64>,
}

impl Controller for Reflex {
    fn excite(&mut self, _t: f64, s: &Sensors<'_>, u: &mut [f64]) {
        // One stencil per run of muscles with the same delay, the run's
        // delayed strains read in one pass (see `Pd::excite`).
        let mut strain = [0.0; DELAY_RUN];
        for (i, end) in delay_runs(&self.tau, u.len()) {
            let k = end - i;
            s.at_delay(self.tau[i]).muscle_strains(i, &mut strain[..k]);
            reflex_law(
                (
                    &self.stim_init[i..end],
                    &self.stim_max[i..end],
                    &self.delta_eps_lim[i..end],
                ),
                &strain[..k],
                &mut u[i..end],
            );
        }
    }
    fn init(&mut self, model: &SimModel, _s: &Sensors<'_>) -> Result<(), SimError> {
        check_len("reflex", self.stim_init.len(), model)
    }
    fn max_delay(&self) -> f64 {
        self.tau.iter().cloned().fold(0.0, f64::max)
    }
}

collic_sim::dispatch! {
/// [`Reflex`]'s law over a run of muscles, `u = Stim_max if eps >
/// delta_eps_lim else Stim_init`, compiled for x86-64-v3 and baseline.
fn reflex_law(levels: (&[f64], &[f64], &[f64]), strain: &[f64], u: &mut [f64]) {
    let (init, max, lim) = levels;
    let n = u.len();
    let (init, max, lim, strain) = (&init[..n], &max[..n], &lim[..n], &strain[..n]);
    for j in 0..n {
        u[j] = if strain[j] > lim[j] { max[j] } else { init[j] };
    }
}
}

/// Muscle-length PD (DiL calibration paper, eq. 2):
/// `Stim_i = Stim_init,i + k_p eps_i(t - tau) + k_d l'_i(t - tau) / l_0,i`,
/// clamped to `[0, 1]`.
#[derive(Debug, Clone)]
pub struct Pd {
    /// Stim_init per muscle.
    pub stim_init: Vec<f64>,
    /// Proportional gain per muscle.
    pub k_p: Vec<f64>,
    /// Derivative gain per muscle (s).
    pub k_d: Vec<f64>,
    /// Delay per muscle (s).
    pub tau: Vec<f64>,
}

impl Controller for Pd {
    fn excite(&mut self, _t: f64, s: &Sensors<'_>, u: &mut [f64]) {
        // One stencil per run of muscles with the same delay; the delayed
        // strains and rates of a run read in one pass, at most DELAY_RUN
        // muscles at a time (stack buffers: no allocation per stage).
        let (mut strain, mut rate) = ([0.0; DELAY_RUN], [0.0; DELAY_RUN]);
        for (i, end) in delay_runs(&self.tau, u.len()) {
            let k = end - i;
            s.at_delay(self.tau[i])
                .muscle_strains_and_rates(i, &mut strain[..k], &mut rate[..k]);
            pd_law(
                (
                    &self.stim_init[i..end],
                    &self.k_p[i..end],
                    &self.k_d[i..end],
                ),
                &strain[..k],
                &rate[..k],
                &mut u[i..end],
            );
        }
    }
    fn init(&mut self, model: &SimModel, _s: &Sensors<'_>) -> Result<(), SimError> {
        check_len("pd", self.stim_init.len(), model)
    }
    fn max_delay(&self) -> f64 {
        self.tau.iter().cloned().fold(0.0, f64::max)
    }
}

collic_sim::dispatch! {
/// [`Pd`]'s law over a run of muscles, `u = clamp(Stim_init + k_p eps +
/// k_d rate)`, compiled for x86-64-v3 and baseline (bit-identical).
fn pd_law(gains: (&[f64], &[f64], &[f64]), strain: &[f64], rate: &[f64], u: &mut [f64]) {
    let (si, kp, kd) = gains;
    let n = u.len();
    let (si, kp, kd, strain, rate) = (&si[..n], &kp[..n], &kd[..n], &strain[..n], &rate[..n]);
    for j in 0..n {
        let v = si[j] + kp[j] * strain[j] + kd[j] * rate[j];
        u[j] = v.clamp(0.0, 1.0);
    }
}
}

/// The co-contraction setpoint of [`PidCcr`] (the paper's Variable
/// Contraction Setpoint).
#[derive(Debug, Clone, PartialEq)]
pub enum Setpoint {
    /// A constant CCR (fraction 0-1).
    Constant(f64),
    /// 0 before `onset`, linear rise to `level` over `rise` seconds, then constant.
    Ramp {
        /// Final CCR (0-1).
        level: f64,
        /// Start of the rise (s).
        onset: f64,
        /// Rise time (s).
        rise: f64,
    },
    /// A time table, linearly interpolated, held outside (times strictly increasing).
    Table {
        /// Times (s).
        t: Vec<f64>,
        /// CCR values (0-1).
        v: Vec<f64>,
    },
}

impl Setpoint {
    /// Value at time `t`.
    pub fn at(&self, t: f64) -> f64 {
        match self {
            Setpoint::Constant(c) => *c,
            Setpoint::Ramp { level, onset, rise } => {
                if t < *onset {
                    0.0
                } else if *rise <= 0.0 || t >= onset + rise {
                    *level
                } else {
                    level * (t - onset) / rise
                }
            }
            Setpoint::Table { t: ts, v } => {
                if ts.is_empty() {
                    return 0.0;
                }
                let n = ts.len();
                if t <= ts[0] {
                    return v[0];
                }
                if t >= ts[n - 1] {
                    return v[n - 1];
                }
                let i = ts.partition_point(|x| *x <= t) - 1;
                let w = (t - ts[i]) / (ts[i + 1] - ts[i]);
                v[i] + w * (v[i + 1] - v[i])
            }
        }
    }

    /// Check the values (fractions in `[0, 1]`, table times increasing).
    pub fn validate(&self) -> Result<(), crate::ControlError> {
        let bad = |m: &str| Err(crate::ControlError::input("ccr setpoint", m));
        match self {
            Setpoint::Constant(c) if !(0.0..=1.0).contains(c) => bad("CCR must be within [0, 1]"),
            Setpoint::Ramp { level, onset, rise }
                if !((0.0..=1.0).contains(level)
                    && onset.is_finite()
                    && rise.is_finite()
                    && *rise >= 0.0) =>
            {
                bad("ramp: level within [0, 1], finite onset, rise >= 0")
            }
            Setpoint::Table { t, v } => {
                if t.is_empty() || t.len() != v.len() {
                    return bad("table: needs as many values as times, at least one");
                }
                if t.iter().any(|x| !x.is_finite()) || v.iter().any(|x| !(0.0..=1.0).contains(x)) {
                    return bad("table: times finite, values within [0, 1]");
                }
                if t.windows(2).any(|w| w[1] <= w[0]) {
                    return bad("table: time must increase strictly");
                }
                Ok(())
            }
            _ => Ok(()),
        }
    }
}

/// Gains of one PID.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct PidGains {
    /// Proportional gain.
    pub k_p: f64,
    /// Integral gain.
    pub k_i: f64,
    /// Derivative gain.
    pub k_d: f64,
}

/// Joint-angle PIDs + co-contraction (postural-control paper): three PIDs
/// on head pitch, roll and yaw relative to T1 (reference: the angles at the
/// start of the run), each output `o_k` driving the recruitment vector of
/// its sign with activation `|o_k|`; plus `CCR(t)` times the zero-moment
/// vector, on top of `Stim_init`:
/// `u = Stim_init + sum_k |o_k| v_k,sign(o_k) + VCS(t) v_ccr`, clamped.
/// `o_k = k_p e_k + k_i int e_k + k_d de_k/dt`, `e_k = ref_k - angle_k(t - tau)`,
/// the derivative from the measured relative angular velocity. The
/// integrals are three controller states (`d/dt int e_k = e_k`); anti-windup:
/// `|k_i int e| <= 1`, the integral stops growing at the bound (conditional
/// integration) and is used clamped to it.
#[derive(Debug, Clone)]
pub struct PidCcr {
    /// Stim_init per muscle.
    pub stim_init: Vec<f64>,
    /// Gains per axis `[pitch, roll, yaw]`.
    pub gains: [PidGains; 3],
    /// Sensor delay (s).
    pub tau: f64,
    /// The co-contraction setpoint.
    pub setpoint: Setpoint,
    /// The recruitment vectors.
    pub recruitment: Recruitment,
    reference: [f64; 3],
}

impl PidCcr {
    /// A controller with recruitment vectors from `db`.
    pub fn new(
        stim_init: Vec<f64>,
        gains: [PidGains; 3],
        tau: f64,
        setpoint: Setpoint,
        db: &EffectDb,
    ) -> PidCcr {
        PidCcr {
            stim_init,
            gains,
            tau,
            setpoint,
            recruitment: Recruitment::new(db),
            reference: [0.0; 3],
        }
    }

    /// Integral bound of axis `k` (`|k_i int e| <= 1`), infinite without integral action.
    fn integral_limit(&self, k: usize) -> f64 {
        let ki = self.gains[k].k_i;
        if ki > 0.0 {
            1.0 / ki
        } else {
            f64::INFINITY
        }
    }

    /// Angle errors `ref - angle(t - tau)` and the angular rates (angle
    /// order), one history look-up for both.
    fn errors_and_rates(&self, s: &Sensors<'_>) -> ([f64; 3], [f64; 3]) {
        let (ang, w) = s.at_delay(self.tau).head_angles_and_rates();
        ([0, 1, 2].map(|k| self.reference[k] - ang[k]), zxy(w))
    }

    /// The reference head angles `[pitch, roll, yaw]` (rad): those at the start of the run.
    pub fn reference(&self) -> [f64; 3] {
        self.reference
    }
}

impl Controller for PidCcr {
    fn excite(&mut self, t: f64, s: &Sensors<'_>, u: &mut [f64]) {
        let (e, rate) = self.errors_and_rates(s);
        u.copy_from_slice(&self.stim_init);
        for k in 0..3 {
            let g = self.gains[k];
            let lim = self.integral_limit(k);
            let integral = if g.k_i > 0.0 {
                s.states[k].clamp(-lim, lim)
            } else {
                0.0
            };
            let o = g.k_p * e[k] + g.k_i * integral - g.k_d * rate[k];
            if o == 0.0 || !o.is_finite() {
                continue;
            }
            let v = &self.recruitment.axes[k][if o > 0.0 { 0 } else { 1 }].coefficients;
            add_scaled(u, o.abs(), v);
        }
        let c = self.setpoint.at(t);
        if c > 0.0 {
            add_scaled(u, c, &self.recruitment.ccr.coefficients);
        }
        clamp_unit(u);
    }
    fn init(&mut self, model: &SimModel, s: &Sensors<'_>) -> Result<(), SimError> {
        check_len("pid-ccr", self.stim_init.len(), model)?;
        check_len(
            "pid-ccr recruitment",
            self.recruitment.ccr.coefficients.len(),
            model,
        )?;
        self.reference = s.head_angles(0.0);
        Ok(())
    }
    fn max_delay(&self) -> f64 {
        self.tau
    }
    fn states(&self) -> usize {
        3
    }
    fn state_rates(&mut self, _t: f64, s: &Sensors<'_>, dz: &mut [f64]) {
        let (e, _) = self.errors_and_rates(s);
        for k in 0..3 {
            let (z, lim) = (s.states[k], self.integral_limit(k));
            let saturated = (z >= lim && e[k] > 0.0) || (z <= -lim && e[k] < 0.0);
            dz[k] = if self.gains[k].k_i > 0.0 && !saturated {
                e[k]
            } else {
                0.0
            };
        }
    }
}

/// Settings of [`VcrCcr`] (see the schema for the paper's values).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct VcrCcrGains {
    /// VCR PID gains on head rotation in space (rad, rad s, rad/s).
    pub vcr: PidGains,
    /// CCR PID gains on stretch (m, m s, m/s).
    pub ccr: PidGains,
    /// VCR threshold on the largest |head angle in space| (rad).
    pub vcr_threshold: f64,
    /// Cap of the CCR contribution.
    pub ccr_cap: f64,
    /// Cap of the VCR contribution.
    pub vcr_cap: f64,
    /// Multiplier on the flexor groups' contributions.
    pub flexor_gain: f64,
    /// Sensor delay (s).
    pub tau: f64,
}

/// VCR + CCR dual PID (multidirectional-impact paper), per group `g` of
/// left/right flexors/extensors:
/// - CCR input: stretch `|l_m(t - tau) - l_0,m|` of the group's monitored
///   muscle `m` (lengthening and shortening both count positive);
///   `ccr_g = k_p s + k_i int s + k_d ds/dt`;
/// - VCR input: the head rotation **in space** (what the semicircular
///   canals sense; the paper also calibrated the VCR PID on the NBDL head
///   rotation, a lab-frame angle): `theta_k = angle_k,ground(t - tau) -
///   angle_k,ground(0)`, Z-X-Y angles of the head in ground relative to
///   the start of the run, derivative from the head's angular velocity in
///   ground ([`VcrCcr::head_rotation`]);
///   `e_g = sum_(k in pitch, roll) -sign(M_g,k) theta_k`,
///   with `M_g` the group's whole-neck moment: positive when the head turns
///   against the group's action (the group is the antagonist), negative
///   for the agonists; `vcr_g = k_p e + k_i int e + k_d de/dt`, zero (and
///   not integrating) while every `|theta_k|` (all three axes) is below the
///   threshold;
/// - flexor groups: both contributions times `flexor_gain`;
/// - each contribution clamped to `[0, cap]`, the group's muscles get
///   `Stim_init + ccr_g + vcr_g` (clamped to 1). Muscles in no group get
///   `Stim_init`.
#[derive(Debug, Clone)]
pub struct VcrCcr {
    /// Stim_init per muscle.
    pub stim_init: Vec<f64>,
    /// Gains.
    pub gains: VcrCcrGains,
    /// The four groups, monitored muscles and roles.
    pub anatomy: Anatomy,
    /// VCR input signs per group `[pitch, roll]`.
    pub vcr_sign: [[f64; 2]; 4],
    reference: [f64; 3],
    last: [[f64; 2]; 4],
}

impl VcrCcr {
    /// Build from the anatomy and the effect database (for the VCR signs).
    pub fn new(stim_init: Vec<f64>, gains: VcrCcrGains, anatomy: Anatomy, db: &EffectDb) -> VcrCcr {
        let mut vcr_sign = [[0.0; 2]; 4];
        for (g, members) in anatomy.groups.iter().enumerate() {
            let mut m = [0.0; 3];
            for &i in members {
                for (mk, ek) in m.iter_mut().zip(&db.whole_neck[i]) {
                    *mk += ek;
                }
            }
            vcr_sign[g] = [-m[0].signum(), -m[1].signum()];
        }
        VcrCcr {
            stim_init,
            gains,
            anatomy,
            vcr_sign,
            reference: [0.0; 3],
            last: [[0.0; 2]; 4],
        }
    }

    /// Per group: CCR stretch, its rate, the VCR error, its rate, and
    /// whether the VCR is on (any head angle in space past the threshold).
    fn inputs(&self, s: &Sensors<'_>) -> ([[f64; 4]; 4], bool) {
        let g = self.gains;
        // One history look-up for every signal (all at the same delay).
        let d = s.at_delay(g.tau);
        let (a, w) = d.head_angles_and_rates_ground();
        let ang = [0, 1, 2].map(|k| a[k] - self.reference[k]);
        let rate = zxy(w);
        let active = ang.iter().any(|a| a.abs() > g.vcr_threshold);
        let mut out = [[0.0; 4]; 4];
        for (grp, o) in out.iter_mut().enumerate() {
            let m = self.anatomy.monitored[grp];
            let l0 = s.initial[s.layout.length(m)];
            let dl = d.get(s.layout.length(m)) - l0;
            let [sp, sr] = self.vcr_sign[grp];
            *o = [
                dl.abs(),
                dl.signum() * d.get(s.layout.velocity(m)),
                sp * ang[0] + sr * ang[1],
                sp * rate[0] + sr * rate[1],
            ];
        }
        (out, active)
    }

    /// `[ccr, vcr]` contribution of each group at the last `excite` call.
    pub fn contributions(&self) -> [[f64; 2]; 4] {
        self.last
    }

    /// The VCR input `[about z, about x, about y]` (rad): the head's Z-X-Y
    /// angles in space, `tau` ago, relative to those at the start of the run.
    #[inline]
    pub fn head_rotation(&self, s: &Sensors<'_>) -> [f64; 3] {
        let a = s.head_angles_ground(self.gains.tau);
        [0, 1, 2].map(|k| a[k] - self.reference[k])
    }

    /// The head-in-space angles at the start of the run (rad): the VCR's zero.
    pub fn reference(&self) -> [f64; 3] {
        self.reference
    }
}

impl Controller for VcrCcr {
    fn excite(&mut self, _t: f64, s: &Sensors<'_>, u: &mut [f64]) {
        let g = self.gains;
        let (inputs, active) = self.inputs(s);
        u.copy_from_slice(&self.stim_init);
        for (grp, [stretch, stretch_rate, e, de]) in inputs.into_iter().enumerate() {
            // states: CCR integrals 0..4, VCR integrals 4..8
            let ccr = g.ccr.k_p * stretch + g.ccr.k_i * s.states[grp] + g.ccr.k_d * stretch_rate;
            let vcr = if active {
                g.vcr.k_p * e + g.vcr.k_i * s.states[4 + grp] + g.vcr.k_d * de
            } else {
                0.0
            };
            let m = self.anatomy.monitored[grp];
            let mult = if self.anatomy.role[m] == Role::Flexor {
                g.flexor_gain
            } else {
                1.0
            };
            let c = (mult * ccr).clamp(0.0, g.ccr_cap);
            let v = (mult * vcr).clamp(0.0, g.vcr_cap);
            self.last[grp] = [c, v];
            for &i in &self.anatomy.groups[grp] {
                u[i] = (self.stim_init[i] + c + v).clamp(0.0, 1.0);
            }
        }
    }
    fn init(&mut self, model: &SimModel, s: &Sensors<'_>) -> Result<(), SimError> {
        check_len("vcr-ccr", self.stim_init.len(), model)?;
        check_len("vcr-ccr anatomy", self.anatomy.role.len(), model)?;
        self.reference = s.head_angles_ground(0.0);
        self.last = [[0.0; 2]; 4];
        Ok(())
    }
    fn max_delay(&self) -> f64 {
        self.gains.tau
    }
    fn states(&self) -> usize {
        8
    }
    fn state_rates(&mut self, _t: f64, s: &Sensors<'_>, dz: &mut [f64]) {
        // The stretch integrates always, the VCR error only while the VCR is on.
        let (inputs, active) = self.inputs(s);
        for (grp, [stretch, _, e, _]) in inputs.into_iter().enumerate() {
            dz[grp] = stretch;
            dz[4 + grp] = if active { e } else { 0.0 };
        }
    }
}

/// A trapezoidal excitation pulse: 0 before `onset`, linear rise to `level`
/// over `rise`, held until `onset + duration`, then 0.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Pulse {
    /// Start (s).
    pub onset: f64,
    /// Rise time (s); 0 = step.
    pub rise: f64,
    /// Level (0-1).
    pub level: f64,
    /// From onset to switch-off (s).
    pub duration: f64,
}

impl Pulse {
    /// Value at `t`.
    #[inline]
    pub fn at(&self, t: f64) -> f64 {
        let tau = t - self.onset;
        if tau < 0.0 || tau >= self.duration {
            0.0
        } else if self.rise > 0.0 && tau < self.rise {
            self.level * tau / self.rise
        } else {
            self.level
        }
    }
}

/// Open-loop activation (MMA, CMA, OMA of the multidirectional-impact
/// paper): each muscle follows its group's [`Pulse`];
/// `u_i = max(Stim_init,i, pulse_i(t))`. Muscles without a pulse keep
/// Stim_init.
#[derive(Debug, Clone)]
pub struct OpenLoop {
    /// Stim_init per muscle.
    pub stim_init: Vec<f64>,
    /// Pulse per muscle (`None`: Stim_init only).
    pub pulse: Vec<Option<Pulse>>,
}

collic_sim::dispatch! {
/// [`OpenLoop`]'s excitations, compiled for x86-64-v3 and baseline
/// (bit-identical: no fused multiply-add).
fn open_loop(t: f64, stim_init: &[f64], pulse: &[Option<Pulse>], u: &mut [f64]) {
    let n = u.len();
    let (stim_init, pulse) = (&stim_init[..n], &pulse[..n]);
    for i in 0..n {
        let p = pulse[i].map(|p| p.at(t)).unwrap_or(0.0);
        u[i] = stim_init[i].max(p).clamp(0.0, 1.0);
    }
}
}

impl Controller for OpenLoop {
    fn excite(&mut self, t: f64, _s: &Sensors<'_>, u: &mut [f64]) {
        open_loop(t, &self.stim_init, &self.pulse, u);
    }
    fn init(&mut self, model: &SimModel, _s: &Sensors<'_>) -> Result<(), SimError> {
        check_len("open-loop", self.stim_init.len(), model)?;
        check_len("open-loop pulses", self.pulse.len(), model)
    }
    fn reads_sensors(&self) -> bool {
        false
    }
}

/// No activation: every excitation is 0.
#[derive(Debug, Clone, Copy, Default)]
pub struct Passive;

impl Controller for Passive {
    fn excite(&mut self, _t: f64, _s: &Sensors<'_>, u: &mut [f64]) {
        u.iter_mut().for_each(|x| *x = 0.0);
    }
    fn reads_sensors(&self) -> bool {
        false
    }
}
