//! Criterion benchmarks of one batched env step, per env, backend and batch size.
//!
//! CPU: one `step_policy(Random, 1)` call (actions drawn in the step pass). GPU: 50 steps per
//! submit with the on-device random policy, then a wait, so submit overhead does not hide the
//! kernel; throughput is reported per env-step in both modes (criterion's "elements").
//! `cargo bench --bench env_step` (set WGRL_BENCH_GPU=0 to skip the GPU).

use criterion::{criterion_group, criterion_main, BenchmarkId, Criterion, Throughput};
use wgrl_engine::{Backend, GpuContext, Policy};

const GPU_STEPS_PER_SUBMIT: u32 = 50;

fn env_step(c: &mut Criterion) {
    let mut backends = vec![Backend::Cpu];
    if std::env::var("WGRL_BENCH_GPU").as_deref() != Ok("0") {
        match GpuContext::get() {
            Ok(ctx) => backends.push(Backend::Gpu(ctx)),
            Err(e) => eprintln!("skipping the GPU: {e}"),
        }
    }
    for name in wgrl_envs::NAMES {
        let mut group = c.benchmark_group(format!("{name}/step"));
        group.sample_size(10);
        for backend in &backends {
            for n in [1usize, 1024, 16384, 65536] {
                let mut env = wgrl_envs::make(name, n, 0, *backend).unwrap();
                let (label, steps) = match backend {
                    Backend::Cpu => ("cpu", 1),
                    Backend::Gpu(_) => ("gpu-50-per-submit", GPU_STEPS_PER_SUBMIT),
                };
                group.throughput(Throughput::Elements(n as u64 * steps as u64));
                group.bench_function(BenchmarkId::new(label, n), |b| {
                    b.iter(|| {
                        env.step_policy(Policy::Random, steps).unwrap();
                        env.sync().unwrap();
                    })
                });
            }
        }
        group.finish();
    }
}

criterion_group!(benches, env_step);
criterion_main!(benches);
