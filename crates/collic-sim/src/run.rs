//! Time integration: a reusable [`Simulator`] (all buffers allocated once),
//! fixed-step RK4 or adaptive Dormand-Prince 5(4), breakpoints of the thorax
//! motion, output channels and divergence detection.

use crate::compile::SimModel;
use crate::controller::{Controller, History, SensorLayout, Sensors};
use crate::dynamics::{self, Data};
use crate::dynamics::{head_accelerations, head_relative};
use crate::math::{zxy_angles_fast, V3};
use crate::motion::{Signal, ThoraxMotion};
use crate::muscle::activation_rate;
use crate::output::{ChannelSet, Response};
use crate::SimError;
use serde::{Deserialize, Serialize};

/// Integration method.
#[derive(Debug, Clone, Copy, Serialize, Deserialize, PartialEq)]
#[serde(tag = "method", rename_all = "snake_case")]
pub enum Integrator {
    /// Classic 4th-order Runge-Kutta with step `dt` (shortened to land on
    /// outputs and motion breakpoints).
    Rk4,
    /// Dormand-Prince 5(4) with error control; `dt` is the initial step.
    Dopri5 {
        /// Relative tolerance.
        rtol: f64,
        /// Absolute tolerance.
        atol: f64,
        /// Largest step (s).
        max_dt: f64,
    },
}

/// First-order activation dynamics settings.
#[derive(Debug, Clone, Copy, Serialize, Deserialize, PartialEq)]
pub struct ActivationDynamics {
    /// When false, activation equals excitation (as OpenSim's `ignore_activation_dynamics`).
    pub enabled: bool,
    /// Activation time constant (s), default 0.010.
    pub tau_act: f64,
    /// Deactivation time constant (s), default 0.040.
    pub tau_deact: f64,
}

impl Default for ActivationDynamics {
    fn default() -> Self {
        Self {
            enabled: true,
            tau_act: 0.010,
            tau_deact: 0.040,
        }
    }
}

/// Limits past which a run is declared divergent.
#[derive(Debug, Clone, Copy, Serialize, Deserialize, PartialEq)]
pub struct DivergenceLimits {
    /// Largest |independent coordinate| (rad).
    pub max_angle: f64,
    /// Largest |independent speed| (rad/s).
    pub max_rate: f64,
}

impl Default for DivergenceLimits {
    fn default() -> Self {
        Self {
            max_angle: 4.0,
            max_rate: 500.0,
        }
    }
}

/// Everything that configures a run except model, motion and controller.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct SimOptions {
    /// End time (s).
    pub duration: f64,
    /// Step (RK4) or initial step (Dopri5) (s).
    pub dt: f64,
    /// Integration method.
    pub integrator: Integrator,
    /// Output interval (s).
    pub output_interval: f64,
    /// Activation dynamics.
    pub activation: ActivationDynamics,
    /// Gravity on (the model's gravity vector) or off.
    pub gravity: bool,
    /// Initial independent coordinates (rad); empty = all zero.
    pub initial_q: Vec<f64>,
    /// Initial independent speeds (rad/s); empty = all zero.
    pub initial_qd: Vec<f64>,
    /// Initial activations; empty = the first excitation of the controller.
    pub initial_activation: Vec<f64>,
    /// Which channels to record.
    pub channels: ChannelSet,
    /// Divergence limits.
    pub limits: DivergenceLimits,
    /// Dense output: steps are not shortened to land on output times; outputs
    /// inside a step are evaluated at the cubic-Hermite interpolated state
    /// (4th-order accurate in q; one extra evaluation per output).
    #[serde(default)]
    pub dense_output: bool,
}

impl Default for SimOptions {
    fn default() -> Self {
        Self {
            duration: 1.0,
            dt: 5e-4,
            integrator: Integrator::Rk4,
            output_interval: 1e-3,
            activation: ActivationDynamics::default(),
            gravity: true,
            initial_q: vec![],
            initial_qd: vec![],
            initial_activation: vec![],
            channels: ChannelSet::default(),
            limits: DivergenceLimits::default(),
            dense_output: false,
        }
    }
}

impl SimOptions {
    /// Check the options, naming the offending field.
    pub fn validate(&self, m: &SimModel) -> Result<(), SimError> {
        let pos = |name: &str, v: f64| {
            if v.is_finite() && v > 0.0 {
                Ok(())
            } else {
                Err(SimError::Input(format!(
                    "{name}: must be a positive number, found {v}"
                )))
            }
        };
        pos("duration", self.duration)?;
        pos("dt", self.dt)?;
        pos("output_interval", self.output_interval)?;
        if self.duration / self.dt > 5e7 {
            return Err(SimError::Input(format!(
                "dt: {} s gives more than 5e7 steps over {} s",
                self.dt, self.duration
            )));
        }
        if self.duration / self.output_interval > 2e6 {
            return Err(SimError::Input(
                "output_interval: more than 2e6 output rows".into(),
            ));
        }
        if self.activation.enabled {
            pos("activation.tau_act", self.activation.tau_act)?;
            pos("activation.tau_deact", self.activation.tau_deact)?;
        }
        if let Integrator::Dopri5 { rtol, atol, max_dt } = self.integrator {
            pos("integrator.rtol", rtol)?;
            pos("integrator.atol", atol)?;
            pos("integrator.max_dt", max_dt)?;
        }
        for (name, v, n) in [
            ("initial_q", &self.initial_q, m.nq()),
            ("initial_qd", &self.initial_qd, m.nq()),
            ("initial_activation", &self.initial_activation, m.nm()),
        ] {
            if !v.is_empty() && v.len() != n {
                return Err(SimError::Input(format!(
                    "{name}: {} values given, expected {n}",
                    v.len()
                )));
            }
            if let Some(i) = v.iter().position(|x| !x.is_finite()) {
                return Err(SimError::Input(format!("{name}[{i}]: not a finite number")));
            }
        }
        Ok(())
    }
}

/// Integration statistics of a run.
#[derive(Debug, Clone, Copy, Default, Serialize, Deserialize, PartialEq)]
pub struct RunStats {
    /// Accepted steps.
    pub steps: usize,
    /// Rejected steps (adaptive only).
    pub rejected: usize,
    /// Right-hand-side evaluations.
    pub evaluations: usize,
}

/// Which state vector a stage evaluates.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Src {
    /// The accepted state `x`.
    X,
    /// The trial state `xt` (RK stages, dense outputs).
    Trial,
}

/// A reusable simulator: allocate once, run many times (one per worker thread).
///
/// State vector: `q` (nq), `qd` (nq), activations (nm), the work of the
/// non-conservative forces (1), the controller's states (nz).
pub struct Simulator<'m> {
    model: &'m SimModel,
    opts: SimOptions,
    data: Data,
    signals: Vec<Signal>,
    motion_breakpoints: Vec<f64>,
    breakpoints: Vec<f64>,
    nx: usize,
    nz: usize,
    /// Whether this run's controller reads the sensors (else no frame and
    /// no history after the initial one).
    sensing: bool,
    x: Vec<f64>,
    xt: Vec<f64>,
    x_prev: Vec<f64>,
    f_prev: Vec<f64>,
    k: [Vec<f64>; 7],
    u: Vec<f64>,
    dz: Vec<f64>,
    frame: Vec<f64>,
    initial_frame: Vec<f64>,
    history: History,
    layout: SensorLayout,
    gravity: V3,
    response: Response,
    /// Statistics of the last run.
    pub stats: RunStats,
}

impl<'m> Simulator<'m> {
    /// Allocate a simulator for `model` with `opts`.
    pub fn new(model: &'m SimModel, opts: SimOptions) -> Result<Simulator<'m>, SimError> {
        opts.validate(model)?;
        let nq = model.nq();
        let nm = model.nm();
        let nx = 2 * nq + nm + 1;
        let layout = SensorLayout { nm };
        let response = Response::new(model, &opts.channels, opts.duration, opts.output_interval);
        let mut m = model.gravity;
        if !opts.gravity {
            m = V3::zeros();
        }
        Ok(Simulator {
            model,
            data: Data::new(model),
            signals: vec![Signal::zero(); model.np()],
            motion_breakpoints: vec![],
            breakpoints: vec![],
            nx,
            nz: 0,
            sensing: true,
            x: vec![0.0; nx],
            xt: vec![0.0; nx],
            x_prev: vec![0.0; nx],
            f_prev: vec![0.0; nx],
            k: std::array::from_fn(|_| vec![0.0; nx]),
            u: vec![0.0; nm],
            dz: vec![],
            frame: vec![0.0; layout.len()],
            initial_frame: vec![0.0; layout.len()],
            history: History::new(16, layout.len()),
            layout,
            gravity: m,
            response,
            stats: RunStats::default(),
            opts,
        })
    }

    /// The options.
    pub fn options(&self) -> &SimOptions {
        &self.opts
    }

    /// The model.
    pub fn model(&self) -> &SimModel {
        self.model
    }

    /// The response of the last run.
    pub fn response(&self) -> &Response {
        &self.response
    }

    /// Take the response of the last run out of the simulator.
    pub fn take_response(&mut self) -> Response {
        let fresh = Response::new(
            self.model,
            &self.opts.channels,
            self.opts.duration,
            self.opts.output_interval,
        );
        std::mem::replace(&mut self.response, fresh)
    }

    /// Set the thorax motion for the next runs.
    pub fn set_motion(&mut self, motion: &ThoraxMotion) -> Result<(), SimError> {
        self.signals = motion.resolve(&self.model.p_names)?;
        let mut bp: Vec<f64> = self.signals.iter().flat_map(|s| s.breakpoints()).collect();
        bp.retain(|t| t.is_finite() && *t > 0.0);
        bp.sort_by(f64::total_cmp);
        bp.dedup_by(|a, b| (*a - *b).abs() < 1e-12);
        self.motion_breakpoints = bp;
        Ok(())
    }

    /// Size the state vector for `nz` controller states (allocates only
    /// when the count changes).
    fn size_states(&mut self, nz: usize) {
        if nz == self.nz && self.dz.len() == nz {
            return;
        }
        self.nz = nz;
        self.nx = 2 * self.model.nq() + self.model.nm() + 1 + nz;
        let nx = self.nx;
        for v in [
            &mut self.x,
            &mut self.xt,
            &mut self.x_prev,
            &mut self.f_prev,
        ] {
            v.resize(nx, 0.0);
        }
        for v in &mut self.k {
            v.resize(nx, 0.0);
        }
        self.dz.resize(nz, 0.0);
    }

    /// Offset of the controller states in the state vector.
    fn z_offset(&self) -> usize {
        2 * self.model.nq() + self.model.nm() + 1
    }

    /// Evaluate the model at `(t, x)` with activations from the state (or
    /// `u` when activation dynamics is off). Fills `self.data`; `false`
    /// when the mass matrix is not positive definite.
    fn eval(&mut self, t: f64, src: Src, left: bool) -> bool {
        let nq = self.model.nq();
        let nm = self.model.nm();
        let x = match src {
            Src::X => &self.x,
            Src::Trial => &self.xt,
        };
        let d = &mut self.data;
        d.q.copy_from_slice(&x[..nq]);
        d.qd.copy_from_slice(&x[nq..2 * nq]);
        for (i, s) in self.signals.iter().enumerate() {
            let (p, v, a) = s.eval_side(t, left);
            d.p[i] = p;
            d.pd[i] = v;
            d.pdd[i] = a;
        }
        if self.opts.activation.enabled {
            for (a, x) in d.act[..nm].iter_mut().zip(&x[2 * nq..2 * nq + nm]) {
                *a = x.clamp(0.0, 1.0);
            }
        } else {
            d.act.copy_from_slice(&self.u);
        }
        dynamics::fwd_position(self.model, d);
        dynamics::fwd_velocity(self.model, d);
        dynamics::fwd_actuation(self.model, d);
        dynamics::mass_and_bias_with_gravity(self.model, d, &self.gravity);
        dynamics::solve_qdd(d)
    }

    fn sensor_frame(&mut self) {
        let m = self.model;
        let d = &self.data;
        let l = self.layout;
        let nm = m.nm();
        self.frame[..nm].copy_from_slice(&d.mt_length);
        self.frame[nm..2 * nm].copy_from_slice(&d.mt_velocity);
        let (rel, wrel) = head_relative(m, d);
        let ang = zxy_angles_fast(&rel);
        for k in 0..3 {
            self.frame[l.head_angle(k)] = ang[k];
            self.frame[l.head_rate(k)] = wrel[k];
        }
        let g = zxy_angles_fast(&d.rot[m.head]);
        let w = d.omega[m.head];
        for k in 0..3 {
            self.frame[l.head_angle_ground(k)] = g[k];
            self.frame[l.head_rate_ground(k)] = w[k];
        }
        self.sensor_accelerations();
    }

    /// The frame's head accelerations (they depend on `qdd`).
    fn sensor_accelerations(&mut self) {
        let (acc, alpha) = head_accelerations(self.model, &self.data);
        let l = self.layout;
        for k in 0..3 {
            self.frame[l.head_acc(k)] = acc[k];
            self.frame[l.head_alpha(k)] = alpha[k];
        }
    }

    /// One stage: evaluate the model at `(t, state)`, form the sensor frame,
    /// ask the controller (with `accept` first and the frame pushed to the
    /// history when `begin`: an accepted step's start), and write the
    /// state derivative into `k[slot]`. With activation dynamics off the
    /// activations are the excitations: the model is evaluated with the
    /// previous excitations, then the forces and accelerations are redone
    /// with the controller's (so an undelayed head acceleration read there
    /// is the one under the previous excitations).
    fn stage(
        &mut self,
        t: f64,
        src: Src,
        left: bool,
        slot: Option<usize>,
        begin: bool,
        ctrl: &mut dyn Controller,
    ) -> Result<(), SimError> {
        self.stats.evaluations += 1;
        if !self.eval(t, src, left) {
            return Err(SimError::Diverged {
                t,
                reason: "mass matrix is not positive definite".into(),
                state: String::new(),
            });
        }
        if self.sensing {
            self.sensor_frame();
            if begin {
                self.history.push(t, &self.frame);
            }
        }
        let zo = self.z_offset();
        {
            let x = match src {
                Src::X => &self.x,
                Src::Trial => &self.xt,
            };
            let sensors = Sensors::new(
                t,
                self.layout,
                &self.frame,
                &self.initial_frame,
                &self.history,
                &x[zo..],
            );
            if begin {
                ctrl.accept(t, &sensors);
            }
            ctrl.excite(t, &sensors, &mut self.u);
            if self.nz > 0 {
                ctrl.state_rates(t, &sensors, &mut self.dz);
            }
        }
        if let Some(i) = self.u.iter().position(|v| v.is_nan()) {
            return Err(SimError::Diverged {
                t,
                reason: format!("controller returned NaN excitation for muscle {i}"),
                state: String::new(),
            });
        }
        for v in self.u.iter_mut() {
            *v = v.clamp(0.0, 1.0);
        }
        if !self.opts.activation.enabled && self.data.act != self.u {
            self.data.act.copy_from_slice(&self.u);
            dynamics::fwd_actuation(self.model, &mut self.data);
            dynamics::resolve_qdd(&mut self.data);
            if self.sensing {
                self.sensor_accelerations();
                if begin {
                    self.history.push(t, &self.frame);
                }
            }
        }
        if let Some(slot) = slot {
            self.deriv_into(slot, src);
        }
        Ok(())
    }

    /// Write the derivative of the stage evaluated last into `k[slot]`.
    fn deriv_into(&mut self, slot: usize, src: Src) {
        let nq = self.model.nq();
        let nm = self.model.nm();
        let zo = self.z_offset();
        let x = match src {
            Src::X => &self.x,
            Src::Trial => &self.xt,
        };
        let k = &mut self.k[slot];
        k[..nq].copy_from_slice(&x[nq..2 * nq]);
        k[nq..2 * nq].copy_from_slice(&self.data.qdd);
        let ad = &self.opts.activation;
        let rates = &mut k[2 * nq..2 * nq + nm];
        if ad.enabled {
            let (u, a) = (&self.u[..nm], &x[2 * nq..2 * nq + nm]);
            for i in 0..nm {
                rates[i] = activation_rate(u[i], a[i], ad.tau_act, ad.tau_deact);
            }
        } else {
            rates.fill(0.0);
        }
        k[2 * nq + nm] = self.data.power_nc;
        k[zo..].copy_from_slice(&self.dz);
    }

    fn check(&self, t: f64) -> Result<(), SimError> {
        let nq = self.model.nq();
        let lim = &self.opts.limits;
        let bad = |reason: String| {
            let mut state = String::new();
            for i in 0..nq {
                state += &format!(
                    "{}={:.6} rad, {:.4} rad/s; ",
                    self.model.q_names[i],
                    self.x[i],
                    self.x[nq + i]
                );
            }
            Err(SimError::Diverged {
                t,
                reason,
                state: state.trim_end_matches("; ").to_string(),
            })
        };
        if let Some(i) = self.x.iter().position(|v| !v.is_finite()) {
            return bad(format!("state component {i} is not finite"));
        }
        for i in 0..nq {
            if self.x[i].abs() > lim.max_angle {
                return bad(format!(
                    "|{}| exceeds {} rad (runaway)",
                    self.model.q_names[i], lim.max_angle
                ));
            }
            if self.x[nq + i].abs() > lim.max_rate {
                return bad(format!(
                    "|{} speed| exceeds {} rad/s (runaway)",
                    self.model.q_names[i], lim.max_rate
                ));
            }
        }
        Ok(())
    }

    /// Append the output row of the last stage (state `src`) at `t`.
    fn record(&mut self, t: f64, src: Src) {
        let nq = self.model.nq();
        let x = match src {
            Src::X => &self.x,
            Src::Trial => &self.xt,
        };
        let work = x[2 * nq + self.model.nm()];
        self.response
            .record(self.model, &self.data, t, &self.u, work);
    }

    /// Run from the initial state to `duration` with controller `ctrl`.
    pub fn run(&mut self, ctrl: &mut dyn Controller) -> Result<&Response, SimError> {
        let m = self.model;
        let nq = m.nq();
        let nm = m.nm();
        self.stats = RunStats::default();
        self.response.clear();
        self.size_states(ctrl.states());
        self.sensing = ctrl.reads_sensors();
        // History: every frame back to the longest delay plus one step.
        let (min_dt, max_dt) = match self.opts.integrator {
            Integrator::Rk4 => (self.opts.dt, self.opts.dt),
            Integrator::Dopri5 { max_dt, .. } => (self.opts.dt.min(1e-4), max_dt),
        };
        let delay = ctrl.max_delay();
        if !(delay.is_finite() && delay >= 0.0) {
            return Err(SimError::Input(format!(
                "controller delay must be a non-negative number, found {delay}"
            )));
        }
        let horizon = delay + max_dt;
        let cap = ((horizon / min_dt).ceil() as usize + 8).min(2_000_000);
        if cap > self.history.capacity() || self.history.width() != self.layout.len() {
            self.history = History::new(cap, self.layout.len());
        }
        self.history.set_horizon(horizon);
        self.history.clear();
        // Steps land on the motion's breakpoints (its acceleration jumps)
        // and on those delayed by the controller's delay, where the delayed
        // sensors, hence the excitations, have their kinks (and at the
        // delay itself, where the delayed sensors leave the initial frame).
        self.breakpoints.clear();
        self.breakpoints.extend_from_slice(&self.motion_breakpoints);
        if delay > 0.0 {
            self.breakpoints.push(delay);
            for i in 0..self.motion_breakpoints.len() {
                self.breakpoints.push(self.motion_breakpoints[i] + delay);
            }
        }
        self.breakpoints.sort_by(f64::total_cmp);
        self.breakpoints.dedup_by(|a, b| (*a - *b).abs() < 1e-12);
        // Initial state.
        self.x.iter_mut().for_each(|v| *v = 0.0);
        if !self.opts.initial_q.is_empty() {
            self.x[..nq].copy_from_slice(&self.opts.initial_q);
        }
        if !self.opts.initial_qd.is_empty() {
            self.x[nq..2 * nq].copy_from_slice(&self.opts.initial_qd);
        }
        // Initial sensors (for l_0) and controller initialisation.
        self.u.iter_mut().for_each(|v| *v = 0.0);
        self.eval(0.0, Src::X, false);
        self.sensor_frame();
        self.initial_frame.copy_from_slice(&self.frame);
        self.history.push(0.0, &self.frame);
        let zo = self.z_offset();
        {
            let sensors = Sensors::new(
                0.0,
                self.layout,
                &self.frame,
                &self.initial_frame,
                &self.history,
                &self.x[zo..],
            );
            ctrl.init(m, &sensors)?;
        }
        ctrl.initial_states(&mut self.x[zo..]);
        {
            let sensors = Sensors::new(
                0.0,
                self.layout,
                &self.frame,
                &self.initial_frame,
                &self.history,
                &self.x[zo..],
            );
            ctrl.excite(0.0, &sensors, &mut self.u);
        }
        if self.opts.initial_activation.is_empty() {
            for i in 0..nm {
                self.x[2 * nq + i] = self.u[i].clamp(0.0, 1.0);
            }
        } else {
            self.x[2 * nq..2 * nq + nm].copy_from_slice(&self.opts.initial_activation);
        }
        let t_end = self.opts.duration;
        let out_dt = self.opts.output_interval;
        let dense = self.opts.dense_output;
        let eps = 1e-12;
        let mut t: f64 = 0.0;
        let mut t0: f64 = 0.0;
        let mut next_out_k: usize = 0;
        let mut bp_i = 0;
        let mut h = self.opts.dt;
        let mut stepped = false;
        let mut on_breakpoint = false;
        loop {
            // Dense outputs of the last step need the derivative at its end
            // (left-sided when it ended on a breakpoint of the motion).
            let dense_due = dense && stepped && {
                let first = next_out_k as f64 * out_dt;
                first < t - eps * t.max(1.0) && first <= t_end + eps
            };
            if dense_due && on_breakpoint {
                self.stage(t, Src::X, true, Some(6), false, ctrl)?;
            }
            self.stage(t, Src::X, false, Some(0), true, ctrl)?;
            if on_breakpoint {
                // The sensors' derivatives jump here: no history stencil
                // reaches across this frame.
                self.history.mark_kink();
            }
            // Output at t (recorded before the last step's dense outputs,
            // then moved behind them).
            let k_here = (t / out_dt).round() as usize;
            let at_output = k_here >= next_out_k
                && (t - k_here as f64 * out_dt).abs() <= eps * t.max(1.0)
                && t <= t_end + eps;
            let row = at_output.then(|| {
                self.record(t, Src::X);
                self.response.rows() - 1
            });
            if dense_due {
                self.dense_outputs(t0, t, on_breakpoint, &mut next_out_k, out_dt, t_end, ctrl)?;
                if let Some(r) = row {
                    self.response.move_row_to_end(r);
                }
            }
            if at_output {
                next_out_k = k_here + 1;
            }
            if t >= t_end - eps {
                break;
            }
            // Next stop: output time (unless dense output), breakpoint or end.
            let mut stop = if dense {
                t_end
            } else {
                (next_out_k as f64 * out_dt).min(t_end)
            };
            t0 = t;
            if dense {
                self.x_prev.copy_from_slice(&self.x);
                self.f_prev.copy_from_slice(&self.k[0]);
            }
            while bp_i < self.breakpoints.len() && self.breakpoints[bp_i] <= t + eps {
                bp_i += 1;
            }
            let bp = self.breakpoints.get(bp_i).copied();
            if let Some(b) = bp {
                stop = stop.min(b);
            }
            match self.opts.integrator {
                Integrator::Rk4 => {
                    let step = (stop - t).min(self.opts.dt);
                    // Avoid a sliver step: spread evenly when close.
                    let n = ((stop - t) / self.opts.dt - 1e-9).ceil().max(1.0);
                    let step = if (stop - t) / n < step {
                        (stop - t) / n
                    } else {
                        step
                    };
                    self.rk4_step(t, step, ctrl)?;
                    t = if (stop - (t + step)).abs() < eps {
                        stop
                    } else {
                        t + step
                    };
                    self.stats.steps += 1;
                }
                Integrator::Dopri5 { rtol, atol, max_dt } => loop {
                    let step = h.min(stop - t).min(max_dt);
                    let err = self.dopri_step(t, step, rtol, atol, ctrl)?;
                    if err <= 1.0 {
                        t = if (stop - (t + step)).abs() < eps {
                            stop
                        } else {
                            t + step
                        };
                        self.stats.steps += 1;
                        let fac = if err == 0.0 {
                            5.0
                        } else {
                            (0.9 * err.powf(-0.2)).clamp(0.2, 5.0)
                        };
                        if step >= h * 0.999 || fac < 1.0 {
                            h = step * fac;
                        }
                        break;
                    }
                    self.stats.rejected += 1;
                    h = step * (0.9 * err.powf(-0.25)).clamp(0.1, 0.9);
                    if h < 1e-12 {
                        return Err(SimError::Diverged {
                            t,
                            reason: "step size underflow (stiff or singular dynamics)".into(),
                            state: String::new(),
                        });
                    }
                },
            }
            stepped = true;
            on_breakpoint = bp.is_some_and(|b| (t - b).abs() < eps);
            self.check(t)?;
        }
        Ok(&self.response)
    }

    /// Record every output time strictly inside `(t0, t1)` at the cubic
    /// Hermite interpolant of the step (states `x_prev`, `x` and their
    /// derivatives `f_prev`, `k[0]`, or `k[6]` when the step ended on a
    /// breakpoint), the controller asked at each output time.
    #[allow(clippy::too_many_arguments)]
    fn dense_outputs(
        &mut self,
        t0: f64,
        t1: f64,
        left_end: bool,
        next_out_k: &mut usize,
        out_dt: f64,
        t_end: f64,
        ctrl: &mut dyn Controller,
    ) -> Result<(), SimError> {
        let eps = 1e-12;
        let h = t1 - t0;
        let end = if left_end { 6 } else { 0 };
        loop {
            let tau = *next_out_k as f64 * out_dt;
            if tau >= t1 - eps * t1.max(1.0) || tau > t_end + eps {
                break;
            }
            let s = (tau - t0) / h;
            let (s2, s3) = (s * s, s * s * s);
            let (h00, h10, h01, h11) = (
                2.0 * s3 - 3.0 * s2 + 1.0,
                s3 - 2.0 * s2 + s,
                -2.0 * s3 + 3.0 * s2,
                s3 - s2,
            );
            for i in 0..self.nx {
                self.xt[i] = h00 * self.x_prev[i]
                    + h10 * h * self.f_prev[i]
                    + h01 * self.x[i]
                    + h11 * h * self.k[end][i];
            }
            self.stage(tau, Src::Trial, false, None, false, ctrl)?;
            self.record(tau, Src::Trial);
            *next_out_k += 1;
        }
        Ok(())
    }

    fn rk4_step(&mut self, t: f64, h: f64, ctrl: &mut dyn Controller) -> Result<(), SimError> {
        let n = self.nx;
        // xt = x + c k[j] (slices: no bounds checks in the loop)
        let trial = |xt: &mut [f64], x: &[f64], k: &[f64], c: f64| {
            for ((xt, x), k) in xt[..n].iter_mut().zip(&x[..n]).zip(&k[..n]) {
                *xt = x + c * k;
            }
        };
        // k[0] holds f(t, x).
        trial(&mut self.xt, &self.x, &self.k[0], 0.5 * h);
        self.stage(t + 0.5 * h, Src::Trial, false, Some(1), false, ctrl)?;
        trial(&mut self.xt, &self.x, &self.k[1], 0.5 * h);
        self.stage(t + 0.5 * h, Src::Trial, false, Some(2), false, ctrl)?;
        trial(&mut self.xt, &self.x, &self.k[2], h);
        self.stage(t + h, Src::Trial, true, Some(3), false, ctrl)?;
        let c = h / 6.0;
        let (k0, k1, k2, k3) = (
            &self.k[0][..n],
            &self.k[1][..n],
            &self.k[2][..n],
            &self.k[3][..n],
        );
        for (i, x) in self.x[..n].iter_mut().enumerate() {
            *x += c * (k0[i] + 2.0 * k1[i] + 2.0 * k2[i] + k3[i]);
        }
        Ok(())
    }

    /// One Dormand-Prince step; on acceptance `x` is advanced. Returns the
    /// scaled error norm.
    fn dopri_step(
        &mut self,
        t: f64,
        h: f64,
        rtol: f64,
        atol: f64,
        ctrl: &mut dyn Controller,
    ) -> Result<f64, SimError> {
        const C: [f64; 7] = [0.0, 1.0 / 5.0, 3.0 / 10.0, 4.0 / 5.0, 8.0 / 9.0, 1.0, 1.0];
        const A: [[f64; 6]; 7] = [
            [0.0; 6],
            [1.0 / 5.0, 0.0, 0.0, 0.0, 0.0, 0.0],
            [3.0 / 40.0, 9.0 / 40.0, 0.0, 0.0, 0.0, 0.0],
            [44.0 / 45.0, -56.0 / 15.0, 32.0 / 9.0, 0.0, 0.0, 0.0],
            [
                19372.0 / 6561.0,
                -25360.0 / 2187.0,
                64448.0 / 6561.0,
                -212.0 / 729.0,
                0.0,
                0.0,
            ],
            [
                9017.0 / 3168.0,
                -355.0 / 33.0,
                46732.0 / 5247.0,
                49.0 / 176.0,
                -5103.0 / 18656.0,
                0.0,
            ],
            [
                35.0 / 384.0,
                0.0,
                500.0 / 1113.0,
                125.0 / 192.0,
                -2187.0 / 6784.0,
                11.0 / 84.0,
            ],
        ];
        const E: [f64; 7] = [
            71.0 / 57600.0,
            0.0,
            -71.0 / 16695.0,
            71.0 / 1920.0,
            -17253.0 / 339200.0,
            22.0 / 525.0,
            -1.0 / 40.0,
        ];
        let n = self.nx;
        for s in 1..7 {
            for i in 0..n {
                let mut acc = 0.0;
                for j in 0..s {
                    acc += A[s][j] * self.k[j][i];
                }
                self.xt[i] = self.x[i] + h * acc;
            }
            self.stage(t + C[s] * h, Src::Trial, s >= 5, Some(s), false, ctrl)?;
        }
        // xt now holds the 5th-order solution (FSAL row); error estimate:
        let mut err: f64 = 0.0;
        // The work of non-conservative forces is a diagnostic and takes no
        // part in step-size control.
        let work = 2 * self.model.nq() + self.model.nm();
        for i in (0..n).filter(|&i| i != work) {
            let mut e = 0.0;
            for (j, ej) in E.iter().enumerate() {
                e += ej * self.k[j][i];
            }
            e *= h;
            let sc = atol + rtol * self.x[i].abs().max(self.xt[i].abs());
            let r = e / sc;
            err = err.max(r.abs());
        }
        if err <= 1.0 {
            self.x.copy_from_slice(&self.xt);
        }
        Ok(err)
    }
}

/// Run one simulation: allocate a [`Simulator`], set the motion, run.
pub fn simulate(
    model: &SimModel,
    motion: &ThoraxMotion,
    ctrl: &mut dyn Controller,
    opts: &SimOptions,
) -> Result<Response, SimError> {
    let mut sim = Simulator::new(model, opts.clone())?;
    sim.set_motion(motion)?;
    sim.run(ctrl)?;
    Ok(sim.take_response())
}
