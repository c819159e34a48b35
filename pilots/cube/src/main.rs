//! Times the `#[cube]` pendulum against the native CPU backend and the hand-written WGSL kernel
//! on the same adapter: env steps per second under the random policy (chosen next to the
//! simulation, as `wgrl bench` does) and the time to a first finished step (kernel compilation).
//!
//!   cargo run --release -p wgrl-cube-pilot [-- SIZES...]   (default 4096 65536)

use std::time::{Duration, Instant};

use wgrl_cube_pilot::CubePendulum;
use wgrl_engine::{Backend, GpuContext, Policy};

/// Steps per timed call (one submit on the GPU paths) and timed calls per measurement.
const STEPS: u32 = 100;
const REPEATS: usize = 5;

fn median(mut v: Vec<Duration>) -> Duration {
    v.sort();
    v[v.len() / 2]
}

/// (time to a first finished step, median env steps per second).
fn measure<S>(n: usize, first: impl FnOnce() -> S, mut steps: impl FnMut(&mut S, u32)) -> (Duration, f64) {
    let t = Instant::now();
    let mut env = first();
    let ready = t.elapsed();
    steps(&mut env, STEPS); // warm-up
    let times = (0..REPEATS)
        .map(|_| {
            let t = Instant::now();
            steps(&mut env, STEPS);
            t.elapsed()
        })
        .collect();
    (ready, (n as f64 * STEPS as f64) / median(times).as_secs_f64())
}

fn main() {
    let sizes: Vec<usize> = std::env::args().skip(1).map(|s| s.parse().expect("sizes are numbers")).collect();
    let sizes = if sizes.is_empty() { vec![4096, 65536] } else { sizes };
    let ctx = GpuContext::get().expect("a wgpu adapter (lavapipe on a machine without a GPU)");
    println!("adapter: {} ({:?})", ctx.info.name, ctx.info.backend);
    println!("| N | path | first step (ms) | env steps/s | vs WGSL |");
    println!("|---|---|---|---|---|");
    for n in sizes {
        let mut rows = Vec::new();
        for (name, backend) in [("native CPU", Backend::Cpu), ("WGSL", Backend::Gpu(ctx))] {
            let (ready, rate) = measure(
                n,
                || {
                    let mut e = wgrl_envs::make("pendulum", n, 0, backend).unwrap();
                    e.step_policy(Policy::Random, 1).unwrap();
                    e.sync().unwrap();
                    e
                },
                |e, k| {
                    e.step_policy(Policy::Random, k).unwrap();
                    e.sync().unwrap();
                },
            );
            rows.push((name, ready, rate));
        }
        let (ready, rate) = measure(
            n,
            || {
                let c = CubePendulum::new(ctx, n, 0);
                c.step_random_once_and_sync();
                c
            },
            |c, k| {
                c.step_random(k);
                c.sync();
            },
        );
        rows.push(("CubeCL", ready, rate));
        let wgsl = rows[1].2;
        for (name, ready, rate) in rows {
            println!("| {n} | {name} | {:.1} | {:.3e} | {:.2}x |", ready.as_secs_f64() * 1e3, rate, rate / wgsl);
        }
    }
}
