//! The stage functions of one model evaluation, MuJoCo style: an immutable
//! [`SimModel`] and a preallocated mutable [`Data`].
//!
//! | stage | reads | writes |
//! |---|---|---|
//! | [`fwd_position`] | `q`, `p` | body poses, Jacobians, muscle path lengths, bushing angles |
//! | [`fwd_velocity`] | `qd`, `pd`, `pdd` | body velocities, bias accelerations, muscle velocities, fibre states |
//! | [`fwd_actuation`] | `act` | muscle forces, generalised forces `tau` |
//! | [`fwd_acceleration`] | all of the above | mass matrix, bias, `qdd` |
//!
//! Equations of motion (Kane's method on the coupled manifold):
//! `M(q) qdd = tau - h(q, qd, p, pd, pdd)` with
//! `M = sum_b m J_c^T J_c + J_w^T I_w J_w` and
//! `h = sum_b J_c^T m (a0_c - g) + J_w^T (I_w w0dot + w x I_w w)`,
//! where `J_c`, `J_w` are the body mass-centre and angular-velocity Jacobians
//! with respect to the independent coordinates and `a0`, `w0dot` the
//! accelerations at `qdd = 0` (velocity products and prescribed thorax motion).
//!
//! What the loops skip, because it is zero by construction: Jacobian
//! columns outside a body's [`SimBody::cols`] (the thorax has none, so its
//! path points and bushing ends are never projected), within-body path
//! segments ([`crate::compile::PathPlan`]), products with identity frames.
//! Nothing here allocates; the muscle, path and joint-angle loops are
//! compiled twice by [`crate::dispatch!`] (x86-64-v3 and baseline).

use crate::compile::{SimBody, SimModel, LANES};
use crate::math::{atan2, post_rotate, quaternion, sin_cos, M3, V3};
use crate::muscle::{fibres, tendon_forces, FiberState, Fibres};

/// Preallocated per-simulation state and intermediate results.
#[derive(Debug, Clone)]
pub struct Data {
    /// Independent coordinates (input).
    pub q: Vec<f64>,
    /// Independent speeds (input).
    pub qd: Vec<f64>,
    /// Prescribed coordinates (input).
    pub p: Vec<f64>,
    /// Prescribed speeds (input).
    pub pd: Vec<f64>,
    /// Prescribed accelerations (input).
    pub pdd: Vec<f64>,
    /// Muscle activations (input, 0..1).
    pub act: Vec<f64>,
    /// Body rotation matrices body->ground (position stage).
    pub rot: Vec<M3>,
    /// Body origins in ground (position stage).
    pub origin: Vec<V3>,
    /// Body mass centres in ground (position stage).
    pub com: Vec<V3>,
    /// Angular Jacobian columns, `nb * nq`, body-major (position stage).
    pub jw: Vec<V3>,
    /// Origin Jacobian columns (position stage).
    pub jo: Vec<V3>,
    /// Mass-centre Jacobian columns (position stage).
    pub jc: Vec<V3>,
    /// World rotation axes of each body's joint, 3 per body (position stage).
    axes: Vec<V3>,
    /// Joint axis values, one per [`crate::compile::AxisTable`] slot (the
    /// rotation angles, 3 per body, first; position stage), then the sines
    /// and cosines of the rotation angles (position stage).
    axis_val: Vec<f64>,
    /// Joint axis rates and prescribed-only accelerations per slot (velocity stage).
    axis_rate: Vec<f64>,
    axis_acc: Vec<f64>,
    sin: Vec<f64>,
    cos: Vec<f64>,
    /// Angular velocities (velocity stage).
    pub omega: Vec<V3>,
    /// Origin velocities (velocity stage).
    pub vel: Vec<V3>,
    /// Mass-centre velocities (velocity stage).
    pub vcom: Vec<V3>,
    /// Angular accelerations at `qdd = 0` (velocity stage).
    pub omegad0: Vec<V3>,
    /// Origin accelerations at `qdd = 0` (velocity stage).
    pub acc0: Vec<V3>,
    /// Mass-centre accelerations at `qdd = 0` (velocity stage).
    pub acom0: Vec<V3>,
    /// Cross-body path segments, one per lane of [`crate::compile::PathPlan`]
    /// (position stage): lengths, unit vectors from start to end point, the
    /// points' offsets from their body origins in ground (x, y, z rows).
    seg_len: Vec<f64>,
    seg_dir: [Vec<f64>; 3],
    seg_ra: [Vec<f64>; 3],
    seg_rb: [Vec<f64>; 3],
    /// Segment lengthening rates (velocity stage) and tensions (actuation stage).
    seg_rate: Vec<f64>,
    seg_tension: Vec<f64>,
    /// Musculotendon lengths (position stage).
    pub mt_length: Vec<f64>,
    /// Musculotendon lengthening velocities (velocity stage).
    pub mt_velocity: Vec<f64>,
    /// Fibre states (velocity stage); see [`Data::fiber`].
    pub fibres: Fibres,
    /// Muscle tendon forces (actuation stage).
    pub force: Vec<f64>,
    /// Bushing X-Y-Z deflection angles (position stage).
    pub bushing_angle: Vec<V3>,
    /// Bushing deflection rates (velocity stage).
    pub bushing_rate: Vec<V3>,
    /// Bushing frame 2 in ground and the inverse rate matrix `N(angle)` (position stage).
    bushing_frame2: Vec<M3>,
    bushing_rate_inv: Vec<M3>,
    /// Body force accumulators (actuation stage).
    body_force: Vec<V3>,
    body_moment: Vec<V3>,
    /// Generalised applied forces: muscles + bushings (actuation stage).
    pub tau: Vec<f64>,
    /// Generalised muscle forces (actuation stage).
    pub tau_muscle: Vec<f64>,
    /// Generalised bushing forces (actuation stage).
    pub tau_bushing: Vec<f64>,
    /// Mass matrix, row-major `nq x nq` (acceleration stage).
    pub mass: Vec<f64>,
    /// Bias forces `h` (acceleration stage).
    pub bias: Vec<f64>,
    /// Accelerations (acceleration stage).
    pub qdd: Vec<f64>,
    /// Power of non-conservative applied forces: bushing damping and muscles (actuation stage).
    pub power_nc: f64,
    chol: Vec<f64>,
    tmp: Vec<V3>,
}

impl Data {
    /// Allocate everything a model needs.
    pub fn new(m: &SimModel) -> Data {
        let nb = m.bodies.len();
        let nq = m.nq();
        let nm = m.nm();
        let nl = m.paths.width();
        let xyz = || [vec![0.0; nl], vec![0.0; nl], vec![0.0; nl]];
        let nbu = m.bushings.len();
        let v3 = |n: usize| vec![V3::zeros(); n];
        Data {
            q: vec![0.0; nq],
            qd: vec![0.0; nq],
            p: vec![0.0; m.np()],
            pd: vec![0.0; m.np()],
            pdd: vec![0.0; m.np()],
            act: vec![0.0; nm],
            rot: vec![M3::identity(); nb],
            origin: v3(nb),
            com: v3(nb),
            jw: v3(nb * nq),
            jo: v3(nb * nq),
            jc: v3(nb * nq),
            axes: v3(nb * 3),
            axis_val: vec![0.0; m.axis_table.len()],
            axis_rate: vec![0.0; m.axis_table.len()],
            axis_acc: vec![0.0; m.axis_table.len()],
            sin: vec![0.0; nb * 3],
            cos: vec![0.0; nb * 3],
            omega: v3(nb),
            vel: v3(nb),
            vcom: v3(nb),
            omegad0: v3(nb),
            acc0: v3(nb),
            acom0: v3(nb),
            seg_len: vec![0.0; nl],
            seg_dir: xyz(),
            seg_ra: xyz(),
            seg_rb: xyz(),
            seg_rate: vec![0.0; nl],
            seg_tension: vec![0.0; nl],
            mt_length: vec![0.0; nm],
            mt_velocity: vec![0.0; nm],
            fibres: Fibres::new(nm),
            force: vec![0.0; nm],
            bushing_angle: v3(nbu),
            bushing_rate: v3(nbu),
            bushing_frame2: vec![M3::identity(); nbu],
            bushing_rate_inv: vec![M3::identity(); nbu],
            body_force: v3(nb),
            body_moment: v3(nb),
            tau: vec![0.0; nq],
            tau_muscle: vec![0.0; nq],
            tau_bushing: vec![0.0; nq],
            mass: vec![0.0; nq * nq],
            bias: vec![0.0; nq],
            qdd: vec![0.0; nq],
            power_nc: 0.0,
            chol: vec![0.0; nq * nq],
            tmp: v3(nq),
        }
    }

    /// Number of Jacobian columns (the independent coordinates; the
    /// prescribed thorax motion enters through the velocity recursion).
    #[inline]
    pub fn ncols(&self) -> usize {
        self.q.len()
    }

    /// Point velocity of a point `pos` (ground) fixed in body `b`.
    #[inline]
    pub fn point_velocity(&self, b: usize, pos: &V3) -> V3 {
        self.vel[b] + self.omega[b].cross(&(pos - self.origin[b]))
    }

    /// Fibre state of muscle `i` (velocity stage).
    pub fn fiber(&self, i: usize) -> FiberState {
        self.fibres.get(i)
    }
}

#[inline(always)]
fn col3(v: &[Vec<f64>; 3], i: usize) -> V3 {
    V3::new(v[0][i], v[1][i], v[2][i])
}

crate::dispatch! {
/// Position stage: poses, Jacobians, path geometry, bushing angles.
pub fn fwd_position(m: &SimModel, d: &mut Data) {
    let nq = d.q.len();
    joint_angles(m, d);
    for (bi, b) in m.bodies.iter().enumerate() {
        body_pose(d, bi, b, nq, m.axis_table.trans_first[bi]);
    }
    segments_position(m, d);
    bushings_position(m, d);
}
}

/// Joint axis values (one pass over the axis table), then the rotation
/// angles' sines and cosines in one loop.
#[inline(always)]
fn joint_angles(m: &SimModel, d: &mut Data) {
    let t = &m.axis_table;
    let v = &mut d.axis_val[..t.c.len()];
    v.copy_from_slice(&t.c);
    for &(slot, i, a) in &t.q_terms {
        v[slot] += a * d.q[i];
    }
    for &(slot, i, b) in &t.p_terms {
        v[slot] += b * d.p[i];
    }
    let n = d.sin.len();
    let (a, s, c) = (&d.axis_val[..n], &mut d.sin[..n], &mut d.cos[..n]);
    for i in 0..n {
        let (si, ci) = sin_cos(a[i]);
        s[i] = si;
        c[i] = ci;
    }
}

/// Bushing deflection angles, frame-2 orientations and inverse rate matrices.
#[inline(always)]
fn bushings_position(m: &SimModel, d: &mut Data) {
    for (k, bu) in m.bushings.iter().enumerate() {
        let frame = |body: Option<usize>, r: &M3, identity: bool| match (body, identity) {
            (Some(b), true) => d.rot[b],
            (Some(b), false) => d.rot[b] * r,
            (None, _) => *r,
        };
        let r1 = frame(bu.body1, &bu.r1, bu.r1_identity);
        let r2 = frame(bu.body2, &bu.r2, bu.r2_identity);
        let (q, n) = angles_and_rate_inverse(&(r1.transpose() * r2));
        d.bushing_angle[k] = q;
        d.bushing_frame2[k] = r2;
        d.bushing_rate_inv[k] = n;
    }
}

/// X-Y-Z angles of `r = Rx(a) Ry(b) Rz(c)` and `N(angles)` (see
/// [`crate::math::xyz_rate_inverse`]), with the sines and cosines of `b`
/// and `c` read off `r` instead of recomputed: `sin b = r02`, `cos b =
/// |(r00, r01)|`, `cos c = r00 / cos b`, `sin c = -r01 / cos b`
/// (branch-free [`atan2`], no libm call).
#[inline(always)]
fn angles_and_rate_inverse(r: &M3) -> (V3, M3) {
    let (r00, r01, r02) = (r[(0, 0)], r[(0, 1)], r[(0, 2)]);
    let cb = (r00 * r00 + r01 * r01).sqrt();
    let q = V3::new(
        atan2(-r[(1, 2)], r[(2, 2)]),
        atan2(r02, cb),
        atan2(-r01, r00),
    );
    let ic = 1.0 / cb;
    let (cc, sc, sb) = (r00 * ic, -r01 * ic, r02);
    let n = M3::new(
        cc * ic,
        -sc * ic,
        0.0,
        sc,
        cc,
        0.0,
        -sb * cc * ic,
        sb * sc * ic,
        1.0,
    );
    (q, n)
}

/// The entries of a rotation matrix as scalars, row-major.
#[inline(always)]
fn entries(r: &M3) -> [f64; 9] {
    [
        r[(0, 0)],
        r[(0, 1)],
        r[(0, 2)],
        r[(1, 0)],
        r[(1, 1)],
        r[(1, 2)],
        r[(2, 0)],
        r[(2, 1)],
        r[(2, 2)],
    ]
}

/// `r * (x, y, z)` with `r` as [`entries`].
#[inline(always)]
fn mul(r: &[f64; 9], x: f64, y: f64, z: f64) -> (f64, f64, f64) {
    (
        r[0] * x + r[1] * y + r[2] * z,
        r[3] * x + r[4] * y + r[5] * z,
        r[6] * x + r[7] * y + r[8] * z,
    )
}

/// `a x b`.
#[inline(always)]
fn cross(a: (f64, f64, f64), b: (f64, f64, f64)) -> (f64, f64, f64) {
    (
        a.1 * b.2 - a.2 * b.1,
        a.2 * b.0 - a.0 * b.2,
        a.0 * b.1 - a.1 * b.0,
    )
}

/// `a . b` (in `V3::dot`'s order).
#[inline(always)]
fn dot(a: (f64, f64, f64), b: (f64, f64, f64)) -> f64 {
    a.0 * b.0 + a.1 * b.1 + a.2 * b.2
}

#[inline(always)]
fn tuple(v: &V3) -> (f64, f64, f64) {
    (v.x, v.y, v.z)
}

/// Blocks `blocks` of path segments (one body-pair group), position stage:
/// lengths, unit vectors, the points' offsets from their body origins,
/// each block's lanes computed as vectors. The arrays are the whole plan's
/// in blocks of [`LANES`] (chunked once per evaluation, not per group).
#[allow(clippy::too_many_arguments)]
#[inline(always)]
fn segment_geometry(
    rm: (&[f64; 9], &[f64; 9]),
    o: ((f64, f64, f64), (f64, f64, f64)),
    blocks: std::ops::Range<usize>,
    [ax, ay, az]: [&[[f64; LANES]]; 3],
    [bx, by, bz]: [&[[f64; LANES]]; 3],
    len: &mut [[f64; LANES]],
    [dx, dy, dz]: [&mut [[f64; LANES]]; 3],
    [rax, ray, raz]: [&mut [[f64; LANES]]; 3],
    [rbx, rby, rbz]: [&mut [[f64; LANES]]; 3],
) {
    let (ra_m, rb_m) = rm;
    let (oa, ob) = o;
    for k in blocks {
        let (ax, ay, az, bx, by, bz) = (ax[k], ay[k], az[k], bx[k], by[k], bz[k]);
        let mut o = [[0.0; LANES]; 10];
        for l in 0..LANES {
            let a = mul(ra_m, ax[l], ay[l], az[l]);
            let b = mul(rb_m, bx[l], by[l], bz[l]);
            let vx = (ob.0 + b.0) - (oa.0 + a.0);
            let vy = (ob.1 + b.1) - (oa.1 + a.1);
            let vz = (ob.2 + b.2) - (oa.2 + a.2);
            let len = (vx * vx + vy * vy + vz * vz).sqrt();
            let inv = 1.0 / len;
            o[0][l] = len;
            o[1][l] = vx * inv;
            o[2][l] = vy * inv;
            o[3][l] = vz * inv;
            (o[4][l], o[5][l], o[6][l]) = a;
            (o[7][l], o[8][l], o[9][l]) = b;
        }
        len[k] = o[0];
        dx[k] = o[1];
        dy[k] = o[2];
        dz[k] = o[3];
        rax[k] = o[4];
        ray[k] = o[5];
        raz[k] = o[6];
        rbx[k] = o[7];
        rby[k] = o[8];
        rbz[k] = o[9];
    }
}

/// The first `nb` blocks of [`LANES`] of a slice (compile-time block
/// length, so indexing a block needs one bounds check, hoisted by `nb`).
#[inline(always)]
fn blocks(x: &[f64], nb: usize) -> &[[f64; LANES]] {
    &x.as_chunks::<LANES>().0[..nb]
}

/// Mutable [`blocks`].
#[inline(always)]
fn blocks_mut(x: &mut [f64], nb: usize) -> &mut [[f64; LANES]] {
    &mut x.as_chunks_mut::<LANES>().0[..nb]
}

/// [`blocks`] of x, y, z rows.
#[inline(always)]
fn blocks3(v: &[Vec<f64>; 3], nb: usize) -> [&[[f64; LANES]]; 3] {
    [blocks(&v[0], nb), blocks(&v[1], nb), blocks(&v[2], nb)]
}

/// [`blocks_mut`] of x, y, z rows.
#[inline(always)]
fn blocks3_mut(v: &mut [Vec<f64>; 3], nb: usize) -> [&mut [[f64; LANES]]; 3] {
    let [x, y, z] = v;
    [blocks_mut(x, nb), blocks_mut(y, nb), blocks_mut(z, nb)]
}

/// The blocks of a group's lane range (a multiple of [`LANES`]).
#[inline(always)]
fn block_range(r: &std::ops::Range<usize>) -> std::ops::Range<usize> {
    r.start / LANES..r.end / LANES
}

/// Path segments, position stage: per body-pair group (both bodies' poses
/// read once), lengths, unit vectors and the points' offsets from their
/// body origins; then the musculotendon lengths.
#[inline(always)]
fn segments_position(m: &SimModel, d: &mut Data) {
    let pl = &m.paths;
    let nb = pl.width() / LANES;
    let (la, lb) = (blocks3(&pl.local_a, nb), blocks3(&pl.local_b, nb));
    let len = blocks_mut(&mut d.seg_len, nb);
    let [dx, dy, dz] = blocks3_mut(&mut d.seg_dir, nb);
    let [rax, ray, raz] = blocks3_mut(&mut d.seg_ra, nb);
    let [rbx, rby, rbz] = blocks3_mut(&mut d.seg_rb, nb);
    for (ba, bb, r) in &pl.groups {
        segment_geometry(
            (&entries(&d.rot[*ba]), &entries(&d.rot[*bb])),
            (tuple(&d.origin[*ba]), tuple(&d.origin[*bb])),
            block_range(r),
            la,
            lb,
            len,
            [&mut *dx, &mut *dy, &mut *dz],
            [&mut *rax, &mut *ray, &mut *raz],
            [&mut *rbx, &mut *rby, &mut *rbz],
        );
    }
    d.mt_length.copy_from_slice(&pl.fixed_length);
    for &(lane, mi) in &pl.lanes {
        d.mt_length[mi] += d.seg_len[lane];
    }
}

/// One group of path segments (its `blocks`), velocity stage:
/// `u . (v_b - v_a)`, each block's lanes as vectors (the arrays the whole
/// plan's in blocks of [`LANES`]).
#[inline(always)]
fn segment_rates(
    a: ((f64, f64, f64), (f64, f64, f64)),
    b: ((f64, f64, f64), (f64, f64, f64)),
    blocks: std::ops::Range<usize>,
    [dx, dy, dz]: [&[[f64; LANES]]; 3],
    [rax, ray, raz]: [&[[f64; LANES]]; 3],
    [rbx, rby, rbz]: [&[[f64; LANES]]; 3],
    rate: &mut [[f64; LANES]],
) {
    let ((va, wa), (vb, wb)) = (a, b);
    for k in blocks {
        let mut o = [0.0; LANES];
        for l in 0..LANES {
            let ca = cross(wa, (rax[k][l], ray[k][l], raz[k][l]));
            let cb = cross(wb, (rbx[k][l], rby[k][l], rbz[k][l]));
            let ux = (vb.0 + cb.0) - (va.0 + ca.0);
            let uy = (vb.1 + cb.1) - (va.1 + ca.1);
            let uz = (vb.2 + cb.2) - (va.2 + ca.2);
            o[l] = dx[k][l] * ux + dy[k][l] * uy + dz[k][l] * uz;
        }
        rate[k] = o;
    }
}

/// Path segments, velocity stage: lengthening rates (`v = v_body + w x r`)
/// per body-pair group, then the musculotendon velocities.
#[inline(always)]
fn segments_velocity(m: &SimModel, d: &mut Data) {
    let pl = &m.paths;
    let nb = pl.width() / LANES;
    let (u, ra, rb) = (
        blocks3(&d.seg_dir, nb),
        blocks3(&d.seg_ra, nb),
        blocks3(&d.seg_rb, nb),
    );
    let rate = blocks_mut(&mut d.seg_rate, nb);
    for (ba, bb, r) in &pl.groups {
        segment_rates(
            (tuple(&d.vel[*ba]), tuple(&d.omega[*ba])),
            (tuple(&d.vel[*bb]), tuple(&d.omega[*bb])),
            block_range(r),
            u,
            ra,
            rb,
            rate,
        );
    }
    d.mt_velocity.fill(0.0);
    for &(lane, mi) in &pl.lanes {
        d.mt_velocity[mi] += d.seg_rate[lane];
    }
}

/// One body-pair group (its `blocks`): the sums over its lanes of the
/// tension's force `t u` and its moments `r_a x f`, `r_b x f` (lane by
/// lane, in order; the arrays the whole plan's in blocks of [`LANES`]).
#[inline(always)]
fn group_wrench(
    blocks: std::ops::Range<usize>,
    t: &[[f64; LANES]],
    [dx, dy, dz]: [&[[f64; LANES]]; 3],
    [rax, ray, raz]: [&[[f64; LANES]]; 3],
    [rbx, rby, rbz]: [&[[f64; LANES]]; 3],
) -> [f64; 9] {
    // Per block of LANES: the nine channels of every lane as vectors
    // (independent lanes), then added to the sums lane by lane, in order.
    let mut s = [-0.0; 9];
    for k in blocks {
        let mut o = [[0.0; LANES]; 9];
        for l in 0..LANES {
            let f = (t[k][l] * dx[k][l], t[k][l] * dy[k][l], t[k][l] * dz[k][l]);
            let ma = cross((rax[k][l], ray[k][l], raz[k][l]), f);
            let mb = cross((rbx[k][l], rby[k][l], rbz[k][l]), f);
            (o[0][l], o[1][l], o[2][l]) = f;
            (o[3][l], o[4][l], o[5][l]) = ma;
            (o[6][l], o[7][l], o[8][l]) = mb;
        }
        for l in 0..LANES {
            for c in 0..9 {
                s[c] += o[c][l];
            }
        }
    }
    s
}

/// Path segments, actuation stage: per body-pair group the sums of its
/// lanes' forces and moments added to the two body wrenches (padding lanes
/// have zero tension).
#[inline(always)]
fn segments_force(m: &SimModel, d: &mut Data) {
    let pl = &m.paths;
    d.seg_tension.fill(0.0);
    for &(lane, mi) in &pl.lanes {
        d.seg_tension[lane] = d.force[mi];
    }
    let nb = pl.width() / LANES;
    let t = blocks(&d.seg_tension, nb);
    let (u, ra, rb) = (
        blocks3(&d.seg_dir, nb),
        blocks3(&d.seg_ra, nb),
        blocks3(&d.seg_rb, nb),
    );
    for (ba, bb, r) in &pl.groups {
        let s = group_wrench(block_range(r), t, u, ra, rb);
        let f = V3::new(s[0], s[1], s[2]);
        d.body_force[*ba] += f;
        d.body_moment[*ba] += V3::new(s[3], s[4], s[5]);
        d.body_force[*bb] -= f;
        d.body_moment[*bb] -= V3::new(s[6], s[7], s[8]);
    }
}

/// Pose and Jacobians of body `bi` from its parent's, over the body's
/// Jacobian columns only.
#[inline(always)]
fn body_pose(d: &mut Data, bi: usize, b: &SimBody, nq: usize, trans_first: usize) {
    let (rp, op) = match b.parent {
        Some(p) => (d.rot[p], d.origin[p]),
        None => (M3::identity(), V3::zeros()),
    };
    let r_f = if b.r_po_identity { rp } else { rp * b.r_po };
    let p_o = op + rp * b.p_po;
    let mut r_acc = r_f;
    let mut axes = [V3::zeros(); 3];
    for (k, ax) in b.rot.iter().enumerate().take(3) {
        axes[k] = match ax.principal {
            Some(c) => V3::new(r_acc[(0, c)], r_acc[(1, c)], r_acc[(2, c)]),
            None => r_acc * ax.axis,
        };
        let (s, c) = (d.sin[bi * 3 + k], d.cos[bi * 3 + k]);
        r_acc = post_rotate(&r_acc, ax.principal, &ax.axis, s, c);
    }
    d.axes[bi * 3..bi * 3 + 3].copy_from_slice(&axes);
    let r_c = if b.r_co_identity {
        r_acc
    } else {
        r_acc * b.r_co.transpose()
    };
    let mut f_o = p_o;
    for (j, ax) in b.trans.iter().enumerate() {
        let t = d.axis_val[trans_first + j];
        f_o += r_f * ax.axis * t;
    }
    let o_c = f_o - r_c * b.p_co;
    let r1 = f_o - op;
    let r2 = o_c - f_o;
    let rc = r_c * b.com;
    d.rot[bi] = r_c;
    d.origin[bi] = o_c;
    d.com[bi] = o_c + rc;
    // Jacobian columns lo..hi (entries outside are never written: zero).
    let (lo, hi) = (b.cols.start, b.cols.end);
    if lo >= hi {
        return;
    }
    if nq == FIXED_NQ {
        return body_jacobian_fixed::<FIXED_NQ>(d, bi, b, &axes, &r_f, (&r1, &r2, &rc));
    }
    let w = hi - lo;
    let row = bi * nq;
    let (jw_before, jw_rest) = d.jw.split_at_mut(row);
    let (jo_before, jo_rest) = d.jo.split_at_mut(row);
    let jw = &mut jw_rest[lo..hi];
    let jo = &mut jo_rest[lo..hi];
    let jc = &mut d.jc[row + lo..row + hi];
    let zero: [V3; 0] = [];
    let (pw, po): (&[V3], &[V3]) = match b.parent {
        Some(p) => (
            &jw_before[p * nq + lo..p * nq + hi],
            &jo_before[p * nq + lo..p * nq + hi],
        ),
        None => (&zero, &zero),
    };
    // Angular velocity Jacobian: the parent's plus this joint's axes; the
    // joint centre's (in jo for now): the parent origin's plus its
    // translation axes.
    if pw.len() == w {
        jw.copy_from_slice(pw);
        jo.copy_from_slice(po);
    } else {
        jw.fill(V3::zeros());
        jo.fill(V3::zeros());
    }
    for (k, ax) in b.rot.iter().enumerate().take(3) {
        for &(c, s) in &ax.a_nz {
            jw[c - lo] += axes[k] * s;
        }
    }
    for ax in &b.trans {
        for &(c, s) in &ax.a_nz {
            jo[c - lo] += r_f * ax.axis * s;
        }
    }
    for k in 0..w {
        let jf = if pw.len() == w {
            jo[k] + pw[k].cross(&r1)
        } else {
            jo[k]
        };
        let o = jf + jw[k].cross(&r2);
        jo[k] = o;
        jc[k] = o + jw[k].cross(&rc);
    }
}

/// The Jacobian part of [`body_pose`] for `N` coordinates over all `N`
/// columns (zero outside the body's range: the parent's are, and this
/// joint's axes have no coefficients there), compile-time sized.
#[inline(always)]
fn body_jacobian_fixed<const N: usize>(
    d: &mut Data,
    bi: usize,
    b: &SimBody,
    axes: &[V3; 3],
    r_f: &M3,
    (r1, r2, rc): (&V3, &V3, &V3),
) {
    let row = bi * N;
    let (mut jw, mut jo) = ([V3::zeros(); N], [V3::zeros(); N]);
    let mut pw = [V3::zeros(); N];
    if let Some(p) = b.parent {
        if let (Ok(w), Ok(o)) = (
            <&[V3; N]>::try_from(&d.jw[p * N..p * N + N]),
            <&[V3; N]>::try_from(&d.jo[p * N..p * N + N]),
        ) {
            pw = *w;
            jw = *w;
            jo = *o;
        }
    }
    for (k, ax) in b.rot.iter().enumerate().take(3) {
        for &(c, s) in &ax.a_nz {
            if let Some(j) = jw.get_mut(c) {
                *j += axes[k] * s;
            }
        }
    }
    for ax in &b.trans {
        let e = r_f * ax.axis;
        for &(c, s) in &ax.a_nz {
            if let Some(j) = jo.get_mut(c) {
                *j += e * s;
            }
        }
    }
    // Over the body's columns only, at a compile-time width for the
    // HYOID's three-column vertebrae (outside, all three terms are zero).
    let mut jc = [V3::zeros(); N];
    let (lo, hi) = (b.cols.start, b.cols.end);
    match hi.saturating_sub(lo) {
        3 if hi <= N => origin_columns::<3>(
            &mut jo[lo..hi],
            &mut jc[lo..hi],
            &pw[lo..hi],
            &jw[lo..hi],
            (r1, r2, rc),
        ),
        _ => origin_columns::<N>(&mut jo, &mut jc, &pw, &jw, (r1, r2, rc)),
    }
    d.jw[row..row + N].copy_from_slice(&jw);
    d.jo[row..row + N].copy_from_slice(&jo);
    d.jc[row..row + N].copy_from_slice(&jc);
}

/// The origin and mass-centre Jacobian columns of [`body_jacobian_fixed`]
/// over `W` columns: `jo = (jo + pw x r1) + jw x r2`, `jc = jo + jw x rc`
/// (`jo` holding the joint centre's translation columns on entry).
#[inline(always)]
fn origin_columns<const W: usize>(
    jo: &mut [V3],
    jc: &mut [V3],
    pw: &[V3],
    jw: &[V3],
    (r1, r2, rc): (&V3, &V3, &V3),
) {
    let (Ok(jo), Ok(jc), Ok(pw), Ok(jw)) = (
        <&mut [V3; W]>::try_from(jo),
        <&mut [V3; W]>::try_from(jc),
        <&[V3; W]>::try_from(pw),
        <&[V3; W]>::try_from(jw),
    ) else {
        return;
    };
    for k in 0..W {
        let o = (jo[k] + pw[k].cross(r1)) + jw[k].cross(r2);
        jo[k] = o;
        jc[k] = o + jw[k].cross(rc);
    }
}

/// Joint axis rates and prescribed-only accelerations, one pass over the
/// axis table.
#[inline(always)]
fn axis_rates(m: &SimModel, d: &mut Data) {
    let t = &m.axis_table;
    let n = t.c.len();
    let (r, a) = (&mut d.axis_rate[..n], &mut d.axis_acc[..n]);
    r.fill(0.0);
    a.fill(0.0);
    for &(slot, i, c) in &t.q_terms {
        r[slot] += c * d.qd[i];
    }
    for &(slot, i, c) in &t.p_terms {
        r[slot] += c * d.pd[i];
        a[slot] += c * d.pdd[i];
    }
}

crate::dispatch! {
/// Velocity stage: body velocities, accelerations at `qdd = 0`, muscle
/// velocities and fibre states, bushing rates.
pub fn fwd_velocity(m: &SimModel, d: &mut Data) {
    axis_rates(m, d);
    for (bi, b) in m.bodies.iter().enumerate() {
        let (op, wp, vp, wdp, ap) = match b.parent {
            Some(p) => (d.origin[p], d.omega[p], d.vel[p], d.omegad0[p], d.acc0[p]),
            None => (
                V3::zeros(),
                V3::zeros(),
                V3::zeros(),
                V3::zeros(),
                V3::zeros(),
            ),
        };
        let mut w = wp;
        let mut wd = wdp;
        let ax = bi * 3..bi * 3 + 3;
        let (rates, accs, axes) = (&d.axis_rate[ax.clone()], &d.axis_acc[ax.clone()], &d.axes[ax]);
        for ((g, rate), acc) in axes.iter().zip(rates).zip(accs).take(b.rot.len()) {
            let gw = g * *rate;
            wd += w.cross(&gw) + g * *acc;
            w += gw;
        }
        // Joint centre F_o in ground, recovered from the child origin.
        let r2 = d.rot[bi] * b.p_co;
        let f_o = d.origin[bi] + r2;
        let r1 = f_o - op;
        let mut v_f = vp + wp.cross(&r1);
        let mut a_f = ap + wdp.cross(&r1) + wp.cross(&wp.cross(&r1));
        if !b.trans.is_empty() {
            let rp = match b.parent {
                Some(p) => d.rot[p],
                None => M3::identity(),
            };
            let r_f = if b.r_po_identity { rp } else { rp * b.r_po };
            let tf = m.axis_table.trans_first[bi];
            for (j, ax) in b.trans.iter().enumerate() {
                let (rate, acc) = (d.axis_rate[tf + j], d.axis_acc[tf + j]);
                let e = r_f * ax.axis;
                v_f += e * rate;
                a_f += wp.cross(&(e * rate)) * 2.0 + e * acc;
            }
        }
        let r2 = -r2; // o_c - F_o
        d.omega[bi] = w;
        d.omegad0[bi] = wd;
        d.vel[bi] = v_f + w.cross(&r2);
        d.acc0[bi] = a_f + wd.cross(&r2) + w.cross(&w.cross(&r2));
        let rc = d.com[bi] - d.origin[bi];
        d.vcom[bi] = d.vel[bi] + w.cross(&rc);
        d.acom0[bi] = d.acc0[bi] + wd.cross(&rc) + w.cross(&w.cross(&rc));
    }
    segments_velocity(m, d);
    fibres(&m.fibres, &d.mt_length, &d.mt_velocity, &mut d.fibres);
    for (k, bu) in m.bushings.iter().enumerate() {
        let w1 = bu.body1.map(|b| d.omega[b]).unwrap_or_else(V3::zeros);
        let w2 = bu.body2.map(|b| d.omega[b]).unwrap_or_else(V3::zeros);
        let wrel = d.bushing_frame2[k].transpose() * (w2 - w1);
        d.bushing_rate[k] = d.bushing_rate_inv[k] * wrel;
    }
}
}

/// End-of-range generalised force and potential for one axis:
/// `f = -sign(q) k (exp(u) - 1 - u)`, `u = d / s`, `d` the excess over the
/// onset. Zero value and slope at the onset, exponential beyond.
#[inline]
pub fn end_of_range(q: f64, lower: f64, upper: f64, k: f64, s: f64) -> (f64, f64) {
    let (d, sign) = if q > upper {
        (q - upper, 1.0)
    } else if q < lower {
        (lower - q, -1.0)
    } else {
        return (0.0, 0.0);
    };
    let u = d / s;
    let em1 = u.exp_m1();
    (-sign * k * (em1 - u), k * s * (em1 - u - 0.5 * u * u))
}

/// Bushing generalised forces (in deflection coordinates): elastic and damping.
#[inline]
pub fn bushing_forces(m: &SimModel, d: &Data, k: usize) -> (V3, V3) {
    let bu = &m.bushings[k];
    let q = d.bushing_angle[k];
    let mut f_el = -bu.k.component_mul(&q);
    if let Some([lo, hi, ks, sc]) = &bu.eor {
        for a in 0..3 {
            f_el[a] += end_of_range(q[a], lo[a], hi[a], ks[a], sc[a]).0;
        }
    }
    (f_el, -bu.c.component_mul(&d.bushing_rate[k]))
}

/// Bushing potential energy (J).
pub fn bushing_energy(m: &SimModel, d: &Data, k: usize) -> f64 {
    let bu = &m.bushings[k];
    let q = d.bushing_angle[k];
    let mut pe = 0.5 * bu.k.dot(&q.component_mul(&q));
    if let Some([lo, hi, ks, sc]) = &bu.eor {
        for a in 0..3 {
            pe += end_of_range(q[a], lo[a], hi[a], ks[a], sc[a]).1;
        }
    }
    pe
}

crate::dispatch! {
/// Actuation stage: muscle forces at `d.act` and the generalised forces of
/// muscles and bushings.
pub fn fwd_actuation(m: &SimModel, d: &mut Data) {
    let nq = d.q.len();
    tendon_forces(&m.fibres, &d.fibres, &d.act, &mut d.force);
    let mut muscle_power = 0.0;
    for mi in 0..m.nm() {
        muscle_power -= d.force[mi] * d.mt_velocity[mi];
    }
    d.body_force.fill(V3::zeros());
    d.body_moment.fill(V3::zeros());
    segments_force(m, d);
    d.tau_muscle.fill(0.0);
    d.tau_bushing.fill(0.0);
    let fixed = nq == FIXED_NQ;
    for (bi, b) in m.bodies.iter().enumerate() {
        let (f, mo) = (d.body_force[bi], d.body_moment[bi]);
        if fixed {
            // Over the body's columns only (the others are zero), with a
            // compile-time width for the HYOID's three-column vertebrae.
            let (lo, hi) = (b.cols.start, b.cols.end);
            let row = bi * FIXED_NQ;
            let (ff, mm) = (tuple(&f), tuple(&mo));
            match hi.saturating_sub(lo) {
                0 => {}
                3 => project_fixed::<3>(
                    &mut d.tau_muscle[lo..],
                    &d.jo[row + lo..],
                    &d.jw[row + lo..],
                    ff,
                    mm,
                ),
                _ => project_fixed::<FIXED_NQ>(
                    &mut d.tau_muscle,
                    &d.jo[row..row + FIXED_NQ],
                    &d.jw[row..row + FIXED_NQ],
                    ff,
                    mm,
                ),
            }
            continue;
        }
        for c in b.cols.clone() {
            d.tau_muscle[c] += d.jo[bi * nq + c].dot(&f) + d.jw[bi * nq + c].dot(&mo);
        }
    }
    let mut damp_power = 0.0;
    for (k, bu) in m.bushings.iter().enumerate() {
        let (f_el, f_damp) = bushing_forces(m, d, k);
        damp_power += f_damp.dot(&d.bushing_rate[k]);
        // Moment on body 2 in frame-2 coordinates: B^-T f = N^T f.
        let m2 = d.bushing_rate_inv[k].transpose() * (f_el + f_damp);
        let mw = d.bushing_frame2[k] * m2;
        if fixed {
            let w = tuple(&mw);
            for (body, sign) in [(bu.body2, 1.0), (bu.body1, -1.0)] {
                let Some(b) = body else { continue };
                // sign * x is exact, so this is `+= dot` / `-= dot`; over
                // the body's columns (the others are zero), three-column
                // vertebrae at a compile-time width
                let (lo, hi) = (m.bodies[b].cols.start, m.bodies[b].cols.end);
                let row = b * FIXED_NQ;
                match hi.saturating_sub(lo) {
                    0 => {}
                    3 => bushing_columns::<3>(&mut d.tau_bushing[lo..], &d.jw[row + lo..], sign, w),
                    _ => bushing_columns::<FIXED_NQ>(&mut d.tau_bushing, &d.jw[row..], sign, w),
                }
            }
            continue;
        }
        if let Some(b2) = bu.body2 {
            for c in m.bodies[b2].cols.clone() {
                d.tau_bushing[c] += d.jw[b2 * nq + c].dot(&mw);
            }
        }
        if let Some(b1) = bu.body1 {
            for c in m.bodies[b1].cols.clone() {
                d.tau_bushing[c] -= d.jw[b1 * nq + c].dot(&mw);
            }
        }
    }
    for i in 0..nq {
        d.tau[i] = d.tau_muscle[i] + d.tau_bushing[i];
    }
    d.power_nc = muscle_power + damp_power;
}
}

/// `tau[c] += jo[c] . f + jw[c] . m` over the first `N` columns of the
/// slices (a body's range, or all columns: those outside a body's range
/// are zero and add zeros).
#[inline(always)]
fn project_fixed<const N: usize>(
    tau: &mut [f64],
    jo: &[V3],
    jw: &[V3],
    f: (f64, f64, f64),
    mo: (f64, f64, f64),
) {
    let (tau, jo, jw) = (&mut tau[..N], &jo[..N], &jw[..N]);
    for c in 0..N {
        tau[c] += dot(tuple(&jo[c]), f) + dot(tuple(&jw[c]), mo);
    }
}

/// `tau[c] += sign * (jw[c] . w)` over the first `N` columns of the slices.
#[inline(always)]
fn bushing_columns<const N: usize>(tau: &mut [f64], jw: &[V3], sign: f64, w: (f64, f64, f64)) {
    let (tau, jw) = (&mut tau[..N], &jw[..N]);
    for c in 0..N {
        tau[c] += sign * dot(tuple(&jw[c]), w);
    }
}

/// Acceleration stage: mass matrix, bias forces and `qdd`. Returns `false`
/// when the mass matrix is not positive definite.
pub fn fwd_acceleration(m: &SimModel, d: &mut Data) -> bool {
    mass_and_bias(m, d);
    solve_qdd(d)
}

/// Solve `M qdd = tau - h` with the current `mass`, `bias`, `tau`.
pub fn solve_qdd(d: &mut Data) -> bool {
    let nq = d.q.len();
    if !cholesky(&d.mass, &mut d.chol, nq) {
        return false;
    }
    resolve_qdd(d);
    true
}

/// Solve `M qdd = tau - h` again after a change of `tau` only (the
/// factorisation of the last [`solve_qdd`] is reused).
pub fn resolve_qdd(d: &mut Data) {
    let nq = d.q.len();
    for i in 0..nq {
        d.qdd[i] = d.tau[i] - d.bias[i];
    }
    cholesky_solve(&d.chol, &mut d.qdd, nq);
}

/// Compute `M` and `h` into `d.mass`, `d.bias` with the model's gravity.
pub fn mass_and_bias(m: &SimModel, d: &mut Data) {
    mass_and_bias_with_gravity(m, d, &m.gravity)
}

crate::dispatch! {
/// Compute `M` and `h` into `d.mass`, `d.bias` with gravity `g`.
pub fn mass_and_bias_with_gravity(m: &SimModel, d: &mut Data, g: &V3) {
    if d.q.len() == FIXED_NQ {
        return mass_and_bias_fixed::<FIXED_NQ>(m, d, g);
    }
    mass_and_bias_general(m, d, g)
}
}

/// [`mass_and_bias_with_gravity`] for any coordinate count, runtime sized.
#[inline(always)]
fn mass_and_bias_general(m: &SimModel, d: &mut Data, g: &V3) {
    let nq = d.q.len();
    d.mass.fill(0.0);
    d.bias.fill(0.0);
    for (bi, b) in m.bodies.iter().enumerate() {
        let (lo, hi) = (b.cols.start, b.cols.end);
        if lo >= hi || b.mass == 0.0 && b.inertia == M3::zeros() {
            continue;
        }
        let w = hi - lo;
        let r = d.rot[bi];
        let iw = r * b.inertia * r.transpose();
        let jw = &d.jw[bi * nq + lo..bi * nq + hi];
        let jc = &d.jc[bi * nq + lo..bi * nq + hi];
        let tmp = &mut d.tmp[..w];
        for j in 0..w {
            tmp[j] = iw * jw[j];
        }
        for i in 0..w {
            let (jci, jwi) = (jc[i], jw[i]);
            let row = &mut d.mass[(lo + i) * nq + lo..(lo + i) * nq + hi];
            for j in i..w {
                row[j] += b.mass * jci.dot(&jc[j]) + jwi.dot(&tmp[j]);
            }
        }
        let f = (d.acom0[bi] - g) * b.mass;
        let wb = d.omega[bi];
        let n = iw * d.omegad0[bi] + wb.cross(&(iw * wb));
        let bias = &mut d.bias[lo..hi];
        for i in 0..w {
            bias[i] += jc[i].dot(&f) + jw[i].dot(&n);
        }
    }
    for i in 0..nq {
        for j in 0..i {
            d.mass[i * nq + j] = d.mass[j * nq + i];
        }
    }
}

/// The coordinate count with compile-time-sized kernels (the HYOID
/// models' six independent coordinates); other counts take the general
/// runtime-sized loops.
const FIXED_NQ: usize = 6;

/// [`mass_and_bias_with_gravity`] for `N` coordinates, compile-time sized
/// (the loops unrolled, no bounds checks). Each body adds its terms over
/// its own column range only ([`SimBody::cols`]; the Jacobian columns
/// outside it are zero and would add zeros), with a compile-time width
/// for the common widths: the HYOID's six lower vertebrae move with three
/// of the six coordinates, so their `J^T M J` terms are 3x3 (6 entries)
/// instead of 6x6 (21). Every matrix entry gets the same terms in the same
/// order as over all `N` columns: the result is bit-identical.
#[inline(always)]
fn mass_and_bias_fixed<const N: usize>(m: &SimModel, d: &mut Data, g: &V3) {
    let mut mass = [[0.0; N]; N];
    let mut bias = [0.0; N];
    for (bi, b) in m.bodies.iter().enumerate() {
        if b.cols.is_empty() || b.mass == 0.0 && b.inertia == M3::zeros() {
            continue;
        }
        let r = d.rot[bi];
        let iw = r * b.inertia * r.transpose();
        let f = (d.acom0[bi] - g) * b.mass;
        let wb = d.omega[bi];
        let n = iw * d.omegad0[bi] + wb.cross(&(iw * wb));
        let row = bi * N;
        let (lo, hi) = (b.cols.start, b.cols.end.min(N));
        let (jw, jc) = (&d.jw[row + lo..row + hi], &d.jc[row + lo..row + hi]);
        let body = BodyTerms {
            mass: b.mass,
            iw: &iw,
            f: &f,
            n: &n,
        };
        match hi - lo {
            1 => body.add::<1, N>(&mut mass, &mut bias, lo, jw, jc),
            2 => body.add::<2, N>(&mut mass, &mut bias, lo, jw, jc),
            3 => body.add::<3, N>(&mut mass, &mut bias, lo, jw, jc),
            4 => body.add::<4, N>(&mut mass, &mut bias, lo, jw, jc),
            _ => body.add::<N, N>(
                &mut mass,
                &mut bias,
                0,
                &d.jw[row..row + N],
                &d.jc[row..row + N],
            ),
        }
    }
    let out = &mut d.mass[..N * N];
    for i in 0..N {
        for j in 0..N {
            // the upper triangle, mirrored
            out[i * N + j] = if j >= i { mass[i][j] } else { mass[j][i] };
        }
    }
    d.bias[..N].copy_from_slice(&bias);
}

/// One body's share of the mass matrix and bias ([`mass_and_bias_fixed`]):
/// mass, world inertia `I_w`, and the mass-centre force `m (a0_c - g)` and
/// moment `I_w w0dot + w x I_w w` that the bias projects.
struct BodyTerms<'a> {
    mass: f64,
    iw: &'a M3,
    f: &'a V3,
    n: &'a V3,
}

impl BodyTerms<'_> {
    /// Add `m J_c^T J_c + J_w^T I_w J_w` into `mass[lo..lo + W][lo..lo + W]`
    /// (upper triangle) and `J_c^T f + J_w^T n` into `bias[lo..lo + W]`,
    /// with `jw`, `jc` the body's `W` columns from `lo` (`lo + W <= N`;
    /// other widths add nothing).
    #[inline(always)]
    fn add<const W: usize, const N: usize>(
        &self,
        mass: &mut [[f64; N]; N],
        bias: &mut [f64; N],
        lo: usize,
        jw: &[V3],
        jc: &[V3],
    ) {
        let (Ok(jw), Ok(jc)) = (<&[V3; W]>::try_from(jw), <&[V3; W]>::try_from(jc)) else {
            return;
        };
        let (Some(rows), Some(bias)) = (mass.get_mut(lo..lo + W), bias.get_mut(lo..lo + W)) else {
            return;
        };
        let mut tmp = [V3::zeros(); W];
        for j in 0..W {
            tmp[j] = self.iw * jw[j];
        }
        for (i, row) in rows.iter_mut().enumerate() {
            let row = &mut row[lo..lo + W];
            for j in i..W {
                row[j] += self.mass * jc[i].dot(&jc[j]) + jw[i].dot(&tmp[j]);
            }
        }
        for i in 0..W {
            bias[i] += jc[i].dot(self.f) + jw[i].dot(self.n);
        }
    }
}

/// In-place Cholesky factorisation `a = L L^T` into `l` (row-major, lower).
pub fn cholesky(a: &[f64], l: &mut [f64], n: usize) -> bool {
    for i in 0..n {
        // rows as slices (rows above `i` done, row `i` being written)
        let (done, rest) = l.split_at_mut(i * n);
        let li = &mut rest[..n];
        let ai = &a[i * n..i * n + n];
        for j in 0..i {
            let lj = &done[j * n..j * n + n];
            let mut s = ai[j];
            for k in 0..j {
                s -= li[k] * lj[k];
            }
            li[j] = s / lj[j];
        }
        let mut s = ai[i];
        for k in 0..i {
            s -= li[k] * li[k];
        }
        if s <= 0.0 || !s.is_finite() {
            return false;
        }
        li[i] = s.sqrt();
    }
    true
}

/// Solve `L L^T x = b` in place.
pub fn cholesky_solve(l: &[f64], b: &mut [f64], n: usize) {
    let (l, b) = (&l[..n * n], &mut b[..n]);
    for i in 0..n {
        let li = &l[i * n..i * n + n];
        let mut s = b[i];
        for k in 0..i {
            s -= li[k] * b[k];
        }
        b[i] = s / li[i];
    }
    for i in (0..n).rev() {
        let mut s = b[i];
        for k in i + 1..n {
            s -= l[k * n + i] * b[k];
        }
        b[i] = s / l[i * n + i];
    }
}

/// Run all four stages.
pub fn forward(m: &SimModel, d: &mut Data) -> bool {
    fwd_position(m, d);
    fwd_velocity(m, d);
    fwd_actuation(m, d);
    fwd_acceleration(m, d)
}

/// Muscle moment arms `r = -dL/dq` (m or m/rad) at the current position
/// stage, written row-major `nm x nq` into `out`.
pub fn moment_arms(m: &SimModel, d: &Data, out: &mut [f64]) {
    let nq = d.q.len();
    let pl = &m.paths;
    out[..m.nm() * nq].fill(0.0);
    for (ba, bb, r) in &pl.groups {
        for &(lane, mi) in pl.lanes.iter().filter(|(l, _)| r.contains(l)) {
            let row = &mut out[mi * nq..(mi + 1) * nq];
            let u = col3(&d.seg_dir, lane);
            // A unit tension pulls the start point along u, the end point back.
            for (b, ra, sign) in [
                (*ba, col3(&d.seg_ra, lane), 1.0),
                (*bb, col3(&d.seg_rb, lane), -1.0),
            ] {
                let mom = ra.cross(&u);
                for c in m.bodies[b].cols.clone() {
                    row[c] += sign * (d.jo[b * nq + c].dot(&u) + d.jw[b * nq + c].dot(&mom));
                }
            }
        }
    }
}

/// Kinetic energy of the moving bodies (J).
pub fn kinetic_energy(m: &SimModel, d: &Data) -> f64 {
    let mut e = 0.0;
    for (bi, b) in m.bodies.iter().enumerate() {
        if bi == m.thorax {
            continue;
        }
        let r = d.rot[bi];
        let w = d.omega[bi];
        let wl = r.transpose() * w;
        e += 0.5 * b.mass * d.vcom[bi].norm_squared() + 0.5 * wl.dot(&(b.inertia * wl));
    }
    e
}

/// Gravitational plus bushing potential energy (J).
pub fn potential_energy(m: &SimModel, d: &Data) -> f64 {
    let mut e = 0.0;
    for (bi, b) in m.bodies.iter().enumerate() {
        if bi != m.thorax {
            e -= b.mass * m.gravity.dot(&d.com[bi]);
        }
    }
    for k in 0..m.bushings.len() {
        e += bushing_energy(m, d, k);
    }
    e
}

/// Rotation of the head relative to the thorax frame and the relative angular
/// velocity expressed in the thorax frame.
pub fn head_relative(m: &SimModel, d: &Data) -> (M3, V3) {
    let rt = d.rot[m.thorax];
    let rh = d.rot[m.head];
    let rel = rt.transpose() * rh;
    let w = rt.transpose() * (d.omega[m.head] - d.omega[m.thorax]);
    (rel, w)
}

/// Head mass-centre linear acceleration and angular acceleration (ground).
pub fn head_accelerations(m: &SimModel, d: &Data) -> (V3, V3) {
    let nq = d.ncols();
    let h = m.head;
    let mut a = d.acom0[h];
    let mut al = d.omegad0[h];
    for c in m.bodies[h].cols.clone() {
        a += d.jc[h * nq + c] * d.qdd[c];
        al += d.jw[h * nq + c] * d.qdd[c];
    }
    (a, al)
}

/// Head mass centre relative to the T1 point, in the thorax frame (m).
pub fn head_rel_t1(m: &SimModel, d: &Data) -> V3 {
    let rt = d.rot[m.thorax];
    let t1 = d.origin[m.thorax] + rt * m.t1_point;
    rt.transpose() * (d.com[m.head] - t1)
}

/// Quaternion of the head in ground.
pub fn head_quaternion(m: &SimModel, d: &Data) -> [f64; 4] {
    quaternion(&d.rot[m.head])
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The compile-time-sized mass matrix and bias (each body over its
    /// own columns, at its compile-time width) are the runtime-sized
    /// loops', bit for bit, at a general state.
    #[test]
    fn fixed_mass_matrix_and_bias_match_the_general_loops_bit_for_bit() {
        let path = concat!(env!("CARGO_MANIFEST_DIR"), "/../../models/hyoid-1.2.json");
        let model = collic_model::Model::load(path.as_ref()).expect("models/hyoid-1.2.json");
        let m = SimModel::new(&model).expect("compile");
        assert_eq!(m.nq(), FIXED_NQ);
        // the narrow path is taken: some bodies move with 3 of the 6 coordinates
        assert!(m.bodies.iter().any(|b| b.cols.len() == 3));
        let mut d = Data::new(&m);
        for (i, q) in d.q.iter_mut().enumerate() {
            *q = 0.1 * (i as f64 + 1.0).sin();
        }
        for (i, v) in d.qd.iter_mut().enumerate() {
            *v = 0.7 * (2.0 * i as f64 + 0.3).cos();
        }
        for (i, v) in d.pd.iter_mut().enumerate() {
            *v = 0.05 * (i as f64 + 0.5).sin();
        }
        for (i, v) in d.pdd.iter_mut().enumerate() {
            *v = 2.0 * (i as f64 + 0.2).cos();
        }
        fwd_position(&m, &mut d);
        fwd_velocity(&m, &mut d);
        let g = V3::new(0.0, -9.80665, 0.0);
        mass_and_bias_fixed::<FIXED_NQ>(&m, &mut d, &g);
        let (mass, bias) = (d.mass.clone(), d.bias.clone());
        assert!(mass.iter().all(|x| x.is_finite()) && mass[0] > 0.0);
        d.mass.fill(f64::NAN);
        d.bias.fill(f64::NAN);
        mass_and_bias_general(&m, &mut d, &g);
        let bits = |v: &[f64]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
        assert_eq!(bits(&mass), bits(&d.mass), "{mass:?}\n{:?}", d.mass);
        assert_eq!(bits(&bias), bits(&d.bias), "{bias:?}\n{:?}", d.bias);
    }
}
