//! Compile a [`collic_model::Model`] into the simulator's [`SimModel`]:
//! welded bodies merged, couplers folded into constant coordinate maps,
//! everything indexed.

use crate::math::{rot_xyz, M3, V3};
use crate::muscle::MuscleParams;
use crate::SimError;
use collic_model::{AxisKind, Function, JointKind, Model};
use std::collections::HashMap;

/// One joint axis of a moving body: value = `a . q + b . p + c`.
#[derive(Debug, Clone)]
pub struct JointAxis {
    /// Unit axis (rotation: in the current joint frame; translation: in the parent joint frame).
    pub axis: V3,
    /// `Some(0 | 1 | 2)` when the axis is exactly x, y or z (closed-form rotation).
    pub principal: Option<usize>,
    /// Coefficients on the independent coordinates.
    pub a: Vec<f64>,
    /// Coefficients on the prescribed (thorax) coordinates.
    pub b: Vec<f64>,
    /// Constant term.
    pub c: f64,
    /// Non-zero entries of `a` as `(index, coefficient)`.
    pub a_nz: Vec<(usize, f64)>,
    /// Non-zero entries of `b`.
    pub b_nz: Vec<(usize, f64)>,
}

impl JointAxis {
    /// Build an axis, recording the non-zero coefficients.
    pub fn new(axis: V3, a: Vec<f64>, b: Vec<f64>, c: f64) -> Self {
        let nz = |v: &[f64]| {
            v.iter()
                .enumerate()
                .filter(|(_, x)| **x != 0.0)
                .map(|(i, x)| (i, *x))
                .collect()
        };
        let principal = [V3::x(), V3::y(), V3::z()].iter().position(|e| *e == axis);
        JointAxis {
            axis,
            principal,
            a_nz: nz(&a),
            b_nz: nz(&b),
            a,
            b,
            c,
        }
    }

    /// Value, rate and prescribed-only acceleration of the axis.
    #[inline]
    pub fn eval(
        &self,
        q: &[f64],
        qd: &[f64],
        p: &[f64],
        pd: &[f64],
        pdd: &[f64],
    ) -> (f64, f64, f64) {
        let mut v = self.c;
        let mut r = 0.0;
        for &(i, a) in &self.a_nz {
            v += a * q[i];
            r += a * qd[i];
        }
        let mut acc = 0.0;
        for &(i, b) in &self.b_nz {
            v += b * p[i];
            r += b * pd[i];
            acc += b * pdd[i];
        }
        (v, r, acc)
    }
}

/// A moving body (welded bodies are merged into it).
#[derive(Debug, Clone)]
pub struct SimBody {
    /// Body name (the weld-group root).
    pub name: String,
    /// Parent moving body; `None` for a body jointed to ground.
    pub parent: Option<usize>,
    /// Joint frame in the parent body: translation.
    pub p_po: V3,
    /// Joint frame in the parent body: orientation.
    pub r_po: M3,
    /// Joint frame in this body: translation.
    pub p_co: V3,
    /// Joint frame in this body: orientation.
    pub r_co: M3,
    /// Rotation axes in composition order.
    pub rot: Vec<JointAxis>,
    /// Translation axes.
    pub trans: Vec<JointAxis>,
    /// Mass (kg), welded bodies included.
    pub mass: f64,
    /// Mass centre in the body frame (m).
    pub com: V3,
    /// Inertia about the mass centre in the body frame (kg m^2).
    pub inertia: M3,
    /// Name of the joint connecting this body to its parent.
    pub joint: String,
    /// Jacobian columns that can be non-zero for this body (the
    /// independent coordinates of its joint and its ancestors' joints,
    /// as a covering range); empty for the thorax.
    pub cols: std::ops::Range<usize>,
    /// `r_po` is the identity (skip the product).
    pub r_po_identity: bool,
    /// `r_co` is the identity (skip the product).
    pub r_co_identity: bool,
}

/// A muscle path point on a moving body.
#[derive(Debug, Clone, Copy)]
pub struct SimPoint {
    /// Moving body index.
    pub body: usize,
    /// Location in that body's frame.
    pub local: V3,
}

/// A compiled muscle.
#[derive(Debug, Clone)]
pub struct SimMuscle {
    /// Name.
    pub name: String,
    /// Force parameters.
    pub params: MuscleParams,
    /// First path point in [`SimModel::points`].
    pub first: usize,
    /// Number of path points.
    pub count: usize,
}

/// A compiled bushing between two frames fixed in moving bodies.
#[derive(Debug, Clone)]
pub struct SimBushing {
    /// Name.
    pub name: String,
    /// Body of frame 1 (`None` = ground).
    pub body1: Option<usize>,
    /// Orientation of frame 1 in its body.
    pub r1: M3,
    /// Body of frame 2.
    pub body2: Option<usize>,
    /// Orientation of frame 2 in its body.
    pub r2: M3,
    /// Stiffness about x, y, z (N m/rad).
    pub k: V3,
    /// Damping about x, y, z (N m s/rad).
    pub c: V3,
    /// End-of-range stiffening: `(lower, upper, stiffness, scale)` per axis.
    pub eor: Option<[V3; 4]>,
    /// `r1` is the identity.
    pub r1_identity: bool,
    /// `r2` is the identity.
    pub r2_identity: bool,
}

/// Vector width the path plan pads its groups to: four `f64` (AVX2).
pub const LANES: usize = 4;

/// The muscle paths as the evaluation loops over them. Only segments whose
/// two points lie on different bodies change length and carry net force
/// onto a body (a within-body segment has a constant length and its two
/// point forces cancel), so only those are stored; their within-body
/// lengths are summed once per muscle. The segments are sorted into groups
/// of one body pair (start on the lower body index), structure-of-arrays,
/// each group padded to a multiple of [`LANES`] (a padding lane repeats the
/// group's first segment and belongs to no muscle), so every kernel reads a
/// group's two body poses once and runs over whole vectors.
#[derive(Debug, Clone, Default)]
pub struct PathPlan {
    /// `(first body, second body, lanes)` of each body-pair group.
    pub groups: Vec<(usize, usize, std::ops::Range<usize>)>,
    /// Start points (on the pair's first body) in its frame, x, y, z per lane.
    pub local_a: [Vec<f64>; 3],
    /// End points (on the pair's second body) in its frame.
    pub local_b: [Vec<f64>; 3],
    /// `(lane, muscle)` of every real (non-padding) lane.
    pub lanes: Vec<(usize, usize)>,
    /// Summed length of each muscle's within-body segments (m).
    pub fixed_length: Vec<f64>,
}

impl PathPlan {
    /// Number of cross-body segments (real lanes).
    pub fn len(&self) -> usize {
        self.lanes.len()
    }

    /// Whether there is no cross-body segment.
    pub fn is_empty(&self) -> bool {
        self.lanes.is_empty()
    }

    /// Number of lanes, padding included.
    pub fn width(&self) -> usize {
        self.local_a[0].len()
    }

    fn new(points: &[SimPoint], muscles: &[SimMuscle]) -> PathPlan {
        let mut p = PathPlan::default();
        // (first body, second body, muscle, start, end), first = lower index.
        let mut segs = vec![];
        for (mi, mu) in muscles.iter().enumerate() {
            let mut fixed = 0.0;
            for k in mu.first..mu.first + mu.count.saturating_sub(1) {
                let (a, b) = (points[k], points[k + 1]);
                if a.body == b.body {
                    fixed += (b.local - a.local).norm();
                } else if a.body < b.body {
                    segs.push((a.body, b.body, mi, a.local, b.local));
                } else {
                    segs.push((b.body, a.body, mi, b.local, a.local));
                }
            }
            p.fixed_length.push(fixed);
        }
        segs.sort_by_key(|s| (s.0, s.1)); // stable: muscle order within a group
        let mut i = 0;
        while i < segs.len() {
            let (ba, bb) = (segs[i].0, segs[i].1);
            let n = segs[i..]
                .iter()
                .take_while(|s| (s.0, s.1) == (ba, bb))
                .count();
            let first = p.width();
            for k in 0..n.div_ceil(LANES) * LANES {
                // padding repeats the group's first segment (finite geometry)
                let s = if k < n { &segs[i + k] } else { &segs[i] };
                for axis in 0..3 {
                    p.local_a[axis].push(s.3[axis]);
                    p.local_b[axis].push(s.4[axis]);
                }
                if k < n {
                    p.lanes.push((first + k, s.2));
                }
            }
            p.groups.push((ba, bb, first..p.width()));
            i += n;
        }
        p
    }
}

/// A point sensor.
#[derive(Debug, Clone)]
pub struct SimSensor {
    /// Name.
    pub name: String,
    /// Point.
    pub point: SimPoint,
}

/// Affine map of a model coordinate from `(q, p)`.
#[derive(Debug, Clone)]
pub struct CoordMap {
    /// Coordinate name.
    pub name: String,
    /// Coefficients on q.
    pub a: Vec<f64>,
    /// Coefficients on p.
    pub b: Vec<f64>,
    /// Constant.
    pub c: f64,
}

/// The immutable, compiled model the simulator runs.
#[derive(Debug, Clone)]
pub struct SimModel {
    /// Model name.
    pub name: String,
    /// Model version.
    pub version: String,
    /// Independent coordinate names (the degrees of freedom).
    pub q_names: Vec<String>,
    /// Ranges of the independent coordinates.
    pub q_ranges: Vec<[f64; 2]>,
    /// Prescribed (thorax) coordinate names.
    pub p_names: Vec<String>,
    /// Whether each prescribed coordinate is an angle (else a length).
    pub p_rotational: Vec<bool>,
    /// Gravity (m/s^2).
    pub gravity: V3,
    /// Moving bodies in tree order (parents first).
    pub bodies: Vec<SimBody>,
    /// All muscle path points.
    pub points: Vec<SimPoint>,
    /// Muscles.
    pub muscles: Vec<SimMuscle>,
    /// Bushings.
    pub bushings: Vec<SimBushing>,
    /// Sensors.
    pub sensors: Vec<SimSensor>,
    /// Muscle groups: name and member indices.
    pub groups: Vec<(String, Vec<usize>)>,
    /// Every model coordinate as a function of `(q, p)`.
    pub coords: Vec<CoordMap>,
    /// Index of the head body.
    pub head: usize,
    /// Index of the thorax (T1) body.
    pub thorax: usize,
    /// T1 reference point in the thorax body frame: the joint centre of the
    /// first neck joint.
    pub t1_point: V3,
    /// The muscle paths' cross-body segments (what the evaluation loops
    /// over), derived from `muscles` and `points`.
    pub paths: PathPlan,
    /// The muscles' force constants, structure-of-arrays, derived from `muscles`.
    pub fibres: crate::muscle::MuscleConstants,
    /// Every joint axis' affine map in one table, derived from `bodies`.
    pub axis_table: AxisTable,
}

/// The affine maps of all joint axes as one flat table, so a stage
/// evaluates every axis value (or rate and acceleration) in one loop.
/// Slot `3 b + k` is rotation axis `k` of body `b` (constant zero where a
/// body has fewer than three), then the bodies' translation axes in order
/// ([`AxisTable::trans_first`]).
#[derive(Debug, Clone, Default)]
pub struct AxisTable {
    /// Constant term per slot.
    pub c: Vec<f64>,
    /// `(slot, independent coordinate, coefficient)`, by slot.
    pub q_terms: Vec<(usize, usize, f64)>,
    /// `(slot, prescribed coordinate, coefficient)`, by slot.
    pub p_terms: Vec<(usize, usize, f64)>,
    /// First translation slot of each body.
    pub trans_first: Vec<usize>,
}

impl AxisTable {
    fn new(bodies: &[SimBody]) -> AxisTable {
        let mut t = AxisTable {
            c: vec![0.0; bodies.len() * 3],
            ..Default::default()
        };
        let add = |t: &mut AxisTable, slot: usize, ax: &JointAxis| {
            t.c[slot] = ax.c;
            t.q_terms.extend(ax.a_nz.iter().map(|&(i, a)| (slot, i, a)));
            t.p_terms.extend(ax.b_nz.iter().map(|&(i, b)| (slot, i, b)));
        };
        for (bi, b) in bodies.iter().enumerate() {
            for (k, ax) in b.rot.iter().enumerate().take(3) {
                add(&mut t, bi * 3 + k, ax);
            }
        }
        for b in bodies {
            t.trans_first.push(t.c.len());
            for ax in &b.trans {
                t.c.push(0.0);
                let slot = t.c.len() - 1;
                add(&mut t, slot, ax);
            }
        }
        t
    }

    /// Number of slots.
    pub fn len(&self) -> usize {
        self.c.len()
    }

    /// Whether there is no slot.
    pub fn is_empty(&self) -> bool {
        self.c.is_empty()
    }
}

fn frame_rot(o: [f64; 3]) -> M3 {
    rot_xyz(o)
}

fn affine(f: &Function, what: &str) -> Result<(f64, f64), SimError> {
    match f {
        Function::Constant { value } => Ok((0.0, *value)),
        Function::Linear { slope, intercept } => Ok((*slope, *intercept)),
        Function::Spline { .. } => Err(SimError::Model(format!(
            "{what}: spline functions with more than 2 points are not supported by collic-sim (only linear couplings)"
        ))),
    }
}

impl SimModel {
    /// Compile and check a model.
    pub fn new(model: &Model) -> Result<SimModel, SimError> {
        model
            .validate()
            .map_err(|e| SimError::Model(e.to_string()))?;
        // Weld groups: map each body to (root body, transform body->root).
        let mut weld_parent: HashMap<&str, (&str, M3, V3)> = HashMap::new();
        for j in &model.joints {
            if let JointKind::Weld = j.kind {
                // X_root_child = X_parent_offset * X_child_offset^-1
                let rp = frame_rot(j.parent.orientation_xyz);
                let rc = frame_rot(j.child.orientation_xyz);
                let r = rp * rc.transpose();
                let p = V3::from(j.parent.translation) - r * V3::from(j.child.translation);
                weld_parent.insert(j.child.body.as_str(), (j.parent.body.as_str(), r, p));
            }
        }
        // Resolve a body to (root, R_root_body, p_root_body).
        let resolve = |name: &str| -> (String, M3, V3) {
            let mut r = M3::identity();
            let mut p = V3::zeros();
            let mut cur = name;
            let mut guard = 0;
            while let Some((par, rr, pp)) = weld_parent.get(cur) {
                // x_par = rr * x_cur + pp; accumulated x_cur = r x + p
                p = rr * p + pp;
                r = rr * r;
                cur = par;
                guard += 1;
                if guard > 64 {
                    break;
                }
            }
            (cur.to_string(), r, p)
        };

        // Coordinates: independent, prescribed, dependent.
        let coupled: HashMap<&str, &collic_model::Coupler> = model
            .couplers
            .iter()
            .map(|c| (c.dependent.as_str(), c))
            .collect();
        let q_names: Vec<String> = model
            .independent_coordinates()
            .into_iter()
            .map(String::from)
            .collect();
        let p_names: Vec<String> = model
            .coordinates
            .iter()
            .filter(|c| c.locked && !coupled.contains_key(c.name.as_str()))
            .map(|c| c.name.clone())
            .collect();
        let nq = q_names.len();
        let np = p_names.len();
        let mut coords = vec![];
        for c in &model.coordinates {
            let mut a = vec![0.0; nq];
            let mut b = vec![0.0; np];
            let mut k = 0.0;
            if let Some(i) = q_names.iter().position(|n| n == &c.name) {
                a[i] = 1.0;
            } else if let Some(i) = p_names.iter().position(|n| n == &c.name) {
                b[i] = 1.0;
            } else if let Some(cp) = coupled.get(c.name.as_str()) {
                let (s, ic) = affine(&cp.function, &format!("coupler `{}`", cp.name))?;
                if let Some(i) = q_names.iter().position(|n| n == &cp.independent) {
                    a[i] = s;
                } else if let Some(i) = p_names.iter().position(|n| n == &cp.independent) {
                    b[i] = s;
                } else {
                    return Err(SimError::Model(format!(
                        "coupler `{}`: independent coordinate `{}` is itself dependent; chained couplers are not supported",
                        cp.name, cp.independent
                    )));
                }
                k = ic;
            }
            coords.push(CoordMap {
                name: c.name.clone(),
                a,
                b,
                c: k,
            });
        }
        let coord_of = |n: &str| coords.iter().find(|c| c.name == n);

        // Moving bodies in tree order from ground.
        let mut bodies: Vec<SimBody> = vec![];
        let mut index: HashMap<String, usize> = HashMap::new();
        let mut pending: Vec<&collic_model::Joint> = model
            .joints
            .iter()
            .filter(|j| !matches!(j.kind, JointKind::Weld))
            .collect();
        let mut progress = true;
        while !pending.is_empty() && progress {
            progress = false;
            let mut rest = vec![];
            for j in pending {
                let (proot, rp_w, pp_w) = resolve(&j.parent.body);
                let parent = if proot == "ground" {
                    None
                } else if let Some(&i) = index.get(&proot) {
                    Some(i)
                } else {
                    rest.push(j);
                    continue;
                };
                progress = true;
                let JointKind::Custom { axes } = &j.kind else {
                    continue;
                };
                let (croot, _, _) = resolve(&j.child.body);
                if croot != j.child.body {
                    return Err(SimError::Model(format!(
                        "joint `{}`: child body `{}` is also welded to another body",
                        j.name, j.child.body
                    )));
                }
                // Parent offset expressed in the parent root body.
                let r_po = rp_w * frame_rot(j.parent.orientation_xyz);
                let p_po = rp_w * V3::from(j.parent.translation) + pp_w;
                let r_co = frame_rot(j.child.orientation_xyz);
                let p_co = V3::from(j.child.translation);
                let mut rot = vec![];
                let mut trans = vec![];
                for (k, ax) in axes.iter().enumerate() {
                    let what = format!("joint `{}` axis {k}", j.name);
                    let (s, ic) = affine(&ax.function, &what)?;
                    let (a, b, c) = match &ax.coordinate {
                        None => (vec![0.0; nq], vec![0.0; np], ic),
                        Some(cn) => {
                            let m = coord_of(cn).ok_or_else(|| {
                                SimError::Model(format!("{what}: unknown coordinate `{cn}`"))
                            })?;
                            (
                                m.a.iter().map(|x| x * s).collect(),
                                m.b.iter().map(|x| x * s).collect(),
                                m.c * s + ic,
                            )
                        }
                    };
                    let axis = JointAxis::new(V3::from(ax.axis).normalize(), a, b, c);
                    match ax.kind {
                        AxisKind::Rotation => {
                            if !trans.is_empty() {
                                return Err(SimError::Model(format!(
                                    "{what}: rotations must come before translations"
                                )));
                            }
                            rot.push(axis)
                        }
                        AxisKind::Translation => trans.push(axis),
                    }
                }
                if !trans.is_empty()
                    && parent.is_some()
                    && trans
                        .iter()
                        .any(|t| t.a.iter().chain(&t.b).any(|&x| x != 0.0))
                {
                    return Err(SimError::Model(format!(
                        "joint `{}`: coordinate-driven translations are supported only on a joint to ground",
                        j.name
                    )));
                }
                if rot.len() > 3 {
                    return Err(SimError::Model(format!(
                        "joint `{}`: at most 3 rotation axes",
                        j.name
                    )));
                }
                let idx = bodies.len();
                index.insert(j.child.body.clone(), idx);
                bodies.push(SimBody {
                    name: j.child.body.clone(),
                    parent,
                    p_po,
                    r_po,
                    p_co,
                    r_co,
                    rot,
                    trans,
                    mass: 0.0,
                    com: V3::zeros(),
                    inertia: M3::zeros(),
                    joint: j.name.clone(),
                    cols: 0..0,
                    r_po_identity: r_po == M3::identity(),
                    r_co_identity: r_co == M3::identity(),
                });
            }
            pending = rest;
        }
        if !pending.is_empty() {
            return Err(SimError::Model(format!(
                "joints not connected to ground: {}",
                pending
                    .iter()
                    .map(|j| j.name.as_str())
                    .collect::<Vec<_>>()
                    .join(", ")
            )));
        }
        // Mass properties: merge each body into its weld root.
        let mut acc: Vec<Vec<(f64, V3, M3)>> = vec![vec![]; bodies.len()];
        for b in &model.bodies {
            let (root, r, p) = resolve(&b.name);
            let Some(&i) = index.get(&root) else {
                if root == "ground" {
                    continue;
                }
                return Err(SimError::Model(format!(
                    "body `{}` is not connected to ground by a joint",
                    b.name
                )));
            };
            let c = r * V3::from(b.mass_center) + p;
            let [ixx, iyy, izz, ixy, ixz, iyz] = b.inertia;
            let ib = M3::new(ixx, ixy, ixz, ixy, iyy, iyz, ixz, iyz, izz);
            acc[i].push((b.mass, c, r * ib * r.transpose()));
        }
        for (i, parts) in acc.into_iter().enumerate() {
            let m: f64 = parts.iter().map(|x| x.0).sum();
            let com = if m > 0.0 {
                parts.iter().map(|x| x.1 * x.0).sum::<V3>() / m
            } else {
                parts.first().map(|x| x.1).unwrap_or_else(V3::zeros)
            };
            let mut inertia = M3::zeros();
            for (mi, ci, ii) in parts {
                let d = ci - com;
                inertia += ii + mi * (M3::identity() * d.dot(&d) - d * d.transpose());
            }
            bodies[i].mass = m;
            bodies[i].com = com;
            bodies[i].inertia = inertia;
        }
        // The thorax is the body jointed to ground; it must be driven by
        // prescribed coordinates only.
        let thorax = bodies
            .iter()
            .position(|b| b.parent.is_none())
            .ok_or_else(|| SimError::Model("no body jointed to ground".into()))?;
        if bodies.iter().filter(|b| b.parent.is_none()).count() != 1 {
            return Err(SimError::Model(
                "exactly one body (the thorax) must be jointed to ground".into(),
            ));
        }
        for ax in bodies[thorax].rot.iter().chain(&bodies[thorax].trans) {
            if ax.a.iter().any(|&x| x != 0.0) {
                return Err(SimError::Model(format!(
                    "joint `{}`: the thorax joint must use locked (prescribed) coordinates only",
                    bodies[thorax].joint
                )));
            }
        }
        let point = |body: &str, loc: [f64; 3], what: &str| -> Result<SimPoint, SimError> {
            let (root, r, p) = resolve(body);
            let &bi = index.get(&root).ok_or_else(|| {
                SimError::Model(format!("{what}: body `{body}` is ground or not connected"))
            })?;
            Ok(SimPoint {
                body: bi,
                local: r * V3::from(loc) + p,
            })
        };
        let mut points = vec![];
        let mut muscles = vec![];
        for m in &model.muscles {
            let first = points.len();
            for (k, pp) in m.path.iter().enumerate() {
                points.push(point(
                    &pp.body,
                    pp.location,
                    &format!("muscle `{}` point {k}", m.name),
                )?);
            }
            muscles.push(SimMuscle {
                name: m.name.clone(),
                params: MuscleParams {
                    f_max: m.max_isometric_force,
                    l_opt: m.optimal_fiber_length,
                    l_slack: m.tendon_slack_length,
                    height: m.optimal_fiber_length * m.pennation_angle_at_optimal.sin(),
                    v_max: m.max_contraction_velocity * m.optimal_fiber_length,
                    e0: m.curves.passive_fiber_strain_at_one_norm_force,
                    width: m.curves.active_force_width_scale,
                    damping: m.curves.fiber_damping,
                },
                first,
                count: m.path.len(),
            });
        }
        let mut bushings = vec![];
        for b in &model.bushings {
            let fr = |f: &collic_model::Frame| -> (Option<usize>, M3) {
                let (root, r, _) = resolve(&f.body);
                (index.get(&root).copied(), r * frame_rot(f.orientation_xyz))
            };
            let (body1, r1) = fr(&b.frame1);
            let (body2, r2) = fr(&b.frame2);
            let eor = b.end_of_range.as_ref().map(|e| {
                [
                    V3::from(e.lower),
                    V3::from(e.upper),
                    V3::from(e.stiffness),
                    V3::from(e.scale),
                ]
            });
            bushings.push(SimBushing {
                name: b.name.clone(),
                body1,
                r1,
                body2,
                r2,
                r1_identity: r1 == M3::identity(),
                r2_identity: r2 == M3::identity(),
                k: V3::from(b.rotational_stiffness),
                c: V3::from(b.rotational_damping),
                eor,
            });
        }
        let mut sensors = vec![];
        for s in &model.sensors {
            sensors.push(SimSensor {
                name: s.name.clone(),
                point: point(&s.body, s.location, &format!("sensor `{}`", s.name))?,
            });
        }
        let groups = model
            .groups
            .iter()
            .map(|g| {
                (
                    g.name.clone(),
                    g.members
                        .iter()
                        .filter_map(|n| model.muscle_index(n))
                        .collect(),
                )
            })
            .collect();
        let head = ["skull", "head"]
            .iter()
            .find_map(|n| index.get(*n).copied())
            .unwrap_or(bodies.len() - 1);
        // T1 point: joint centre of the first joint whose parent is the thorax.
        let t1_point = bodies
            .iter()
            .find(|b| b.parent == Some(thorax))
            .map(|b| b.p_po)
            .unwrap_or_else(V3::zeros);
        let q_ranges = q_names
            .iter()
            .map(|n| {
                model
                    .coordinates
                    .iter()
                    .find(|c| &c.name == n)
                    .map(|c| c.range)
                    .unwrap_or([-1.0, 1.0])
            })
            .collect();
        let p_rotational = p_names
            .iter()
            .map(|n| {
                model
                    .coordinates
                    .iter()
                    .any(|c| &c.name == n && c.kind == collic_model::CoordinateKind::Rotational)
            })
            .collect();
        // Jacobian columns per body: its joint's coordinates and its parent's.
        for i in 0..bodies.len() {
            let mut cols = bodies[i]
                .parent
                .map(|p| bodies[p].cols.clone())
                .unwrap_or(0..0);
            for ax in bodies[i].rot.iter().chain(&bodies[i].trans) {
                for &(c, _) in &ax.a_nz {
                    cols = if cols.is_empty() {
                        c..c + 1
                    } else {
                        cols.start.min(c)..cols.end.max(c + 1)
                    };
                }
            }
            bodies[i].cols = cols;
        }
        let paths = PathPlan::new(&points, &muscles);
        let axis_table = AxisTable::new(&bodies);
        let fibres = crate::muscle::MuscleConstants::new(
            &muscles.iter().map(|m| m.params).collect::<Vec<_>>(),
        );
        Ok(SimModel {
            paths,
            fibres,
            axis_table,
            p_rotational,
            name: model.name.clone(),
            version: model.version.clone(),
            q_names,
            q_ranges,
            p_names,
            gravity: V3::from(model.gravity),
            bodies,
            points,
            muscles,
            bushings,
            sensors,
            groups,
            coords,
            head,
            thorax,
            t1_point,
        })
    }

    /// Number of independent coordinates.
    pub fn nq(&self) -> usize {
        self.q_names.len()
    }

    /// Number of prescribed coordinates.
    pub fn np(&self) -> usize {
        self.p_names.len()
    }

    /// Number of muscles.
    pub fn nm(&self) -> usize {
        self.muscles.len()
    }

    /// Index of an independent coordinate.
    pub fn q_index(&self, name: &str) -> Option<usize> {
        self.q_names.iter().position(|n| n == name)
    }

    /// Index of a prescribed coordinate.
    pub fn p_index(&self, name: &str) -> Option<usize> {
        self.p_names.iter().position(|n| n == name)
    }

    /// Index of a muscle group.
    pub fn group(&self, name: &str) -> Option<&[usize]> {
        self.groups
            .iter()
            .find(|g| g.0 == name)
            .map(|g| g.1.as_slice())
    }

    /// The same model without muscles (passive runs). Edit a model's
    /// muscles or points only through such methods: [`SimModel::paths`] and
    /// [`SimModel::fibres`] are derived from them.
    pub fn without_muscles(&self) -> SimModel {
        let mut m = self.clone();
        m.muscles.clear();
        m.points.clear();
        for g in &mut m.groups {
            g.1.clear();
        }
        m.paths = PathPlan::new(&m.points, &m.muscles);
        m.fibres = crate::muscle::MuscleConstants::new(&[]);
        m
    }

    /// Total mass of the moving (non-thorax) bodies.
    pub fn neck_mass(&self) -> f64 {
        self.bodies
            .iter()
            .enumerate()
            .filter(|(i, _)| *i != self.thorax)
            .map(|(_, b)| b.mass)
            .sum()
    }
}
