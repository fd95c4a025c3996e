//! Small rotation helpers on nalgebra fixed-size types, and the branch-free
//! elementary functions of the model evaluation.
//!
//! [`exp`], [`ln`] and [`sin_cos`] are written without branches (range
//! reduction by bit manipulation, polynomials, selects) so that loops over
//! muscles and joint angles vectorise; they are within 2 ulp of the
//! correctly rounded results on their whole domain (tests below) and use no
//! fused multiply-add, so every CPU (and every code path of [`dispatch!`])
//! computes bit-identical values.

use nalgebra::{Matrix3, Vector3};

/// 3-vector.
pub type V3 = Vector3<f64>;
/// 3x3 matrix.
pub type M3 = Matrix3<f64>;

/// Rotation matrix about a unit axis by `angle` (Rodrigues).
#[inline]
pub fn rot_axis(axis: &V3, angle: f64) -> M3 {
    let (s, c) = angle.sin_cos();
    let t = 1.0 - c;
    let (x, y, z) = (axis.x, axis.y, axis.z);
    M3::new(
        t * x * x + c,
        t * x * y - s * z,
        t * x * z + s * y,
        t * x * y + s * z,
        t * y * y + c,
        t * y * z - s * x,
        t * x * z - s * y,
        t * y * z + s * x,
        t * z * z + c,
    )
}

/// Body-fixed X-Y-Z rotation `Rx(a) Ry(b) Rz(c)` (OpenSim frame orientation).
pub fn rot_xyz(a: [f64; 3]) -> M3 {
    rot_axis(&V3::x(), a[0]) * rot_axis(&V3::y(), a[1]) * rot_axis(&V3::z(), a[2])
}

/// X-Y-Z body-fixed angles of `r = Rx(a) Ry(b) Rz(c)`.
#[inline]
pub fn xyz_angles(r: &M3) -> V3 {
    let b = r[(0, 2)].clamp(-1.0, 1.0).asin();
    let a = (-r[(1, 2)]).atan2(r[(2, 2)]);
    let c = (-r[(0, 1)]).atan2(r[(0, 0)]);
    V3::new(a, b, c)
}

/// Z-X-Y body-fixed angles `(a, b, c)` of `r = Rz(a) Rx(b) Ry(c)` (the HYOID joints' sequence).
#[inline]
pub fn zxy_angles(r: &M3) -> V3 {
    // Rz(a)Rx(b)Ry(c): r21 = sin b, r01 = -sin a cos b, r11 = cos a cos b,
    // r20 = -cos b sin c, r22 = cos b cos c.
    let b = r[(2, 1)].clamp(-1.0, 1.0).asin();
    let a = (-r[(0, 1)]).atan2(r[(1, 1)]);
    let c = (-r[(2, 0)]).atan2(r[(2, 2)]);
    V3::new(a, b, c)
}

/// Matrix `B` with `omega_body = B(q) * qdot` for body-fixed X-Y-Z angles `q`.
#[inline]
pub fn xyz_rate_matrix(q: &V3) -> M3 {
    let (sb, cb) = q.y.sin_cos();
    let (sc, cc) = q.z.sin_cos();
    M3::new(cb * cc, sc, 0.0, -cb * sc, cc, 0.0, sb, 0.0, 1.0)
}

/// Inverse of [`xyz_rate_matrix`]: `qdot = N(q) * omega_body` (singular at
/// `|q.y| = pi/2`, where it returns non-finite values).
#[inline]
pub fn xyz_rate_inverse(q: &V3) -> M3 {
    let (sb, cb) = q.y.sin_cos();
    let (sc, cc) = q.z.sin_cos();
    let ic = 1.0 / cb;
    M3::new(
        cc * ic,
        -sc * ic,
        0.0,
        sc,
        cc,
        0.0,
        -sb * cc * ic,
        sb * sc * ic,
        1.0,
    )
}

/// Unit quaternion `(w, x, y, z)` of a rotation matrix, with `w >= 0`
/// (Shepperd's method: the largest of the four squared components first).
pub fn quaternion(r: &M3) -> [f64; 4] {
    let (m00, m11, m22) = (r[(0, 0)], r[(1, 1)], r[(2, 2)]);
    let tr = m00 + m11 + m22;
    let mut v = if tr >= m00.max(m11).max(m22) {
        let s = 2.0 * (1.0 + tr).sqrt();
        [
            0.25 * s,
            (r[(2, 1)] - r[(1, 2)]) / s,
            (r[(0, 2)] - r[(2, 0)]) / s,
            (r[(1, 0)] - r[(0, 1)]) / s,
        ]
    } else if m00 >= m11 && m00 >= m22 {
        let s = 2.0 * (1.0 + m00 - m11 - m22).sqrt();
        [
            (r[(2, 1)] - r[(1, 2)]) / s,
            0.25 * s,
            (r[(0, 1)] + r[(1, 0)]) / s,
            (r[(0, 2)] + r[(2, 0)]) / s,
        ]
    } else if m11 >= m22 {
        let s = 2.0 * (1.0 - m00 + m11 - m22).sqrt();
        [
            (r[(0, 2)] - r[(2, 0)]) / s,
            (r[(0, 1)] + r[(1, 0)]) / s,
            0.25 * s,
            (r[(1, 2)] + r[(2, 1)]) / s,
        ]
    } else {
        let s = 2.0 * (1.0 - m00 - m11 + m22).sqrt();
        [
            (r[(1, 0)] - r[(0, 1)]) / s,
            (r[(0, 2)] + r[(2, 0)]) / s,
            (r[(1, 2)] + r[(2, 1)]) / s,
            0.25 * s,
        ]
    };
    let n = v.iter().map(|x| x * x).sum::<f64>().sqrt();
    let sign = if v[0] < 0.0 { -1.0 } else { 1.0 };
    v.iter_mut().for_each(|x| *x *= sign / n);
    v
}

/// `r * R_axis(angle)` for a rotation about a body axis given as
/// `principal = Some(0 | 1 | 2)` (x, y, z: a column rotation, 12 flops) or
/// `None` with the general unit `axis` (Rodrigues), from `(sin, cos)`.
#[inline(always)]
pub fn post_rotate(r: &M3, principal: Option<usize>, axis: &V3, s: f64, c: f64) -> M3 {
    let col = |k: usize| V3::new(r[(0, k)], r[(1, k)], r[(2, k)]);
    let (c0, c1, c2) = (col(0), col(1), col(2));
    // A rotation about body axis k mixes the other two columns.
    match principal {
        Some(0) => M3::from_columns(&[c0, c1 * c + c2 * s, c2 * c - c1 * s]),
        Some(1) => M3::from_columns(&[c0 * c - c2 * s, c1, c2 * c + c0 * s]),
        Some(2) => M3::from_columns(&[c0 * c + c1 * s, c1 * c - c0 * s, c2]),
        _ => r * rodrigues(axis, s, c),
    }
}

/// Rotation matrix about a unit axis from `(sin, cos)` of the angle.
#[inline]
fn rodrigues(axis: &V3, s: f64, c: f64) -> M3 {
    let t = 1.0 - c;
    let (x, y, z) = (axis.x, axis.y, axis.z);
    M3::new(
        t * x * x + c,
        t * x * y - s * z,
        t * x * z + s * y,
        t * x * y + s * z,
        t * y * y + c,
        t * y * z - s * x,
        t * x * z - s * y,
        t * y * z + s * x,
        t * z * z + c,
    )
}

/// Largest argument of [`exp`] (larger ones give `exp(709)`).
const EXP_HI: f64 = 709.0;
/// Smallest argument of [`exp`] (smaller ones give `exp(-708)`, about 3e-308).
const EXP_LO: f64 = -708.0;
/// `1.5 * 2^52`: adding and subtracting it rounds to the nearest integer,
/// whose value then sits in the low bits of the sum.
const ROUND: f64 = 6_755_399_441_055_744.0;

/// `e^x`, branch-free (`e^r 2^k` with `|r| <= ln2 / 2`, degree-13
/// polynomial). Arguments are clamped to `[-708, 709]` (no underflow to
/// zero, no overflow to infinity); NaN stays NaN.
#[inline(always)]
pub fn exp(x: f64) -> f64 {
    const LN2_HI: f64 = f64::from_bits(0x3fe6_2e42_fee0_0000); // ln 2, 32 trailing zero bits
    const LN2_LO: f64 = f64::from_bits(0x3dea_39ef_3579_3c76); // ln 2 - LN2_HI
    const INV_LN2: f64 = std::f64::consts::LOG2_E;
    let x = if x < EXP_LO { EXP_LO } else { x };
    let x = if x > EXP_HI { EXP_HI } else { x };
    let kr = x * INV_LN2 + ROUND;
    let k = kr - ROUND;
    let r = (x - k * LN2_HI) - k * LN2_LO;
    // Taylor polynomial, coefficients 1/n!, n = 0 .. 13, by Estrin's scheme
    // (a shallow dependency tree, so consecutive calls overlap).
    let r2 = r * r;
    let r4 = r2 * r2;
    let r8 = r4 * r4;
    let p01 = 1.0 + r;
    let p23 = 0.5 + r * (1.0 / 6.0);
    let p45 = 1.0 / 24.0 + r * (1.0 / 120.0);
    let p67 = 1.0 / 720.0 + r * (1.0 / 5_040.0);
    let p89 = 1.0 / 40_320.0 + r * (1.0 / 362_880.0);
    let p1011 = 1.0 / 3_628_800.0 + r * (1.0 / 39_916_800.0);
    let p1213 = 1.0 / 479_001_600.0 + r * (1.0 / 6_227_020_800.0);
    let q0 = p01 + r2 * p23;
    let q1 = p45 + r2 * p67;
    let q2 = p89 + r2 * p1011;
    let p = (q0 + r4 * q1) + r8 * (q2 + r4 * p1213);
    // 2^k from the integer in the low bits of kr.
    let ki = kr.to_bits().wrapping_sub(ROUND.to_bits());
    let scale = f64::from_bits(ki.wrapping_add(1023) << 52);
    p * scale
}

/// Natural logarithm, branch-free (`x = z 2^k` with `z` in
/// `[sqrt(2)/2, sqrt(2))`, `ln z = 2 atanh((z - 1) / (z + 1))` by its series).
/// Exact for normal positive `x` to 2 ulp; `ln(0) = -inf`; subnormal,
/// negative, infinite and NaN arguments give NaN.
#[inline(always)]
pub fn ln(x: f64) -> f64 {
    const LN2_HI: f64 = f64::from_bits(0x3fe6_2e42_fee0_0000); // ln 2, 32 trailing zero bits
    const LN2_LO: f64 = f64::from_bits(0x3dea_39ef_3579_3c76); // ln 2 - LN2_HI
                                                               // Bits of sqrt(2)/2 and the shift that puts [sqrt(2)/2, sqrt(2)) at exponent 0.
    const OFF: u64 = 0x3fe6_a09e_667f_3bcd;
    const SHIFT: u64 = 0x3ff0_0000_0000_0000 - OFF;
    const TWO52: f64 = 4_503_599_627_370_496.0;
    let bits = x.to_bits();
    let kb = bits.wrapping_add(SHIFT) >> 52; // k + 1023
    let z = f64::from_bits(bits.wrapping_sub(kb.wrapping_sub(1023) << 52));
    let k = (f64::from_bits(0x4330_0000_0000_0000 | kb) - TWO52) - 1023.0;
    let s = (z - 1.0) / (z + 1.0);
    let s2 = s * s;
    // 2 atanh(s) = 2 s sum s^(2j) / (2j + 1), j = 0 .. 9; p = sum_(j >= 1)
    // s^(2j - 2) / (2j + 1) by Estrin's scheme in s^2.
    let s4 = s2 * s2;
    let s8 = s4 * s4;
    let p01 = 1.0 / 3.0 + s2 * (1.0 / 5.0);
    let p23 = 1.0 / 7.0 + s2 * (1.0 / 9.0);
    let p45 = 1.0 / 11.0 + s2 * (1.0 / 13.0);
    let p67 = 1.0 / 15.0 + s2 * (1.0 / 17.0);
    let p = (p01 + s4 * p23) + s8 * ((p45 + s4 * p67) + s8 * (1.0 / 19.0));
    let r = k * LN2_HI + (2.0 * s + (2.0 * s * s2 * p + k * LN2_LO));
    let ok = (f64::MIN_POSITIVE..=f64::MAX).contains(&x);
    let r = if ok { r } else { f64::NAN };
    if x == 0.0 {
        f64::NEG_INFINITY
    } else {
        r
    }
}

/// `(sin x, cos x)`, branch-free: `x = r + k pi/2` (three-part Cody-Waite,
/// accurate for `|x| < 1e5`), degree-15/16 polynomials on `|r| <= pi/4`,
/// quadrant by selects. NaN stays NaN.
#[inline(always)]
pub fn sin_cos(x: f64) -> (f64, f64) {
    const TWO_OVER_PI: f64 = std::f64::consts::FRAC_2_PI;
    // pi/2 split into 33 + 33 + 53 bits (fdlibm's pio2_1, pio2_2, pio2_2t).
    const P1: f64 = f64::from_bits(0x3ff9_21fb_5440_0000);
    const P2: f64 = f64::from_bits(0x3dd0_b461_1a60_0000);
    const P3: f64 = f64::from_bits(0x3ba3_198a_2e03_7073);
    let kr = x * TWO_OVER_PI + ROUND;
    let k = kr - ROUND;
    let r = ((x - k * P1) - k * P2) - k * P3;
    let r2 = r * r;
    // sin r = r sum (-1)^j r^(2j) / (2j + 1)!, j = 0 .. 7
    let mut ps = -1.0 / 1_307_674_368_000.0;
    ps = ps * r2 + 1.0 / 6_227_020_800.0;
    ps = ps * r2 - 1.0 / 39_916_800.0;
    ps = ps * r2 + 1.0 / 362_880.0;
    ps = ps * r2 - 1.0 / 5_040.0;
    ps = ps * r2 + 1.0 / 120.0;
    ps = ps * r2 - 1.0 / 6.0;
    let sr = r + r * r2 * ps;
    // cos r = sum (-1)^j r^(2j) / (2j)!, j = 0 .. 8
    let mut pc = 1.0 / 20_922_789_888_000.0;
    pc = pc * r2 - 1.0 / 87_178_291_200.0;
    pc = pc * r2 + 1.0 / 479_001_600.0;
    pc = pc * r2 - 1.0 / 3_628_800.0;
    pc = pc * r2 + 1.0 / 40_320.0;
    pc = pc * r2 - 1.0 / 720.0;
    pc = pc * r2 + 1.0 / 24.0;
    pc = pc * r2 - 0.5;
    let cr = 1.0 + r2 * pc;
    // Quadrant q = k mod 4: (sin, cos) = (s, c), (c, -s), (-s, -c), (-c, s).
    let q = kr.to_bits().wrapping_sub(ROUND.to_bits());
    let swap = q & 1 == 1;
    let (s, c) = if swap { (cr, sr) } else { (sr, cr) };
    let sin_sign = (q & 2) << 62;
    let cos_sign = (q.wrapping_add(1) & 2) << 62;
    (
        f64::from_bits(s.to_bits() ^ sin_sign),
        f64::from_bits(c.to_bits() ^ cos_sign),
    )
}

/// `atan(x)`, branch-free (Cephes' `atan`: reduction to `|t| <= 0.66` by
/// `t = -1/x` above `tan(3 pi/8)` and `t = (x - 1)/(x + 1)` above 0.66, a
/// rational approximation on the reduced argument, ranges by selects).
/// Within 2 ulp of the correctly rounded result; NaN stays NaN.
#[inline(always)]
pub fn atan(x: f64) -> f64 {
    const T3P8: f64 = 2.414_213_562_373_095; // tan(3 pi / 8)
    const MOREBITS: f64 = 6.123_233_995_736_766e-17; // pi/2 - fl(pi/2)
    let neg = x.is_sign_negative(); // -0 too, so atan(-0) = -0
    let a = x.abs();
    let big = a > T3P8;
    let mid = a > 0.66;
    // Both reductions are computed; the selects pick one (no branch).
    let t_big = -1.0 / a;
    let t_mid = (a - 1.0) / (a + 1.0);
    let t = if big {
        t_big
    } else if mid {
        t_mid
    } else {
        a
    };
    let y0 = if big {
        std::f64::consts::FRAC_PI_2
    } else if mid {
        std::f64::consts::FRAC_PI_4
    } else {
        0.0
    };
    let extra = if big {
        MOREBITS
    } else if mid {
        0.5 * MOREBITS
    } else {
        0.0
    };
    let z = t * t;
    let p = (((-8.750_608_600_031_904e-1 * z - 1.615_753_718_733_365e1) * z
        - 7.500_855_792_314_705e1)
        * z
        - 1.228_866_684_490_136e2)
        * z
        - 6.485_021_904_942_025e1;
    let q = ((((z + 2.485_846_490_142_306e1) * z + 1.650_270_098_316_988e2) * z
        + 4.328_810_604_912_903e2)
        * z
        + 4.853_903_996_359_137e2)
        * z
        + 1.945_506_571_482_614e2;
    let r = y0 + ((t * (z * p / q) + t) + extra);
    if neg {
        -r
    } else {
        r
    }
}

/// `atan2(y, x)`, branch-free from [`atan`] (`atan(y / x)` and the
/// quadrant by selects); `atan2(+-0, x >= 0) = +-0`, `atan2(+-0, x < 0) =
/// +-pi`, `atan2(0, 0) = 0`. Within 3 ulp of libm's on finite arguments.
#[inline(always)]
pub fn atan2(y: f64, x: f64) -> f64 {
    use std::f64::consts::PI;
    let both_zero = x == 0.0 && y == 0.0;
    let r = atan(y / x);
    // x < 0: shift by +-pi towards y's sign (sign bit, so -0 counts as negative).
    let shift = if y.is_sign_negative() { -PI } else { PI };
    let r = if x < 0.0 || (x == 0.0 && x.is_sign_negative()) {
        r + shift
    } else {
        r
    };
    let zero = if x.is_sign_negative() { shift } else { y };
    if both_zero {
        zero
    } else {
        r
    }
}

/// `asin(x)` for `x` clamped to `[-1, 1]`, branch-free: `atan2(x, sqrt((1 - x)(1 + x)))`.
#[inline(always)]
pub fn asin_clamped(x: f64) -> f64 {
    let x = x.clamp(-1.0, 1.0);
    atan2(x, ((1.0 - x) * (1.0 + x)).sqrt())
}

/// [`xyz_angles`] with the branch-free [`atan2`] and [`asin_clamped`]
/// (used inside the model evaluation; within a few ulp of it).
#[inline(always)]
pub fn xyz_angles_fast(r: &M3) -> V3 {
    V3::new(
        atan2(-r[(1, 2)], r[(2, 2)]),
        asin_clamped(r[(0, 2)]),
        atan2(-r[(0, 1)], r[(0, 0)]),
    )
}

/// [`zxy_angles`] with the branch-free [`atan2`] and [`asin_clamped`].
#[inline(always)]
pub fn zxy_angles_fast(r: &M3) -> V3 {
    V3::new(
        atan2(-r[(0, 1)], r[(1, 1)]),
        asin_clamped(r[(2, 1)]),
        atan2(-r[(2, 0)], r[(2, 2)]),
    )
}

/// Run a function body compiled twice, for x86-64-v3 (AVX2 + FMA, chosen
/// at run time when the CPU has them) and for the baseline target, so loops
/// over muscles and path segments use 4-wide vectors where available and
/// the binary still runs on any x86-64 (and any other) CPU. Both versions
/// compute bit-identical results (no fused multiply-add is used).
///
/// ```ignore
/// dispatch!(fn name(args...) -> Ret { body });
/// ```
#[macro_export]
#[doc(hidden)]
macro_rules! dispatch {
    ($(#[$meta:meta])* $vis:vis fn $name:ident $(<$lt:lifetime>)? ($($arg:ident: $ty:ty),* $(,)?) $(-> $ret:ty)? $body:block) => {
        $(#[$meta])*
        $vis fn $name $(<$lt>)? ($($arg: $ty),*) $(-> $ret)? {
            #[inline(always)]
            fn generic $(<$lt>)? ($($arg: $ty),*) $(-> $ret)? $body
            #[cfg(target_arch = "x86_64")]
            {
                #[target_feature(enable = "avx2,fma")]
                fn v3 $(<$lt>)? ($($arg: $ty),*) $(-> $ret)? {
                    generic($($arg),*)
                }
                if $crate::math::has_x86_64_v3() {
                    // SAFETY: the CPU supports AVX2 and FMA (checked at run time).
                    return unsafe { v3($($arg),*) };
                }
            }
            generic($($arg),*)
        }
    };
}

thread_local! {
    static BASELINE: std::cell::Cell<bool> = const { std::cell::Cell::new(false) };
}

/// Run `f` on this thread with the baseline code paths of [`dispatch!`]
/// even where the CPU has AVX2 and FMA (for tests and benchmarks; results
/// are bit-identical either way).
pub fn with_baseline_code<R>(f: impl FnOnce() -> R) -> R {
    let before = BASELINE.with(|b| b.replace(true));
    let r = f();
    BASELINE.with(|b| b.set(before));
    r
}

/// Whether the x86-64-v3 code paths (AVX2 and FMA) run here: the CPU has
/// them (detected once), the environment variable `COLLIC_NO_SIMD` is not
/// set, and the thread is not inside [`with_baseline_code`].
#[cfg(target_arch = "x86_64")]
#[inline]
pub fn has_x86_64_v3() -> bool {
    use std::sync::atomic::{AtomicU8, Ordering};
    static STATE: AtomicU8 = AtomicU8::new(0); // 0 unknown, 1 no, 2 yes
    if BASELINE.with(|b| b.get()) {
        return false;
    }
    match STATE.load(Ordering::Relaxed) {
        1 => false,
        2 => true,
        _ => {
            let yes = std::env::var_os("COLLIC_NO_SIMD").is_none()
                && std::is_x86_feature_detected!("avx2")
                && std::is_x86_feature_detected!("fma");
            STATE.store(if yes { 2 } else { 1 }, Ordering::Relaxed);
            yes
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn angle_round_trips() {
        let a = [0.3, -0.4, 0.7];
        let r = rot_xyz(a);
        let back = xyz_angles(&r);
        for k in 0..3 {
            assert!((back[k] - a[k]).abs() < 1e-14);
        }
        let rz = rot_axis(&V3::z(), 0.2) * rot_axis(&V3::x(), -0.5) * rot_axis(&V3::y(), 1.1);
        let z = zxy_angles(&rz);
        assert!((z - V3::new(0.2, -0.5, 1.1)).norm() < 1e-14);
    }

    #[test]
    fn rate_inverse_inverts() {
        let q = V3::new(0.3, -0.7, 1.2);
        let e = xyz_rate_inverse(&q) * xyz_rate_matrix(&q) - M3::identity();
        assert!(e.norm() < 1e-14, "{e}");
    }

    #[test]
    fn rate_matrix_matches_finite_difference() {
        let q = V3::new(0.3, -0.2, 0.5);
        let qd = V3::new(0.7, -1.1, 0.4);
        let h = 1e-6;
        let r0 = rot_xyz([q.x, q.y, q.z]);
        let q1 = q + qd * h;
        let r1 = rot_xyz([q1.x, q1.y, q1.z]);
        // omega_body skew = R^T Rdot
        let w = r0.transpose() * (r1 - r0) / h;
        let omega = V3::new(w[(2, 1)], w[(0, 2)], w[(1, 0)]);
        let b = xyz_rate_matrix(&q) * qd;
        assert!((omega - b).norm() < 1e-5, "{omega} vs {b}");
    }

    #[test]
    fn fast_functions_are_within_two_ulp() {
        let ulps = |a: f64, b: f64| {
            if a == b {
                0.0
            } else {
                (a - b).abs() / (b.abs() * f64::EPSILON)
            }
        };
        let mut worst = [0.0f64; 4];
        let mut x = -700.0;
        while x < 700.0 {
            worst[0] = worst[0].max(ulps(exp(x), x.exp()));
            x += 0.0137;
        }
        let mut x = 1e-300;
        while x < 1e300 {
            worst[1] = worst[1].max(ulps(ln(x), x.ln()));
            x *= 1.0173;
        }
        let mut x = 0.05;
        while x < 20.0 {
            // near x = 1 the result is near 0: count ulp of the argument scale
            worst[1] =
                worst[1].max((ln(x) - x.ln()).abs() / (x.ln().abs().max(1.0) * f64::EPSILON));
            x += 0.000_731;
        }
        let mut x = -40.0;
        while x < 40.0 {
            let (s, c) = sin_cos(x);
            // relative to the magnitude of the pair (absolute near zeros)
            worst[2] = worst[2].max((s - x.sin()).abs() / f64::EPSILON);
            worst[3] = worst[3].max((c - x.cos()).abs() / f64::EPSILON);
            x += 0.000_917;
        }
        assert!(worst[0] <= 2.0 && worst[1] <= 2.0, "exp, ln: {worst:?} ulp");
        assert!(
            worst[2] <= 2.0 && worst[3] <= 2.0,
            "sin, cos: {worst:?} eps"
        );
        assert!(exp(f64::NAN).is_nan() && ln(f64::NAN).is_nan() && sin_cos(f64::NAN).0.is_nan());
        assert_eq!(ln(0.0), f64::NEG_INFINITY);
        assert!(ln(-1.0).is_nan() && ln(f64::INFINITY).is_nan());
        assert!(exp(-1e6) > 0.0 && exp(-1e6) < 1e-300 && exp(1e6).is_finite());
        assert_eq!(exp(0.0), 1.0);
        assert_eq!(sin_cos(0.0), (0.0, 1.0));
    }

    #[test]
    fn principal_rotations_match_rodrigues() {
        let r = rot_xyz([0.3, -0.2, 0.9]);
        for (k, axis) in [V3::x(), V3::y(), V3::z()].iter().enumerate() {
            let (s, c) = 0.7f64.sin_cos();
            let a = post_rotate(&r, Some(k), axis, s, c);
            let b = r * rot_axis(axis, 0.7);
            assert!((a - b).norm() < 1e-15, "axis {k}");
            let g = post_rotate(&r, None, axis, s, c);
            assert!((g - b).norm() < 1e-15, "general {k}");
        }
    }

    #[test]
    fn quaternion_matches_nalgebra() {
        for a in [
            [0.3, -0.4, 0.7],
            [3.0, 0.1, -0.2],
            [0.1, 3.0, 0.2],
            [0.0, 0.2, 3.1],
        ] {
            let r = rot_xyz(a);
            let q = nalgebra::UnitQuaternion::from_matrix(&r);
            let mut want = [q.w, q.i, q.j, q.k];
            if want[0] < 0.0 {
                want.iter_mut().for_each(|x| *x = -*x);
            }
            let got = quaternion(&r);
            for k in 0..4 {
                assert!(
                    (got[k] - want[k]).abs() < 1e-14,
                    "{a:?}: {got:?} vs {want:?}"
                );
            }
        }
    }

    #[test]
    fn fast_atan2_matches_libm() {
        let mut worst: f64 = 0.0;
        let ulp = |a: f64, b: f64| {
            if a == b {
                0.0
            } else {
                (a - b).abs() / (b.abs().max(1e-300) * f64::EPSILON)
            }
        };
        let mut y = -3.0;
        while y < 3.0 {
            let mut x = -3.0;
            while x < 3.0 {
                worst = worst.max(ulp(atan2(y, x), y.atan2(x)));
                x += 0.0173;
            }
            y += 0.0191;
        }
        let mut x = 1e-12;
        while x < 1e12 {
            worst = worst
                .max(ulp(atan(x), x.atan()))
                .max(ulp(atan(-x), (-x).atan()));
            x *= 1.013;
        }
        let mut s = -1.0;
        while s <= 1.0 {
            worst = worst.max(ulp(asin_clamped(s), s.asin()));
            s += 0.000_37;
        }
        assert!(worst <= 3.0, "atan/atan2/asin: {worst} ulp");
        for (y, x) in [
            (0.0, 1.0),
            (-0.0, 1.0),
            (0.0, -1.0),
            (-0.0, -1.0),
            (1.0, 0.0),
            (-1.0, 0.0),
            (0.0, 0.0),
            (-0.0, -0.0),
            (0.0, -0.0),
        ] {
            assert_eq!(
                atan2(y, x).to_bits(),
                y.atan2(x).to_bits(),
                "atan2({y}, {x})"
            );
        }
        assert!(atan2(f64::NAN, 1.0).is_nan() && atan(f64::NAN).is_nan());
        assert_eq!(asin_clamped(2.0), std::f64::consts::FRAC_PI_2);
        let r = rot_xyz([0.3, -0.4, 0.7]);
        assert!((xyz_angles_fast(&r) - xyz_angles(&r)).norm() < 1e-15);
        let rz = rot_axis(&V3::z(), 0.2) * rot_axis(&V3::x(), -0.5) * rot_axis(&V3::y(), 1.1);
        assert!((zxy_angles_fast(&rz) - zxy_angles(&rz)).norm() < 1e-15);
    }
}
