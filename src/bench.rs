//! `wgrl bench`: simulation-only throughput (no learner), per env, backend and batch size, and
//! with `--record` the same collection recorded to MCAP, so recording's cost is one command; with
//! `--learner`, a learner's update rate instead ([`crate::learner_bench`]).
//!
//! Actions come from a policy next to the simulation (zero, uniform random, or the scripted
//! expert on the CPU), so nothing crosses to the host per step. On the GPU many steps are encoded
//! per submit, so submit overhead does not hide the kernels' speed; the `mode` column says so.
//! `startup_seconds` is what a fresh process running only that configuration would wait for its
//! first completed step: process start to backend ready, plus env creation to first step.

use anyhow::{bail, Context, Result};
use serde::Serialize;
use std::time::{Duration, Instant};
use wgrl_engine::{Backend, BackendKind, Policy};

#[derive(clap::Args)]
pub struct Args {
    /// Env name, a comma list, or `all`.
    #[arg(long)]
    env: String,
    /// cpu, gpu or auto (default: WGRL_BACKEND, else auto).
    #[arg(long)]
    backend: Option<String>,
    /// Batch sizes, comma separated.
    #[arg(long, default_value = "1,1024,16384,65536", value_delimiter = ',')]
    num_envs: Vec<usize>,
    /// Steps to time per configuration (default: as many as fit in about 2 seconds).
    #[arg(long)]
    steps: Option<u64>,
    /// zero, random or expert.
    #[arg(long, default_value = "random")]
    policy: String,
    /// Expert action noise (with --policy expert).
    #[arg(long, default_value_t = 0.0)]
    noise: f32,
    #[arg(long, default_value_t = 0)]
    seed: u32,
    /// Also render every env every step at this size (WxH), one submit per step, and count
    /// rendered env-frames (needs a wgpu adapter; the simulation runs on --backend).
    #[arg(long)]
    render: Option<String>,
    /// Camera for --render: third or wrist.
    #[arg(long, default_value = "third")]
    camera: String,
    /// Also time collection with recording: after each simulation-only run, the same
    /// configuration collects for as long (at least a second) into a temporary MCAP file (CDR
    /// steps, the writer thread, the file finished), and a second row gives its simulated
    /// steps/s and how far below the simulation alone that is. Give --steps so that the runs
    /// span several episodes: the first episodes' buffers are fresh memory.
    #[arg(long)]
    record: bool,
    /// Also write the records as a JSON array here.
    #[arg(long)]
    json: Option<std::path::PathBuf>,
    /// Time learner updates instead of the simulation: algorithms, comma separated (sac, rlpd,
    /// cql, calql, iql, td3bc, bc, fbc), with the env's observation and action widths. --steps
    /// counts updates (default: as many as fit in about 5 seconds).
    #[arg(long, value_delimiter = ',')]
    learner: Vec<String>,
    /// With --learner: a learner config key=value (as in the config file's algo table; values
    /// in JSON, e.g. hidden=[256,256]), repeatable.
    #[arg(long = "set")]
    set: Vec<String>,
}

#[derive(Clone, Serialize)]
struct Record {
    env: String,
    backend: String,
    adapter: String,
    num_envs: usize,
    steps: u64,
    seconds: f64,
    env_steps_per_sec: f64,
    startup_seconds: f64,
    policy: String,
    /// Episodes finished during the run (warm-up included), and the share that succeeded.
    episodes: u64,
    success_rate: Option<f64>,
    mode: String,
    /// Of a recorded row: 1 − its env-steps/s over the simulation alone's, and bytes written per
    /// recorded step.
    #[serde(skip_serializing_if = "Option::is_none")]
    recording_overhead: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    bytes_per_step: Option<f64>,
}

/// Steps per GPU submit in sim-only runs.
const STEPS_PER_SUBMIT: u64 = 50;
const TARGET: Duration = Duration::from_secs(2);

pub fn run(args: Args, process_start: Instant) -> Result<()> {
    let kind = BackendKind::resolve(args.backend.as_deref().map(str::parse).transpose()?)?;
    let backend = Backend::select(kind)?;
    let ready = process_start.elapsed();
    let envs = wgrl_envs::split_names(&args.env);
    if !args.learner.is_empty() {
        return bench_learners(&args, &envs, backend);
    }
    if !args.set.is_empty() {
        bail!("--set: learner config overrides need --learner");
    }
    let mut policy: Policy = args.policy.parse()?;
    if let Policy::Expert { noise } = &mut policy {
        *noise = args.noise;
    }
    if args.num_envs.contains(&0) {
        bail!("--num-envs: batch sizes must be at least 1");
    }
    println!(
        "{:<11} {:<4} {:<34} {:>9} {:>9} {:>8} {:>14} {:>9} {:>9} {:>8}  mode",
        "env", "back", "adapter", "num_envs", "steps", "seconds", "env-steps/s", "startup", "episodes", "success"
    );
    let mut records = Vec::new();
    for name in &envs {
        for &n in &args.num_envs {
            let alone = bench_one(name, n, &args, backend, policy, ready)?;
            let recorded = match args.record {
                true => Some(bench_recording(name, n, &args, backend, policy, &alone)?),
                false => None,
            };
            for r in std::iter::once(alone).chain(recorded) {
                println!(
                    "{:<11} {:<4} {:<34} {:>9} {:>9} {:>8.3} {:>14.4e} {:>9.3} {:>9} {:>8}  {}",
                    r.env,
                    r.backend,
                    truncate(&r.adapter, 34),
                    r.num_envs,
                    r.steps,
                    r.seconds,
                    r.env_steps_per_sec,
                    r.startup_seconds,
                    r.episodes,
                    r.success_rate.map_or("-".to_string(), |x| format!("{x:.3}")),
                    r.mode
                );
                records.push(r);
            }
        }
    }
    if let Some(path) = &args.json {
        let text = serde_json::to_string_pretty(&records)?;
        wgrl::write_atomic(path, text.as_bytes()).with_context(|| format!("writing {}", path.display()))?;
    }
    Ok(())
}

fn bench_learners(args: &Args, envs: &[String], backend: Backend) -> Result<()> {
    use crate::learner_bench;
    let set = learner_bench::overrides(&args.set)?;
    let mut records = Vec::new();
    for name in &args.learner {
        let algo: wgrl_learn::algo::Algo = name.parse()?;
        for env in envs {
            records.push(learner_bench::run(algo, env, backend, &set, args.steps, args.seed)?);
        }
    }
    learner_bench::print(&records);
    match &args.json {
        Some(path) => learner_bench::write_json(path, &records),
        None => Ok(()),
    }
}

fn truncate(s: &str, n: usize) -> String {
    s.chars().take(n).collect()
}

fn bench_one(name: &str, n: usize, args: &Args, backend: Backend, policy: Policy, ready: Duration) -> Result<Record> {
    let t0 = Instant::now();
    let mut env = wgrl_envs::make(name, n, args.seed, backend)?;
    env.step_policy(policy, 1)?;
    env.sync()?;
    let startup = ready + t0.elapsed();
    let view: wgrl_engine::View = args.camera.parse()?;
    let mut renderer = match &args.render {
        Some(size) => {
            let (w, h) = crate::render::parse_size("--render", size)?;
            Some(wgrl_engine::render::Renderer::new(wgrl_engine::GpuContext::get()?, w, h, n)?)
        }
        None => None,
    };
    // Rendering looks at every step; the simulation alone runs many steps per GPU submit.
    let per_call = match backend {
        Backend::Gpu(_) if renderer.is_none() => STEPS_PER_SUBMIT,
        _ => 1,
    };
    let mode = match (&args.render, backend) {
        (Some(size), _) => format!("rendered {size} every step, one submit per frame"),
        (None, Backend::Gpu(_)) => format!("{per_call} steps per submit, policy on device"),
        (None, Backend::Cpu) => "policy in the step pass".to_string(),
    };
    let bar = indicatif::ProgressBar::hidden();
    let start = Instant::now();
    let mut steps = 0u64;
    // Clock and progress bar are looked at about once a millisecond, not per call (at N = 1 a
    // step takes a few hundred nanoseconds).
    let mut check_every = 1u64;
    let mut calls = 0u64;
    loop {
        let chunk = match args.steps {
            Some(total) if steps >= total => break,
            Some(total) => per_call.min(total - steps),
            None => per_call,
        };
        if let Some(r) = &mut renderer {
            wgrl_data::render::render_now(r, env.as_mut(), view)?;
        }
        env.step_policy(policy, chunk as u32)?;
        if per_call > 1 {
            // Wait for each GPU submit, so the clock sees the device's progress.
            env.sync()?;
        }
        steps += chunk;
        calls += 1;
        if calls == 1 {
            check_every = (1e-3 / start.elapsed().as_secs_f64().max(1e-9)).clamp(1.0, 4096.0) as u64;
        }
        if !calls.is_multiple_of(check_every) {
            continue;
        }
        let elapsed = start.elapsed();
        if args.steps.is_none() && elapsed >= TARGET {
            break;
        }
        if bar.is_hidden() && elapsed > Duration::from_secs(1) {
            bar.set_draw_target(indicatif::ProgressDrawTarget::stderr());
            bar.set_style(indicatif::ProgressStyle::with_template("{msg} {elapsed} {pos} steps").unwrap());
            bar.set_message(format!("{name} x {n}"));
        }
        bar.set_position(steps);
    }
    env.sync()?;
    let seconds = start.elapsed().as_secs_f64();
    bar.finish_and_clear();
    // One readback of the per-env episode counters, after the clock stopped.
    let counters = &env.outputs()?.episodes;
    let episodes: u64 = counters.iter().map(|e| e.index as u64).sum();
    let successes: u64 = counters.iter().map(|e| e.successes as u64).sum();
    Ok(Record {
        env: name.to_string(),
        backend: backend.name().to_string(),
        adapter: backend.adapter_name(),
        num_envs: n,
        steps,
        seconds,
        env_steps_per_sec: (steps as f64 * n as f64) / seconds,
        startup_seconds: startup.as_secs_f64(),
        policy: args.policy.clone(),
        episodes,
        success_rate: (episodes > 0).then(|| successes as f64 / episodes as f64),
        mode,
        recording_overhead: None,
        bytes_per_step: None,
    })
}

/// Collects with the same env, size and policy for as long as `alone` ran (at least a second),
/// recording every episode that completes to a temporary MCAP file, and times it up to the
/// finished file.
fn bench_recording(
    name: &str,
    n: usize,
    args: &Args,
    backend: Backend,
    policy: Policy,
    alone: &Record,
) -> Result<Record> {
    use wgrl_data::{collect, ActionSource, Recorder, RunInfo, StepEncoding};
    let mut env = wgrl_envs::make(name, n, args.seed, backend)?;
    let path = std::env::temp_dir().join(format!("wgrl-bench-{}-{name}-{n}.mcap", std::process::id()));
    let info =
        RunInfo { encoding: StepEncoding::Cdr, ..RunInfo::new(env.as_ref(), args.seed, &args.policy, args.noise) };
    let mut recorder = Recorder::create(&path, info, &serde_json::json!({"wgrl bench": name, "num_envs": n}))?;
    let stop = &std::sync::atomic::AtomicBool::new(false);
    let duration = Duration::from_secs_f64(alone.seconds).max(Duration::from_secs(1));
    let (ended, end) = std::sync::mpsc::channel::<()>();
    let start = Instant::now();
    let stats = std::thread::scope(|s| {
        // Stops the collection after `duration`, or sooner once it ended by itself (`ended` drops).
        s.spawn(move || {
            let _ = end.recv_timeout(duration);
            stop.store(true, std::sync::atomic::Ordering::Relaxed);
        });
        let stats = collect(env.as_mut(), ActionSource::Runtime(policy), None, false, usize::MAX, &mut recorder, stop);
        drop(ended);
        stats
    })?;
    let bytes = recorder.finish()?;
    let seconds = start.elapsed().as_secs_f64();
    let _ = std::fs::remove_file(&path);
    let rate = stats.simulated_steps as f64 / seconds;
    let overhead = 1.0 - rate / alone.env_steps_per_sec;
    let bytes_per_step = (stats.steps > 0).then(|| bytes as f64 / stats.steps as f64);
    let size = match bytes_per_step {
        Some(b) => format!("{b:.0} bytes per step"),
        None => "no episode completed: pass a larger --steps".into(),
    };
    Ok(Record {
        steps: stats.simulated_steps / n as u64,
        seconds,
        env_steps_per_sec: rate,
        startup_seconds: 0.0,
        episodes: stats.episodes as u64,
        success_rate: None,
        mode: format!("recorded to MCAP (cdr, zstd, {size}): {:.1} % below the simulation alone", 100.0 * overhead),
        recording_overhead: Some(overhead),
        bytes_per_step,
        ..alone.clone()
    })
}
