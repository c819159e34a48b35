//! Counter-based RNG: every random number is a pure function of
//! (seed, stream, env index, episode or step counter, draw index), integer-only, so the CPU
//! backend and the WGSL kernels (`shaders/common/rng.wgsl`) produce the same bits.
//! Episode k of env i under seed s is therefore replayable on its own.

crate::wgsl_consts! {
    pub fn declare_streams("") {
        /// Stream of the draws made when an episode resets.
        pub const STREAM_RESET: u32 = 0x5245_5345; // "RESE"
        /// Stream of the on-device random policy.
        pub const STREAM_POLICY: u32 = 0x504f_4c49; // "POLI"
        /// Stream of expert noise.
        pub const STREAM_EXPERT: u32 = 0x4558_5052; // "EXPR"
        /// Draws an env makes while it steps (commands, pushes, sensor noise), keyed per episode.
        pub const STREAM_STEP: u32 = 0x5354_4550; // "STEP"
        /// Draws of dataset pipelines (hindsight relabeling), per episode of the dataset.
        pub const STREAM_DATA: u32 = 0x4441_5441; // "DATA"
        /// The learner's seed at each checkpoint of a run, keyed by its position there.
        pub const STREAM_LEARNER: u32 = 0x4c52_4e52; // "LRNR"
        /// A simulated teleoperator's noise and choices, keyed per step of its batch.
        pub const STREAM_OPERATOR: u32 = 0x4f50_4552; // "OPER"
    }
}

/// lowbias32 (C. Wellons): a well-mixed 32-bit integer hash.
#[inline(always)]
pub fn mix(mut x: u32) -> u32 {
    x ^= x >> 16;
    x = x.wrapping_mul(0x7feb_352d);
    x ^= x >> 15;
    x = x.wrapping_mul(0x846c_a68b);
    x ^= x >> 16;
    x
}

/// The hash of a full counter. Same chain as `rng_u32` in WGSL.
#[inline(always)]
pub fn hash(seed: u32, stream: u32, env: u32, counter: u32, draw: u32) -> u32 {
    let h = mix(seed ^ 0x9e37_79b9);
    let h = mix(h ^ stream);
    let h = mix(h ^ env);
    let h = mix(h ^ counter);
    mix(h ^ draw)
}

/// Top 24 bits as a float in [0, 1): exact in f32 on both backends.
#[inline(always)]
pub fn unit_f32(bits: u32) -> f32 {
    (bits >> 8) as f32 * (1.0 / 16_777_216.0)
}

/// A sequence of draws under one key: draw k is `hash(seed, stream, env, counter, k)`.
#[derive(Clone, Copy, Debug)]
pub struct Draws {
    pub seed: u32,
    pub stream: u32,
    pub env: u32,
    pub counter: u32,
    pub next: u32,
}

impl Draws {
    pub fn new(seed: u32, stream: u32, env: u32, counter: u32) -> Self {
        Self { seed, stream, env, counter, next: 0 }
    }
    /// The draws of episode `episode` of env `env`'s reset.
    pub fn reset(seed: u32, env: u32, episode: u32) -> Self {
        Self::new(seed, STREAM_RESET, env, episode)
    }
    #[inline(always)]
    pub fn u32(&mut self) -> u32 {
        let v = hash(self.seed, self.stream, self.env, self.counter, self.next);
        self.next += 1;
        v
    }
    /// Uniform in [lo, hi).
    #[inline(always)]
    pub fn uniform(&mut self, lo: f32, hi: f32) -> f32 {
        lo + (hi - lo) * unit_f32(self.u32())
    }
    /// Standard normal by Box-Muller (uses two draws), with the shared polynomial math.
    pub fn normal(&mut self) -> f32 {
        let u1 = 1.0 - unit_f32(self.u32()); // (0, 1]
        let u2 = unit_f32(self.u32());
        let r = (-2.0 * u1.ln()).sqrt();
        r * crate::math::cos(std::f32::consts::TAU * u2)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn hash_is_a_pure_function_of_the_counter() {
        assert_eq!(hash(1, 2, 3, 4, 5), hash(1, 2, 3, 4, 5));
        assert_ne!(hash(1, 2, 3, 4, 5), hash(1, 2, 3, 4, 6));
        assert_ne!(hash(1, 2, 3, 4, 5), hash(2, 2, 3, 4, 5));
        // Values from an independent (Python) implementation of lowbias32, pinned so that a change
        // of the hash, which would silently change every episode, fails here.
        assert_eq!(mix(1), 0x6889_90c0);
        assert_eq!(hash(1, 2, 3, 4, 5), 0xacdc_0dc0);
        assert_eq!(hash(0, STREAM_RESET, 7, 0, 0), 0x7aba_7427);
    }

    #[test]
    fn uniform_is_in_range_and_roughly_uniform() {
        let mut d = Draws::new(7, STREAM_RESET, 0, 0);
        let n = 100_000;
        let mut sum = 0.0f64;
        for _ in 0..n {
            let x = d.uniform(-2.0, 3.0);
            assert!((-2.0..3.0).contains(&x));
            sum += x as f64;
        }
        assert!((sum / n as f64 - 0.5).abs() < 0.02);
    }
}
