// Counter-based RNG, bit-identical to engine/src/rng.rs: every draw is a pure function of
// (seed, stream, env, counter, draw). The STREAM_ constants come from engine/src/rng.rs.
#import common/math

// lowbias32 (C. Wellons).
fn rng_mix(x_in: u32) -> u32 {
    var x = x_in;
    x = x ^ (x >> 16u);
    x = x * 0x7feb352du;
    x = x ^ (x >> 15u);
    x = x * 0x846ca68bu;
    x = x ^ (x >> 16u);
    return x;
}

fn rng_hash(seed: u32, stream: u32, env: u32, counter: u32, draw: u32) -> u32 {
    var h = rng_mix(seed ^ 0x9e3779b9u);
    h = rng_mix(h ^ stream);
    h = rng_mix(h ^ env);
    h = rng_mix(h ^ counter);
    return rng_mix(h ^ draw);
}

// Top 24 bits as a float in [0, 1), exact.
fn rng_unit(bits: u32) -> f32 {
    return f32(bits >> 8u) * (1.0 / 16777216.0);
}

struct Rng {
    seed: u32,
    stream: u32,
    env: u32,
    counter: u32,
    next: u32,
}

fn rng_new(seed: u32, stream: u32, env: u32, counter: u32) -> Rng {
    return Rng(seed, stream, env, counter, 0u);
}

fn rng_u32(r: ptr<function, Rng>) -> u32 {
    let v = rng_hash((*r).seed, (*r).stream, (*r).env, (*r).counter, (*r).next);
    (*r).next = (*r).next + 1u;
    return v;
}

// Uniform in [lo, hi).
fn rng_uniform(r: ptr<function, Rng>, lo: f32, hi: f32) -> f32 {
    return lo + (hi - lo) * rng_unit(rng_u32(r));
}

// Standard normal by Box-Muller (two draws), as Draws::normal.
fn rng_normal(r: ptr<function, Rng>) -> f32 {
    let u1 = 1.0 - rng_unit(rng_u32(r));
    let u2 = rng_unit(rng_u32(r));
    return sqrt(-2.0 * log(u1)) * sincos(6.28318530717959 * u2).y;
}
