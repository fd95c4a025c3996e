//! C3D motion-capture files → a [`Trace`] of head displacement in platform
//! coordinates (the DiL paper's measured signal).
//!
//! The file is parsed with the `c3dio` crate. The caller names the head
//! marker, the platform marker(s) and an axis:
//!
//! - one platform marker (`platform: [P]`): platform coordinates are the lab
//!   axes carried along with the platform marker (a translating platform);
//! - three platform markers (`platform: [O, A, B]`): a platform frame with
//!   origin `O`, x axis along `A - O`, z axis along `(A - O) × (B - O)` and
//!   y = z × x, so a pitching or rolling platform is followed too.
//!
//! The signal is `s(t) = ±[R(t)ᵀ (H(t) − O(t)) − R(0)ᵀ (H(0) − O(0))]_axis`:
//! the head marker's displacement from its initial position, in the platform
//! frame, along `axis` (`x`, `y`, `z`, or `-x`, `-y`, `-z` to flip the lab's
//! sign convention into the model's). Times start at `time_offset_s` for the
//! first frame. Marker units come from `POINT:UNITS` (`mm`, `cm`, `m`); the
//! trace column is `head_d<axis>_platform_mm` unless `channel` names another
//! base name.
//!
//! Missing samples (negative residual) inside a record are filled by linear
//! interpolation between the neighbouring valid samples, up to
//! [`MAX_GAP_FRAMES`] consecutive frames; longer gaps, or gaps at either end,
//! are errors naming the marker and frame. A malformed file is an error, never
//! a panic (the parser is isolated with `catch_unwind`).

use crate::fit_error::FitError;
use crate::trace::{Trace, TraceColumn, Unit};
use nalgebra::{Matrix3, Vector3};

/// Longest run of missing frames that is interpolated.
pub const MAX_GAP_FRAMES: usize = 20;

/// Which markers and axis make the signal.
#[derive(Debug, Clone, PartialEq)]
pub struct C3dSpec {
    /// Head marker label.
    pub head: String,
    /// One platform marker (translation only) or three (origin, x point, plane point).
    pub platform: Vec<String>,
    /// Axis `x|y|z`, optionally with a leading `-`.
    pub axis: String,
    /// Time of the first frame (s).
    pub time_offset_s: f64,
    /// Base name of the output column (default `head_d<axis>_platform`).
    pub channel: Option<String>,
}

fn parse_axis(axis: &str) -> Result<(usize, f64), FitError> {
    let (sign, name) = match axis.strip_prefix('-') {
        Some(rest) => (-1.0, rest),
        None => (1.0, axis.strip_prefix('+').unwrap_or(axis)),
    };
    let i = match name {
        "x" => 0,
        "y" => 1,
        "z" => 2,
        _ => {
            return Err(FitError::input(
                "trace/axis",
                format!("unknown axis {axis:?}: use x, y, z, -x, -y or -z"),
            ))
        }
    };
    Ok((i, sign))
}

/// Factor from the file's `POINT:UNITS` to metres.
fn unit_factor(units: &[char]) -> Result<f64, FitError> {
    let u: String = units.iter().collect::<String>().trim().to_lowercase();
    match u.as_str() {
        "mm" => Ok(1e-3),
        "cm" => Ok(1e-2),
        "m" => Ok(1.0),
        other => Err(FitError::input(
            "trace: POINT:UNITS",
            format!("unknown marker unit {other:?} (mm, cm, m)"),
        )),
    }
}

/// One marker's positions (m), gaps filled; errors name the marker.
fn marker_track(
    c3d: &c3dio::C3d,
    label: &str,
    field: &str,
    scale: f64,
) -> Result<Vec<Vector3<f64>>, FitError> {
    let labels: Vec<String> = c3d
        .points
        .labels
        .iter()
        .map(|l| l.trim().to_string())
        .collect();
    let col = labels.iter().position(|l| l == label).ok_or_else(|| {
        FitError::input(
            field,
            format!(
                "no marker {label:?} in the file (markers: {})",
                labels.join(", ")
            ),
        )
    })?;
    let frames = c3d.points.rows();
    if col >= c3d.points.cols() {
        return Err(FitError::input(
            field,
            format!("marker {label:?} has no data column"),
        ));
    }
    let mut track: Vec<Option<Vector3<f64>>> = (0..frames)
        .map(|f| {
            let p = &c3d.points[(f, col)];
            let v = Vector3::new(p.point[0] as f64, p.point[1] as f64, p.point[2] as f64) * scale;
            (p.residual >= 0.0 && v.iter().all(|x| x.is_finite())).then_some(v)
        })
        .collect();
    let first = track.iter().position(Option::is_some);
    let last = track.iter().rposition(Option::is_some);
    let (Some(first), Some(last)) = (first, last) else {
        return Err(FitError::input(
            field,
            format!("marker {label:?} has no valid sample"),
        ));
    };
    if first > 0 || last + 1 < frames {
        let at = if first > 0 { 0 } else { last + 1 };
        return Err(FitError::input(
            field,
            format!(
                "marker {label:?} is missing at the {} of the record (frame {})",
                if first > 0 { "start" } else { "end" },
                at + 1
            ),
        ));
    }
    let mut f = first;
    while f <= last {
        if track[f].is_some() {
            f += 1;
            continue;
        }
        let start = f - 1;
        let mut end = f;
        while track[end].is_none() {
            end += 1;
        }
        let gap = end - start - 1;
        if gap > MAX_GAP_FRAMES {
            return Err(FitError::input(
                field,
                format!(
                    "marker {label:?} is missing for {gap} frames from frame {} (at most {MAX_GAP_FRAMES} are interpolated)",
                    start + 2
                ),
            ));
        }
        let (a, b) = match (track[start], track[end]) {
            (Some(a), Some(b)) => (a, b),
            _ => unreachable!("gap bounded by valid samples"),
        };
        for (k, slot) in track.iter_mut().enumerate().take(end).skip(start + 1) {
            let s = (k - start) as f64 / (end - start) as f64;
            *slot = Some(a + (b - a) * s);
        }
        f = end + 1;
    }
    Ok(track.into_iter().flatten().collect())
}

/// Rotation (columns = platform axes in lab coordinates) of three markers.
fn platform_frame(
    o: &Vector3<f64>,
    a: &Vector3<f64>,
    b: &Vector3<f64>,
    frame: usize,
) -> Result<Matrix3<f64>, FitError> {
    let x = a - o;
    let z = x.cross(&(b - o));
    if x.norm() < 1e-9 || z.norm() < 1e-9 * x.norm().max(1e-9) {
        return Err(FitError::input(
            "trace/platform_markers",
            format!(
                "the three platform markers are coincident or collinear at frame {}",
                frame + 1
            ),
        ));
    }
    let x = x.normalize();
    let z = z.normalize();
    let y = z.cross(&x);
    Ok(Matrix3::from_columns(&[x, y, z]))
}

fn parse_guarded(bytes: &[u8]) -> Result<c3dio::C3d, FitError> {
    if bytes.len() < 512 {
        return Err(FitError::input(
            "trace",
            format!(
                "not a C3D file: {} bytes, a C3D header alone is 512",
                bytes.len()
            ),
        ));
    }
    let owned = bytes.to_vec();
    match std::panic::catch_unwind(move || {
        c3dio::C3d::from_bytes(&owned).map_err(|e| format!("{e:?}"))
    }) {
        Ok(Ok(c)) => Ok(c),
        Ok(Err(e)) => Err(FitError::input(
            "trace",
            format!("not a readable C3D file: {e}"),
        )),
        Err(_) => Err(FitError::input(
            "trace",
            "not a readable C3D file (malformed header, parameters or data)",
        )),
    }
}

/// Converts C3D bytes into a one-column trace (length in mm) per `spec`.
pub fn trace_from_c3d(bytes: &[u8], spec: &C3dSpec, source: &str) -> Result<Trace, FitError> {
    let (axis, sign) = parse_axis(&spec.axis)?;
    if !(spec.platform.len() == 1 || spec.platform.len() == 3) {
        return Err(FitError::input(
            "trace/platform_markers",
            format!(
                "give one platform marker or three (origin, x point, plane point), not {}",
                spec.platform.len()
            ),
        ));
    }
    if !spec.time_offset_s.is_finite() {
        return Err(FitError::input(
            "trace/time_offset_s",
            "must be a finite number",
        ));
    }
    let c3d = parse_guarded(bytes)?;
    let rate = c3d.points.frame_rate as f64;
    if !(rate.is_finite() && rate > 0.0) {
        return Err(FitError::input(
            "trace: POINT:RATE",
            format!("frame rate {rate} is not positive"),
        ));
    }
    let scale = unit_factor(&c3d.points.units)?;
    let head = marker_track(&c3d, &spec.head, "trace/head_marker", scale)?;
    let field = if spec.platform.len() == 1 {
        "trace/platform_marker"
    } else {
        "trace/platform_markers"
    };
    let platform: Vec<Vec<Vector3<f64>>> = spec
        .platform
        .iter()
        .map(|l| marker_track(&c3d, l, field, scale))
        .collect::<Result<_, _>>()?;
    let n = head.len();
    let mut local = Vec::with_capacity(n);
    for f in 0..n {
        let o = platform[0][f];
        let r = if platform.len() == 3 {
            platform_frame(&o, &platform[1][f], &platform[2][f], f)?
        } else {
            Matrix3::identity()
        };
        local.push(r.transpose() * (head[f] - o));
    }
    let axis_name = ["x", "y", "z"][axis];
    let base = spec
        .channel
        .clone()
        .unwrap_or_else(|| format!("head_d{axis_name}_platform"));
    let values: Vec<f64> = local
        .iter()
        .map(|p| sign * (p[axis] - local[0][axis]) * 1e3)
        .collect();
    let time: Vec<f64> = (0..n)
        .map(|f| spec.time_offset_s + f as f64 / rate)
        .collect();
    let unit =
        Unit::from_suffix("mm").ok_or_else(|| FitError::input("trace", "unit table lacks mm"))?;
    let mut trace = Trace::new(source, time, vec![TraceColumn { base, unit, values }])?;
    trace.comments.push(format!(
        "from C3D: head marker {}, platform {} ({}), axis {}, {} frames at {rate} Hz",
        spec.head,
        spec.platform.join("/"),
        if spec.platform.len() == 3 {
            "rotating frame"
        } else {
            "translating"
        },
        spec.axis,
        n
    ));
    Ok(trace)
}

/// Writes marker positions (mm) as a minimal C3D file: Intel processor, float
/// data, points only (`POINT:USED/FRAMES/SCALE/RATE/UNITS/LABELS`), so a
/// synthesised trace can exercise the C3D path. `frames[f][m]` is marker `m`
/// at frame `f` with a validity flag (invalid = negative residual). Written
/// from the C3D format description, independently of the c3dio reader.
pub fn write_c3d(
    labels: &[&str],
    frames: &[Vec<([f32; 3], bool)>],
    rate: f32,
) -> Result<Vec<u8>, FitError> {
    fn param(out: &mut Vec<u8>, name: &str, kind: i8, dims: &[u8], data: &[u8]) {
        out.push(name.len() as u8);
        out.push(1);
        out.extend_from_slice(name.as_bytes());
        let rest = 2 + 1 + 1 + dims.len() + data.len() + 1;
        out.extend_from_slice(&(rest as i16).to_le_bytes());
        out.push(kind as u8);
        out.push(dims.len() as u8);
        out.extend_from_slice(dims);
        out.extend_from_slice(data);
        out.push(0);
    }
    let n = labels.len();
    let width = labels.iter().map(|l| l.len()).max().unwrap_or(1).max(1);
    if n == 0 || n > 255 || width > 255 || labels.iter().any(|l| !l.is_ascii()) {
        return Err(FitError::input(
            "labels",
            "1 to 255 ASCII labels of at most 255 characters",
        ));
    }
    if frames.is_empty() || frames.len() > i16::MAX as usize || frames.iter().any(|f| f.len() != n)
    {
        return Err(FitError::input(
            "frames",
            format!("1 to {} frames of {n} markers each", i16::MAX),
        ));
    }
    if !(rate.is_finite() && rate > 0.0) {
        return Err(FitError::input(
            "rate",
            "must be a positive frame rate (Hz)",
        ));
    }
    let mut p = vec![0x01, 0x50, 0, 84];
    // Group POINT (id 1: groups carry negative ids).
    p.extend_from_slice(&[5, (-1i8) as u8]);
    p.extend_from_slice(b"POINT");
    p.extend_from_slice(&3i16.to_le_bytes());
    p.push(0);
    param(&mut p, "USED", 2, &[], &(n as i16).to_le_bytes());
    param(
        &mut p,
        "FRAMES",
        2,
        &[],
        &(frames.len() as i16).to_le_bytes(),
    );
    param(&mut p, "SCALE", 4, &[], &(-1.0f32).to_le_bytes());
    param(&mut p, "RATE", 4, &[], &rate.to_le_bytes());
    param(&mut p, "UNITS", -1, &[4], b"mm  ");
    let mut names = vec![];
    for l in labels {
        names.extend_from_slice(format!("{l:<width$}").as_bytes());
    }
    param(&mut p, "LABELS", -1, &[width as u8, n as u8], &names);
    // The last record's offset is 0.
    p.extend_from_slice(&[4, 1]);
    p.extend_from_slice(b"LAST");
    p.extend_from_slice(&0i16.to_le_bytes());
    p.extend_from_slice(&[2, 0, 0]);
    let blocks = p.len().div_ceil(512);
    p[2] = blocks as u8;
    p.resize(blocks * 512, 0);
    let mut out = vec![0u8; 512];
    out[0] = 2;
    out[1] = 0x50;
    out[2..4].copy_from_slice(&(n as u16).to_le_bytes());
    out[6..8].copy_from_slice(&1u16.to_le_bytes());
    out[8..10].copy_from_slice(&(frames.len() as u16).to_le_bytes());
    out[12..16].copy_from_slice(&(-1.0f32).to_le_bytes());
    out[16..18].copy_from_slice(&((2 + blocks) as u16).to_le_bytes());
    out[20..24].copy_from_slice(&rate.to_le_bytes());
    out.extend(p);
    for frame in frames {
        for (xyz, valid) in frame {
            for v in xyz {
                out.extend_from_slice(&v.to_le_bytes());
            }
            out.extend_from_slice(&(if *valid { 0.0f32 } else { -1.0 }).to_le_bytes());
        }
    }
    let padded = out.len().div_ceil(512) * 512;
    out.resize(padded, 0);
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn axes_parse_with_sign() {
        assert_eq!(parse_axis("x").unwrap(), (0, 1.0));
        assert_eq!(parse_axis("-z").unwrap(), (2, -1.0));
        assert!(parse_axis("w").is_err());
    }

    #[test]
    fn garbage_is_an_error_not_a_panic() {
        let spec = C3dSpec {
            head: "HEAD".into(),
            platform: vec!["SLED".into()],
            axis: "x".into(),
            time_offset_s: 0.0,
            channel: None,
        };
        for bytes in [vec![], vec![0u8; 100], vec![0x50u8; 2048], {
            let mut v = vec![0u8; 4096];
            v[0] = 2;
            v[1] = 0x50;
            v
        }] {
            assert!(trace_from_c3d(&bytes, &spec, "t.c3d").is_err());
        }
    }
}
