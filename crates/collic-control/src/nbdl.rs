//! NBDL frontal volunteer runs as experiment files: one CSV carries its own
//! input (T1 motion) and response (head motion), and becomes an
//! `nbdl-frontal` [`Scenario`] with the measured head channels as references.
//!
//! # File format
//!
//! The format of `shared/data/nbdl-{8g,12g,15g}-frontal/` (their READMEs
//! document the conventions and how they were established): a header of
//! column names that carry their unit, then one row per sample; `#` comment
//! lines and blank lines are skipped. A leading byte-order mark, CRLF line
//! ends and one pair of double quotes around a field (spreadsheet exports)
//! read as the plain file.
//!
//! | column (base name) | quantity | units accepted | needed |
//! |---|---|---|---|
//! | `time` | time from the start of the record, uniform steps | `s`, `ms` | yes |
//! | `t1_ax`, `t1_az` | T1 acceleration, inertial, sled X forward / Z up, gravity removed | `g`, `m_s2`, `mm_s2` | `t1_ax` |
//! | `t1_x`, `t1_z` | T1 displacement relative to the sled, sled axes | `m`, `cm`, `mm` | yes |
//! | `t1_roty` | T1 rotation relative to the sled, flexion positive | `deg`, `rad` | yes |
//! | `head_x_rel_t1`, `head_z_rel_t1` | head point minus T1 point, sled axes | `m`, `cm`, `mm` | yes, unless `head_x`/`head_z` are given (then `head_x - t1_x`, `head_z - t1_z`) |
//! | `head_roty` | head rotation relative to the sled, flexion positive | `deg`, `rad` | yes |
//! | `head_x`, `head_z` | head point relative to the sled | `m`, `cm`, `mm` | no |
//! | `head_ax`, `head_az` | head acceleration | `g`, `m_s2`, `mm_s2` | no |
//! | `head_alphay` | head angular acceleration | `rad_s2`, `deg_s2` | no |
//!
//! Other columns are allowed (and ignored) when their name ends in one of
//! those units. [`RunFile::parse`] is strict, and every error names the file,
//! the line and the column: a missing column, a column without a unit (or
//! with the wrong kind of unit), a value that is empty, not a number or NaN,
//! a row with too few or too many values, time that does not increase (or
//! steps that are not uniform: the filters need a uniform grid), and
//! trailing padding (rows after the motion whose values are all exactly 0,
//! the source's replacement for missing samples).
//!
//! # T1 as measured
//!
//! The model's T1 point follows the measured T1 trajectory in an inertial
//! frame ([`t1_motion`]):
//!
//! 1. every T1 channel is low-pass filtered with an SAE J211 CFC 60 filter
//!    (2-pole Butterworth run forwards and backwards: zero phase, 4 poles;
//!    [`cfc_filter`]): run 1635's T1 accelerometer carries spikes over 100 g,
//!    the displacement channels are clean but their second derivative is not;
//! 2. the sled acceleration is `a_sled = t1_ax - d2(t1_x)/dt2` (second
//!    central difference of the filtered displacement), integrated twice
//!    from rest (trapezoidal rule) to the sled displacement `X_sled`. The
//!    sled does not move vertically (`t1_az - d2(t1_z)/dt2` ~ 0 in every
//!    run, see the READMEs), so `t1_az` is not used;
//! 3. T1 in the inertial frame: `X = X_sled + t1_x`, `Z = t1_z`, rotation
//!    `phi = -t1_roty` (model `gndpitch`: rotation about the lateral axis,
//!    extension positive). No channel is integrated but the sled pulse, and
//!    only `t1_x` is differentiated (twice, once filtered);
//! 4. HYOID's thorax rotates about its own origin (`gndpitch` sits 0.36 m
//!    below C7-T1: a 20 deg rotation there moves T1 by 12.5 cm), so the
//!    translations are corrected to make the rotation act about the T1
//!    point `p` (thorax frame): `spine_tx = X + p_x - (R(phi) p)_x`,
//!    `spine_ty = Z + p_y - (R(phi) p)_y`. Gravity stays on (the
//!    simulator's default).
//!
//! # Initial inclination
//!
//! [`NbdlOptions::tilt`] (`tilt=DEG` in a spec) starts thorax, neck and
//! head inclined forward about the T1 point (the volunteer's seated
//! posture relative to the model's neutral one); [`estimate_tilt`] gives
//! it from the run's own head-T1 kinematics (`collic validate nbdl
//! --tilt auto`, the default there) and [`inclined_stim_init`] the
//! stimulation that holds the neutral neck in that posture. A spec or
//! upload without `tilt` (or with `tilt=auto`) built for the model it is
//! fitted on (`collic calibrate`, the service, campaigns) takes the
//! estimate as [`auto_tilt`] does; built without a model (`collic
//! simulate`, the `run=N` built-in parameter) it starts upright (0).
//!
//! # Named points
//!
//! The response channels compare the model's head point minus its T1 point
//! in ground (= sled) axes with `head_x_rel_t1`/`head_z_rel_t1`, and the
//! head rotation in space with `head_roty`, all relative to their initial
//! values. [`HeadPoint::Cg`] (default) is the head mass centre,
//! [`HeadPoint::Ao`] the head anatomical origin between the ear canals
//! (model marker `head_ao`); [`T1Point::Ao`] (default) is the T1 anatomical
//! origin, the anterior-superior corner of the T1 body (model marker
//! `t1_ao`), [`T1Point::Joint`] the model's C7-T1 joint centre. The marker
//! positions come from [`collic_model::variants`] (`HEAD_AO_IN_SKULL`,
//! `T1_AO_IN_THORAX`) and are added by the `impact` and `nbdl` variants.

use crate::error::ControlError;
use crate::scenario::{
    shared_dir, Frame, MeasuredChannel, OutputSpec, Reference, Scenario, Term, Window, G,
};
use collic_sim::{Quantity, Signal, ThoraxMotion};
use std::path::{Path, PathBuf};

/// Name of the scenario built from a run file.
pub const SCENARIO: &str = "nbdl-frontal";

/// End of the evaluation window and of the simulation (s): the 0-250 ms of
/// the classic NBDL analyses (and of the VCR/CCR paper).
pub const WINDOW_END_S: f64 = 0.25;

/// Cut-off class of the T1 filters (SAE J211 CFC 60, -3 dB at 100 Hz).
pub const T1_FILTER_CFC: f64 = 60.0;

/// Sampling step of the evaluation window (s).
pub const WINDOW_STEP_S: f64 = 1e-3;

/// The NBDL sets of `$COLLIC_SHARED/data` (`nbdl-<set>-frontal/`).
pub const SETS: [&str; 3] = ["8g", "12g", "15g"];

/// Which physical quantity a column holds (and so which units it accepts).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Kind {
    Time,
    Length,
    Angle,
    Acceleration,
    AngularAcceleration,
}

impl Kind {
    /// Accepted unit suffixes with their factor to SI (s, m, rad, m/s^2, rad/s^2).
    fn units(self) -> &'static [(&'static str, f64)] {
        match self {
            Kind::Time => &[("s", 1.0), ("ms", 1e-3)],
            Kind::Length => &[("mm", 1e-3), ("cm", 1e-2), ("m", 1.0)],
            Kind::Angle => &[("deg", std::f64::consts::PI / 180.0), ("rad", 1.0)],
            Kind::Acceleration => &[("g", G), ("m_s2", 1.0), ("mm_s2", 1e-3)],
            Kind::AngularAcceleration => {
                &[("rad_s2", 1.0), ("deg_s2", std::f64::consts::PI / 180.0)]
            }
        }
    }
}

/// The columns of the format: base name, kind, needed.
const COLUMNS: [(&str, Kind, bool); 14] = [
    ("time", Kind::Time, true),
    ("t1_ax", Kind::Acceleration, true),
    ("t1_az", Kind::Acceleration, false),
    ("t1_x", Kind::Length, true),
    ("t1_z", Kind::Length, true),
    ("t1_roty", Kind::Angle, true),
    ("head_ax", Kind::Acceleration, false),
    ("head_az", Kind::Acceleration, false),
    ("head_alphay", Kind::AngularAcceleration, false),
    ("head_x", Kind::Length, false),
    ("head_z", Kind::Length, false),
    ("head_x_rel_t1", Kind::Length, true),
    ("head_z_rel_t1", Kind::Length, true),
    ("head_roty", Kind::Angle, true),
];

/// Columns a file may leave out when it gives the two they derive from:
/// (derived, head point relative to the sled, T1 relative to the sled),
/// `derived = head - T1` (all three in sled axes).
const DERIVED: [(&str, &str, &str); 2] = [
    ("head_x_rel_t1", "head_x", "t1_x"),
    ("head_z_rel_t1", "head_z", "t1_z"),
];

/// Every unit suffix any column may carry, longest first (so `_mm_s2` is
/// not read as `_s2` nor `_mm` as `_m`).
fn all_suffixes() -> Vec<&'static str> {
    let mut v: Vec<&'static str> = [
        Kind::Time,
        Kind::Length,
        Kind::Angle,
        Kind::Acceleration,
        Kind::AngularAcceleration,
    ]
    .iter()
    .flat_map(|k| k.units().iter().map(|(u, _)| *u))
    .collect();
    v.sort_by_key(|u| std::cmp::Reverse(u.len()));
    v.dedup();
    v
}

/// Split `name` into (base, unit) at the longest known unit suffix.
fn split_unit(name: &str) -> Option<(&str, &str)> {
    all_suffixes().into_iter().find_map(|u| {
        let base = name.strip_suffix(u)?.strip_suffix('_')?;
        (!base.is_empty()).then_some((base, u))
    })
}

/// The header and data lines of a run file's text, numbered from 1 and
/// trimmed: without a leading byte-order mark (spreadsheet exports write
/// one; it is not part of the first column's name), `#` comment lines and
/// blank lines.
fn content_lines(text: &str) -> impl Iterator<Item = (usize, &str)> {
    text.strip_prefix('\u{feff}')
        .unwrap_or(text)
        .lines()
        .enumerate()
        .map(|(i, l)| (i + 1, l.trim()))
        .filter(|(_, l)| !l.is_empty() && !l.starts_with('#'))
}

/// Whether a CSV text's header is a run file's (this module's format):
/// `t1_ax`, `head_roty` and head minus T1 (`head_x_rel_t1`, or `head_x` to
/// derive it from) in any of their units, after the byte-order mark,
/// comment and blank lines the parser skips. It looks at the header only;
/// [`RunFile::parse`] checks the rest.
pub fn is_run_header(text: &str) -> bool {
    let Some((_, header)) = content_lines(text).next() else {
        return false;
    };
    let bases: Vec<&str> = header
        .split(',')
        .filter_map(|n| split_unit(field(n)).map(|(b, _)| b))
        .collect();
    let has = |b: &str| bases.contains(&b);
    has("t1_ax") && has("head_roty") && (has("head_x_rel_t1") || has("head_x"))
}

/// A run file that does not parse: where (file, line, column) and why.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct RunFileError {
    /// The file (path or upload name).
    pub source: String,
    /// 1-based line number, when the problem is on one line.
    pub line: Option<usize>,
    /// Column name, when the problem is in one column.
    pub column: Option<String>,
    /// What is wrong.
    pub message: String,
}

impl RunFileError {
    /// `FILE, line L, column `C``: the place the error names.
    pub fn place(&self) -> String {
        let mut s = self.source.clone();
        if let Some(l) = self.line {
            s += &format!(", line {l}");
        }
        if let Some(c) = &self.column {
            s += &format!(", column `{c}`");
        }
        s
    }
}

impl std::fmt::Display for RunFileError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{}: {}", self.place(), self.message)
    }
}

impl std::error::Error for RunFileError {}

impl From<RunFileError> for ControlError {
    fn from(e: RunFileError) -> Self {
        ControlError::input(e.place(), e.message)
    }
}

/// One parsed run file: uniform time grid and every known column in SI
/// units (s, m, rad, m/s^2, rad/s^2).
#[derive(Debug, Clone, PartialEq)]
pub struct RunFile {
    /// Where it came from (file path or upload name), for messages.
    pub source: String,
    /// Sample times (s), strictly increasing, uniform.
    pub t: Vec<f64>,
    /// Columns by base name (`t1_x`, `head_roty`, ...), SI units.
    pub columns: Vec<(String, Vec<f64>)>,
}

impl RunFile {
    /// Read and parse a run file (see the module documentation).
    pub fn load(path: &Path) -> Result<RunFile, ControlError> {
        let text = std::fs::read_to_string(path).map_err(|e| {
            ControlError::input(path.display().to_string(), format!("cannot read: {e}"))
        })?;
        Ok(RunFile::parse(&text, &path.display().to_string())?)
    }

    /// Parse a run file's text; `source` names it in errors.
    pub fn parse(text: &str, source: &str) -> Result<RunFile, RunFileError> {
        let err = |line: Option<usize>, col: Option<&str>, message: String| RunFileError {
            source: source.to_string(),
            line,
            column: col.map(str::to_string),
            message,
        };
        let mut lines = content_lines(text);
        let (hline, header) = lines
            .next()
            .ok_or_else(|| err(None, None, "empty file: no header line".into()))?;
        let names: Vec<&str> = header.split(',').map(field).collect();
        // (column index, base name, factor to SI) of every column.
        let mut cols: Vec<(usize, String, f64)> = vec![];
        for (i, name) in names.iter().enumerate() {
            if name.is_empty() {
                return Err(err(
                    Some(hline),
                    None,
                    format!("column {} has an empty name", i + 1),
                ));
            }
            let Some((base, unit)) = split_unit(name) else {
                let hint = COLUMNS
                    .iter()
                    .find(|(b, _, _)| b == name)
                    .map(|(b, k, _)| {
                        let us: Vec<String> =
                            k.units().iter().map(|(u, _)| format!("{b}_{u}")).collect();
                        format!(" (expected {})", us.join(", "))
                    })
                    .unwrap_or_default();
                return Err(err(
                    Some(hline),
                    Some(name),
                    format!("no unit in the column name{hint}"),
                ));
            };
            let known = COLUMNS.iter().find(|(b, _, _)| *b == base);
            let factor = match known {
                Some((_, kind, _)) => kind
                    .units()
                    .iter()
                    .find(|(u, _)| *u == unit)
                    .map(|(_, f)| *f)
                    .ok_or_else(|| {
                        let us: Vec<&str> = kind.units().iter().map(|(u, _)| *u).collect();
                        err(
                            Some(hline),
                            Some(name),
                            format!(
                                "unit `{unit}` is not a unit of `{base}` (expected {})",
                                us.join(", ")
                            ),
                        )
                    })?,
                None => 1.0,
            };
            if known.is_some() {
                if cols.iter().any(|(_, b, _)| b == base) {
                    return Err(err(
                        Some(hline),
                        Some(name),
                        format!("`{base}` is given twice"),
                    ));
                }
                cols.push((i, base.to_string(), factor));
            }
        }
        let has = |base: &str| cols.iter().any(|(_, b, _)| b == base);
        for (base, kind, needed) in COLUMNS {
            // Head minus T1 can be derived from head and T1 relative to the
            // sled (both in sled axes): `head_x_rel_t1 = head_x - t1_x`.
            let derivable = DERIVED
                .iter()
                .any(|(d, h, t)| *d == base && has(h) && has(t));
            if needed && !has(base) && !derivable {
                let us: Vec<String> = kind
                    .units()
                    .iter()
                    .map(|(u, _)| format!("{base}_{u}"))
                    .collect();
                return Err(err(
                    Some(hline),
                    Some(base),
                    format!("missing from the header (give one of {})", us.join(", ")),
                ));
            }
        }
        let time_col = cols
            .iter()
            .position(|(_, b, _)| b == "time")
            .ok_or_else(|| err(None, None, "no time column".into()))?;
        let mut data: Vec<Vec<f64>> = vec![vec![]; cols.len()];
        let mut line_of: Vec<usize> = vec![];
        for (ln, line) in lines {
            let vals: Vec<&str> = line.split(',').map(field).collect();
            if vals.len() < names.len() {
                return Err(err(
                    Some(ln),
                    Some(names[vals.len()]),
                    format!(
                        "missing value ({} values for {} columns)",
                        vals.len(),
                        names.len()
                    ),
                ));
            }
            if vals.len() > names.len() {
                return Err(err(
                    Some(ln),
                    None,
                    format!(
                        "{} values for {} columns: trailing values after column `{}`",
                        vals.len(),
                        names.len(),
                        names[names.len() - 1]
                    ),
                ));
            }
            for (i, v) in vals.iter().enumerate() {
                let x = parse_value(v).map_err(|m| err(Some(ln), Some(names[i]), m))?;
                if let Some(k) = cols.iter().position(|(c, _, _)| *c == i) {
                    data[k].push(x * cols[k].2);
                }
            }
            line_of.push(ln);
        }
        let t = std::mem::take(&mut data[time_col]);
        let tname = names[cols[time_col].0];
        if t.len() < 3 {
            return Err(err(
                None,
                Some(tname),
                format!("need at least 3 rows, found {}", t.len()),
            ));
        }
        for i in 1..t.len() {
            if t[i] <= t[i - 1] {
                return Err(err(
                    Some(line_of[i]),
                    Some(tname),
                    format!(
                        "time must increase strictly ({} s after {} s)",
                        t[i],
                        t[i - 1]
                    ),
                ));
            }
        }
        let dt = t[1] - t[0];
        for i in 2..t.len() {
            let step = t[i] - t[i - 1];
            if (step - dt).abs() > 1e-3 * dt + 1e-9 {
                return Err(err(Some(line_of[i]), Some(tname), format!(
                        "time step {step} s differs from the first step {dt} s: the T1 filters need uniform sampling"
                    ),
                ));
            }
        }
        // Trailing padding: every non-time value exactly 0 from some row to
        // the end, after rows that moved.
        let row_zero = |r: usize| {
            data.iter()
                .enumerate()
                .filter(|(k, _)| *k != time_col)
                .all(|(_, c)| c[r] == 0.0)
        };
        let n = t.len();
        let mut first_pad = n;
        while first_pad > 0 && row_zero(first_pad - 1) {
            first_pad -= 1;
        }
        if first_pad < n && first_pad > 0 {
            return Err(err(
                Some(line_of[first_pad]),
                None,
                format!(
                    "trailing padding: every value is exactly 0 on lines {}-{} after the motion \
                     (the source's replacement for missing samples); cut the file at line {}",
                    line_of[first_pad],
                    line_of[n - 1],
                    line_of[first_pad - 1]
                ),
            ));
        }
        if first_pad == 0 {
            return Err(err(
                None,
                None,
                "every value is 0: the file holds no motion".into(),
            ));
        }
        let mut columns: Vec<(String, Vec<f64>)> = cols
            .iter()
            .zip(data)
            .filter(|((_, b, _), _)| b != "time")
            .map(|((_, b, _), d)| (b.clone(), d))
            .collect();
        for (d, h, t1) in DERIVED {
            let col = |b: &str| columns.iter().find(|(c, _)| c == b).map(|(_, v)| v);
            if col(d).is_none() {
                if let (Some(h), Some(t1)) = (col(h), col(t1)) {
                    let v = h.iter().zip(t1).map(|(h, t)| h - t).collect();
                    columns.push((d.to_string(), v));
                }
            }
        }
        Ok(RunFile {
            source: source.to_string(),
            t,
            columns,
        })
    }

    /// A column by base name (SI units).
    pub fn column(&self, base: &str) -> Option<&[f64]> {
        self.columns
            .iter()
            .find(|(b, _)| b == base)
            .map(|(_, v)| v.as_slice())
    }

    /// A needed column (the parser checked it is there).
    pub fn need(&self, base: &str) -> Result<&[f64], ControlError> {
        self.column(base).ok_or_else(|| {
            ControlError::input(format!("{}: column `{base}`", self.source), "missing")
        })
    }

    /// The sampling step (s).
    pub fn dt(&self) -> f64 {
        (self.t[self.t.len() - 1] - self.t[0]) / (self.t.len() - 1) as f64
    }

    /// The run number in the file name (`..._run1635.csv` -> 1635), if any.
    pub fn run_number(&self) -> Option<u32> {
        run_number(Path::new(&self.source))
    }
}

/// One comma-separated field: surrounding blanks and one pair of double
/// quotes removed (`"time_s"` is `time_s`; no field of the format holds a
/// comma, so quoting never has to protect one).
fn field(f: &str) -> &str {
    let f = f.trim();
    f.strip_prefix('"')
        .and_then(|g| g.strip_suffix('"'))
        .map_or(f, str::trim)
}

fn parse_value(v: &str) -> Result<f64, String> {
    if v.is_empty() {
        return Err("empty value".into());
    }
    let x: f64 = v.parse().map_err(|_| format!("`{v}` is not a number"))?;
    if x.is_nan() {
        return Err(
            "NaN is not a measurement (the source's missing samples: cut or fill them)".into(),
        );
    }
    if !x.is_finite() {
        return Err(format!("{v} is not a finite number"));
    }
    Ok(x)
}

/// The run number in a file name `...run<digits>.csv`.
pub fn run_number(path: &Path) -> Option<u32> {
    let stem = path.file_stem()?.to_str()?;
    let i = stem.rfind("run")?;
    stem[i + 3..].parse().ok()
}

/// Zero-phase low-pass filter of SAE J211-1 (Appendix C) for channel
/// frequency class `cfc` (CFC 60: flat to 60 Hz, -3 dB near 100 Hz): a
/// 2-pole Butterworth run forwards, then backwards (4 poles, no phase
/// shift). `dt` is the sampling step (s). Both
/// ends are extended by a point reflection about the end value (as
/// `scipy.signal.filtfilt` does), so a signal starting at rest stays at
/// rest and a ramp passes unchanged.
pub fn cfc_filter(x: &[f64], dt: f64, cfc: f64) -> Vec<f64> {
    let n = x.len();
    if n < 3 {
        return x.to_vec();
    }
    let wd = 2.0 * std::f64::consts::PI * cfc * 2.0775;
    let wa = (wd * dt / 2.0).tan();
    let s2 = std::f64::consts::SQRT_2;
    let den = 1.0 + s2 * wa + wa * wa;
    let a0 = wa * wa / den;
    let (a1, a2) = (2.0 * a0, a0);
    let b1 = -2.0 * (wa * wa - 1.0) / den;
    let b2 = (-1.0 + s2 * wa - wa * wa) / den;
    // Extension: about 3 time constants of the corner, at most n - 1 samples.
    let pad = ((3.0 / (cfc * dt)).ceil() as usize).clamp(1, n - 1);
    let mut y = Vec::with_capacity(n + 2 * pad);
    for k in (1..=pad).rev() {
        y.push(2.0 * x[0] - x[k]);
    }
    y.extend_from_slice(x);
    for k in 1..=pad {
        y.push(2.0 * x[n - 1] - x[n - 1 - k]);
    }
    let pass = |v: &mut Vec<f64>| {
        let (mut x1, mut x2) = (v[0], v[0]);
        let (mut y1, mut y2) = (v[0], v[0]);
        for s in v.iter_mut() {
            let x0 = *s;
            let y0 = a0 * x0 + a1 * x1 + a2 * x2 + b1 * y1 + b2 * y2;
            x2 = x1;
            x1 = x0;
            y2 = y1;
            y1 = y0;
            *s = y0;
        }
    };
    pass(&mut y);
    y.reverse();
    pass(&mut y);
    y.reverse();
    y[pad..pad + n].to_vec()
}

/// Second derivative by central differences (the end values repeat their
/// neighbours').
fn second_derivative(x: &[f64], dt: f64) -> Vec<f64> {
    let n = x.len();
    let mut d = vec![0.0; n];
    for i in 1..n - 1 {
        d[i] = (x[i + 1] - 2.0 * x[i] + x[i - 1]) / (dt * dt);
    }
    if n >= 3 {
        d[0] = d[1];
        d[n - 1] = d[n - 2];
    }
    d
}

/// Integrate from 0 with the trapezoidal rule.
fn integrate(x: &[f64], dt: f64) -> Vec<f64> {
    let mut out = Vec::with_capacity(x.len());
    let mut acc = 0.0;
    out.push(0.0);
    for w in x.windows(2) {
        acc += 0.5 * (w[0] + w[1]) * dt;
        out.push(acc);
    }
    out
}

/// The model point that stands for the measured head point.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum HeadPoint {
    /// Head centre of gravity (the classic NBDL analyses' point).
    #[default]
    Cg,
    /// Head anatomical origin, midway between the ear canals (marker `head_ao`).
    Ao,
}

/// The model point that stands for the measured T1 point.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum T1Point {
    /// T1 anatomical origin, anterior-superior corner of the T1 body (marker `t1_ao`).
    #[default]
    Ao,
    /// The model's C7-T1 joint centre.
    Joint,
}

impl HeadPoint {
    /// Parse `cg` or `ao`.
    pub fn parse(s: &str) -> Result<HeadPoint, ControlError> {
        match s {
            "cg" => Ok(HeadPoint::Cg),
            "ao" => Ok(HeadPoint::Ao),
            _ => Err(ControlError::input(
                "nbdl-frontal: head",
                format!(
                    "`{s}`: expected cg (head centre of gravity) or ao (between the ear canals)"
                ),
            )),
        }
    }
    /// `cg` or `ao`.
    pub fn name(self) -> &'static str {
        match self {
            HeadPoint::Cg => "cg",
            HeadPoint::Ao => "ao",
        }
    }
    /// Simulator channels of the point's ground x and y (m).
    fn channels(self) -> [&'static str; 2] {
        match self {
            HeadPoint::Cg => ["head_x_m", "head_y_m"],
            HeadPoint::Ao => ["marker_head_ao_x_m", "marker_head_ao_y_m"],
        }
    }
}

impl T1Point {
    /// Parse `ao` or `joint`.
    pub fn parse(s: &str) -> Result<T1Point, ControlError> {
        match s {
            "ao" => Ok(T1Point::Ao),
            "joint" => Ok(T1Point::Joint),
            _ => Err(ControlError::input(
                "nbdl-frontal: t1",
                format!("`{s}`: expected ao (T1 anatomical origin) or joint (C7-T1 joint centre)"),
            )),
        }
    }
    /// `ao` or `joint`.
    pub fn name(self) -> &'static str {
        match self {
            T1Point::Ao => "ao",
            T1Point::Joint => "joint",
        }
    }
    /// Simulator channels of the point's ground x and y (m).
    fn channels(self) -> [&'static str; 2] {
        match self {
            T1Point::Ao => ["marker_t1_ao_x_m", "marker_t1_ao_y_m"],
            T1Point::Joint => ["t1_x_m", "t1_y_m"],
        }
    }
    /// The point in the thorax frame of HYOID 1.2 (m): the rotation centre
    /// of the prescribed T1 motion.
    pub fn in_thorax(self) -> [f64; 3] {
        match self {
            T1Point::Ao => collic_model::variants::T1_AO_IN_THORAX,
            T1Point::Joint => collic_model::variants::C7_T1_JOINT_IN_THORAX,
        }
    }
}

/// How a run file becomes a scenario.
#[derive(Debug, Clone, PartialEq)]
pub struct NbdlOptions {
    /// Model head point compared with the measured head point.
    pub head: HeadPoint,
    /// Model T1 point compared with (and driven along) the measured T1 point.
    pub t1: T1Point,
    /// Simulated time and end of the evaluation window (s); at most the record's.
    pub duration: f64,
    /// Initial forward inclination of the thorax, neck and head about the
    /// T1 point (rad, flexion positive): the subject's seated posture
    /// relative to the model's neutral one (see [`estimate_tilt`]).
    pub tilt: f64,
}

impl Default for NbdlOptions {
    fn default() -> Self {
        Self {
            head: HeadPoint::Cg,
            t1: T1Point::Ao,
            duration: WINDOW_END_S,
            tilt: 0.0,
        }
    }
}

/// The T1 motion of a run in the inertial frame, as thorax coordinates
/// (see the module documentation), with the derived sled acceleration
/// (m/s^2) for reports.
#[derive(Debug, Clone, PartialEq)]
pub struct T1Motion {
    /// Prescribed thorax coordinates (`gndpitch`, `spine_tx`, `spine_ty`).
    pub motion: ThoraxMotion,
    /// Sled acceleration along sled X (m/s^2), one value per sample.
    pub sled_ax: Vec<f64>,
    /// Sled displacement along sled X (m), from rest.
    pub sled_x: Vec<f64>,
}

/// Derive the prescribed thorax motion of a run (module documentation,
/// "T1 as measured"); `centre` is the T1 point in the thorax frame (m),
/// `tilt` a constant forward inclination about it (rad, flexion +).
pub fn t1_motion(run: &RunFile, centre: [f64; 3], tilt: f64) -> Result<T1Motion, ControlError> {
    let dt = run.dt();
    let f = |x: &[f64]| cfc_filter(x, dt, T1_FILTER_CFC);
    let x = f(run.need("t1_x")?);
    let z = f(run.need("t1_z")?);
    let rot = f(run.need("t1_roty")?);
    let ax = f(run.need("t1_ax")?);
    let d2x = second_derivative(&x, dt);
    let sled_ax: Vec<f64> = ax.iter().zip(&d2x).map(|(a, d)| a - d).collect();
    let sled_x = integrate(&integrate(&sled_ax, dt), dt);
    let (px, py) = (centre[0], centre[1]);
    let n = run.t.len();
    let (mut tx, mut ty, mut phi) = (vec![0.0; n], vec![0.0; n], vec![0.0; n]);
    for i in 0..n {
        let p = -rot[i] - tilt;
        let (s, c) = p.sin_cos();
        phi[i] = p;
        tx[i] = sled_x[i] + x[i] + px - (px * c - py * s);
        ty[i] = z[i] + py - (px * s + py * c);
    }
    let t = run.t.clone();
    let sig = |name: &str, v: Vec<f64>| {
        Signal::samples(name, t.clone(), v, Quantity::Displacement, [0.0, 0.0])
    };
    let motion = ThoraxMotion::fixed()
        .with("gndpitch", sig("gndpitch", phi)?)
        .with("spine_tx", sig("spine_tx", tx)?)
        .with("spine_ty", sig("spine_ty", ty)?);
    Ok(T1Motion {
        motion,
        sled_ax,
        sled_x,
    })
}

fn channel(
    name: &str,
    unit: &str,
    terms: Vec<(&str, f64)>,
    t: &[f64],
    v: Vec<f64>,
) -> MeasuredChannel {
    MeasuredChannel {
        name: name.into(),
        unit: unit.into(),
        terms: terms
            .into_iter()
            .map(|(c, s)| Term {
                channel: c.into(),
                scale: s,
            })
            .collect(),
        relative_to_initial: true,
        reference: Some(Reference { t: t.to_vec(), v }),
    }
}

/// The measured channels of an NBDL scenario (in this order).
pub const CHANNELS: [&str; 3] = ["head_roty_deg", "head_x_rel_t1_mm", "head_z_rel_t1_mm"];

/// Build the `nbdl-frontal` scenario of a parsed run.
pub fn scenario(run: &RunFile, opts: &NbdlOptions) -> Result<Scenario, ControlError> {
    let end = run.t[run.t.len() - 1];
    if !(opts.duration.is_finite() && opts.duration > 0.0) {
        return Err(ControlError::input(
            "nbdl-frontal: duration",
            format!(
                "must be a positive number of seconds, found {}",
                opts.duration
            ),
        ));
    }
    if run.t[0].abs() > 1e-9 {
        // Also a negative start (pre-trigger samples): every window of the
        // format (fit 0-250 ms, inclination 0-150 ms) counts from the
        // record's first sample, at rest.
        return Err(ControlError::input(
            format!("{}: time", run.source),
            format!(
                "the record must start at 0 s (the sled at rest), found {} s{}",
                run.t[0],
                if run.t[0] < 0.0 {
                    ": time counts from the record's first sample; shift the column so it starts at 0"
                } else {
                    ""
                }
            ),
        ));
    }
    let duration = opts.duration.min(end);
    if !(opts.tilt.is_finite() && opts.tilt.abs() <= 0.8) {
        return Err(ControlError::input(
            "nbdl-frontal: tilt",
            format!("{} deg is outside -45..45 deg", opts.tilt.to_degrees()),
        ));
    }
    let t1 = t1_motion(run, opts.t1.in_thorax(), opts.tilt)?;
    let deg = 180.0 / std::f64::consts::PI;
    let mm = |v: &[f64]| v.iter().map(|x| x * 1000.0).collect::<Vec<_>>();
    let [hx, hy] = opts.head.channels();
    let [tx, ty] = opts.t1.channels();
    let channels = vec![
        channel(
            CHANNELS[0],
            "deg",
            vec![("head_rotz_deg", -1.0)],
            &run.t,
            run.need("head_roty")?.iter().map(|x| x * deg).collect(),
        ),
        channel(
            CHANNELS[1],
            "mm",
            vec![(hx, 1000.0), (tx, -1000.0)],
            &run.t,
            mm(run.need("head_x_rel_t1")?),
        ),
        channel(
            CHANNELS[2],
            "mm",
            vec![(hy, 1000.0), (ty, -1000.0)],
            &run.t,
            mm(run.need("head_z_rel_t1")?),
        ),
    ];
    let peak = t1
        .sled_ax
        .iter()
        .cloned()
        .fold(0.0f64, |a, b| a.max(b.abs()))
        / G;
    let mut s = Scenario {
        name: SCENARIO.into(),
        description: format!(
            "NBDL frontal volunteer run `{}` (sled peak {peak:.1} g): T1 as measured in the inertial frame \
             (sled = t1_ax - d2(t1_x)/dt2, CFC {T1_FILTER_CFC} filtered; T1 x, z and rotation about the T1 point), \
             gravity on; initial inclination {:.1} deg; head point {} minus T1 point {} in sled axes, head rotation; 0-{duration} s",
            run.source,
            opts.tilt.to_degrees(),
            opts.head.name(),
            opts.t1.name()
        ),
        motion: t1.motion,
        duration,
        output: OutputSpec {
            frame: Frame::Ground,
            channels,
        },
        window: Some(Window {
            start: 0.0,
            end: duration,
            step: WINDOW_STEP_S,
        }),
    };
    s.prepare()?;
    Ok(s)
}

/// `$COLLIC_SHARED/data/nbdl-<set>-frontal`.
pub fn set_dir(set: &str) -> PathBuf {
    shared_dir()
        .join("data")
        .join(format!("nbdl-{set}-frontal"))
}

/// Every run file (`*.csv`) of a folder, sorted by name.
pub fn run_files(dir: &Path) -> Result<Vec<PathBuf>, ControlError> {
    let rd = std::fs::read_dir(dir).map_err(|e| {
        ControlError::input(
            dir.display().to_string(),
            format!("cannot read the folder: {e}"),
        )
    })?;
    let mut v: Vec<PathBuf> = rd
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| {
            p.is_file()
                && p.extension()
                    .and_then(|e| e.to_str())
                    .is_some_and(|e| e.eq_ignore_ascii_case("csv"))
        })
        .collect();
    v.sort();
    Ok(v)
}

/// The file of run `run` in set `set` (or in any of [`SETS`] when `None`).
pub fn run_path(set: Option<&str>, run: u32) -> Result<PathBuf, ControlError> {
    let sets: Vec<&str> = match set {
        Some(s) => vec![s],
        None => SETS.to_vec(),
    };
    let mut seen = vec![];
    for s in &sets {
        let dir = set_dir(s);
        let Ok(files) = run_files(&dir) else {
            continue;
        };
        if let Some(p) = files.iter().find(|p| run_number(p) == Some(run)) {
            return Ok(p.clone());
        }
        let runs: Vec<String> = files
            .iter()
            .filter_map(|p| run_number(p))
            .map(|r| r.to_string())
            .collect();
        seen.push(format!(
            "{} ({})",
            dir.display(),
            if runs.is_empty() {
                "no runs".into()
            } else {
                runs.join(", ")
            }
        ));
    }
    if seen.is_empty() {
        return Err(ControlError::input(
            "nbdl-frontal: set",
            format!(
                "no NBDL folder found ({}): set $COLLIC_SHARED to the shared folder",
                sets.iter()
                    .map(|s| set_dir(s).display().to_string())
                    .collect::<Vec<_>>()
                    .join(", ")
            ),
        ));
    }
    Err(ControlError::input(
        "nbdl-frontal: run",
        format!("run {run} is not in {}", seen.join("; ")),
    ))
}

/// The scenario for a spec's parameters (the part after `nbdl-frontal:`):
/// `set=8g|12g|15g,run=N`, `run=N` (any set), or `file=PATH`, each with
/// optional `head=cg|ao`, `t1=ao|joint`, `duration=S` and `tilt=DEG|auto`.
/// An empty spec is the first run of the 15 g set.
///
/// `model` is the model the scenario will be fitted on, when the caller
/// knows it: then a spec without `tilt` (or with `tilt=auto`) starts at the
/// run's estimated inclination ([`auto_tilt`], the run file's folder for
/// the fallback), as `collic validate nbdl` does; without it a spec without
/// `tilt` starts at the model's neutral posture (0) and `tilt=auto` is an
/// error.
pub fn from_spec(
    params: &str,
    model: Option<&collic_sim::SimModel>,
) -> Result<Scenario, ControlError> {
    let mut set = None;
    let mut run = None;
    let mut file = None;
    let mut opts = NbdlOptions::default();
    let mut tilt = TiltSpec::Absent;
    for kv in params.split(',').map(str::trim).filter(|s| !s.is_empty()) {
        let (k, v) = kv.split_once('=').ok_or_else(|| {
            ControlError::input(format!("nbdl-frontal: `{kv}`"), "expected name=value")
        })?;
        let (k, v) = (k.trim(), v.trim());
        match k {
            "set" => {
                if v.is_empty() || !v.chars().all(|c| c.is_ascii_alphanumeric() || c == '.') {
                    return Err(ControlError::input(
                        "nbdl-frontal: set",
                        format!("`{v}` is not a set name (8g, 12g, 15g, or the <set> of a data/nbdl-<set>-frontal folder)"),
                    ));
                }
                set = Some(v.to_string());
            }
            "run" => {
                let r: f64 = v.parse().map_err(|_| {
                    ControlError::input("nbdl-frontal: run", format!("`{v}` is not a run number"))
                })?;
                if !(r.fract() == 0.0 && r >= 0.0 && r <= u32::MAX as f64) {
                    return Err(ControlError::input(
                        "nbdl-frontal: run",
                        format!("`{v}` is not a run number"),
                    ));
                }
                run = Some(r as u32);
            }
            "file" => file = Some(PathBuf::from(v)),
            "head" => opts.head = HeadPoint::parse(v)?,
            "t1" => opts.t1 = T1Point::parse(v)?,
            "duration" => {
                opts.duration = v.parse().map_err(|_| {
                    ControlError::input("nbdl-frontal: duration", format!("`{v}` is not a number"))
                })?
            }
            "tilt" => {
                tilt =
                    TiltSpec::parse(v).map_err(|m| ControlError::input("nbdl-frontal: tilt", m))?
            }
            _ => {
                return Err(ControlError::UnknownParam {
                    owner: SCENARIO.into(),
                    name: k.into(),
                    expected: "set, run, file, head, t1, duration, tilt".into(),
                })
            }
        }
    }
    let path = match (file, run) {
        (Some(_), Some(_)) => {
            return Err(ControlError::input(
                "nbdl-frontal",
                "give file=PATH or run=N (with set=...), not both",
            ))
        }
        (Some(f), None) => {
            if set.is_some() {
                return Err(ControlError::input(
                    "nbdl-frontal",
                    "set= goes with run=N, not with file=",
                ));
            }
            f
        }
        (None, Some(r)) => run_path(set.as_deref(), r)?,
        (None, None) => {
            let dir = set_dir(set.as_deref().unwrap_or("15g"));
            run_files(&dir)?.into_iter().next().ok_or_else(|| {
                ControlError::input(
                    dir.display().to_string(),
                    "no run file (*.csv) in the folder",
                )
            })?
        }
    };
    build(&path, opts, tilt, model)
}

/// The `nbdl-frontal` scenario of a run file with the default options,
/// fitted on `model` when given: then it starts at the run's estimated
/// inclination ([`auto_tilt`]), else upright (the `--scenario RUN.csv` form).
pub fn from_file(
    path: &Path,
    model: Option<&collic_sim::SimModel>,
) -> Result<Scenario, ControlError> {
    build(path, NbdlOptions::default(), TiltSpec::Absent, model)
}

fn build(
    path: &Path,
    mut opts: NbdlOptions,
    tilt: TiltSpec,
    model: Option<&collic_sim::SimModel>,
) -> Result<Scenario, ControlError> {
    let run = RunFile::load(path)?;
    // The folder of a bare file name is the working directory.
    let folder = path.parent().map(|p| {
        if p.as_os_str().is_empty() {
            Path::new(".")
        } else {
            p
        }
    });
    let how = tilt.apply(&mut opts, &run, model, folder)?;
    let mut sc = scenario(&run, &opts)?;
    sc.description += &how;
    Ok(sc)
}

/// A spec's `tilt`: absent, `auto`, or degrees.
#[derive(Debug, Clone, Copy, PartialEq)]
enum TiltSpec {
    Absent,
    Auto,
    Deg(f64),
}

impl TiltSpec {
    fn parse(v: &str) -> Result<TiltSpec, String> {
        if v == "auto" {
            return Ok(TiltSpec::Auto);
        }
        v.parse::<f64>()
            .ok()
            .filter(|x| x.is_finite())
            .map(TiltSpec::Deg)
            .ok_or_else(|| format!("`{v}` is neither a number of degrees nor `auto`"))
    }

    /// Set `opts.tilt` for `run`; returns what the scenario's description
    /// adds about where the inclination came from.
    fn apply(
        self,
        opts: &mut NbdlOptions,
        run: &RunFile,
        model: Option<&collic_sim::SimModel>,
        folder: Option<&Path>,
    ) -> Result<String, ControlError> {
        let model = match (self, model) {
            (TiltSpec::Deg(d), _) => {
                opts.tilt = d.to_radians();
                return Ok(String::new());
            }
            (TiltSpec::Absent, None) => return Ok(String::new()),
            (TiltSpec::Auto, None) => {
                return Err(ControlError::input(
                    "nbdl-frontal: tilt",
                    "`auto` needs the model the run is fitted on (collic calibrate and the \
                     service give it); give a number of degrees here",
                ))
            }
            (_, Some(m)) => m,
        };
        let v0 = initial_vector(model, opts)?;
        let (t, pick) = auto_tilt(run, v0, folder)?;
        opts.tilt = t;
        Ok(format!(" (inclination {})", pick.describe()))
    }
}

/// Whether a run's head x and z displacements pass their accelerometer
/// check ([`accelerometer_check`]), so that [`estimate_tilt`], which reads
/// exactly those displacements, can use them.
pub fn displacements_trusted(checks: &[ChannelCheck]) -> bool {
    !checks
        .iter()
        .any(|c| c.inconsistent && c.channel != "head_roty_deg")
}

/// Median of a list (`None` when it is empty).
pub fn median(mut v: Vec<f64>) -> Option<f64> {
    v.sort_by(f64::total_cmp);
    let n = v.len();
    (n > 0).then(|| 0.5 * (v[(n - 1) / 2] + v[n / 2]))
}

/// A run's initial inclination as `collic validate nbdl --tilt auto` takes
/// it (rad, and where it comes from): its own [`estimate_tilt`], unless its
/// head x or z displacement fails its accelerometer check; then the median
/// estimate of the other run files of `folder` that pass theirs, or its
/// own estimate after all when there is no folder (an upload) or no such
/// run, said so.
pub fn auto_tilt(
    run: &RunFile,
    v0: [f64; 2],
    folder: Option<&Path>,
) -> Result<(f64, TiltPick), ControlError> {
    let own = estimate_tilt(run, v0)?;
    let trusted = displacements_trusted(&accelerometer_check(run));
    let me = Path::new(&run.source);
    let others: Vec<f64> = match folder {
        Some(f) if !trusted => run_files(f)?
            .iter()
            .filter(|p| p.file_name() != me.file_name())
            .filter_map(|p| RunFile::load(p).ok())
            .filter(|r| displacements_trusted(&accelerometer_check(r)))
            .filter_map(|r| estimate_tilt(&r, v0).ok())
            .collect(),
        _ => vec![],
    };
    Ok(pick_tilt(own, trusted, &others))
}

/// Which inclination [`pick_tilt`] took.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum TiltPick {
    /// The run's own estimate (its displacements pass their check).
    Estimate,
    /// The median estimate of the folder's other runs that pass theirs.
    FolderMedian,
    /// The run's own estimate although its displacements fail their check
    /// (no folder, or no other run passes).
    EstimateDespiteCheck,
}

impl TiltPick {
    /// Where the inclination came from, in words.
    pub fn describe(self) -> &'static str {
        match self {
            TiltPick::Estimate => "estimated from the run",
            TiltPick::FolderMedian => "the median estimate of the folder's other runs: a head displacement channel fails its accelerometer check",
            TiltPick::EstimateDespiteCheck => "its own estimate although a head displacement channel fails its accelerometer check",
        }
    }
}

/// The inclination rule of [`auto_tilt`] (and of `collic validate nbdl`,
/// which has its folder's estimates in memory): the run's `own` estimate
/// when its head displacements are `trusted`, else the median of `others`
/// (the estimates of the folder's other runs that pass their check), else
/// `own` after all.
pub fn pick_tilt(own: f64, trusted: bool, others: &[f64]) -> (f64, TiltPick) {
    if trusted {
        return (own, TiltPick::Estimate);
    }
    match median(others.to_vec()) {
        Some(m) => (m, TiltPick::FolderMedian),
        None => (own, TiltPick::EstimateDespiteCheck),
    }
}

/// Estimate a run's initial inclination from its own kinematics: the head
/// point of a subject whose neck flexes as one link keeps its distance from
/// T1 over the first 150 ms (to about 2 mm in most public runs), so the
/// inclination `alpha` that rotates the model's initial head-minus-T1
/// vector `v0` (m, sled axes x forward, z up) such that
/// `|R(-alpha) v0 + d(t)|` stays closest to `|v0|` (least squares over
/// 0-150 ms, `d` the measured head minus T1 relative to its start) is the
/// subject's forward inclination relative to the model. Searched over
/// -30..45 deg by golden section (the cost is smooth and unimodal there in
/// every public run).
pub fn estimate_tilt(run: &RunFile, v0: [f64; 2]) -> Result<f64, ControlError> {
    let end = run.t.last().copied().unwrap_or(0.0);
    if end < TILT_WINDOW_S - 1e-9 {
        return Err(ControlError::input(
            format!("{}: time", run.source),
            format!(
                "the record ends at {end} s, before the end of the {} ms over which the \
                 subject's initial inclination is estimated: give the inclination (tilt=DEG \
                 in a scenario spec, --tilt DEG for validate nbdl)",
                TILT_WINDOW_S * 1e3
            ),
        ));
    }
    let dx = run.need("head_x_rel_t1")?;
    let dz = run.need("head_z_rel_t1")?;
    let n = run
        .t
        .iter()
        .take_while(|&&t| t <= TILT_WINDOW_S + 1e-9)
        .count();
    let (dx, dz) = (&dx[..n.min(dx.len())], &dz[..n.min(dz.len())]);
    let cost = |a: f64| {
        distance_change(v0, a, dx, dz)
            .iter()
            .map(|e| e.powi(2))
            .sum::<f64>()
    };
    let (mut lo, mut hi) = ((-30f64).to_radians(), 45f64.to_radians());
    let g = (5f64.sqrt() - 1.0) / 2.0;
    let (mut a, mut b) = (hi - g * (hi - lo), lo + g * (hi - lo));
    let (mut fa, mut fb) = (cost(a), cost(b));
    for _ in 0..60 {
        if fa < fb {
            hi = b;
            b = a;
            fb = fa;
            a = hi - g * (hi - lo);
            fa = cost(a);
        } else {
            lo = a;
            a = b;
            fa = fb;
            b = lo + g * (hi - lo);
            fb = cost(b);
        }
    }
    Ok(0.5 * (lo + hi))
}

/// The change of the head-point-to-T1-point distance over a run: for the
/// initial head-minus-T1 vector `v0` inclined forward by `tilt` (rad;
/// `R(-tilt) v0`, as in [`estimate_tilt`]) and the head-minus-T1
/// displacements `dx`, `dz` relative to their start (same unit as `v0`),
/// `|R(-tilt) v0 + d(t)| - |v0|` at every sample. A neck that flexes as one
/// inextensible link keeps it near 0; the model's neck (rigid vertebrae,
/// joint translations coupled to the rotations) can change it by a few
/// millimetres only, so a run whose measured change is several centimetres
/// cannot be matched in head x/z relative to T1 by any controller.
pub fn distance_change(v0: [f64; 2], tilt: f64, dx: &[f64], dz: &[f64]) -> Vec<f64> {
    let l0 = (v0[0] * v0[0] + v0[1] * v0[1]).sqrt();
    let (s, c) = tilt.sin_cos();
    let (vx, vz) = (v0[0] * c + v0[1] * s, -v0[0] * s + v0[1] * c);
    dx.iter()
        .zip(dz)
        .map(|(x, z)| ((vx + x).powi(2) + (vz + z).powi(2)).sqrt() - l0)
        .collect()
}

/// Window of [`accelerometer_check`] (s): from after the filter's start-up
/// to the end of the rated window.
pub const CHECK_WINDOW_S: [f64; 2] = [0.02, WINDOW_END_S];

/// A residual of [`accelerometer_check`] above this fraction of the
/// acceleration's own RMS marks the channel as inconsistent.
pub const CHECK_FLAG_RATIO: f64 = 0.25;

/// How well one head displacement channel of a run agrees with the run's
/// accelerometers (see [`accelerometer_check`]).
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct ChannelCheck {
    /// The rated channel (`head_x_rel_t1_mm`, `head_z_rel_t1_mm`,
    /// `head_roty_deg`).
    pub channel: &'static str,
    /// RMS over [`CHECK_WINDOW_S`] of the second derivative of the
    /// displacement minus the measured acceleration (m/s^2, rad/s^2 for
    /// the rotation).
    pub residual_rms: f64,
    /// RMS of the measured acceleration over the same window (same unit).
    pub signal_rms: f64,
    /// `residual_rms > CHECK_FLAG_RATIO * signal_rms`.
    pub inconsistent: bool,
    /// Largest distance, from 0 to the end of [`CHECK_WINDOW_S`], between
    /// the displacement (relative to its start) and the acceleration
    /// integrated twice from rest (m, rad for the rotation). A gap of a few
    /// mm over 250 ms means the displacement channel *is* the integrated
    /// accelerometers, not an independent (e.g. film) measurement: it then
    /// carries their errors, and agreeing with them proves nothing about
    /// its geometry.
    pub integrated_gap: f64,
}

/// The run's own consistency check of its head kinematics, as the data
/// README establishes the conventions: for head x and z relative to T1,
/// `d2(head_rel_t1)/dt2` against `head_a - t1_a` (both inertial, sled
/// axes); for the rotation, `d2(head_roty)/dt2` against `head_alphay`.
/// Every signal is CFC 60 filtered first ([`cfc_filter`], the T1 channels'
/// filter), so both sides see the same bandwidth. A channel whose residual
/// is a large part of its acceleration disagrees with its own
/// accelerometers: a fit to it rates the instrumentation, not the person.
/// Channels whose accelerometers the file does not carry are left out. No
/// model or fit is involved, so it can be run on any folder first.
pub fn accelerometer_check(run: &RunFile) -> Vec<ChannelCheck> {
    let dt = run.dt();
    let f = |x: &[f64]| cfc_filter(x, dt, T1_FILTER_CFC);
    let window: Vec<usize> = (0..run.t.len())
        .filter(|&i| {
            let t = run.t[i] - run.t[0];
            (CHECK_WINDOW_S[0] - 1e-9..=CHECK_WINDOW_S[1] + 1e-9).contains(&t)
        })
        .collect();
    let last = window.last().copied().unwrap_or(0);
    let rms = |v: &[f64]| {
        (window.iter().map(|&i| v[i] * v[i]).sum::<f64>() / window.len().max(1) as f64).sqrt()
    };
    let mut out = vec![];
    let mut check = |channel: &'static str, disp: &[f64], acc: Vec<f64>| {
        let acc = f(&acc);
        let d2 = second_derivative(&f(disp), dt);
        let res: Vec<f64> = d2.iter().zip(&acc).map(|(a, b)| a - b).collect();
        let (residual_rms, signal_rms) = (rms(&res), rms(&acc));
        let twice = integrate(&integrate(&acc, dt), dt);
        let integrated_gap = (0..=last)
            .map(|i| (disp[i] - disp[0] - twice[i]).abs())
            .fold(0.0, f64::max);
        out.push(ChannelCheck {
            channel,
            residual_rms,
            signal_rms,
            inconsistent: residual_rms > CHECK_FLAG_RATIO * signal_rms,
            integrated_gap,
        });
    };
    if window.is_empty() || run.t.len() < 3 {
        return out;
    }
    for (channel, axis) in [("head_x_rel_t1_mm", "x"), ("head_z_rel_t1_mm", "z")] {
        let disp = run.column(&format!("head_{axis}_rel_t1"));
        let head = run.column(&format!("head_a{axis}"));
        let t1 = run.column(&format!("t1_a{axis}"));
        if let (Some(d), Some(h), Some(t)) = (disp, head, t1) {
            check(channel, d, h.iter().zip(t).map(|(h, t)| h - t).collect());
        }
    }
    if let (Some(d), Some(a)) = (run.column("head_roty"), run.column("head_alphay")) {
        check("head_roty_deg", d, a.to_vec());
    }
    out
}

/// The model's initial head point minus T1 point (m; ground x and y, the
/// sled's x forward and z up) in the neutral posture, for the points of
/// `opts`. Errors name a missing marker.
pub fn initial_vector(
    model: &collic_sim::SimModel,
    opts: &NbdlOptions,
) -> Result<[f64; 2], ControlError> {
    let mut d = collic_sim::Data::new(model);
    collic_sim::dynamics::fwd_position(model, &mut d);
    let marker = |name: &str| {
        model
            .sensors
            .iter()
            .find(|s| s.name == name)
            .map(|s| d.origin[s.point.body] + d.rot[s.point.body] * s.point.local)
            .ok_or_else(|| {
                ControlError::input(
                    format!("model `{}`", model.name),
                    format!(
                        "has no marker `{name}` (the NBDL point; the impact and nbdl variants add it)"
                    ),
                )
            })
    };
    let head = match opts.head {
        HeadPoint::Cg => d.com[model.head],
        HeadPoint::Ao => marker("head_ao")?,
    };
    let t1 = match opts.t1 {
        T1Point::Ao => marker("t1_ao")?,
        T1Point::Joint => d.origin[model.thorax] + d.rot[model.thorax] * model.t1_point,
    };
    Ok([head.x - t1.x, head.y - t1.y])
}

/// Window of [`estimate_tilt`] (s).
pub const TILT_WINDOW_S: f64 = 0.15;

/// The gravity vector that, in the model's neutral thorax frame, acts as
/// the model's gravity acts on the scenario's initial thorax orientation:
/// settling ([`collic_sim::statics::settle`]) with it gives the
/// stimulation that holds the neutral neck in the scenario's initial
/// posture (a tilted thorax, as a seat angle or [`NbdlOptions::tilt`]).
pub fn initial_gravity(
    model: &collic_sim::SimModel,
    scenario: &Scenario,
) -> Result<collic_sim::math::V3, ControlError> {
    let signals = scenario.motion.resolve(&model.p_names)?;
    let mut d = collic_sim::Data::new(model);
    collic_sim::dynamics::fwd_position(model, &mut d);
    let neutral = d.rot[model.thorax];
    for (p, s) in d.p.iter_mut().zip(&signals) {
        *p = s.eval(0.0).0;
    }
    collic_sim::dynamics::fwd_position(model, &mut d);
    let start = d.rot[model.thorax];
    Ok(neutral * start.transpose() * model.gravity)
}

/// `Stim_init` for the scenario's initial posture: `None` when the
/// scenario starts with the model's thorax as in its neutral posture (the
/// stimulation the calibration pipeline settles already holds it), else
/// the stimulation settled with gravity in the inclined thorax frame
/// ([`initial_gravity`]; `min_stim` is the co-contraction floor). The
/// service's `nbdl-frontal` uploads with `tilt=` need it as much as
/// `collic calibrate` and `collic validate nbdl` do.
pub fn inclined_stim_init(
    model: &collic_sim::SimModel,
    scenario: &Scenario,
    min_stim: f64,
) -> Result<Option<Vec<f64>>, ControlError> {
    let g = initial_gravity(model, scenario)?;
    if (g - model.gravity).norm() < 1e-12 {
        return Ok(None);
    }
    let mut tilted = model.clone();
    tilted.gravity = g;
    let st = collic_sim::statics::settle(
        &tilted,
        &collic_sim::statics::SettleOptions {
            check_duration: 0.0,
            min_stim,
            ..Default::default()
        },
    )?;
    Ok(Some(st.stim_init))
}

/// A run file's text (an upload) as the `nbdl-frontal` scenario.
pub fn from_text(text: &str, source: &str, opts: &NbdlOptions) -> Result<Scenario, ControlError> {
    scenario(&RunFile::parse(text, source)?, opts)
}

/// A problem with an uploaded run file or its scenario options, as a
/// request field and a message (for an RFC 9457 422 `errors` entry).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct UploadProblem {
    /// `<trace field>/<column>` (or the trace field itself) for a problem
    /// of the file, `<scenario field>/<option>` for one of the options.
    pub field: String,
    /// What is wrong, with the line when the problem is on one line.
    pub message: String,
}

impl std::fmt::Display for UploadProblem {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{}: {}", self.field, self.message)
    }
}

impl std::error::Error for UploadProblem {}

/// The `nbdl-frontal` scenario of an uploaded run file: the trace of
/// `POST /calibrations` with scenario `nbdl-frontal` (the scenario is
/// built from the file itself: T1 motion as input, head channels as the
/// references the objective compares with).
///
/// `bytes` are the upload (UTF-8, a leading BOM is skipped), `source`
/// names it in messages (the upload's file name), `params` the part of
/// the scenario spec after `nbdl-frontal:` (may be empty): `head=cg|ao`,
/// `t1=ao|joint`, `duration=S`, `tilt=DEG|auto`; `set`, `run` and `file`
/// are refused (an upload is its own run, and a service must not read
/// paths a client names). `model`, the model the upload is fitted on,
/// makes an upload without `tilt` start at its estimated inclination
/// ([`auto_tilt`] without a folder: its own estimate); without it, no
/// `tilt` is 0 and `tilt=auto` an error. `trace_field` and
/// `scenario_field` are the request fields errors are reported under
/// (`trace`, `scenario`): a file problem becomes `trace/<column>` (message
/// with the line), an option problem `scenario/<option>` (a record too
/// short for the inclination estimate: `scenario/tilt`, the option that
/// avoids it), a model without the NBDL markers `model`. Nothing is read
/// from disk.
pub fn from_upload(
    bytes: &[u8],
    source: &str,
    params: &str,
    trace_field: &str,
    scenario_field: &str,
    model: Option<&collic_sim::SimModel>,
) -> Result<Scenario, UploadProblem> {
    let opt_err = |name: &str, message: String| UploadProblem {
        field: format!("{scenario_field}/{name}"),
        message,
    };
    let mut opts = NbdlOptions::default();
    let mut tilt = TiltSpec::Absent;
    for kv in params.split(',').map(str::trim).filter(|s| !s.is_empty()) {
        let Some((k, v)) = kv.split_once('=') else {
            return Err(UploadProblem {
                field: scenario_field.into(),
                message: format!("nbdl-frontal option `{kv}`: expected name=value"),
            });
        };
        let (k, v) = (k.trim(), v.trim());
        match k {
            "head" => opts.head = HeadPoint::parse(v).map_err(|e| opt_err(k, e.to_string()))?,
            "t1" => opts.t1 = T1Point::parse(v).map_err(|e| opt_err(k, e.to_string()))?,
            "duration" => {
                opts.duration = v
                    .parse()
                    .ok()
                    .filter(|x: &f64| x.is_finite())
                    .ok_or_else(|| opt_err(k, format!("`{v}` is not a number")))?;
            }
            "tilt" => tilt = TiltSpec::parse(v).map_err(|m| opt_err(k, m))?,
            "set" | "run" | "file" => {
                return Err(opt_err(
                    k,
                    "not with an uploaded run file: the upload is the run (set, run and file \
                     name files of the server)"
                        .into(),
                ))
            }
            _ => {
                return Err(opt_err(
                    k,
                    "unknown nbdl-frontal option (expected head, t1, duration, tilt)".into(),
                ))
            }
        }
    }
    let text = std::str::from_utf8(bytes).map_err(|e| UploadProblem {
        field: trace_field.into(),
        message: format!("{source}: the run file is not UTF-8 text ({e})"),
    })?;
    let run = RunFile::parse(text, source).map_err(|e| UploadProblem {
        field: match &e.column {
            Some(c) => format!("{trace_field}/{c}"),
            None => trace_field.into(),
        },
        message: match e.line {
            Some(l) => format!("{source}, line {l}: {}", e.message),
            None => format!("{source}: {}", e.message),
        },
    })?;
    // A model without the NBDL markers is the model's fault; a record too
    // short for the estimate is reported under the option that avoids it.
    let how = tilt
        .apply(&mut opts, &run, model, None)
        .map_err(|e| match e {
            ControlError::Input { field, message } if field.starts_with("model") => UploadProblem {
                field: "model".into(),
                message: format!("{field}: {message}"),
            },
            ControlError::Input { message, .. } => opt_err("tilt", message),
            other => opt_err("tilt", other.to_string()),
        })?;
    let mut sc = scenario(&run, &opts).map_err(|e| match e {
        ControlError::Input { field, message } if field.starts_with("nbdl-frontal: ") => {
            opt_err(field.trim_start_matches("nbdl-frontal: "), message)
        }
        other => UploadProblem {
            field: trace_field.into(),
            message: other.to_string(),
        },
    })?;
    sc.description += &how;
    Ok(sc)
}

/// The mean of the other runs of a folder as a prediction of run `k`:
/// per measured channel, the mean of the others' references sampled on
/// run `k`'s window grid (the population-average baseline). At each grid
/// time only the runs whose record reaches it are averaged (a shorter
/// record is not held at its last value); where none does, every run's
/// last value is.
pub fn mean_of_others(
    scenarios: &[Scenario],
    k: usize,
    name: &str,
    grid: &[f64],
) -> Option<Vec<f64>> {
    // (value, whether the record reaches the grid time) per other run.
    let others: Vec<Vec<(f64, bool)>> = scenarios
        .iter()
        .enumerate()
        .filter(|(j, _)| *j != k)
        .filter_map(|(_, s)| {
            let r = s
                .output
                .channels
                .iter()
                .find(|c| c.name == name)?
                .reference
                .as_ref()?;
            let end = r.t.last().copied()?;
            Some(
                grid.iter()
                    .map(|&x| (interp(&r.t, &r.v, x), x <= end + 1e-9))
                    .collect(),
            )
        })
        .collect();
    if others.is_empty() {
        return None;
    }
    let mean = |vals: Vec<f64>| vals.iter().sum::<f64>() / vals.len() as f64;
    Some(
        (0..grid.len())
            .map(|i| {
                let covering: Vec<f64> = others.iter().filter(|o| o[i].1).map(|o| o[i].0).collect();
                if covering.is_empty() {
                    mean(others.iter().map(|o| o[i].0).collect())
                } else {
                    mean(covering)
                }
            })
            .collect(),
    )
}

/// Linear interpolation, clamped at the ends.
fn interp(t: &[f64], v: &[f64], x: f64) -> f64 {
    if x <= t[0] {
        return v[0];
    }
    let n = t.len();
    if x >= t[n - 1] {
        return v[n - 1];
    }
    let i = t.partition_point(|&s| s <= x).max(1);
    let w = (x - t[i - 1]) / (t[i] - t[i - 1]);
    v[i - 1] + w * (v[i] - v[i - 1])
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sine(f: f64, dt: f64, n: usize) -> Vec<f64> {
        (0..n)
            .map(|i| (2.0 * std::f64::consts::PI * f * i as f64 * dt).sin())
            .collect()
    }

    #[test]
    fn cfc60_passes_slow_signals_and_removes_fast_ones() {
        let (dt, n) = (5e-4, 2000);
        // A constant and a ramp pass unchanged (the point-reflected ends).
        let c = cfc_filter(&vec![3.0; n], dt, 60.0);
        assert!(c.iter().all(|x| (x - 3.0).abs() < 1e-9));
        let ramp: Vec<f64> = (0..n).map(|i| i as f64 * dt).collect();
        let r = cfc_filter(&ramp, dt, 60.0);
        assert!(ramp.iter().zip(&r).all(|(a, b)| (a - b).abs() < 1e-9));
        // Amplitude away from the ends: 10 Hz within 0.5 %, 100 Hz near
        // -3 dB (J211 CFC 60), 500 Hz below 1 %.
        let amp = |f: f64| {
            let y = cfc_filter(&sine(f, dt, n), dt, 60.0);
            y[n / 4..3 * n / 4]
                .iter()
                .fold(0.0f64, |m, v| m.max(v.abs()))
        };
        assert!((amp(10.0) - 1.0).abs() < 5e-3, "{}", amp(10.0));
        assert!((0.6..0.8).contains(&amp(100.0)), "{}", amp(100.0));
        assert!(amp(500.0) < 0.01, "{}", amp(500.0));
        // No phase shift: a filtered 10 Hz sine lies on the input (a 1 ms
        // delay would leave 6 % of the amplitude).
        let x = sine(10.0, dt, n);
        let y = cfc_filter(&x, dt, 60.0);
        let err = (n / 4..3 * n / 4).fold(0.0f64, |m, i| m.max((x[i] - y[i]).abs()));
        assert!(err < 5e-3, "{err}");
    }

    #[test]
    fn second_derivative_and_integration_invert_each_other() {
        let dt = 1e-3;
        let x: Vec<f64> = (0..300).map(|i| (i as f64 * dt).powi(2) * 2.0).collect();
        let d2 = second_derivative(&x, dt);
        assert!(d2.iter().all(|a| (a - 4.0).abs() < 1e-6));
        let back = integrate(&integrate(&d2, dt), dt);
        assert!(x.iter().zip(&back).all(|(a, b)| (a - b).abs() < 1e-9));
    }

    /// A head point that moves on a circle about T1 from the model's
    /// vector inclined by `alpha` gives back `alpha`.
    #[test]
    fn the_inclination_of_a_link_motion_is_recovered() {
        let v0 = [0.032, 0.187];
        for alpha in [-10f64, 0.0, 12.5, 30.0] {
            let a = alpha.to_radians();
            let (s, c) = a.sin_cos();
            let w = [v0[0] * c + v0[1] * s, -v0[0] * s + v0[1] * c];
            let n = 400;
            let t: Vec<f64> = (0..n).map(|i| i as f64 * 5e-4).collect();
            let phi: Vec<f64> = t.iter().map(|t| 1.4 * (t / 0.2).min(1.0).powi(2)).collect();
            let pos = |p: f64| {
                let (s, c) = p.sin_cos();
                [w[0] * c + w[1] * s - w[0], -w[0] * s + w[1] * c - w[1]]
            };
            let run = RunFile {
                source: "synthetic".into(),
                t: t.clone(),
                columns: vec![
                    (
                        "head_x_rel_t1".into(),
                        phi.iter().map(|p| pos(*p)[0]).collect(),
                    ),
                    (
                        "head_z_rel_t1".into(),
                        phi.iter().map(|p| pos(*p)[1]).collect(),
                    ),
                ],
            };
            let est = estimate_tilt(&run, v0).unwrap().to_degrees();
            assert!((est - alpha).abs() < 0.05, "{alpha}: {est}");
        }
    }

    /// Displacements that are the double integral of their accelerations
    /// pass the check; a displacement channel that is not (here z carries
    /// another motion) is flagged, and missing accelerometers leave their
    /// channel out.
    #[test]
    fn a_run_header_is_recognised_in_any_unit_and_export_form() {
        let plain = "time_s,t1_ax_g,t1_x_mm,t1_z_mm,t1_roty_deg,head_x_rel_t1_mm,head_z_rel_t1_mm,head_roty_deg\n0,0,0,0,0,0,0,0\n";
        assert!(is_run_header(plain));
        assert!(is_run_header(
            "\u{feff}# a comment\n\n\"time_ms\",\"t1_ax_m_s2\",\"head_x_m\",\"head_roty_rad\"\n"
        ));
        // a calibration trace, and a header without head minus T1 or head x
        assert!(!is_run_header("time_s,head_dx_platform_mm\n0,0\n"));
        assert!(!is_run_header("time_s,t1_ax_g,head_z_mm,head_roty_deg\n"));
        assert!(!is_run_header(""));
    }

    #[test]
    fn the_accelerometer_check_flags_a_channel_that_disagrees() {
        let dt = 5e-4;
        let t: Vec<f64> = (0..600).map(|i| i as f64 * dt).collect();
        let w = 2.0 * std::f64::consts::PI * 4.0;
        let pos = |a: f64, t: f64| a * (1.0 - (w * t).cos());
        let acc = |a: f64, t: f64| a * w * w * (w * t).cos();
        let col = |f: &dyn Fn(f64) -> f64| t.iter().map(|&t| f(t)).collect::<Vec<f64>>();
        let mut run = RunFile {
            source: "synthetic".into(),
            t: t.clone(),
            columns: vec![
                ("head_x_rel_t1".into(), col(&|t| pos(0.1, t))),
                ("head_ax".into(), col(&|t| acc(0.1, t) + 3.0)),
                ("t1_ax".into(), col(&|_| 3.0)),
                ("head_z_rel_t1".into(), col(&|t| pos(-0.05, t))),
                ("head_az".into(), col(&|t| acc(0.05, t))),
                ("t1_az".into(), col(&|_| 0.0)),
            ],
        };
        let c = accelerometer_check(&run);
        assert_eq!(c.len(), 2, "{c:?}");
        assert_eq!(c[0].channel, "head_x_rel_t1_mm");
        assert!(
            !c[0].inconsistent && c[0].residual_rms < 0.02 * c[0].signal_rms,
            "{c:?}"
        );
        assert!(
            c[1].inconsistent && c[1].residual_rms > c[1].signal_rms,
            "{c:?}"
        );
        // x is its accelerometers integrated twice; z, of the wrong sign,
        // ends up to 2 * 2 * 0.05 m away from them.
        assert!(c[0].integrated_gap < 1e-3, "{c:?}");
        assert!((c[1].integrated_gap - 0.2).abs() < 0.01, "{c:?}");
        run.columns.retain(|(n, _)| n != "head_az");
        let c = accelerometer_check(&run);
        assert_eq!(c.len(), 1, "{c:?}");
    }

    /// The mean of the others averages, at each time, the runs whose
    /// record reaches it: a shorter record is not held at its last value.
    #[test]
    fn the_mean_of_others_leaves_out_a_record_that_has_ended() {
        let dt = 5e-4;
        let run = |rate: f64, n: usize| {
            let t: Vec<f64> = (0..n).map(|i| i as f64 * dt).collect();
            let zero = vec![0.0; n];
            let mut columns: Vec<(String, Vec<f64>)> =
                ["t1_ax", "t1_az", "t1_x", "t1_z", "t1_roty"]
                    .iter()
                    .map(|c| (c.to_string(), zero.clone()))
                    .collect();
            columns.push(("head_roty".into(), t.iter().map(|t| rate * t).collect()));
            columns.push(("head_x_rel_t1".into(), t.iter().map(|t| 0.1 * t).collect()));
            columns.push(("head_z_rel_t1".into(), zero.clone()));
            let r = RunFile {
                source: format!("rate {rate}"),
                t,
                columns,
            };
            scenario(&r, &NbdlOptions::default()).unwrap()
        };
        // Run 0 is predicted by run 1 (ends at 0.2 s) and run 2 (0.3 s).
        let runs = [run(1.0, 600), run(2.0, 401), run(4.0, 600)];
        let grid = [0.1, 0.2, 0.24];
        let m = mean_of_others(&runs, 0, CHANNELS[0], &grid).unwrap();
        let deg = 180.0 / std::f64::consts::PI;
        let want = [3.0 * 0.1 * deg, 3.0 * 0.2 * deg, 4.0 * 0.24 * deg];
        for (m, w) in m.iter().zip(want) {
            assert!((m - w).abs() < 1e-9 * w, "{m} vs {w}");
        }
    }

    #[test]
    fn a_link_keeps_its_distance_and_a_stretch_is_measured() {
        // Head-minus-T1 displacements of an inextensible link inclined by
        // 15 deg, flexing by up to 80 deg: no change; the same with the
        // link lengthened by 40 mm at the end: +40 mm there.
        let (v0, a) = ([0.032, 0.187], 15f64.to_radians());
        let (s, c) = a.sin_cos();
        let w = [v0[0] * c + v0[1] * s, -v0[0] * s + v0[1] * c];
        let l0 = v0[0].hypot(v0[1]);
        let path = |p: f64, l: f64| {
            let (s, c) = p.sin_cos();
            let k = l / l0;
            (
                k * (w[0] * c + w[1] * s) - w[0],
                k * (-w[0] * s + w[1] * c) - w[1],
            )
        };
        let phis: Vec<f64> = (0..=80).map(|d| f64::from(d).to_radians()).collect();
        let (dx, dz): (Vec<f64>, Vec<f64>) = phis.iter().map(|p| path(*p, l0)).unzip();
        let rigid = distance_change(v0, a, &dx, &dz);
        assert!(rigid.iter().all(|e| e.abs() < 1e-12), "{rigid:?}");
        let (dx, dz): (Vec<f64>, Vec<f64>) = phis
            .iter()
            .map(|p| path(*p, l0 + 0.04 * p / phis[80]))
            .unzip();
        let stretched = distance_change(v0, a, &dx, &dz);
        assert!((stretched[80] - 0.04).abs() < 1e-12, "{}", stretched[80]);
        assert!((stretched[40] - 0.02).abs() < 1e-12, "{}", stretched[40]);
        // At another inclination the same displacements are not a link motion.
        let other = distance_change(v0, 0.0, &dx[..1], &dz[..1]);
        assert!(other[0].abs() < 1e-12);
        let off = distance_change(v0, 0.0, &dx, &dz);
        assert!(off[80].abs() > 0.005, "{}", off[80]);
    }

    #[test]
    fn units_split_at_the_longest_suffix() {
        assert_eq!(split_unit("t1_ax_mm_s2"), Some(("t1_ax", "mm_s2")));
        assert_eq!(split_unit("t1_ax_m_s2"), Some(("t1_ax", "m_s2")));
        assert_eq!(split_unit("t1_x_mm"), Some(("t1_x", "mm")));
        assert_eq!(split_unit("time_ms"), Some(("time", "ms")));
        assert_eq!(
            split_unit("head_alphay_rad_s2"),
            Some(("head_alphay", "rad_s2"))
        );
        assert_eq!(split_unit("t1_x"), None);
        assert_eq!(split_unit("_mm"), None);
        assert_eq!(
            run_number(Path::new("a/nbdl_8g_frontal_run1587.csv")),
            Some(1587)
        );
        assert_eq!(run_number(Path::new("a/other.csv")), None);
    }
}
