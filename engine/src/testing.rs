//! Helpers shared by the tests of every crate: the backends to run on (a GPU test runs on whatever
//! adapter exists, lavapipe on CI, prints one skip line without one, and fails instead under
//! `WGRL_REQUIRE_GPU=1`), float comparison and deterministic test data.

use crate::backend::GpuContext;

/// The process's GPU context, or `None` (with a skip line) when there is no adapter.
/// Panics when `WGRL_REQUIRE_GPU=1` and there is no adapter.
pub fn gpu_or_skip(test: &str) -> Option<&'static GpuContext> {
    match GpuContext::get() {
        Ok(ctx) => Some(ctx),
        Err(e) => {
            if std::env::var("WGRL_REQUIRE_GPU").as_deref() == Ok("1") {
                panic!("{test}: WGRL_REQUIRE_GPU=1 but {e}");
            }
            eprintln!("SKIP {test}: {e}");
            None
        }
    }
}

/// The CPU backend, and the GPU backend when an adapter exists (else a skip line; under
/// `WGRL_REQUIRE_GPU=1` a missing adapter fails the test).
pub fn backends(test: &str) -> Vec<crate::Backend> {
    let mut v = vec![crate::Backend::Cpu];
    v.extend(gpu(test));
    v
}

/// The GPU backend, or `None` with a skip line.
pub fn gpu(test: &str) -> Option<crate::Backend> {
    gpu_or_skip(test).map(crate::Backend::Gpu)
}

/// Largest |a - b| over two slices of equal length.
/// Whether `python3` imports `module`; without it, a skip line, or under `WGRL_REQUIRE_PYTHON=1`
/// (as `.ci/run` sets) a failure: the outside readers' and libraries' checks must not skip there.
pub fn python_has(module: &str, check: &str) -> bool {
    let ok = std::process::Command::new("python3")
        .args(["-c", &format!("import {module}")])
        .status()
        .is_ok_and(|s| s.success());
    if !ok {
        assert!(
            std::env::var("WGRL_REQUIRE_PYTHON").as_deref() != Ok("1"),
            "{check}: WGRL_REQUIRE_PYTHON=1 but python3 cannot import {module}"
        );
        eprintln!("SKIP {check}: python3 cannot import {module}");
    }
    ok
}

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

/// A count a bounded CI test takes from the environment (`WGRL_FUZZ_CASES`, `WGRL_KILLS`), so a
/// longer one-off run is the same test; `default` where unset.
pub fn count_from_env(name: &str, default: usize) -> usize {
    std::env::var(name).ok().and_then(|v| v.parse().ok()).unwrap_or(default)
}

/// One random mutation of `bytes` for the hostile-input tests, and what it did: bit flips, a
/// cut, a zeroed, repeated or random region, or one of `tokens` written over the bytes or
/// inserted among them (huge lengths for a binary format, odd numbers for a text one).
pub fn mutate(bytes: &[u8], tokens: &[&[u8]], rng: &mut TestRng) -> (Vec<u8>, String) {
    let mut b = bytes.to_vec();
    let at = |rng: &mut TestRng, len: usize| ((rng.next_f32() * len as f32) as usize).min(len.saturating_sub(1));
    let upto = |rng: &mut TestRng, most: usize, room: usize| (1 + (rng.next_f32() * most as f32) as usize).min(room);
    let token = tokens[(rng.next_f32() * tokens.len() as f32) as usize % tokens.len()];
    let what = match (rng.next_f32() * 7.0) as usize {
        0 => {
            let n = upto(rng, 8, 8);
            for _ in 0..n {
                let i = at(rng, b.len());
                b[i] ^= 1 << ((rng.next_f32() * 8.0) as u32).min(7);
            }
            format!("{n} bit flips")
        }
        1 => {
            let cut = at(rng, b.len());
            b.truncate(cut);
            format!("cut at {cut}")
        }
        2 => {
            let i = at(rng, b.len().saturating_sub(token.len()));
            let end = (i + token.len()).min(b.len());
            b[i..end].copy_from_slice(&token[..end - i]);
            format!("{token:?} written at {i}")
        }
        3 => {
            let i = at(rng, b.len());
            b.splice(i..i, token.iter().copied());
            format!("{token:?} inserted at {i}")
        }
        4 => {
            let i = at(rng, b.len());
            let n = upto(rng, 4096, b.len() - i);
            b[i..i + n].fill(0);
            format!("{n} zeros at {i}")
        }
        5 => {
            // A region repeated in place: records that overlap, chunks twice.
            let i = at(rng, b.len());
            let n = upto(rng, 65536, b.len() - i);
            let region = b[i..i + n].to_vec();
            let j = at(rng, b.len());
            b.splice(j..j, region);
            format!("{n} bytes from {i} repeated at {j}")
        }
        _ => {
            let i = at(rng, b.len());
            let n = upto(rng, 64, b.len() - i);
            for x in &mut b[i..i + n] {
                *x = (rng.next_f32() * 256.0) as u8;
            }
            format!("{n} random bytes at {i}")
        }
    };
    (b, what)
}

/// A device buffer's first `bytes` bytes, read back through a staging buffer (tests only: the
/// runtime's own readbacks reuse their staging buffers).
pub fn read_f32(ctx: &GpuContext, src: &wgpu::Buffer, bytes: u64) -> Vec<f32> {
    let staging = ctx.device.create_buffer(&wgpu::BufferDescriptor {
        label: Some("test read"),
        size: bytes,
        usage: wgpu::BufferUsages::MAP_READ | wgpu::BufferUsages::COPY_DST,
        mapped_at_creation: false,
    });
    let mut enc = ctx.device.create_command_encoder(&Default::default());
    enc.copy_buffer_to_buffer(src, 0, &staging, 0, bytes);
    ctx.queue.submit([enc.finish()]);
    staging.slice(..).map_async(wgpu::MapMode::Read, |r| r.unwrap());
    ctx.device.poll(wgpu::PollType::wait_indefinitely()).unwrap();
    let v = bytemuck::cast_slice(&staging.slice(..).get_mapped_range().unwrap()).to_vec();
    v
}
