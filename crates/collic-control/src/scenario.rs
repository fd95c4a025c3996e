//! Scenarios: the prescribed thorax (T1) motion of an experiment, how long
//! to simulate, which measured channels the experiment reports in which
//! frame, and the evaluation window.
//!
//! # File format (JSON)
//!
//! ```json
//! {
//!   "name": "my-sled",
//!   "description": "what it reproduces, with sources",
//!   "duration": 0.3,
//!   "motion": { "coordinates": [
//!       ["spine_tx", { "type": "sin2_pulse", "amplitude": 35.3, "start": 0.02,
//!                      "duration": 0.095, "quantity": "acceleration" }],
//!       ["gndpitch", { "type": "samples", "t": [0, 0.1, 0.2], "v": [0, 0.01, 0.02],
//!                      "quantity": "displacement" }] ] },
//!   "output": { "frame": "t1", "channels": [
//!       { "name": "head_extension_deg", "unit": "deg",
//!         "terms": [ { "channel": "head_rotz_rel_t1_deg", "scale": 1.0 } ],
//!         "relative_to_initial": true } ] },
//!   "window": { "start": 0.0, "end": 0.3, "step": 0.001 }
//! }
//! ```
//!
//! # File format (TOML)
//!
//! The same schema; [`Scenario::load`] picks the parser by extension
//! (`.json` or `.toml`). `[name, signal]` pairs are arrays holding a string
//! and an inline table:
//!
//! ```toml
//! name = "my-sled"
//! description = "what it reproduces, with sources"
//! duration = 0.3
//!
//! [motion]
//! coordinates = [
//!   ["spine_tx", { type = "sin2_pulse", amplitude = 35.3, start = 0.02, duration = 0.095, quantity = "acceleration" }],
//!   ["gndpitch", { type = "constant", value = 0.1745 }],
//! ]
//!
//! [output]
//! frame = "t1"
//!
//! [[output.channels]]
//! name = "head_extension_deg"
//! unit = "deg"
//! terms = [{ channel = "head_rotz_rel_t1_deg", scale = 1.0 }]
//! relative_to_initial = true
//!
//! [window]
//! start = 0.0
//! end = 0.3
//! step = 0.001
//! ```
//!
//! # Fields
//!
//! - `motion.coordinates`: `[name, signal]` pairs for the thorax coordinates
//!   `gndpitch`, `gndroll`, `gndyaw` (rad, rotations about ground z, x, y:
//!   z = right, so `gndpitch` > 0 tilts the thorax backwards) and
//!   `spine_tx`, `spine_ty`, `spine_tz` (m, ground x anterior, y up, z
//!   right); signals are those of [`collic_sim::Signal`]: `constant`
//!   (`value`), `sin2_pulse` (`amplitude`, `start`, `duration`, `quantity`),
//!   `multisine` (`amplitudes`, `frequencies` in Hz, `phases` in rad),
//!   `samples` (`t` strictly increasing, `v`, `quantity`, optional
//!   `initial` `[position, velocity]` for accelerations). Unnamed
//!   coordinates stay at 0.
//! - `output.frame`: `ground` (sled / platform inertial frame), `t1` (the
//!   thorax frame at the T1 joint centre) or `platform` (the moving platform
//!   the thorax is fixed to: identical to `t1` in a head-neck submodel).
//! - `output.channels`: each measured channel is a linear combination
//!   `sum(scale * model channel)` of simulator channels (names in
//!   `collic_sim::output`), optionally minus its value at `t = 0`, with an
//!   optional measured `reference` (`t`, `v`) to compare with.
//! - `window`: the evaluation (cost) window, `start < end <= duration`,
//!   sampled every `step`.
//!
//! Every number is checked on load ([`Scenario::from_json`],
//! [`Scenario::validate`]): NaN, non-monotonic times, empty channels and
//! a bad window are errors naming the field.

use crate::error::ControlError;
use crate::params::{ParamSpec, Params};
use collic_sim::{ChannelSet, Quantity, Response, Signal, SimModel, SimOptions, ThoraxMotion};
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::f64::consts::PI;
use std::path::{Path, PathBuf};

/// Standard gravity (m/s^2) used to convert g units.
pub const G: f64 = 9.80665;

/// The frame the measured channels are expressed in.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Frame {
    /// The inertial sled / laboratory frame (model ground).
    Ground,
    /// The thorax frame with its origin at the T1 joint centre.
    T1,
    /// The moving platform (DiL simulator); the thorax is fixed to it.
    Platform,
}

/// One term of a measured channel: `scale * channel`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Term {
    /// Simulator channel name.
    pub channel: String,
    /// Factor (unit conversion and sign).
    pub scale: f64,
}

/// A measured time history to compare with.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Reference {
    /// Times (s), strictly increasing.
    pub t: Vec<f64>,
    /// Values, in the channel's unit.
    pub v: Vec<f64>,
}

/// A channel the experiment reports, computed from simulator channels.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct MeasuredChannel {
    /// Name (with unit suffix by convention).
    pub name: String,
    /// Unit.
    pub unit: String,
    /// Linear combination of simulator channels.
    pub terms: Vec<Term>,
    /// Subtract the value at the first output row.
    #[serde(default)]
    pub relative_to_initial: bool,
    /// The measured values, when known.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub reference: Option<Reference>,
}

/// Measured channels and their frame.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct OutputSpec {
    /// Frame of the measured channels.
    pub frame: Frame,
    /// The channels.
    pub channels: Vec<MeasuredChannel>,
}

/// An evaluation window.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Window {
    /// Start (s).
    pub start: f64,
    /// End (s).
    pub end: f64,
    /// Sampling step (s).
    pub step: f64,
}

impl Window {
    /// Sample times `start, start + step, ..., <= end`.
    pub fn times(&self) -> Vec<f64> {
        let n = ((self.end - self.start) / self.step + 1e-9).floor() as usize;
        (0..=n).map(|k| self.start + k as f64 * self.step).collect()
    }
}

/// A scenario: thorax motion, duration, measured channels, window.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Scenario {
    /// Name.
    pub name: String,
    /// What it reproduces, with sources.
    pub description: String,
    /// Prescribed thorax motion.
    pub motion: ThoraxMotion,
    /// Simulated time (s).
    pub duration: f64,
    /// Measured channels and their frame.
    pub output: OutputSpec,
    /// Evaluation window.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub window: Option<Window>,
}

/// Names of the built-in scenarios.
pub const BUILTINS: [&str; 5] = [
    "dil-braking",
    "jari-rear-3.6g",
    "keshner-multisine",
    "nbdl-frontal",
    "lateral-pulse",
];

fn finite(field: &str, x: f64) -> Result<(), ControlError> {
    if x.is_finite() {
        Ok(())
    } else {
        Err(ControlError::input(
            field,
            format!("{x} is not a finite number"),
        ))
    }
}

fn check_signal(field: &str, s: &Signal) -> Result<(), ControlError> {
    match s {
        Signal::Constant { value } => finite(&format!("{field}.value"), *value),
        Signal::Sin2Pulse {
            amplitude,
            start,
            duration,
            ..
        } => {
            finite(&format!("{field}.amplitude"), *amplitude)?;
            finite(&format!("{field}.start"), *start)?;
            finite(&format!("{field}.duration"), *duration)?;
            if *duration <= 0.0 {
                return Err(ControlError::input(
                    format!("{field}.duration"),
                    "must be > 0",
                ));
            }
            Ok(())
        }
        Signal::Multisine {
            amplitudes,
            frequencies,
            phases,
        } => {
            for (name, v) in [
                ("amplitudes", amplitudes),
                ("frequencies", frequencies),
                ("phases", phases),
            ] {
                if let Some(i) = v.iter().position(|x| !x.is_finite()) {
                    return Err(ControlError::input(
                        format!("{field}.{name}[{i}]"),
                        "not a finite number",
                    ));
                }
            }
            if amplitudes.len() != frequencies.len() || amplitudes.len() != phases.len() {
                return Err(ControlError::input(
                    field,
                    "amplitudes, frequencies and phases must have equal lengths",
                ));
            }
            Ok(())
        }
        Signal::Samples { t, v, initial, .. } => {
            if let Some(i) = t.iter().position(|x| !x.is_finite()) {
                return Err(ControlError::input(
                    format!("{field}.t[{i}]"),
                    "not a finite number",
                ));
            }
            if let Some(i) = v.iter().position(|x| !x.is_finite()) {
                return Err(ControlError::input(
                    format!("{field}.v[{i}]"),
                    "not a finite number",
                ));
            }
            if let Some(i) = t.windows(2).position(|w| w[1] <= w[0]) {
                return Err(ControlError::input(
                    format!("{field}.t[{}]", i + 1),
                    format!("time must increase strictly ({} after {})", t[i + 1], t[i]),
                ));
            }
            finite(&format!("{field}.initial[0]"), initial[0])?;
            finite(&format!("{field}.initial[1]"), initial[1])?;
            let mut s = s.clone();
            s.prepare(field)?;
            Ok(())
        }
    }
}

impl Scenario {
    /// Parse and validate a JSON scenario file's text.
    pub fn from_json(text: &str) -> Result<Scenario, ControlError> {
        let mut s: Scenario = serde_json::from_str(text)
            .map_err(|e| ControlError::input("scenario", format!("invalid JSON: {e}")))?;
        s.prepare()?;
        Ok(s)
    }

    /// Parse and validate a TOML scenario file's text (the same schema as
    /// the JSON one; see the module documentation for an example).
    pub fn from_toml(text: &str) -> Result<Scenario, ControlError> {
        let mut s: Scenario = toml::from_str(text)
            .map_err(|e| ControlError::input("scenario", format!("invalid TOML: {e}")))?;
        s.prepare()?;
        Ok(s)
    }

    /// The scenario as TOML text (readable by [`Scenario::from_toml`]).
    pub fn to_toml(&self) -> Result<String, ControlError> {
        toml::to_string(self)
            .map_err(|e| ControlError::input("scenario", format!("cannot write as TOML: {e}")))
    }

    /// Read a scenario file: `.json` or `.toml`, chosen by extension.
    pub fn load(path: &Path) -> Result<Scenario, ControlError> {
        let ext = path
            .extension()
            .and_then(|e| e.to_str())
            .map(str::to_ascii_lowercase);
        let parse: fn(&str) -> Result<Scenario, ControlError> = match ext.as_deref() {
            Some("json") => Scenario::from_json,
            Some("toml") => Scenario::from_toml,
            _ => {
                return Err(ControlError::input(
                    path.display().to_string(),
                    "a scenario file must end in .json or .toml",
                ))
            }
        };
        let text = std::fs::read_to_string(path).map_err(|e| {
            ControlError::input(path.display().to_string(), format!("cannot read: {e}"))
        })?;
        parse(&text).map_err(|e| match e {
            ControlError::Input { field, message } => {
                ControlError::input(format!("{}: {field}", path.display()), message)
            }
            other => other,
        })
    }

    /// Validate, then precompute the sampled signals.
    pub fn prepare(&mut self) -> Result<(), ControlError> {
        self.validate()?;
        for (name, s) in self.motion.coordinates.iter_mut() {
            s.prepare(&format!("motion.{name}"))?;
        }
        Ok(())
    }

    /// Check every field (model-independent); errors name the field.
    pub fn validate(&self) -> Result<(), ControlError> {
        if self.name.trim().is_empty() {
            return Err(ControlError::input("name", "must not be empty"));
        }
        if !(self.duration.is_finite() && self.duration > 0.0) {
            return Err(ControlError::input(
                "duration",
                format!("must be a positive number, found {}", self.duration),
            ));
        }
        let mut seen = vec![];
        for (name, s) in &self.motion.coordinates {
            if seen.contains(&name) {
                return Err(ControlError::input(format!("motion.{name}"), "given twice"));
            }
            seen.push(name);
            check_signal(&format!("motion.{name}"), s)?;
        }
        if self.output.channels.is_empty() {
            return Err(ControlError::input(
                "output.channels",
                "at least one measured channel is needed",
            ));
        }
        for (k, c) in self.output.channels.iter().enumerate() {
            let f = format!("output.channels[{k}] ({})", c.name);
            if c.name.trim().is_empty() {
                return Err(ControlError::input(
                    format!("output.channels[{k}].name"),
                    "must not be empty",
                ));
            }
            if c.terms.is_empty() {
                return Err(ControlError::input(
                    format!("{f}.terms"),
                    "at least one term is needed",
                ));
            }
            for (j, t) in c.terms.iter().enumerate() {
                finite(&format!("{f}.terms[{j}].scale"), t.scale)?;
                if t.channel.trim().is_empty() {
                    return Err(ControlError::input(
                        format!("{f}.terms[{j}].channel"),
                        "must not be empty",
                    ));
                }
            }
            if let Some(r) = &c.reference {
                if r.t.len() != r.v.len() || r.t.is_empty() {
                    return Err(ControlError::input(
                        format!("{f}.reference"),
                        format!(
                            "{} times and {} values: need equal, non-zero counts",
                            r.t.len(),
                            r.v.len()
                        ),
                    ));
                }
                if let Some(i) = r.t.iter().position(|x| !x.is_finite()) {
                    return Err(ControlError::input(
                        format!("{f}.reference.t[{i}]"),
                        "not a finite number",
                    ));
                }
                if let Some(i) = r.v.iter().position(|x| !x.is_finite()) {
                    return Err(ControlError::input(
                        format!("{f}.reference.v[{i}]"),
                        "not a finite number",
                    ));
                }
                if let Some(i) = r.t.windows(2).position(|w| w[1] <= w[0]) {
                    return Err(ControlError::input(
                        format!("{f}.reference.t[{}]", i + 1),
                        "time must increase strictly",
                    ));
                }
            }
        }
        if let Some(w) = &self.window {
            for (n, v) in [("start", w.start), ("end", w.end), ("step", w.step)] {
                finite(&format!("window.{n}"), v)?;
            }
            if !(w.start >= 0.0 && w.start < w.end && w.end <= self.duration + 1e-12) {
                return Err(ControlError::input(
                    "window",
                    format!(
                        "need 0 <= start < end <= duration ({}), found {} .. {}",
                        self.duration, w.start, w.end
                    ),
                ));
            }
            if w.step <= 0.0 {
                return Err(ControlError::input("window.step", "must be > 0"));
            }
        }
        Ok(())
    }

    /// Check the motion and channel names against a model.
    pub fn validate_for(&self, model: &SimModel) -> Result<(), ControlError> {
        self.validate()?;
        self.motion.resolve(&model.p_names)?;
        let names = collic_sim::output::channel_names(model, &ChannelSet::all());
        for (k, c) in self.output.channels.iter().enumerate() {
            for (j, t) in c.terms.iter().enumerate() {
                if !names.contains(&t.channel) {
                    return Err(ControlError::input(
                        format!("output.channels[{k}] ({}).terms[{j}].channel", c.name),
                        format!("`{}` is not a simulator channel", t.channel),
                    ));
                }
            }
        }
        Ok(())
    }

    /// Simulation options for this scenario: its duration, RK4 at 0.5 ms,
    /// output every 1 ms, default channels.
    pub fn sim_options(&self) -> SimOptions {
        SimOptions {
            duration: self.duration,
            dt: 5e-4,
            output_interval: 1e-3,
            ..SimOptions::default()
        }
    }

    /// Compute measured channel `name` from a simulated response, one value
    /// per response row.
    pub fn measure(&self, name: &str, resp: &Response) -> Result<Vec<f64>, ControlError> {
        let c = self
            .output
            .channels
            .iter()
            .find(|c| c.name == name)
            .ok_or_else(|| {
                ControlError::input(format!("measured channel `{name}`"), "not in this scenario")
            })?;
        let mut out = vec![0.0; resp.rows()];
        for t in &c.terms {
            let v = resp.channel(&t.channel).ok_or_else(|| {
                ControlError::input(
                    format!("{}: channel `{}`", c.name, t.channel),
                    "not recorded in the response",
                )
            })?;
            for (o, x) in out.iter_mut().zip(v) {
                *o += t.scale * x;
            }
        }
        if c.relative_to_initial {
            if let Some(&first) = out.first() {
                out.iter_mut().for_each(|x| *x -= first);
            }
        }
        Ok(out)
    }

    /// Parameters a built-in scenario accepts.
    pub fn builtin_schema(name: &str) -> Result<Vec<ParamSpec>, ControlError> {
        let p = ParamSpec::new;
        let dur = |d: f64| p("duration", "s", d, 0.01, 600.0, "simulated time");
        Ok(match name {
            "dil-braking" => vec![dur(3.0)],
            "jari-rear-3.6g" => vec![
                dur(0.3),
                p(
                    "seat_angle_deg",
                    "deg",
                    10.0,
                    0.0,
                    30.0,
                    "backward tilt of the rigid seat (Ono 1999: 10 deg)",
                ),
            ],
            "keshner-multisine" => vec![dur(25.0)],
            "nbdl-frontal" => vec![
                dur(crate::nbdl::WINDOW_END_S),
                p(
                    "run",
                    "1",
                    1635.0,
                    0.0,
                    u32::MAX as f64,
                    "NBDL run number: the run file of that number in any \
                     $COLLIC_SHARED/data/nbdl-<set>-frontal/ folder (the spec form \
                     `nbdl-frontal:set=8g,run=N`, `nbdl-frontal:file=PATH` also takes head=cg|ao, t1=ao|joint, tilt=DEG|auto; a calibration starts at the run's estimated inclination unless tilt=DEG is given)",
                ),
            ],
            "lateral-pulse" => vec![
                dur(0.25),
                p(
                    "peak_g",
                    "g",
                    5.0,
                    4.0,
                    7.0,
                    "peak sled acceleration (NBDL lateral series: 4-7 g)",
                ),
                p("pulse_duration", "s", 0.10, 0.03, 0.3, "sin^2 pulse length"),
            ],
            _ => {
                return Err(ControlError::UnknownName {
                    what: "scenario",
                    name: name.to_string(),
                    expected: BUILTINS.join(", "),
                })
            }
        })
    }

    /// A built-in scenario with parameters (see [`Scenario::builtin_schema`]).
    /// `nbdl-frontal` reads the run file of number `run` from the
    /// `$COLLIC_SHARED/data/nbdl-<set>-frontal/` folders (`$COLLIC_SHARED`
    /// defaults to `../shared`; see [`crate::nbdl::from_spec`] for the
    /// other options).
    pub fn builtin(name: &str, params: &BTreeMap<String, f64>) -> Result<Scenario, ControlError> {
        Scenario::builtin_on(name, params, None)
    }

    /// [`Scenario::builtin`] for a calibration on `model`: `nbdl-frontal`
    /// then starts at the run's estimated inclination
    /// ([`crate::nbdl::from_spec`]).
    pub fn builtin_on(
        name: &str,
        params: &BTreeMap<String, f64>,
        model: Option<&collic_sim::SimModel>,
    ) -> Result<Scenario, ControlError> {
        let p = Params::resolve(name, &Scenario::builtin_schema(name)?, params)?;
        let mut s = match name {
            "dil-braking" => dil_braking(),
            "jari-rear-3.6g" => jari_rear(p.get("seat_angle_deg")),
            "keshner-multisine" => keshner_multisine(),
            "nbdl-frontal" => {
                let run = p.get("run");
                if run.fract() != 0.0 {
                    return Err(ControlError::input(
                        "nbdl-frontal: run",
                        format!("{run} is not a run number"),
                    ));
                }
                crate::nbdl::from_spec(&format!("run={}", run as u32), model)?
            }
            "lateral-pulse" => lateral_pulse(p.get("peak_g"), p.get("pulse_duration")),
            _ => unreachable!("builtin_schema rejected unknown names"),
        };
        s.duration = p.get("duration");
        if let Some(w) = &mut s.window {
            w.end = w.end.min(s.duration);
            if w.start >= w.end {
                s.window = None;
            }
        }
        s.prepare()?;
        Ok(s)
    }
}

/// The shared data directory: `$COLLIC_SHARED`, else `../shared`.
pub fn shared_dir() -> PathBuf {
    std::env::var_os("COLLIC_SHARED")
        .map(PathBuf::from)
        .unwrap_or_else(|| PathBuf::from("../shared"))
}

fn term(channel: &str, scale: f64) -> Term {
    Term {
        channel: channel.into(),
        scale,
    }
}

fn measured(name: &str, unit: &str, terms: Vec<Term>, rel: bool) -> MeasuredChannel {
    MeasuredChannel {
        name: name.into(),
        unit: unit.into(),
        terms,
        relative_to_initial: rel,
        reference: None,
    }
}

/// `dil-braking`: the driver-in-the-loop braking manoeuvre of the DiL
/// calibration paper (Fig. 2: longitudinal platform displacement with a
/// superposed pitch used as motion cueing). The paper plots but does not
/// tabulate the trajectory, so the numbers are collic's reconstruction:
/// - braking onset at 1.0 s (the paper's calibration window, 1.2-2.2 s,
///   starts about 0.2 s after the onset, around the head's first excursion);
/// - longitudinal platform displacement: a `sin^2` displacement pulse of
///   -0.15 m over 1.5 s (platform moves rearwards and back; peak
///   acceleration `0.15 * 2 pi^2 / 1.5^2` = 1.3 m/s^2, within a hexapod's
///   cueing envelope);
/// - superposed pitch (tilt coordination, nose down = negative
///   `gndpitch`): a `sin^2` pulse of -4 deg over 2.0 s from 1.0 s;
///   the tilt makes gravity pull the occupant forwards, as sustained
///   braking deceleration does;
/// - output: head x displacement in platform coordinates (the DiL paper's
///   cost signal) = `head_x_rel_t1_m` minus its initial value (the thorax
///   is fixed to the platform in the head-neck submodel);
/// - 3 s, window 1.2-2.2 s every 0.01 s (the paper's MSE grid).
pub fn dil_braking() -> Scenario {
    Scenario {
        name: "dil-braking".into(),
        description: "DiL simulator braking manoeuvre: longitudinal platform motion (-0.15 m sin^2 displacement \
                      pulse over 1.5 s) with superposed pitch cueing (-4 deg sin^2 over 2 s), onset 1.0 s; \
                      head x in platform coordinates; window 1.2-2.2 s every 0.01 s (DiL calibration paper)"
            .into(),
        motion: ThoraxMotion::fixed()
            .with(
                "spine_tx",
                Signal::Sin2Pulse {
                    amplitude: -0.15,
                    start: 1.0,
                    duration: 1.5,
                    quantity: Quantity::Displacement,
                },
            )
            .with(
                "gndpitch",
                Signal::Sin2Pulse {
                    amplitude: -4f64.to_radians(),
                    start: 1.0,
                    duration: 2.0,
                    quantity: Quantity::Displacement,
                },
            ),
        duration: 3.0,
        output: OutputSpec {
            frame: Frame::Platform,
            channels: vec![
                measured("head_dx_platform_m", "m", vec![term("head_x_rel_t1_m", 1.0)], true),
                measured("head_flexion_rel_t1_deg", "deg", vec![term("head_flexion_rel_t1_deg", 1.0)], true),
            ],
        },
        window: Some(Window {
            start: 1.2,
            end: 2.2,
            step: 0.01,
        }),
    }
}

/// `jari-rear-3.6g`: JARI low-speed rear-impact volunteer sled tests (Ono
/// et al. 1999, as used by the postural-control paper): rigid seat at
/// `seat_angle_deg` (10 deg), sled peak acceleration 3.6 g, no headrest.
/// - sled pulse: `sin^2` acceleration pulse of 3.6 g (35.3 m/s^2) forward
///   (+x) over 95 ms from 20 ms: velocity change `3.6 g * 0.095 / 2` =
///   1.68 m/s (6 km/h, the JARI tests' speed change);
/// - seat angle: the torso reclines with the seat: constant
///   `gndpitch = +seat_angle` (backwards tilt);
/// - output: head rotation relative to T1, flexion positive (the paper's
///   Fig. 2 convention), and head x relative to T1;
/// - 0.3 s (the experiment's 300 ms), window 0-0.3 s.
pub fn jari_rear(seat_angle_deg: f64) -> Scenario {
    Scenario {
        name: "jari-rear-3.6g".into(),
        description: format!(
            "JARI rear impact (Ono 1999): sled sin^2 acceleration pulse 3.6 g over 95 ms (dv 6 km/h) from 20 ms, \
             seat {seat_angle_deg} deg; head rotation relative to T1 (flexion +)"
        ),
        motion: ThoraxMotion::fixed()
            .with(
                "spine_tx",
                Signal::Sin2Pulse {
                    amplitude: 3.6 * G,
                    start: 0.02,
                    duration: 0.095,
                    quantity: Quantity::Acceleration,
                },
            )
            .with(
                "gndpitch",
                Signal::Constant {
                    value: seat_angle_deg.to_radians(),
                },
            ),
        duration: 0.3,
        output: OutputSpec {
            frame: Frame::T1,
            channels: vec![
                measured("head_flexion_rel_t1_deg", "deg", vec![term("head_flexion_rel_t1_deg", 1.0)], false),
                measured("head_x_rel_t1_m", "m", vec![term("head_x_rel_t1_m", 1.0)], true),
            ],
        },
        window: Some(Window {
            start: 0.0,
            end: 0.3,
            step: 0.001,
        }),
    }
}

/// Frequencies (Hz) of [`keshner_multisine`]: eight from 0.35 to 4.05 Hz
/// (the postural-control paper's range; Keshner 2003's exact set is not
/// given there), roughly log-spaced and all multiples of 0.05 Hz so that a
/// 20 s record holds whole periods of each.
pub const KESHNER_FREQUENCIES: [f64; 8] = [0.35, 0.50, 0.70, 1.00, 1.40, 2.00, 2.85, 4.05];

/// `keshner-multisine`: anterior-posterior trunk translation as a sum of
/// eight sines 0.35-4.05 Hz, torso fixed to the sled (Keshner 2003, as
/// replicated by the postural-control paper, perfect restraint below T1).
/// Each component has 0.02 m/s velocity amplitude (displacement
/// `0.02 / (2 pi f)`: 9.1 mm at 0.35 Hz to 0.79 mm at 4.05 Hz), Schroeder
/// phases `-pi k (k - 1) / 8` for a low crest factor; peak acceleration
/// below 1.5 m/s^2. 25 s: 5 s of settling, then the analysis window
/// 5-25 s (one 20 s period of the 0.05 Hz grid). Output: head pitch in
/// space (`head_pitch_deg` = `head_rotz_deg`, extension +), the same as
/// flexion + (`head_flexion_deg`, the sign [`crate::analysis`] reports) and
/// T1 x, for gain and phase per frequency.
pub fn keshner_multisine() -> Scenario {
    let n = KESHNER_FREQUENCIES.len() as f64;
    let amplitudes = KESHNER_FREQUENCIES
        .iter()
        .map(|f| 0.02 / (2.0 * PI * f))
        .collect();
    let phases = (0..KESHNER_FREQUENCIES.len())
        .map(|k| {
            let k = k as f64 + 1.0;
            -PI * k * (k - 1.0) / n
        })
        .collect();
    Scenario {
        name: "keshner-multisine".into(),
        description:
            "Keshner 2003 trunk A-P translation: sum of 8 sines 0.35-4.05 Hz (0.02 m/s each, \
                      Schroeder phases), torso fixed; head-in-space pitch response; window 5-25 s"
                .into(),
        motion: ThoraxMotion::fixed().with(
            "spine_tx",
            Signal::Multisine {
                amplitudes,
                frequencies: KESHNER_FREQUENCIES.to_vec(),
                phases,
            },
        ),
        duration: 25.0,
        output: OutputSpec {
            frame: Frame::Ground,
            channels: vec![
                measured(
                    "head_pitch_deg",
                    "deg",
                    vec![term("head_rotz_deg", 1.0)],
                    false,
                ),
                measured(
                    "head_flexion_deg",
                    "deg",
                    vec![term("head_rotz_deg", -1.0)],
                    false,
                ),
                measured("t1_x_m", "m", vec![term("t1_x_m", 1.0)], false),
            ],
        },
        window: Some(Window {
            start: 5.0,
            end: 25.0,
            step: 0.01,
        }),
    }
}

/// `lateral-pulse`: NBDL-style lateral sled impact (the multidirectional
/// paper's LAT series, 4-7 g, 250 ms): a `sin^2` acceleration pulse of
/// `peak_g` over `pulse_duration` from 20 ms, driving T1 towards the left
/// (-z, "right to left"); the head lags and bends to the right (right ear
/// down, `rotx` > 0). Output: head lateral bending relative to T1 and head
/// z relative to T1.
pub fn lateral_pulse(peak_g: f64, pulse_duration: f64) -> Scenario {
    Scenario {
        name: "lateral-pulse".into(),
        description: format!(
            "lateral sled pulse: sin^2 acceleration {peak_g} g over {pulse_duration} s from 20 ms, towards the left"
        ),
        motion: ThoraxMotion::fixed().with(
            "spine_tz",
            Signal::Sin2Pulse {
                amplitude: -peak_g * G,
                start: 0.02,
                duration: pulse_duration,
                quantity: Quantity::Acceleration,
            },
        ),
        duration: 0.25,
        output: OutputSpec {
            frame: Frame::T1,
            channels: vec![
                measured("head_lateral_rel_t1_deg", "deg", vec![term("head_rotx_rel_t1_deg", 1.0)], true),
                measured("head_z_rel_t1_m", "m", vec![term("head_z_rel_t1_m", 1.0)], true),
            ],
        },
        window: Some(Window {
            start: 0.0,
            end: 0.25,
            step: 0.001,
        }),
    }
}

/// `nbdl-frontal` from a run file with the default options (see
/// [`crate::nbdl`]).
pub fn nbdl_frontal_from_csv(path: &Path) -> Result<Scenario, ControlError> {
    crate::nbdl::scenario(&crate::nbdl::RunFile::load(path)?, &Default::default())
}

/// `nbdl-frontal` from a run file's text with the default options (see
/// [`crate::nbdl`]); `source` names it in errors.
pub fn nbdl_frontal_from_str(csv: &str, source: &str) -> Result<Scenario, ControlError> {
    crate::nbdl::from_text(csv, source, &Default::default())
}

/// `set` plus the head channels (for the plot) and every channel group the
/// scenario's measured channels read (`muscle_*`, `thorax_*`, `coord_*`,
/// `energy_*`, `marker_*`).
pub fn channels_for(sc: &Scenario, mut set: ChannelSet) -> ChannelSet {
    set.head = true;
    for t in sc.output.channels.iter().flat_map(|c| c.terms.iter()) {
        let c = t.channel.as_str();
        if c.starts_with("muscle_") {
            set.muscles = true;
        } else if c.starts_with("thorax_") {
            set.thorax = true;
        } else if c.starts_with("coord_") {
            set.all_coordinates = true;
        } else if c.starts_with("energy_") || c == "work_nonconservative_j" {
            set.energy = true;
        } else if c.starts_with("marker_") {
            set.markers = true;
        } else if c.starts_with("q_") || c.starts_with("qd_") {
            set.coordinates = true;
        }
    }
    set
}
