// Scalar math shared with engine/src/math.rs, operation for operation: WGSL's sin/cos are only
// specified to ~2^-11 and differ between drivers, so both backends use these polynomials.

const PI: f32 = 3.14159265358979;
const TAU: f32 = 6.28318530717959;
const FRAC_2_PI: f32 = 0.636619772367581;
const PIO2_HI: f32 = 1.5703125;
const PIO2_MID: f32 = 4.837513e-4;
const PIO2_LO: f32 = 7.54979e-8;
const S1: f32 = -1.6666655e-1;
const S2: f32 = 8.332161e-3;
const S3: f32 = -1.9515296e-4;
const C1: f32 = 4.1666646e-2;
const C2: f32 = -1.3887316e-3;
const C3: f32 = 2.4433157e-5;

// (sin x, cos x).
fn sincos(x: f32) -> vec2<f32> {
    let k = floor(x * FRAC_2_PI + 0.5);
    let r = ((x - k * PIO2_HI) - k * PIO2_MID) - k * PIO2_LO;
    let q = i32(k) & 3;
    let z = r * r;
    let s = r + r * z * (S1 + z * (S2 + z * S3));
    let c = 1.0 - 0.5 * z + z * z * (C1 + z * (C2 + z * C3));
    let odd = (q & 1) == 1;
    let s1 = select(s, c, odd);
    let c1 = select(c, s, odd);
    let sn = select(s1, -s1, (q & 2) == 2);
    let cs = select(c1, -c1, ((q + 1) & 2) == 2);
    return vec2<f32>(sn, cs);
}

// Wraps to [-pi, pi) with floor-mod semantics (Gymnasium's angle_normalize).
fn angle_normalize(x: f32) -> f32 {
    let y = x + PI;
    return y - TAU * floor(y / TAU) - PI;
}

// Clamp that maps NaN to lo.
fn clip(x: f32, lo: f32, hi: f32) -> f32 {
    let y = select(lo, x, x > lo);
    return select(hi, y, y < hi);
}

fn is_finite(x: f32) -> bool {
    return (bitcast<u32>(x) & 0x7f800000u) != 0x7f800000u;
}

// arccos to 7e-5 rad (Abramowitz & Stegun 4.4.45), as math::acos.
fn acos_poly(x: f32) -> f32 {
    let a = abs(clip(x, -1.0, 1.0));
    let r = sqrt(1.0 - a) * (1.5707288 + a * (-0.2121144 + a * (0.074261 + a * -0.0187293)));
    return select(r, PI - r, x < 0.0);
}

// arcsin on [0, 1], as math::asin.
fn asin_poly(x_in: f32) -> f32 {
    let x = clip(x_in, 0.0, 1.0);
    let z = x * x;
    if x < 0.5 {
        return x * (1.0 + z * (1.0 / 6.0 + z * (3.0 / 40.0 + z * (15.0 / 336.0))));
    }
    return 1.57079632679490 - acos_poly(x);
}

// atan2(y, x) in (-pi, pi], as math::atan2.
fn atan2_poly(y: f32, x: f32) -> f32 {
    let ax = abs(x);
    let ay = abs(y);
    let lo = select(ay, ax, ax < ay);
    let hi = select(ax, ay, ax < ay);
    let t = select(0.0, lo / hi, hi > 0.0);
    let z = t * t;
    let p = 0.99997726 + z * (-0.33262347 + z * (0.19354346 + z * (-0.11643287 + z * (0.05265332 + z * -0.0117212))));
    var a = t * p;
    a = select(a, 1.57079632679490 - a, ay > ax);
    a = select(a, PI - a, x < 0.0);
    return select(a, -a, y < 0.0);
}
