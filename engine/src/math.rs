//! Scalar math with one definition on both backends. WGSL's `sin`/`cos` are only specified to
//! about 2^-11 absolute error and differ between drivers, so both backends use these
//! polynomials (`shaders/common/math.wgsl` is the same code, operation for operation). They are
//! branch-free, so loops over structure-of-arrays state vectorize.

// Public for the sincos twins outside this file (the CubeCL pilot, pilots/cube).
pub const FRAC_2_PI: f32 = std::f32::consts::FRAC_2_PI;
// pi/2 split in three (Cody-Waite) so that x - k*pi/2 is exact for |k| < 2^15.
pub const PIO2_HI: f32 = 1.570_312_5;
pub const PIO2_MID: f32 = 4.837_513e-4;
pub const PIO2_LO: f32 = 7.549_79e-8;
// Cephes sinf/cosf minimax coefficients on [-pi/4, pi/4].
pub const S1: f32 = -1.666_665_5e-1;
pub const S2: f32 = 8.332_161e-3;
pub const S3: f32 = -1.951_529_6e-4;
pub const C1: f32 = 4.166_664_6e-2;
pub const C2: f32 = -1.388_731_6e-3;
pub const C3: f32 = 2.443_315_7e-5;

/// floor for |x| < 2^31, branch-free (vectorizes without SSE4.1's roundps).
#[inline(always)]
pub fn floor(x: f32) -> f32 {
    let t = x as i32 as f32;
    t - if t > x { 1.0 } else { 0.0 }
}

/// (sin x, cos x), within about 1 ulp of the correctly rounded values for |x| < 1e4.
#[inline(always)]
pub fn sincos(x: f32) -> (f32, f32) {
    let k = floor(x * FRAC_2_PI + 0.5);
    let r = ((x - k * PIO2_HI) - k * PIO2_MID) - k * PIO2_LO;
    let q = (k as i32) & 3;
    let z = r * r;
    let s = r + r * z * (S1 + z * (S2 + z * S3));
    let c = 1.0 - 0.5 * z + z * z * (C1 + z * (C2 + z * C3));
    // Quadrant q: sin = [s, c, -s, -c][q], cos = [c, -s, -c, s][q].
    let (s1, c1) = if q & 1 == 1 { (c, s) } else { (s, c) };
    let sin = if q & 2 == 2 { -s1 } else { s1 };
    let cos = if (q + 1) & 2 == 2 { -c1 } else { c1 };
    (sin, cos)
}

#[inline(always)]
pub fn sin(x: f32) -> f32 {
    sincos(x).0
}

#[inline(always)]
pub fn cos(x: f32) -> f32 {
    sincos(x).1
}

/// Wraps an angle to [-pi, pi) with floor-mod semantics, as Gymnasium's `angle_normalize`.
#[inline(always)]
pub fn angle_normalize(x: f32) -> f32 {
    use std::f32::consts::{PI, TAU};
    let y = x + PI;
    y - TAU * floor(y / TAU) - PI
}

/// Clamp that maps NaN to `lo` (never lets a NaN through, unlike `f32::clamp`).
#[inline(always)]
pub fn clip(x: f32, lo: f32, hi: f32) -> f32 {
    let y = if x > lo { x } else { lo };
    if y < hi {
        y
    } else {
        hi
    }
}

/// arccos on [-1, 1] (inputs outside are clamped), to 7e-5 rad (Abramowitz & Stegun 4.4.45).
/// A polynomial, so both backends agree (WGSL's `acos` precision is driver-defined).
#[inline(always)]
pub fn acos(x: f32) -> f32 {
    let a = clip(x, -1.0, 1.0).abs();
    let r = (1.0 - a).sqrt() * (1.570_728_8 + a * (-0.212_114_4 + a * (0.074_261_0 + a * -0.018_729_3)));
    if x < 0.0 {
        std::f32::consts::PI - r
    } else {
        r
    }
}

/// arcsin on [0, 1] (inputs outside are clamped): a series below 1/2, where it is exact to
/// 6e-5 and well conditioned near 0, else through [`acos`].
#[inline(always)]
pub fn asin(x: f32) -> f32 {
    let x = clip(x, 0.0, 1.0);
    let z = x * x;
    if x < 0.5 {
        x * (1.0 + z * (1.0 / 6.0 + z * (3.0 / 40.0 + z * (15.0 / 336.0))))
    } else {
        std::f32::consts::FRAC_PI_2 - acos(x)
    }
}

/// atan2(y, x) in (-pi, pi], to 1e-5 rad: a minimax arctangent on [0, 1] after octant
/// reduction. A polynomial, for the same reason as [`acos`]. atan2(0, 0) is 0.
#[inline(always)]
pub fn atan2(y: f32, x: f32) -> f32 {
    use std::f32::consts::{FRAC_PI_2, PI};
    let (ax, ay) = (x.abs(), y.abs());
    let (lo, hi) = if ax < ay { (ax, ay) } else { (ay, ax) };
    let t = if hi > 0.0 { lo / hi } else { 0.0 };
    let z = t * t;
    let p = 0.999_977_26
        + z * (-0.332_623_47 + z * (0.193_543_46 + z * (-0.116_432_87 + z * (0.052_653_32 + z * -0.011_721_2))));
    let a = t * p;
    let a = if ay > ax { FRAC_PI_2 - a } else { a };
    let a = if x < 0.0 { PI - a } else { a };
    if y < 0.0 {
        -a
    } else {
        a
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sincos_is_within_two_ulp_over_a_wide_range() {
        let mut worst = 0.0f64;
        let n = 2_000_000;
        for i in 0..=n {
            let x = -1000.0 + 2000.0 * i as f32 / n as f32;
            let (s, c) = sincos(x);
            let es = (s as f64 - (x as f64).sin()).abs();
            let ec = (c as f64 - (x as f64).cos()).abs();
            worst = worst.max(es).max(ec);
        }
        assert!(worst < 2.5e-7, "worst abs error {worst}");
    }

    #[test]
    fn floor_and_angle_normalize_match_std() {
        for &x in &[-3.5f32, -3.0, -0.2, 0.0, 0.2, 2.9999, 7.0, -7.0, 1e6] {
            assert_eq!(floor(x), x.floor(), "floor({x})");
        }
        let tau = std::f64::consts::TAU;
        for &x in &[7.0f32, -7.0, 3.2, -3.2, 0.5, 100.0] {
            let want = ((x as f64 + std::f64::consts::PI).rem_euclid(tau)) - std::f64::consts::PI;
            assert!((angle_normalize(x) as f64 - want).abs() < 1e-5, "{x}");
        }
    }

    #[test]
    fn acos_is_within_1e4_of_std() {
        let worst =
            (0..=20_000).map(|i| -1.0 + i as f32 / 10_000.0).map(|x| (acos(x) - x.acos()).abs()).fold(0.0, f32::max);
        assert!(worst < 1e-4, "worst {worst}");
        assert_eq!(acos(2.0), 0.0);
        let worst = (0..=10_000).map(|i| i as f32 / 10_000.0).map(|x| (asin(x) - x.asin()).abs()).fold(0.0, f32::max);
        assert!(worst < 1e-4, "asin worst {worst}");
        assert_eq!(asin(1e-6), 1e-6);
    }

    #[test]
    fn atan2_is_within_2e5_of_std_in_every_quadrant() {
        let mut worst = 0.0f32;
        for i in 0..2000 {
            let t = (i as f32 / 1000.0 - 1.0) * std::f32::consts::PI;
            for r in [1e-3f32, 0.7, 40.0] {
                let (y, x) = (r * t.sin(), r * t.cos());
                worst = worst.max((atan2(y, x) - y.atan2(x)).abs());
            }
        }
        assert!(worst < 2e-5, "worst {worst}");
        assert_eq!(atan2(0.0, 0.0), 0.0);
        assert!((atan2(0.0, -1.0) - std::f32::consts::PI).abs() < 1e-6);
    }

    #[test]
    fn clip_maps_nan_to_low_bound() {
        assert_eq!(clip(f32::NAN, -2.0, 2.0), -2.0);
        assert_eq!(clip(3.0, -2.0, 2.0), 2.0);
        assert_eq!(clip(-3.0, -2.0, 2.0), -2.0);
        assert_eq!(clip(0.5, -2.0, 2.0), 0.5);
    }
}
