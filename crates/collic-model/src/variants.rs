//! Documented model variants derived from a published model.
//!
//! [`impact`] turns HYOID 1.2 into a variant for impact loading:
//!
//! 1. **Vertebral masses** C1..C7 scaled by one factor so that they sum to
//!    [`NECK_MASS_KG`] = 0.954 kg: head + neck = 6.94 % of body mass
//!    (de Leva 1996, J Biomech 29:1223, Table 4) x 75.7 kg (the 50th-percentile
//!    occupant of the DiL calibration paper) - the 4.3 kg HYOID skull. The file's
//!    3.42 kg (3.6x more) is kept in its relative distribution and mass centres.
//! 2. **Vertebral inertias** of an elliptic-cylinder neck slice per vertebra:
//!    `Ixx = m (b^2/4 + h^2/12)`, `Iyy = m (a^2 + b^2)/4`, `Izz = m (a^2/4 + h^2/12)`
//!    with semi-axes `a = b =` [`NECK_SEMI_AXIS_M`] (0.06 m, a 0.38 m neck
//!    circumference; an assumption) and `h` the vertical distance between the
//!    vertebra's two joints in the file. The file's diag(0.02, 0.08, 0.02) kg m^2
//!    violates the triangle inequality `Ixx + Izz >= Iyy` and is 120-380x too large.
//! 3. **End-of-range stiffening** on every bushing axis: onset at the level's
//!    share `c_i Q0` of the Vasavada, Li & Delp 1998 (Spine 23:412, Table 2)
//!    one-side range of motion, `Q0 = ROM / sum(c)`, where `c_i` is the level's
//!    coupling ratio in the model; law `-sign(q) K (exp(u) - 1 - u)`,
//!    `u = (|q| - c_i Q0) / (c_i S)` with `K` = [`EOR_MOMENT_NM`] = 8 N m and
//!    `S` = [`EOR_SCALE_RAD`] = 0.0625 rad (design values to calibrate on NBDL
//!    15 g: extra moment 13 N m at 5 deg and 100 N m at 10 deg past the onset).
//!    Below the onset the bushings are unchanged (they already reach the
//!    Vasavada ranges at 0.4-3.2 N m).
//!
//! 4. **NBDL reference points** as markers (sensors): `t1_ao`, the T1
//!    anatomical origin (anterior-superior corner of the T1 body) at
//!    [`T1_AO_IN_THORAX`], and `head_ao`, the head anatomical origin midway
//!    between the ear canals, at [`HEAD_AO_IN_SKULL`]. They name the points
//!    the NBDL comparisons use (`collic_control::nbdl`); they add no force.
//!
//! The derivation is a research note of the project (ARCHITECTURE.md points to
//! the numbers); the per-vertebra masses and inertias from de Jager 1996 or van
//! der Horst 2002 could not be consulted and are not used.

use crate::{EndOfRange, Function, JointKind, Model, ModelError};

/// Total C1..C7 mass of the variant (kg).
pub const NECK_MASS_KG: f64 = 0.954;
/// Neck slice semi-axes (m).
pub const NECK_SEMI_AXIS_M: f64 = 0.06;
/// End-of-range moment scale per level (N m).
pub const EOR_MOMENT_NM: f64 = 8.0;
/// End-of-range angle scale of the whole region (rad), spread over levels by their ratio.
pub const EOR_SCALE_RAD: f64 = 0.0625;
/// Vasavada 1998 one-side ranges of motion (deg) per independent coordinate.
pub const VASAVADA_ONE_SIDE_DEG: [(&str, f64); 6] = [
    ("pitch1", 20.0),
    ("pitch2", 41.0),
    ("roll1", 6.5),
    ("roll2", 33.5),
    ("yaw1", 38.5),
    ("yaw2", 27.5),
];

/// The C7-T1 joint centre of HYOID 1.2 in the thorax (`spine`) frame (m):
/// the location of joint `auxt1jnt` in its parent.
pub const C7_T1_JOINT_IN_THORAX: [f64; 3] = [-0.0475, 0.3613, 0.0];

/// T1 anatomical origin (anterior-superior corner of the T1 body) in the
/// thorax frame of HYOID 1.2 (m): the T1 attachment of longus colli
/// (C5-T1 part), on the anterior face of the T1 body just below the
/// C7-T1 disc, 5 mm anterior and 3.5 mm inferior of the joint centre.
/// An estimate from the model's own geometry (the model has no bone
/// surfaces).
pub const T1_AO_IN_THORAX: [f64; 3] = [-0.04239, 0.35783, 0.0];

/// Head anatomical origin (midway between the ear canals, on the
/// Frankfort plane) in the skull frame of HYOID 1.2 (m): the skull mass
/// centre (0.0173, 0.063, 0) minus the mean offset of the head CG from
/// the ear canals, 8 mm anterior and 31 mm superior (Beier et al. 1979,
/// as quoted in the NBDL folders' READMEs), taking the skull frame's x-y
/// plane as Frankfort-aligned in the neutral posture (an assumption).
pub const HEAD_AO_IN_SKULL: [f64; 3] = [0.0093, 0.032, 0.0];

/// Add (or move) the NBDL reference-point markers `t1_ao` (thorax) and
/// `head_ao` (skull). Errors when the model has no `spine` or `skull` body.
pub fn add_nbdl_markers(m: &mut Model) -> Result<(), ModelError> {
    for (name, body, at) in [
        ("t1_ao", "spine", T1_AO_IN_THORAX),
        ("head_ao", "skull", HEAD_AO_IN_SKULL),
    ] {
        if m.body(body).is_none() {
            return Err(ModelError::Invalid(format!(
                "NBDL markers: the model has no `{body}` body for marker `{name}`"
            )));
        }
        m.sensors.retain(|s| s.name != name);
        m.sensors.push(crate::Sensor {
            name: name.into(),
            body: body.into(),
            location: at,
        });
    }
    Ok(())
}

const VERTEBRAE: [&str; 7] = [
    "cerv1", "cerv2", "cerv3", "cerv4", "cerv5", "cerv6", "cerv7",
];

/// Slope of a coordinate (joint-function or coupler) relative to its
/// independent coordinate, and that coordinate's name.
fn level_ratio(m: &Model, joint_coord: &str, func: &Function) -> Option<(String, f64)> {
    let s = match func {
        Function::Linear { slope, .. } => *slope,
        _ => return None,
    };
    if let Some(c) = m.couplers.iter().find(|c| c.dependent == joint_coord) {
        if let Function::Linear { slope, .. } = c.function {
            return Some((c.independent.clone(), s * slope));
        }
        return None;
    }
    Some((joint_coord.to_string(), s))
}

/// Coupling ratio of every bushing axis: bushing axes x, y, z <-> joint
/// rotation axes about x, y, z of the joint whose child is frame2's body,
/// as (independent coordinate, ratio); and the sum of |ratio| per
/// independent coordinate.
#[allow(clippy::type_complexity)]
fn bushing_ratios(
    m: &Model,
) -> Result<
    (
        Vec<[Option<(String, f64)>; 3]>,
        std::collections::HashMap<String, f64>,
    ),
    ModelError,
> {
    let mut per_bushing = vec![];
    let mut sums: std::collections::HashMap<String, f64> = Default::default();
    for b in &m.bushings {
        let joint = m
            .joints
            .iter()
            .find(|j| j.child.body == b.frame2.body)
            .ok_or_else(|| {
                ModelError::Invalid(format!("bushing `{}`: no joint for frame2", b.name))
            })?;
        let JointKind::Custom { axes } = &joint.kind else {
            return Err(ModelError::Invalid(format!(
                "bushing `{}`: joint `{}` is not a custom joint",
                b.name, joint.name
            )));
        };
        let mut ratios: [Option<(String, f64)>; 3] = [None, None, None];
        for ax in axes {
            let Some(cn) = &ax.coordinate else { continue };
            let k = ax.axis.iter().position(|x| x.abs() > 0.999);
            if let Some(k) = k {
                ratios[k] = level_ratio(m, cn, &ax.function);
            }
        }
        for (name, c) in ratios.iter().flatten() {
            *sums.entry(name.clone()).or_default() += c.abs();
        }
        per_bushing.push(ratios);
    }
    Ok((per_bushing, sums))
}

/// Derive the impact-loading variant of HYOID 1.2 (see the module docs).
pub fn impact(base: &Model) -> Result<Model, ModelError> {
    let mut m = base.clone();
    let total: f64 = VERTEBRAE
        .iter()
        .map(|n| m.body(n).map(|b| b.mass).unwrap_or(0.0))
        .sum();
    if total <= 0.0 {
        return Err(ModelError::Invalid(
            "impact variant: the model has no vertebral bodies cerv1..cerv7".into(),
        ));
    }
    let scale = NECK_MASS_KG / total;
    for name in VERTEBRAE {
        let own = m.joints.iter().find(|j| j.child.body == name).cloned();
        let above = m.joints.iter().find(|j| j.parent.body == name).cloned();
        let (Some(own), Some(above)) = (own, above) else {
            return Err(ModelError::Invalid(format!(
                "impact variant: body `{name}` lacks a joint below or above"
            )));
        };
        let h = (above.parent.translation[1] - own.child.translation[1]).abs();
        let (a, bb) = (NECK_SEMI_AXIS_M, NECK_SEMI_AXIS_M);
        let Some(body) = m.bodies.iter_mut().find(|b| b.name == name) else {
            continue;
        };
        body.mass *= scale;
        let mass = body.mass;
        body.inertia = [
            mass * (bb * bb / 4.0 + h * h / 12.0),
            mass * (a * a + bb * bb) / 4.0,
            mass * (a * a / 4.0 + h * h / 12.0),
            0.0,
            0.0,
            0.0,
        ];
    }
    let (per_bushing, sums) = bushing_ratios(&m)?;
    for (b, ratios) in m.bushings.iter_mut().zip(per_bushing) {
        let mut eor = EndOfRange {
            lower: [0.0; 3],
            upper: [0.0; 3],
            stiffness: [0.0; 3],
            scale: [1.0; 3],
            source: "collic impact variant: onset = level share of Vasavada 1998 Table 2 one-side ROM; K = 8 N m, S = 0.0625 rad (design values)".into(),
        };
        for (k, r) in ratios.iter().enumerate() {
            let Some((name, c)) = r else { continue };
            let Some(&(_, deg)) = VASAVADA_ONE_SIDE_DEG.iter().find(|(n, _)| n == name) else {
                continue;
            };
            let sum = sums.get(name).copied().unwrap_or(1.0);
            let q0 = deg.to_radians() / sum;
            let c = c.abs();
            eor.lower[k] = -c * q0;
            eor.upper[k] = c * q0;
            eor.stiffness[k] = EOR_MOMENT_NM;
            eor.scale[k] = c * EOR_SCALE_RAD;
        }
        b.end_of_range = Some(eor);
    }
    for (name, deg) in VASAVADA_ONE_SIDE_DEG {
        let sum = sums.get(name).copied().unwrap_or(1.0);
        if let Some(c) = m.coordinates.iter_mut().find(|c| c.name == name) {
            let q0 = deg.to_radians() / sum;
            c.range = [-q0, q0];
        }
    }
    add_nbdl_markers(&mut m)?;
    m.name = format!("{}-impact", base.name);
    m.version = format!("{}-impact.1", base.version);
    m.description = format!(
        "{} - impact-loading variant: realistic vertebral masses and inertias, end-of-range bushing stiffening reaching the Vasavada 1998 ranges of motion",
        base.description
    );
    m.provenance.notes.extend([
        format!("Vertebral masses C1..C7 scaled by {scale:.4} to {NECK_MASS_KG} kg: de Leva 1996 (J Biomech 29:1223, Table 4) head+neck 6.94% of 75.7 kg minus the 4.3 kg skull."),
        "Vertebral inertias: elliptic-cylinder neck slices, semi-axes 0.06 m (assumed), heights from the joint offsets; the file's diag(0.02, 0.08, 0.02) kg m^2 is physically impossible.".into(),
        "End-of-range stiffening: onsets at each level's share of the Vasavada, Li & Delp 1998 (Spine 23:412, Table 2) one-side ranges; K = 8 N m, S = 0.0625 rad are design values to calibrate.".into(),
        "Coordinate ranges set to the symmetric Vasavada one-side ranges.".into(),
        "Markers t1_ao (T1 anatomical origin, estimated at the longus colli T1 attachment) and head_ao (between the ear canals: head CG - (8, 31) mm, Beier 1979) name the NBDL comparison points; they add no force.".into(),
    ]);
    m.validate()?;
    Ok(m)
}

/// The passive properties of the `nbdl` variant: the design values of the
/// [`impact`] variant (rather than measurements) that the NBDL volunteer
/// runs calibrate. Flexion-extension (bushing z axis) only: the frontal runs
/// do not load lateral bending or axial rotation, which keep the impact
/// values. "Lower" is the C2-T1 region (coordinate `pitch2`, bushings
/// Spine-C7 .. C3-C2), "upper" the C0-C2 region (`pitch1`, C2-C1 and
/// C1-skull).
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct NbdlPassive {
    /// Onset of the lower-neck end-of-range stiffening, as a multiple of its
    /// Vasavada 1998 static range (impact: 1).
    pub lower_onset: f64,
    /// Lower-neck end-of-range moment scale `K` (N m; impact: 8).
    pub lower_moment_nm: f64,
    /// Lower-neck end-of-range angle scale `S` of the region (rad; impact: 0.0625).
    pub lower_scale_rad: f64,
    /// Upper-neck onset multiple (impact: 1).
    pub upper_onset: f64,
    /// Upper-neck moment scale `K` (N m; impact: 8).
    pub upper_moment_nm: f64,
    /// Upper-neck angle scale `S` (rad; impact: 0.0625).
    pub upper_scale_rad: f64,
    /// Bushing damping as a multiple of the bushing stiffness (s; HYOID: 0.1).
    pub damping_s: f64,
}

impl NbdlPassive {
    /// Parameter names, in [`NbdlPassive::to_vec`] order.
    pub const NAMES: [&'static str; 7] = [
        "lower_onset",
        "lower_moment_nm",
        "lower_scale_rad",
        "upper_onset",
        "upper_moment_nm",
        "upper_scale_rad",
        "damping_s",
    ];

    /// Search bounds of the calibration, in [`NbdlPassive::NAMES`] order:
    /// onsets 0.5-2.5 x the static range, `K` 0.5-100 N m, `S` 0.01-1 rad
    /// (0.6-57 deg), damping 0.005-0.5 s.
    pub const BOUNDS: [(f64, f64); 7] = [
        (0.5, 2.5),
        (0.5, 100.0),
        (0.01, 1.0),
        (0.5, 2.5),
        (0.5, 100.0),
        (0.01, 1.0),
        (0.005, 0.5),
    ];

    /// The impact variant's design values.
    pub fn design() -> NbdlPassive {
        NbdlPassive {
            lower_onset: 1.0,
            lower_moment_nm: EOR_MOMENT_NM,
            lower_scale_rad: EOR_SCALE_RAD,
            upper_onset: 1.0,
            upper_moment_nm: EOR_MOMENT_NM,
            upper_scale_rad: EOR_SCALE_RAD,
            damping_s: 0.1,
        }
    }

    /// The values in [`NbdlPassive::NAMES`] order.
    pub fn to_vec(&self) -> Vec<f64> {
        vec![
            self.lower_onset,
            self.lower_moment_nm,
            self.lower_scale_rad,
            self.upper_onset,
            self.upper_moment_nm,
            self.upper_scale_rad,
            self.damping_s,
        ]
    }

    /// From values in [`NbdlPassive::NAMES`] order; checks count and range.
    pub fn from_slice(v: &[f64]) -> Result<NbdlPassive, ModelError> {
        if v.len() != Self::NAMES.len() {
            return Err(ModelError::Invalid(format!(
                "nbdl variant: {} passive values for {} parameters",
                v.len(),
                Self::NAMES.len()
            )));
        }
        for ((name, (lo, hi)), x) in Self::NAMES.iter().zip(Self::BOUNDS).zip(v) {
            if !(x.is_finite() && *x >= lo && *x <= hi) {
                return Err(ModelError::Invalid(format!(
                    "nbdl variant: `{name}` = {x} is outside [{lo}, {hi}]"
                )));
            }
        }
        Ok(NbdlPassive {
            lower_onset: v[0],
            lower_moment_nm: v[1],
            lower_scale_rad: v[2],
            upper_onset: v[3],
            upper_moment_nm: v[4],
            upper_scale_rad: v[5],
            damping_s: v[6],
        })
    }
}

/// Derive the NBDL variant: the [`impact`] variant with passive properties
/// `p` (see [`NbdlPassive`]); `notes` are appended to the provenance (the
/// fit that produced `p`: runs, objective, seed, command).
pub fn nbdl_with(base: &Model, p: &NbdlPassive, notes: &[String]) -> Result<Model, ModelError> {
    NbdlPassive::from_slice(&p.to_vec())?;
    let mut m = impact(base)?;
    let (ratios, _) = bushing_ratios(&m)?;
    for (b, r) in m.bushings.iter_mut().zip(&ratios) {
        b.rotational_damping = [
            p.damping_s * b.rotational_stiffness[0],
            p.damping_s * b.rotational_stiffness[1],
            p.damping_s * b.rotational_stiffness[2],
        ];
        let (Some((coord, c)), Some(e)) = (&r[2], b.end_of_range.as_mut()) else {
            continue;
        };
        let (onset, k, s) = match coord.as_str() {
            "pitch1" => (p.upper_onset, p.upper_moment_nm, p.upper_scale_rad),
            "pitch2" => (p.lower_onset, p.lower_moment_nm, p.lower_scale_rad),
            _ => continue,
        };
        e.lower[2] *= onset;
        e.upper[2] *= onset;
        e.stiffness[2] = k;
        e.scale[2] = c.abs() * s;
        e.source = format!(
            "collic nbdl variant: flexion-extension onset {onset:.4} x the level share of Vasavada 1998 Table 2, \
             K = {k:.4} N m, S = {s:.5} rad (fitted on NBDL frontal runs); other axes as the impact variant"
        );
    }
    let values = NbdlPassive::NAMES
        .iter()
        .zip(p.to_vec())
        .map(|(n, v)| format!("{n} = {v:.5}"))
        .collect::<Vec<_>>()
        .join(", ");
    m.name = format!("{}-nbdl", base.name);
    // The version names the values (as recorded, 5 decimals), so parameter
    // sets fitted on two different variants never share a model version.
    m.version = format!(
        "{}-nbdl.{}",
        base.version,
        &crate::osim::sha256_hex(values.as_bytes())[..8]
    );
    m.description = format!(
        "{} - NBDL variant: the impact variant with its design passive properties (end-of-range onset, K, S \
         per neck region in flexion-extension, bushing damping) fitted on NBDL frontal volunteer runs",
        base.description
    );
    m.provenance
        .notes
        .push(format!("NBDL passive properties: {values}."));
    m.provenance.notes.extend(notes.iter().cloned());
    m.validate()?;
    Ok(m)
}
