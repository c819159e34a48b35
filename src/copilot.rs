//! `wgrl copilot`: the manipulation paper's copilot trade-off. A simulated operator's episodes
//! through a diffusion run's copilot at each switching step k_sw, over seeds: success and the
//! shared action's departure from the operator's, `‖a_h − a_s‖²` per step, with 95 % bootstrap
//! intervals over the seeds (k_sw = 0 is the operator alone). Each (k_sw, seed) cell records
//! its episodes to `k<K>-seed<S>.mcap` and its figures to `k<K>-seed<S>.json`; a cell with its
//! JSON is not run again, so an interrupted sweep goes on where it stopped.

use std::path::PathBuf;
use std::sync::atomic::AtomicBool;

use anyhow::{bail, Context, Result};
use serde_json::{json, Value};
use wgrl_data::{collect, Recorder, RunInfo};
use wgrl_engine::{Backend, BackendKind};

use crate::policy::{CopilotArgs, PolicyArg};

#[derive(clap::Args)]
pub struct Args {
    /// The diffusion run whose policy is the copilot.
    #[arg(long)]
    run: PathBuf,
    /// The env (default: the run's).
    #[arg(long)]
    env: Option<String>,
    /// The simulated operator: expert:noise=N,axes=A,delay=D.
    #[arg(long)]
    operator: String,
    /// The switching steps.
    #[arg(long, value_delimiter = ',', default_value = "0,5,10,25,50,100")]
    k_sw: Vec<usize>,
    #[arg(long, value_delimiter = ',', default_value = "0,1,2,3,4")]
    seeds: Vec<u32>,
    /// Episodes per (k_sw, seed), all run at once.
    #[arg(long, default_value_t = 50)]
    episodes: usize,
    /// cpu, gpu or auto (default: WGRL_BACKEND, else auto).
    #[arg(long)]
    backend: Option<String>,
    /// The sweep's directory: a recording and a JSON per cell, then copilot.md, copilot.json and
    /// copilot.png.
    #[arg(long)]
    out: PathBuf,
}

pub fn run(args: Args) -> Result<()> {
    if args.k_sw.is_empty() || args.seeds.is_empty() || args.episodes == 0 {
        bail!("--k-sw, --seeds and --episodes must each give at least one");
    }
    let backend = Backend::select(BackendKind::resolve(args.backend.as_deref().map(str::parse).transpose()?)?)?;
    let env = match &args.env {
        Some(e) => e.clone(),
        None => wgrl_learn::train::read_run_config(&args.run)?.env,
    };
    std::fs::create_dir_all(&args.out).with_context(|| format!("creating {}", args.out.display()))?;
    let mut cells = Vec::new();
    for &k_sw in &args.k_sw {
        for &seed in &args.seeds {
            cells.push(cell(&args, &env, backend, k_sw, seed)?);
        }
    }
    let md = summarize(&args, &env, &cells)?;
    println!("{md}");
    Ok(())
}

/// One (k_sw, seed) cell's figures: run now, or read from its JSON.
fn cell(args: &Args, env: &str, backend: Backend, k_sw: usize, seed: u32) -> Result<Value> {
    let stem = args.out.join(format!("k{k_sw}-seed{seed}"));
    let done = stem.with_extension("json");
    if let Ok(text) = std::fs::read_to_string(&done) {
        return serde_json::from_str(&text).with_context(|| format!("{}", done.display()));
    }
    let copilot = CopilotArgs { operator: Some(args.operator.clone()), k_sw: Some(k_sw) };
    let text = format!("copilot:{}", args.run.display());
    let policy = PolicyArg::parse(&text, 0.0, &copilot, env, backend, seed)?;
    let mut batch = wgrl_envs::make(env, args.episodes, seed, backend)?;
    let config = json!({"env": env, "policy": text, "operator": args.operator, "k_sw": k_sw, "seed": seed,
                        "episodes": args.episodes, "backend": backend.name(), "wgrl": env!("CARGO_PKG_VERSION")});
    let mcap = stem.with_extension("mcap");
    let mut recorder = Recorder::create(&mcap, RunInfo::new(batch.as_ref(), seed, &text, 0.0), &config)?;
    let stop = AtomicBool::new(false);
    policy.with(args.episodes, |actor| {
        collect(batch.as_mut(), actor, None, false, args.episodes, &mut recorder, &stop)
    })?;
    recorder.finish()?;
    let stats = wgrl_data::summarize(&mcap)?;
    let (departure, steps) = policy.copilot_departure().expect("a copilot policy");
    let row = json!({"k_sw": k_sw, "seed": seed, "episodes": stats["episodes"], "success_rate": stats["success_rate"],
                     "return_mean": stats["return"]["mean"], "departure": departure, "steps": steps});
    wgrl::write_atomic(&done, serde_json::to_string_pretty(&row)?.as_bytes())?;
    eprintln!("k_sw {k_sw}, seed {seed}: success {}, departure {departure:.4}", row["success_rate"]);
    Ok(row)
}

/// Per k_sw: the mean over seeds and its 95 % bootstrap interval, of success and departure.
fn summarize(args: &Args, env: &str, cells: &[Value]) -> Result<String> {
    use wgrl::plot::{line_chart, Series};
    use wgrl::stats::mean_ci;
    let of = |k_sw: usize, key: &str| -> Vec<f64> {
        cells.iter().filter(|c| c["k_sw"] == k_sw).map(|c| c[key].as_f64().unwrap_or(f64::NAN)).collect()
    };
    let mut md = format!(
        "# The copilot's trade-off on {env}\n\n`wgrl copilot --run {} --operator {} --episodes {}` over seeds {:?}: \
         mean over seeds [95 % bootstrap interval]; departure is ‖a_h − a_s‖² per step in [-1, 1] action units.\n\n\
         | k_sw | success | departure |\n|---|---|---|\n",
        args.run.display(),
        args.operator,
        args.episodes,
        args.seeds
    );
    let (mut success, mut departure, mut rows) = (Vec::new(), Vec::new(), Vec::new());
    for &k in &args.k_sw {
        let (s, s_lo, s_hi) = mean_ci(&of(k, "success_rate"));
        let (d, d_lo, d_hi) = mean_ci(&of(k, "departure"));
        md.push_str(&format!("| {k} | {s:.3} [{s_lo:.3}, {s_hi:.3}] | {d:.4} [{d_lo:.4}, {d_hi:.4}] |\n"));
        success.push((k as f64, s, s_lo, s_hi));
        departure.push((k as f64, d, d_lo, d_hi));
        rows.push(json!({"k_sw": k, "success": [s, s_lo, s_hi], "departure": [d, d_lo, d_hi]}));
    }
    let charts = [
        ("copilot-success.png", "success rate", (0.0, 1.0), success),
        ("copilot-departure.png", "departure: squared distance", (0.0, 0.0), departure),
    ];
    for (file, label, span, points) in charts {
        let title = format!("copilot on {env}, {}", args.operator);
        line_chart(&title, "k_sw", label, span, &[Series { name: label.into(), points }])
            .write_png(&args.out.join(file))?;
    }
    wgrl::write_atomic(&args.out.join("copilot.md"), md.as_bytes())?;
    wgrl::write_atomic(&args.out.join("copilot.json"), serde_json::to_string_pretty(&rows)?.as_bytes())?;
    Ok(md)
}
