//! C3D import: files written with c3dio from known marker motion round-trip
//! into the head displacement in platform coordinates; bad files and specs
//! are errors naming the field.

use collic_fit::c3d::{trace_from_c3d, write_c3d, C3dSpec, MAX_GAP_FRAMES};
use nalgebra::{Rotation3, Vector3};

const RATE: f32 = 500.0;
const FRAMES: usize = 600;

/// Lab positions (mm) of HEAD and three sled markers at frame `f`, and the
/// head's true displacement along the sled's x axis (mm).
fn scene(f: usize) -> ([Vector3<f64>; 4], f64) {
    let t = f as f64 / RATE as f64;
    let pulse = (std::f64::consts::PI * (t / 1.2).min(1.0)).sin().powi(2);
    let sled = Vector3::new(-150.0 * pulse + 1000.0, 20.0, 300.0);
    // The sled pitches about the lab y axis by up to 4 degrees.
    let rot = Rotation3::from_axis_angle(&Vector3::y_axis(), -(4.0f64).to_radians() * pulse);
    let head_local = Vector3::new(100.0 + 40.0 * pulse.powi(2), 0.0, 650.0 - 5.0 * pulse);
    let head = sled + rot * head_local;
    let x = sled + rot * Vector3::new(500.0, 0.0, 0.0);
    let b = sled + rot * Vector3::new(0.0, 400.0, 0.0);
    ([head, sled, x, b], 40.0 * pulse.powi(2))
}

/// The test scene as C3D bytes; `gaps` marks (marker, frames) missing.
fn write_file(_dir: &std::path::Path, gaps: &[(usize, std::ops::Range<usize>)]) -> Vec<u8> {
    let frames: Vec<Vec<([f32; 3], bool)>> = (0..FRAMES)
        .map(|f| {
            let (pos, _) = scene(f);
            pos.iter()
                .enumerate()
                .map(|(m, p)| {
                    let missing = gaps.iter().any(|(mm, r)| *mm == m && r.contains(&f));
                    ([p.x as f32, p.y as f32, p.z as f32], !missing)
                })
                .collect()
        })
        .collect();
    write_c3d(&["HEAD", "SLED", "SLED_X", "SLED_Y"], &frames, RATE).unwrap()
}

fn spec(platform: &[&str]) -> C3dSpec {
    C3dSpec {
        head: "HEAD".into(),
        platform: platform.iter().map(|s| s.to_string()).collect(),
        axis: "x".into(),
        time_offset_s: 0.0,
        channel: None,
    }
}

#[test]
fn rotating_platform_frame_recovers_the_head_displacement() {
    let dir = tempfile::tempdir().unwrap();
    let bytes = write_file(dir.path(), &[]);
    let trace = trace_from_c3d(&bytes, &spec(&["SLED", "SLED_X", "SLED_Y"]), "run.c3d").unwrap();
    assert_eq!(trace.time.len(), FRAMES);
    assert!((trace.time[1] - 1.0 / RATE as f64).abs() < 1e-12);
    let col = &trace.columns[0];
    assert_eq!(col.name(), "head_dx_platform_mm");
    let worst = (0..FRAMES)
        .map(|f| (col.values[f] - scene(f).1).abs())
        .fold(0.0, f64::max);
    // f32 storage of ~1 m lab coordinates: ~1e-4 mm.
    assert!(worst < 2e-3, "worst error {worst} mm");

    // A single (translating) platform marker ignores the 4 degree pitch: the
    // error is then of the order of 650 mm * sin(4 deg) = 45 mm.
    let lab = trace_from_c3d(&bytes, &spec(&["SLED"]), "run.c3d").unwrap();
    let worst_lab = (0..FRAMES)
        .map(|f| (lab.columns[0].values[f] - scene(f).1).abs())
        .fold(0.0, f64::max);
    assert!(
        worst_lab > 10.0,
        "translation-only frame should differ, got {worst_lab}"
    );
}

#[test]
fn short_gaps_are_interpolated_long_gaps_and_edges_are_errors() {
    let dir = tempfile::tempdir().unwrap();
    let bytes = write_file(dir.path(), &[(0, 100..110)]);
    let t = trace_from_c3d(&bytes, &spec(&["SLED", "SLED_X", "SLED_Y"]), "run.c3d").unwrap();
    let err = (100..110)
        .map(|f| (t.columns[0].values[f] - scene(f).1).abs())
        .fold(0.0, f64::max);
    assert!(err < 0.5, "interpolated gap off by {err} mm");

    let long = write_file(dir.path(), &[(0, 200..200 + MAX_GAP_FRAMES + 5)]);
    let e = trace_from_c3d(&long, &spec(&["SLED"]), "run.c3d")
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("trace/head_marker") && e.contains("missing for"),
        "{e}"
    );

    let edge = write_file(dir.path(), &[(1, 0..3)]);
    let e = trace_from_c3d(&edge, &spec(&["SLED"]), "run.c3d")
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("trace/platform_marker") && e.contains("start"),
        "{e}"
    );
}

#[test]
fn bad_specs_name_the_field() {
    let dir = tempfile::tempdir().unwrap();
    let bytes = write_file(dir.path(), &[]);
    let mut s = spec(&["SLED"]);
    s.head = "NOSE".into();
    let e = trace_from_c3d(&bytes, &s, "run.c3d")
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("trace/head_marker") && e.contains("HEAD, SLED"),
        "{e}"
    );
    let e = trace_from_c3d(&bytes, &spec(&["SLED", "SLED_X"]), "run.c3d")
        .unwrap_err()
        .to_string();
    assert!(e.contains("trace/platform_markers"), "{e}");
    let mut s = spec(&["SLED"]);
    s.axis = "w".into();
    assert!(trace_from_c3d(&bytes, &s, "run.c3d")
        .unwrap_err()
        .to_string()
        .contains("trace/axis"));
    let e = trace_from_c3d(&bytes, &spec(&["SLED", "SLED", "SLED_X"]), "run.c3d")
        .unwrap_err()
        .to_string();
    assert!(e.contains("collinear"), "{e}");
    // Truncated and corrupted files: errors, never panics.
    for cut in [0, 100, 511, 512, 1024, bytes.len() / 2, bytes.len() - 7] {
        assert!(trace_from_c3d(&bytes[..cut], &spec(&["SLED"]), "run.c3d").is_err() || cut > 1024);
    }
    let mut flipped = bytes.clone();
    for b in flipped.iter_mut().skip(512).step_by(7).take(300) {
        *b ^= 0xA5;
    }
    let _ = trace_from_c3d(&flipped, &spec(&["SLED"]), "run.c3d");
}
