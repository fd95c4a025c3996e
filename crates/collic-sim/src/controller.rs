//! The [`Controller`] trait, the sensor signals it reads (current and delayed),
//! and the two reference controllers of this crate: constant and time-table
//! excitation. The controllers of the papers live in `collic-control`.

use crate::compile::SimModel;
use crate::SimError;
use std::cell::{Cell, OnceCell};

/// Layout of one sensor frame (a flat `f64` slice), per muscle count `nm`:
///
/// | offset | length | signal |
/// |---|---|---|
/// | 0 | nm | muscle-tendon length (m) |
/// | nm | nm | muscle-tendon lengthening velocity (m/s) |
/// | 2 nm | 3 | head angles relative to T1, Z-X-Y sequence: about z (extension +), x, y (rad) |
/// | 2 nm + 3 | 3 | head angular velocity relative to T1, in the T1 frame (rad/s) |
/// | 2 nm + 6 | 3 | head mass-centre linear acceleration, ground frame (m/s^2) |
/// | 2 nm + 9 | 3 | head angular acceleration, ground frame (rad/s^2) |
/// | 2 nm + 12 | 3 | head angles in ground (head in space), Z-X-Y sequence (rad) |
/// | 2 nm + 15 | 3 | head angular velocity in ground (rad/s) |
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct SensorLayout {
    /// Number of muscles.
    pub nm: usize,
}

impl SensorLayout {
    /// Frame length.
    pub fn len(&self) -> usize {
        2 * self.nm + 18
    }
    /// Always false (a frame has at least the 12 head signals).
    pub fn is_empty(&self) -> bool {
        false
    }
    /// Offset of muscle lengths.
    pub fn length(&self, i: usize) -> usize {
        i
    }
    /// Offset of muscle velocities.
    pub fn velocity(&self, i: usize) -> usize {
        self.nm + i
    }
    /// Offset of head angle `k` (0 = z, 1 = x, 2 = y).
    pub fn head_angle(&self, k: usize) -> usize {
        2 * self.nm + k
    }
    /// Offset of head relative angular velocity component `k` (x, y, z of the T1 frame).
    pub fn head_rate(&self, k: usize) -> usize {
        2 * self.nm + 3 + k
    }
    /// Offset of head linear acceleration component `k`.
    pub fn head_acc(&self, k: usize) -> usize {
        2 * self.nm + 6 + k
    }
    /// Offset of head angular acceleration component `k`.
    pub fn head_alpha(&self, k: usize) -> usize {
        2 * self.nm + 9 + k
    }
    /// Offset of head-in-space angle `k` (0 = z, 1 = x, 2 = y).
    pub fn head_angle_ground(&self, k: usize) -> usize {
        2 * self.nm + 12 + k
    }
    /// Offset of head angular velocity component `k` in ground.
    pub fn head_rate_ground(&self, k: usize) -> usize {
        2 * self.nm + 15 + k
    }
}

/// Ring buffer of past sensor frames, one per accepted integration step
/// (at the step's start). Values between frames are interpolated by the
/// cubic through the four nearest frames (Lagrange, any spacing; fewer
/// near the start of the run), which keeps a delayed signal as accurate
/// as the fourth-order state it comes from; times before the first frame
/// return the first (the state before the run is the initial one). Frames
/// marked as kinks ([`History::mark_kink`]: where the signals' derivatives
/// jump, at the motion's breakpoints) are never inside a stencil, only at
/// its ends, so the cubic stays fourth order on both sides of a kink.
#[derive(Debug, Clone)]
pub struct History {
    times: Vec<f64>,
    kinks: Vec<bool>,
    frames: Vec<f64>,
    width: usize,
    head: usize,
    len: usize,
    horizon: f64,
}

/// Where a delayed value comes from: weights on up to four history frames
/// and on the current frame (see [`History::stencil`]).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Stencil {
    /// Buffer slots of the frames.
    pub slots: [usize; 4],
    /// Weights of those frames.
    pub weights: [f64; 4],
    /// Weight of the current frame (queries after the newest frame).
    pub current: f64,
}

impl Stencil {
    /// The current frame only.
    pub const CURRENT: Stencil = Stencil {
        slots: [0; 4],
        weights: [0.0; 4],
        current: 1.0,
    };
}

impl History {
    /// A buffer holding `capacity` frames of `width` values.
    pub fn new(capacity: usize, width: usize) -> History {
        let capacity = capacity.max(4);
        History {
            times: vec![0.0; capacity],
            kinks: vec![false; capacity],
            frames: vec![0.0; capacity * width],
            width,
            head: 0,
            len: 0,
            horizon: f64::INFINITY,
        }
    }

    /// Keep every frame needed for queries up to `horizon` seconds before
    /// the newest frame: when the buffer is full of such frames it grows
    /// (allocating) instead of dropping one. Default: never grow.
    pub fn set_horizon(&mut self, horizon: f64) {
        self.horizon = horizon;
    }

    /// Forget everything.
    pub fn clear(&mut self) {
        self.head = 0;
        self.len = 0;
    }

    /// Append a frame at time `t` (times must not decrease; the same time
    /// again overwrites the newest frame).
    pub fn push(&mut self, t: f64, frame: &[f64]) {
        let cap = self.times.len();
        if self.len > 0 {
            let last = (self.head + cap - 1) % cap;
            if t <= self.times[last] {
                self.frames[last * self.width..(last + 1) * self.width].copy_from_slice(frame);
                return;
            }
        }
        // A full buffer drops its oldest frame only when the queries still
        // possible (at or after t - horizon) do not need it: the cubic
        // stencil reaches one frame below the query's interval.
        if self.len == cap && self.horizon.is_finite() && self.time(2) > t - self.horizon {
            self.grow();
        }
        let cap = self.times.len();
        self.times[self.head] = t;
        self.kinks[self.head] = false;
        self.frames[self.head * self.width..(self.head + 1) * self.width].copy_from_slice(frame);
        self.head = (self.head + 1) % cap;
        self.len = (self.len + 1).min(cap);
    }

    fn grow(&mut self) {
        let cap = self.times.len();
        let mut times = Vec::with_capacity(2 * cap);
        let mut kinks = Vec::with_capacity(2 * cap);
        let mut frames = Vec::with_capacity(2 * cap * self.width);
        for k in 0..self.len {
            let s = self.slot(k);
            times.push(self.times[s]);
            kinks.push(self.kinks[s]);
            frames.extend_from_slice(&self.frames[s * self.width..(s + 1) * self.width]);
        }
        times.resize(2 * cap, 0.0);
        kinks.resize(2 * cap, false);
        frames.resize(2 * cap * self.width, 0.0);
        self.times = times;
        self.kinks = kinks;
        self.frames = frames;
        self.head = self.len;
    }

    fn slot(&self, k: usize) -> usize {
        // k-th oldest frame: `(head + cap - len + k) % cap` without the
        // division (head < cap and k < len <= cap: the sum is below 2 cap)
        let cap = self.times.len();
        let x = self.head + cap - self.len + k;
        if x >= cap {
            x - cap
        } else {
            x
        }
    }

    fn time(&self, k: usize) -> f64 {
        self.times[self.slot(k)]
    }

    /// Mark the newest frame as a kink: stencils end there instead of
    /// reaching across it.
    pub fn mark_kink(&mut self) {
        if self.len > 0 {
            let cap = self.times.len();
            self.kinks[(self.head + cap - 1) % cap] = true;
        }
    }

    fn kink(&self, k: usize) -> bool {
        self.kinks[self.slot(k)]
    }

    /// Time of the newest frame.
    pub fn newest(&self) -> Option<f64> {
        (self.len > 0).then(|| self.time(self.len - 1))
    }

    /// How to get values at time `t`, with the current frame at time
    /// `now` (`now` >= the newest frame) for queries after the newest
    /// frame (linear between the two there). One binary search.
    pub fn stencil(&self, t: f64, now: f64) -> Stencil {
        let n = self.len;
        if n == 0 {
            return Stencil::CURRENT;
        }
        let one = |k: usize, w: f64, current: f64| Stencil {
            slots: [self.slot(k), 0, 0, 0],
            weights: [w, 0.0, 0.0, 0.0],
            current,
        };
        if t <= self.time(0) {
            return one(0, 1.0, 0.0);
        }
        let t_last = self.time(n - 1);
        if t >= t_last {
            if now > t_last && t < now {
                let w = (t - t_last) / (now - t_last);
                return one(n - 1, 1.0 - w, w);
            }
            return if t >= now && now > t_last {
                Stencil::CURRENT
            } else {
                one(n - 1, 1.0, 0.0)
            };
        }
        // Logical k with times[k] <= t < times[k + 1].
        let (mut lo, mut hi) = (0usize, n - 1);
        while hi - lo > 1 {
            let mid = (lo + hi) / 2;
            if self.time(mid) <= t {
                lo = mid;
            } else {
                hi = mid;
            }
        }
        // Four points around the interval [lo, lo + 1]: centred, else
        // shifted (to fit the buffer, or to keep kinks out of the inside);
        // two (linear) if no window of four avoids a kink inside.
        let inside_kink = |first: usize, m: usize| (first + 1..first + m - 1).any(|k| self.kink(k));
        let (first, m) = if n < 4 {
            let m = if inside_kink(0, n) { 2 } else { n };
            (if m == 2 { lo } else { 0 }, m)
        } else {
            [lo.saturating_sub(1), lo, lo.saturating_sub(2)]
                .into_iter()
                .map(|f| f.min(n - 4))
                .find(|&f| f <= lo && lo + 1 < f + 4 && !inside_kink(f, 4))
                .map_or((lo, 2), |f| (f, 4))
        };
        let mut st = Stencil {
            slots: [0; 4],
            weights: [0.0; 4],
            current: 0.0,
        };
        let ts: [f64; 4] = std::array::from_fn(|j| if j < m { self.time(first + j) } else { 0.0 });
        for j in 0..m {
            let mut w = 1.0;
            for i in 0..m {
                if i != j {
                    w *= (t - ts[i]) / (ts[j] - ts[i]);
                }
            }
            st.slots[j] = self.slot(first + j);
            st.weights[j] = w;
        }
        st
    }

    /// Value `idx` by a stencil, with `current` the current frame.
    #[inline]
    pub fn value(&self, st: &Stencil, current: &[f64], idx: usize) -> f64 {
        let w = self.width;
        let mut v = if st.current != 0.0 {
            st.current * current[idx]
        } else {
            0.0
        };
        for j in 0..4 {
            v += st.weights[j] * self.frames[st.slots[j] * w + idx];
        }
        v
    }

    /// Value `idx` of the frames at time `t` (no current frame: after the
    /// newest frame, the newest).
    pub fn sample(&self, t: f64, idx: usize) -> f64 {
        if self.len == 0 {
            return 0.0;
        }
        let st = self.stencil(t, f64::NEG_INFINITY);
        self.value(&st, &[], idx)
    }

    /// Number of frames it can hold.
    pub fn capacity(&self) -> usize {
        self.times.len()
    }

    /// Values per frame.
    pub fn width(&self) -> usize {
        self.width
    }

    /// Oldest time still held.
    pub fn oldest(&self) -> Option<f64> {
        (self.len > 0).then(|| self.times[self.slot(0)])
    }
}

/// Distinct delays whose stencils a [`Sensors`] keeps.
const CACHED_DELAYS: usize = 8;

/// What a controller sees at time `t`: the current and past sensor frames,
/// the frame at the start of the run, and the controller's own states.
///
/// Delayed values come from [`History`]; the stencil (interpolation weights)
/// of each distinct delay is computed once per `Sensors` (i.e. once per
/// integrator stage), however many signals are read at that delay.
#[derive(Debug, Clone)]
pub struct Sensors<'a> {
    /// Current time (s).
    pub t: f64,
    /// Layout of the frames.
    pub layout: SensorLayout,
    /// The frame at time `t`.
    pub current: &'a [f64],
    /// The frame at the start of the run (reference lengths `l_0`).
    pub initial: &'a [f64],
    /// Past frames.
    pub history: &'a History,
    /// The controller's continuous states at time `t` (see [`Controller::states`]).
    pub states: &'a [f64],
    cache: [(Cell<f64>, OnceCell<Stencil>); CACHED_DELAYS],
}

impl<'a> Sensors<'a> {
    /// Sensors at time `t`.
    pub fn new(
        t: f64,
        layout: SensorLayout,
        current: &'a [f64],
        initial: &'a [f64],
        history: &'a History,
        states: &'a [f64],
    ) -> Sensors<'a> {
        Sensors {
            t,
            layout,
            current,
            initial,
            history,
            states,
            cache: std::array::from_fn(|_| (Cell::new(f64::NAN), OnceCell::new())),
        }
    }

    /// The stencil of `delay` (> 0), cached.
    #[inline]
    fn stencil(&self, delay: f64) -> Stencil {
        for (key, st) in &self.cache {
            match st.get() {
                Some(s) if key.get() == delay => return *s,
                Some(_) => continue,
                None => {
                    key.set(delay);
                    return *st.get_or_init(|| self.history.stencil(self.t - delay, self.t));
                }
            }
        }
        self.history.stencil(self.t - delay, self.t)
    }

    /// The signals `delay` seconds ago (`delay <= 0`: current), with the
    /// look-up done once for all of them.
    #[inline]
    pub fn at_delay(&self, delay: f64) -> Delayed<'_> {
        Delayed {
            sensors: self,
            stencil: if delay > 0.0 {
                self.stencil(delay)
            } else {
                Stencil::CURRENT
            },
        }
    }

    /// Signal `idx` delayed by `delay` seconds (`delay = 0`: current).
    #[inline]
    pub fn delayed(&self, idx: usize, delay: f64) -> f64 {
        if delay <= 0.0 {
            self.current[idx]
        } else {
            self.history.value(&self.stencil(delay), self.current, idx)
        }
    }

    /// Muscle-tendon length of muscle `i`, `delay` seconds ago (m).
    #[inline]
    pub fn muscle_length(&self, i: usize, delay: f64) -> f64 {
        self.delayed(self.layout.length(i), delay)
    }

    /// Strain `(l(t - delay) - l_0) / l_0` of muscle `i`.
    #[inline]
    pub fn muscle_strain(&self, i: usize, delay: f64) -> f64 {
        let l0 = self.initial[self.layout.length(i)];
        (self.muscle_length(i, delay) - l0) / l0
    }

    /// Lengthening velocity of muscle `i`, `delay` seconds ago (m/s).
    #[inline]
    pub fn muscle_velocity(&self, i: usize, delay: f64) -> f64 {
        self.delayed(self.layout.velocity(i), delay)
    }

    /// Strain rate `l'(t - delay) / l_0` of muscle `i` (1/s).
    #[inline]
    pub fn muscle_strain_rate(&self, i: usize, delay: f64) -> f64 {
        self.muscle_velocity(i, delay) / self.initial[self.layout.length(i)]
    }

    /// Head angles relative to T1 `[about z, about x, about y]` (rad), delayed.
    #[inline]
    pub fn head_angles(&self, delay: f64) -> [f64; 3] {
        self.at_delay(delay).head_angles()
    }

    /// Head angular velocity relative to T1 in the T1 frame `[x, y, z]` (rad/s), delayed.
    #[inline]
    pub fn head_rates(&self, delay: f64) -> [f64; 3] {
        self.at_delay(delay).head_rates()
    }

    /// Head angles in space (ground) `[about z, about x, about y]` (rad), delayed:
    /// what the vestibular system senses.
    #[inline]
    pub fn head_angles_ground(&self, delay: f64) -> [f64; 3] {
        self.at_delay(delay).head_angles_ground()
    }

    /// Head angular velocity in ground `[x, y, z]` (rad/s), delayed.
    #[inline]
    pub fn head_rates_ground(&self, delay: f64) -> [f64; 3] {
        self.at_delay(delay).head_rates_ground()
    }

    /// Head linear acceleration (ground frame, m/s^2), delayed.
    #[inline]
    pub fn head_acceleration(&self, delay: f64) -> [f64; 3] {
        self.at_delay(delay).head_acceleration()
    }
}

/// `cw cur[i] + w_0 f_0[i] + ... + w_3 f_3[i]` with `w` and `cw` the
/// stencil's weights, evaluated in the order of [`History::value`]
/// (starting from `0.0` without a current frame: `cur` empty), so the
/// values are bit for bit those of one signal at a time.
#[inline(always)]
fn stencil_value(st: &Stencil, cur: &[f64], f: &[&[f64]; 4], i: usize) -> f64 {
    let mut v = match cur.get(i) {
        Some(c) => st.current * c,
        None => 0.0,
    };
    for j in 0..4 {
        v += st.weights[j] * f[j][i];
    }
    v
}

/// `out[i]` = the stencil's value of each signal ([`stencil_value`]; the
/// rows `f` as long as `out`, `cur` as long or empty), one pass.
#[inline(always)]
fn fill_values(st: &Stencil, cur: &[f64], f: [&[f64]; 4], out: &mut [f64]) {
    let n = out.len();
    let f = [&f[0][..n], &f[1][..n], &f[2][..n], &f[3][..n]];
    if cur.is_empty() {
        for (i, o) in out.iter_mut().enumerate() {
            *o = stencil_value(st, &[], &f, i);
        }
    } else {
        let cur = &cur[..n];
        for (i, o) in out.iter_mut().enumerate() {
            *o = stencil_value(st, cur, &f, i);
        }
    }
}

crate::dispatch! {
/// [`fill_values`], compiled twice.
fn stencil_values(st: &Stencil, cur: &[f64], f: [&[f64]; 4], out: &mut [f64]) {
    fill_values(st, cur, f, out)
}
}

crate::dispatch! {
/// `out[i] = (v_i - l0[i]) / l0[i]` (`strain`) or `v_i / l0[i]`, `v_i` the
/// stencil's value ([`fill_values`]), compiled twice.
fn stencil_ratios(st: &Stencil, cur: &[f64], f: [&[f64]; 4], l0: &[f64], strain: bool, out: &mut [f64]) {
    fill_values(st, cur, f, out);
    let l0 = &l0[..out.len()];
    if strain {
        for (o, l) in out.iter_mut().zip(l0) {
            *o = (*o - l) / l;
        }
    } else {
        for (o, l) in out.iter_mut().zip(l0) {
            *o /= l;
        }
    }
}
}

/// `[a, b, c, d, e, f]` as `([a, b, c], [d, e, f])`.
#[inline]
fn split6(v: [f64; 6]) -> ([f64; 3], [f64; 3]) {
    ([v[0], v[1], v[2]], [v[3], v[4], v[5]])
}

/// The sensor signals at one delay ([`Sensors::at_delay`]).
#[derive(Debug, Clone, Copy)]
pub struct Delayed<'s> {
    sensors: &'s Sensors<'s>,
    stencil: Stencil,
}

impl Delayed<'_> {
    /// Signal `idx` of the frame layout.
    #[inline]
    pub fn get(&self, idx: usize) -> f64 {
        let s = self.sensors;
        s.history.value(&self.stencil, s.current, idx)
    }

    /// Signals `first..first + out.len()` of the frame layout into `out`,
    /// in one pass per stencil frame (the same values, bit for bit, as
    /// [`Delayed::get`] of each).
    #[inline]
    pub fn get_range(&self, first: usize, out: &mut [f64]) {
        let (st, cur, rows) = self.rows(first, out.len());
        stencil_values(st, cur, rows, out);
    }

    /// The stencil, the current frame's signals `first..first + n` and the
    /// four stencil frames' rows of them.
    #[inline]
    fn rows(&self, first: usize, n: usize) -> (&Stencil, &[f64], [&[f64]; 4]) {
        let s = self.sensors;
        let w = s.history.width;
        let row = |j: usize| {
            let start = self.stencil.slots[j] * w + first;
            &s.history.frames[start..start + n]
        };
        let cur: &[f64] = if self.stencil.current != 0.0 {
            &s.current[first..first + n]
        } else {
            &[]
        };
        (&self.stencil, cur, [row(0), row(1), row(2), row(3)])
    }

    /// Strains of muscles `first..first + strain.len()`, one pass for all
    /// of them: the values of [`Delayed::muscle_strain`], bit for bit.
    #[inline]
    pub fn muscle_strains(&self, first: usize, strain: &mut [f64]) {
        let s = self.sensors;
        let n = strain.len();
        let (st, cur, rows) = self.rows(s.layout.length(first), n);
        let l0 = &s.initial[s.layout.length(first)..s.layout.length(first) + n];
        stencil_ratios(st, cur, rows, l0, true, strain);
    }

    /// Strains and strain rates of muscles `first..first + strain.len()`
    /// (`rate` as long), one pass for all of them: the values of
    /// [`Delayed::muscle_strain`] and [`Delayed::muscle_strain_rate`], bit
    /// for bit.
    #[inline]
    pub fn muscle_strains_and_rates(&self, first: usize, strain: &mut [f64], rate: &mut [f64]) {
        let s = self.sensors;
        let n = strain.len();
        let l0 = &s.initial[s.layout.length(first)..s.layout.length(first) + n];
        let (st, cur, rows) = self.rows(s.layout.length(first), n);
        stencil_ratios(st, cur, rows, l0, true, strain);
        let (st, cur, rows) = self.rows(s.layout.velocity(first), n);
        stencil_ratios(st, cur, rows, l0, false, &mut rate[..n]);
    }

    /// Signals `first..first + N` of the frame layout, in one pass per
    /// stencil frame ([`Delayed::get_range`]; bit for bit the values of
    /// [`Delayed::get`] of each).
    #[inline]
    pub fn get_array<const N: usize>(&self, first: usize) -> [f64; N] {
        let mut out = [0.0; N];
        self.get_range(first, &mut out);
        out
    }

    /// Head angles relative to T1 `[about z, about x, about y]` (rad).
    #[inline]
    pub fn head_angles(&self) -> [f64; 3] {
        self.get_array(self.sensors.layout.head_angle(0))
    }

    /// Head angular velocity relative to T1 in the T1 frame `[x, y, z]` (rad/s).
    #[inline]
    pub fn head_rates(&self) -> [f64; 3] {
        self.get_array(self.sensors.layout.head_rate(0))
    }

    /// Head angles relative to T1 and the relative angular velocity
    /// ([`Delayed::head_angles`], [`Delayed::head_rates`]) in one pass.
    #[inline]
    pub fn head_angles_and_rates(&self) -> ([f64; 3], [f64; 3]) {
        split6(self.get_array(self.sensors.layout.head_angle(0)))
    }

    /// Head angles in space (ground) `[about z, about x, about y]` (rad).
    #[inline]
    pub fn head_angles_ground(&self) -> [f64; 3] {
        self.get_array(self.sensors.layout.head_angle_ground(0))
    }

    /// Head angular velocity in ground `[x, y, z]` (rad/s).
    #[inline]
    pub fn head_rates_ground(&self) -> [f64; 3] {
        self.get_array(self.sensors.layout.head_rate_ground(0))
    }

    /// Head angles and angular velocity in ground
    /// ([`Delayed::head_angles_ground`], [`Delayed::head_rates_ground`]) in
    /// one pass.
    #[inline]
    pub fn head_angles_and_rates_ground(&self) -> ([f64; 3], [f64; 3]) {
        split6(self.get_array(self.sensors.layout.head_angle_ground(0)))
    }

    /// Head linear acceleration (ground frame, m/s^2).
    #[inline]
    pub fn head_acceleration(&self) -> [f64; 3] {
        self.get_array(self.sensors.layout.head_acc(0))
    }

    /// Strain of muscle `i`.
    #[inline]
    pub fn muscle_strain(&self, i: usize) -> f64 {
        let s = self.sensors;
        let l0 = s.initial[s.layout.length(i)];
        (self.get(s.layout.length(i)) - l0) / l0
    }

    /// Strain rate of muscle `i` (1/s).
    #[inline]
    pub fn muscle_strain_rate(&self, i: usize) -> f64 {
        let s = self.sensors;
        self.get(s.layout.velocity(i)) / s.initial[s.layout.length(i)]
    }
}

/// A neck-muscle controller: reads sensors, writes one excitation per muscle.
///
/// **Contract.** [`Controller::excite`] is called at every stage of the
/// integrator (four times per RK4 step, seven per Dormand-Prince step, once
/// per dense output), at trial states, sometimes twice at the same time and
/// out of time order (rejected adaptive steps, dense outputs inside the
/// last step). It must therefore be a function of `t`, the sensors and the
/// controller's states only: nothing may advance inside it. What a
/// controller integrates over time (PID integrals, filters) are its
/// continuous states ([`Controller::states`], with derivatives from
/// [`Controller::state_rates`]), integrated by the simulator with the
/// model, so they are as accurate as the model's state; discrete changes
/// (latches, counters, logs) belong in [`Controller::accept`], called once
/// per accepted step. With that, a controller run stays fourth order in the
/// step (RK4), where a held excitation made it first order.
///
/// Values are clamped to `[0, 1]` by the simulator; a NaN ends the run with
/// an error.
pub trait Controller {
    /// Write the excitation of every muscle into `u` (length = muscle count).
    fn excite(&mut self, t: f64, sensors: &Sensors<'_>, u: &mut [f64]);

    /// Called once before the run with the model and the initial sensors
    /// (the states are zero here; their initial values come after, from
    /// [`Controller::initial_states`]).
    fn init(&mut self, _model: &SimModel, _sensors: &Sensors<'_>) -> Result<(), SimError> {
        Ok(())
    }

    /// The longest delay the controller will ask for (s); sizes the history.
    fn max_delay(&self) -> f64 {
        0.0
    }

    /// Number of continuous states (integrators, filters) the simulator
    /// integrates for the controller.
    fn states(&self) -> usize {
        0
    }

    /// Initial values of the states (after [`Controller::init`]); default zero.
    fn initial_states(&self, _z: &mut [f64]) {}

    /// Time derivatives of the states at a stage, with the same sensors as
    /// the [`Controller::excite`] call just before it. Same contract: a
    /// function of its arguments only.
    fn state_rates(&mut self, _t: f64, _sensors: &Sensors<'_>, _dz: &mut [f64]) {}

    /// Whether [`Controller::excite`], [`Controller::state_rates`] or
    /// [`Controller::accept`] read the sensors (default `true`). `false`
    /// lets the simulator skip the sensor frame and its history at every
    /// stage; the sensors passed are then the ones at the start of the run
    /// (still given to [`Controller::init`]).
    fn reads_sensors(&self) -> bool {
        true
    }

    /// Called once per accepted step, at its start (accepted state, the
    /// step's sensor frame already in the history), before the
    /// [`Controller::excite`] call at that time.
    fn accept(&mut self, _t: f64, _sensors: &Sensors<'_>) {}
}

/// Constant excitation per muscle.
#[derive(Debug, Clone)]
pub struct ConstantExcitation {
    /// One value per muscle.
    pub u: Vec<f64>,
}

impl ConstantExcitation {
    /// The same value for all `n` muscles.
    pub fn uniform(n: usize, u: f64) -> Self {
        Self { u: vec![u; n] }
    }
}

impl Controller for ConstantExcitation {
    fn excite(&mut self, _t: f64, _s: &Sensors<'_>, u: &mut [f64]) {
        u.copy_from_slice(&self.u);
    }

    fn reads_sensors(&self) -> bool {
        false
    }

    fn init(&mut self, model: &SimModel, _s: &Sensors<'_>) -> Result<(), SimError> {
        if self.u.len() != model.nm() {
            return Err(SimError::Input(format!(
                "excitation: {} values given, the model has {} muscles",
                self.u.len(),
                model.nm()
            )));
        }
        if let Some(i) = self.u.iter().position(|x| !(0.0..=1.0).contains(x)) {
            return Err(SimError::Input(format!(
                "excitation[{i}] = {}: must be within [0, 1]",
                self.u[i]
            )));
        }
        Ok(())
    }
}

/// Excitation from a time table, linearly interpolated, held outside it.
#[derive(Debug, Clone)]
pub struct TableExcitation {
    /// Times (s), strictly increasing.
    pub t: Vec<f64>,
    /// Rows: one excitation vector (per muscle) per time.
    pub rows: Vec<Vec<f64>>,
}

impl Controller for TableExcitation {
    fn excite(&mut self, t: f64, _s: &Sensors<'_>, u: &mut [f64]) {
        let n = self.t.len();
        let i = match self.t.iter().position(|&x| x > t) {
            None => {
                u.copy_from_slice(&self.rows[n - 1]);
                return;
            }
            Some(0) => {
                u.copy_from_slice(&self.rows[0]);
                return;
            }
            Some(i) => i - 1,
        };
        let w = (t - self.t[i]) / (self.t[i + 1] - self.t[i]);
        for (k, x) in u.iter_mut().enumerate() {
            *x = self.rows[i][k] + w * (self.rows[i + 1][k] - self.rows[i][k]);
        }
    }

    fn reads_sensors(&self) -> bool {
        false
    }

    fn init(&mut self, model: &SimModel, _s: &Sensors<'_>) -> Result<(), SimError> {
        if self.t.is_empty() || self.t.len() != self.rows.len() {
            return Err(SimError::Input(
                "excitation table: needs at least one row and one time per row".into(),
            ));
        }
        if self.t.windows(2).any(|w| w[1] <= w[0]) {
            return Err(SimError::Input(
                "excitation table: time must increase strictly".into(),
            ));
        }
        for (r, row) in self.rows.iter().enumerate() {
            if row.len() != model.nm() {
                return Err(SimError::Input(format!(
                    "excitation table row {r}: {} values, the model has {} muscles",
                    row.len(),
                    model.nm()
                )));
            }
            if row.iter().any(|x| !(0.0..=1.0).contains(x)) {
                return Err(SimError::Input(format!(
                    "excitation table row {r}: values must be within [0, 1]"
                )));
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bulk_delayed_reads_match_single_reads_bit_for_bit() {
        let layout = SensorLayout { nm: 5 };
        let w = layout.len();
        let frame = |t: f64| -> Vec<f64> {
            (0..w)
                .map(|k| 0.05 + 0.01 * k as f64 + (3.0 * t + k as f64).sin() * 1e-3)
                .collect()
        };
        let mut h = History::new(16, w);
        let mut t = 0.0;
        for _ in 0..12 {
            h.push(t, &frame(t));
            t += 0.007;
        }
        let (current, initial) = (frame(t), frame(0.0));
        let s = Sensors::new(t, layout, &current, &initial, &h, &[]);
        for delay in [0.0, 0.003, 0.0211, 0.05, 1.0] {
            let d = s.at_delay(delay);
            let (mut e, mut r) = ([0.0; 3], [0.0; 3]);
            d.muscle_strains_and_rates(1, &mut e, &mut r);
            let mut e2 = [0.0; 3];
            d.muscle_strains(1, &mut e2);
            assert_eq!(e2.map(f64::to_bits), e.map(f64::to_bits));
            for j in 0..3 {
                assert_eq!(e[j].to_bits(), d.muscle_strain(1 + j).to_bits(), "{delay}");
                assert_eq!(
                    r[j].to_bits(),
                    d.muscle_strain_rate(1 + j).to_bits(),
                    "{delay}"
                );
            }
            let mut g = [0.0; 4];
            d.get_range(2 * layout.nm, &mut g);
            for (j, v) in g.iter().enumerate() {
                assert_eq!(v.to_bits(), d.get(2 * layout.nm + j).to_bits());
            }
            // the head signals, one pass per group
            let l = layout;
            let ((a, w), (ag, wg)) = (d.head_angles_and_rates(), d.head_angles_and_rates_ground());
            let acc = d.head_acceleration();
            for k in 0..3 {
                for (v, idx) in [
                    (a[k], l.head_angle(k)),
                    (w[k], l.head_rate(k)),
                    (ag[k], l.head_angle_ground(k)),
                    (wg[k], l.head_rate_ground(k)),
                    (acc[k], l.head_acc(k)),
                    (d.head_angles()[k], l.head_angle(k)),
                    (d.head_rates()[k], l.head_rate(k)),
                    (d.head_angles_ground()[k], l.head_angle_ground(k)),
                    (d.head_rates_ground()[k], l.head_rate_ground(k)),
                    (s.head_angles(delay)[k], l.head_angle(k)),
                    (s.head_rates_ground(delay)[k], l.head_rate_ground(k)),
                ] {
                    assert_eq!(v.to_bits(), d.get(idx).to_bits(), "{delay}: {idx}");
                }
            }
        }
    }

    #[test]
    fn history_interpolates_and_wraps() {
        let mut h = History::new(4, 1);
        for k in 0..10 {
            h.push(k as f64 * 0.1, &[k as f64]);
        }
        // holds t = 0.6..0.9; a linear signal is reproduced exactly
        assert!((h.sample(0.75, 0) - 7.5).abs() < 1e-12);
        assert_eq!(h.sample(0.0, 0), 6.0, "older than held: oldest");
        assert_eq!(h.sample(5.0, 0), 9.0);
        assert!((h.oldest().unwrap() - 0.6).abs() < 1e-12);
    }

    #[test]
    fn history_is_exact_for_cubics_on_uneven_steps() {
        let f = |t: f64| 1.0 - 2.0 * t + 0.5 * t * t - 3.0 * t * t * t;
        let mut h = History::new(64, 1);
        let mut t = 0.0;
        for k in 0..40 {
            h.push(t, &[f(t)]);
            t += 0.01 + 0.004 * ((k % 3) as f64);
        }
        for q in [0.013, 0.2, 0.377, 0.51] {
            assert!((h.sample(q, 0) - f(q)).abs() < 1e-12, "at {q}");
        }
        // After the newest frame: linear towards the current frame.
        let last = h.newest().unwrap();
        let st = h.stencil(last + 0.005, last + 0.01);
        assert!((st.current - 0.5).abs() < 1e-12);
        assert!((h.value(&st, &[10.0], 0) - 0.5 * (f(last) + 10.0)).abs() < 1e-12);
    }

    #[test]
    fn history_stencils_end_at_kinks() {
        // Two cubics meeting with a jump in slope at t = 0.5.
        let f = |t: f64| {
            if t <= 0.5 {
                t * t * t
            } else {
                0.125 + 2.0 * (t - 0.5) - (t - 0.5) * (t - 0.5)
            }
        };
        let mut h = History::new(64, 1);
        for k in 0..=20 {
            let t = k as f64 * 0.05;
            h.push(t, &[f(t)]);
            if k == 10 {
                h.mark_kink();
            }
        }
        for q in [0.41, 0.47, 0.52, 0.58, 0.97] {
            assert!((h.sample(q, 0) - f(q)).abs() < 1e-12, "at {q}");
        }
    }

    #[test]
    fn history_grows_rather_than_drop_frames_still_needed() {
        let mut h = History::new(4, 1);
        h.set_horizon(0.5);
        for k in 0..100 {
            h.push(k as f64 * 0.01, &[k as f64]);
        }
        assert!(h.capacity() >= 52, "capacity {}", h.capacity());
        assert!((h.sample(0.5, 0) - 50.0).abs() < 1e-9);
        assert!(h.oldest().unwrap() <= 0.99 - 0.5 - 0.01);
    }

    #[test]
    fn sensors_cache_one_stencil_per_delay() {
        let mut h = History::new(16, 2);
        for k in 0..10 {
            let t = k as f64 * 0.1;
            h.push(t, &[t, 2.0 * t]);
        }
        let cur = [0.95, 1.9];
        let s = Sensors::new(0.95, SensorLayout { nm: 0 }, &cur, &cur, &h, &[]);
        for _ in 0..3 {
            assert!((s.delayed(0, 0.3) - 0.65).abs() < 1e-12);
            assert!((s.delayed(1, 0.3) - 1.3).abs() < 1e-12);
            assert!((s.delayed(0, 0.05) - 0.9).abs() < 1e-12);
        }
        assert_eq!(
            s.cache.iter().filter(|c| c.1.get().is_some()).count(),
            2,
            "two distinct delays, two stencils"
        );
        assert_eq!(s.at_delay(0.0).get(1), 1.9);
    }
}
