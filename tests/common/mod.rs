//! Shared helpers of the integration tests.
#![allow(dead_code)]

use wgrl_engine::testing::gpu_or_skip;
use wgrl_engine::Backend;

/// The CPU backend, and the GPU backend when an adapter exists (else a skip line; under
/// `WGRL_REQUIRE_GPU=1` a missing adapter fails the test).
pub fn backends(test: &str) -> Vec<Backend> {
    let mut v = vec![Backend::Cpu];
    if let Some(ctx) = gpu_or_skip(test) {
        v.push(Backend::Gpu(ctx));
    }
    v
}

/// The GPU backend, or `None` with a skip line.
pub fn gpu(test: &str) -> Option<Backend> {
    gpu_or_skip(test).map(Backend::Gpu)
}

/// Largest |a - b| over two slices of equal length.
pub fn max_abs_diff(a: &[f32], b: &[f32]) -> f32 {
    assert_eq!(a.len(), b.len());
    a.iter().zip(b).map(|(x, y)| (x - y).abs()).fold(0.0, f32::max)
}

/// Deterministic test data: a small xorshift, independent of the engine's RNG.
pub struct TestRng(pub u64);

impl TestRng {
    pub fn next_f32(&mut self) -> f32 {
        self.0 ^= self.0 << 13;
        self.0 ^= self.0 >> 7;
        self.0 ^= self.0 << 17;
        (self.0 >> 40) as f32 / (1u64 << 24) as f32
    }
    pub fn uniform(&mut self, lo: f32, hi: f32) -> f32 {
        lo + (hi - lo) * self.next_f32()
    }
}
