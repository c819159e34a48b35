//! `wgrl collect`: records complete episodes of a policy to an MCAP dataset. Ctrl-C stops the
//! collection and still finishes a valid file with the episodes completed so far.

use crate::policy::PolicyArg;
use crate::render;
use anyhow::{bail, Context, Result};
use serde_json::json;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::Instant;
use wgrl_data::{collect, FrameSource, Recorder, RunInfo};
use wgrl_engine::render::Renderer;
use wgrl_engine::{Backend, BackendKind, BatchEnv};

#[derive(clap::Args)]
pub struct Args {
    #[arg(long)]
    env: String,
    /// expert, random, zero, checkpoint:DIR (a `wgrl train` run's policy), or copilot:DIR (a
    /// diffusion run assisting --operator at --k-sw).
    #[arg(long, default_value = "expert")]
    policy: String,
    #[command(flatten)]
    copilot: crate::policy::CopilotArgs,
    /// Gaussian action noise of the expert or a checkpoint policy, times half of each action's
    /// range.
    #[arg(long, default_value_t = 0.0)]
    noise: f32,
    #[arg(long, default_value_t = 100)]
    episodes: usize,
    #[arg(long, default_value_t = 64)]
    num_envs: usize,
    #[arg(long, default_value_t = 0)]
    seed: u32,
    /// Also record a camera: third or wrist; PNG frames of every env before every step on
    /// `/camera` (needs a wgpu adapter; lavapipe will do).
    #[arg(long)]
    camera: Option<String>,
    /// Also record every env's scene before every step on `/scene` (foxglove.SceneUpdate), for
    /// Foxglove's 3D panel.
    #[arg(long)]
    scene: bool,
    /// Camera frame size, WxH.
    #[arg(long, default_value = "128x128")]
    size: String,
    /// cpu, gpu or auto (default: WGRL_BACKEND, else auto).
    #[arg(long)]
    backend: Option<String>,
    /// How step messages are encoded: json (a JSON schema) or cdr (a ros2msg schema; Foxglove
    /// and the MCAP ROS 2 decoders read it; faster to write and smaller).
    #[arg(long, default_value = "json")]
    encoding: String,
    #[arg(long)]
    out: std::path::PathBuf,
}

pub fn run(args: Args) -> Result<()> {
    if args.out.extension().and_then(|e| e.to_str()) != Some("mcap") {
        bail!("--out {}: the dataset file must end in .mcap", args.out.display());
    }
    if args.episodes == 0 {
        bail!("--episodes must be at least 1");
    }
    let backend = Backend::select(BackendKind::resolve(args.backend.as_deref().map(str::parse).transpose()?)?)?;
    let policy = PolicyArg::parse(&args.policy, args.noise, &args.copilot, &args.env, backend, args.seed)?;
    let mut env = wgrl_envs::make(&args.env, args.num_envs, args.seed, backend)?;
    let encoding = args.encoding.parse().map_err(|e: String| anyhow::anyhow!("--encoding: {e}"))?;
    let info = RunInfo { encoding, ..RunInfo::new(env.as_ref(), args.seed, &args.policy, args.noise) };
    let config = json!({
        "env": args.env, "policy": args.policy, "noise": args.noise, "episodes": args.episodes,
        "num_envs": args.num_envs, "seed": args.seed, "backend": backend.name(), "adapter": backend.adapter_name(),
        "encoding": args.encoding, "operator": args.copilot.operator, "k_sw": args.copilot.k_sw,
        "wgrl": env!("CARGO_PKG_VERSION"),
    });
    let stop = Arc::new(AtomicBool::new(false));
    let flag = stop.clone();
    ctrlc::set_handler(move || flag.store(true, Ordering::Relaxed)).context("installing the Ctrl-C handler")?;
    let mut recorder = Recorder::create(&args.out, info, &config)?;
    let start = Instant::now();
    let mut renderer = match &args.camera {
        Some(view) => {
            let (w, h) = render::parse_size("--size", &args.size)?;
            let ctx = wgrl_engine::GpuContext::get().context("--camera needs a wgpu adapter")?;
            Some((view.parse::<wgrl_engine::View>()?, Renderer::new(ctx, w, h, args.num_envs)?))
        }
        None => None,
    };
    let mut frames = |env: &mut dyn BatchEnv| -> Result<Vec<Vec<u8>>, String> {
        let (view, r) = renderer.as_mut().expect("a camera");
        let images = wgrl_data::render::render_now(r, env, *view).map_err(|e| e.to_string())?;
        images.iter().map(|img| wgrl_data::render::png_bytes(img).map_err(|e| e.to_string())).collect()
    };
    let camera = if args.camera.is_some() { Some(&mut frames as FrameSource) } else { None };
    let stats = policy.with(args.num_envs, |actor| {
        collect(env.as_mut(), actor, camera, args.scene, args.episodes, &mut recorder, &stop)
    })?;
    let bytes = recorder.finish()?;
    let secs = start.elapsed().as_secs_f64();
    println!(
        "{}{} episodes, {} steps of {} on {} ({}) in {secs:.2} s: {:.3e} recorded steps/s ({:.3e} simulated), {} bytes ({:.1} MB per 1e6 steps) -> {}",
        if stats.interrupted { "interrupted: " } else { "" },
        stats.episodes,
        stats.steps,
        args.env,
        backend.name(),
        backend.adapter_name(),
        stats.steps as f64 / secs,
        stats.simulated_steps as f64 / secs,
        bytes,
        bytes as f64 / stats.steps.max(1) as f64,
        args.out.display()
    );
    if let Some((departure, steps)) = policy.copilot_departure() {
        println!(
            "copilot at k_sw {}: mean ‖a_h − a_s‖² {departure:.4} per step over {steps} steps",
            args.copilot.k_sw.unwrap_or(0)
        );
    }
    let summary: Vec<String> = env.summary()?.iter().map(|(k, v)| format!("{k} {v}")).collect();
    if !summary.is_empty() {
        println!("{}: {}", env.name(), summary.join(", "));
    }
    Ok(())
}
