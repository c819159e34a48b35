//! `wgrl bench --learner ALGO`: a learner's update rate alone (no env steps, no evaluation), on the
//! device `wgrl train` would give it, with the env's observation and action widths.
//!
//! Each update samples its minibatches from a replay buffer of synthetic transitions (observations
//! N(0, 1), actions U(−1, 1)), as the training loop samples its buffers: the update's cost does not
//! depend on the values. The clock starts after a few warm-up updates (allocator pools, shader
//! compilation on a GPU) and stops after the device has finished the last update.

use anyhow::{bail, Context, Result};
use serde::Serialize;
use serde_json::Value;
use std::time::{Duration, Instant};
use wgrl_engine::Backend;
use wgrl_learn::algo::{self, Algo};
use wgrl_learn::replay::{Batch, Replay};
use wgrl_learn::train::Devices;

/// Transitions in the synthetic buffer.
const BUFFER: usize = 10_000;
const WARMUP: u64 = 3;
const TARGET: Duration = Duration::from_secs(5);

#[derive(Serialize)]
pub struct Record {
    algo: String,
    env: String,
    backend: String,
    adapter: String,
    batch_size: usize,
    /// Critic minibatches per update (UTD).
    minibatches: usize,
    updates: u64,
    seconds: f64,
    updates_per_sec: f64,
    ms_per_update: f64,
    /// The resolved learner config, as `config.json` would hold it.
    config: Value,
}

/// Learner-config overrides from `--set key=value`: the value as JSON where it parses, else a string.
pub fn overrides(pairs: &[String]) -> Result<Value> {
    let mut map = serde_json::Map::new();
    for pair in pairs {
        let Some((key, text)) = pair.split_once('=') else {
            bail!("--set {pair}: expected key=value");
        };
        let value = serde_json::from_str(text).unwrap_or_else(|_| Value::String(text.to_string()));
        map.insert(key.trim().to_string(), value);
    }
    Ok(Value::Object(map))
}

pub fn run(algo: Algo, env: &str, backend: Backend, set: &Value, updates: Option<u64>, seed: u32) -> Result<Record> {
    let spec = wgrl_envs::spec(env)?;
    let cfg = algo::resolve_config(algo, spec, set.clone())?;
    let devices = Devices::for_backend(backend, seed as u64)?;
    let mut agent = algo::make(&cfg, spec, &devices.train);
    let rows = agent.batch_size() * agent.minibatches();
    let dims = (spec.obs_dim(), spec.priv_dim(), spec.action_dim());
    let buffer = Replay::from_batch(Batch::random(BUFFER.max(rows), dims, &devices.plain));
    let mut done = 0u64;
    let mut update = |n: u64| {
        let mut last = Vec::new();
        for _ in 0..n {
            last = agent.update(&buffer.sample(rows));
        }
        // One read of the statistics' sum: it waits for the device to finish every queued update.
        last.into_iter().map(|(_, t)| t).reduce(|a, b| a + b).map_or(0.0, |t| t.into_scalar::<f32>())
    };
    update(WARMUP);
    let start = Instant::now();
    loop {
        let check = update(1);
        if !check.is_finite() {
            bail!("{}: an update's statistics went non-finite ({check})", algo.name());
        }
        done += 1;
        match updates {
            Some(n) if done >= n => break,
            None if start.elapsed() >= TARGET && done >= 3 => break,
            _ => {}
        }
    }
    let seconds = start.elapsed().as_secs_f64();
    Ok(Record {
        algo: algo.name().to_string(),
        env: env.to_string(),
        backend: backend.name().to_string(),
        adapter: backend.adapter_name(),
        batch_size: agent.batch_size(),
        minibatches: agent.minibatches(),
        updates: done,
        seconds,
        updates_per_sec: done as f64 / seconds,
        ms_per_update: 1e3 * seconds / done as f64,
        config: cfg.to_value(),
    })
}

/// Prints one row per record.
pub fn print(records: &[Record]) {
    println!(
        "{:<6} {:<11} {:<4} {:<28} {:>6} {:>4} {:>8} {:>8} {:>10} {:>10}",
        "algo", "env", "back", "adapter", "batch", "utd", "updates", "seconds", "updates/s", "ms/update"
    );
    for r in records {
        println!(
            "{:<6} {:<11} {:<4} {:<28} {:>6} {:>4} {:>8} {:>8.2} {:>10.2} {:>10.2}",
            r.algo,
            r.env,
            r.backend,
            r.adapter.chars().take(28).collect::<String>(),
            r.batch_size,
            r.minibatches,
            r.updates,
            r.seconds,
            r.updates_per_sec,
            r.ms_per_update
        );
    }
}

pub fn write_json(path: &std::path::Path, records: &[Record]) -> Result<()> {
    let text = serde_json::to_string_pretty(records)?;
    wgrl::write_atomic(path, text.as_bytes()).with_context(|| format!("writing {}", path.display()))
}
