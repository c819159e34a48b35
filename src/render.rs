//! `wgrl render`: episodes rendered offscreen, headless on any wgpu adapter (lavapipe too).
//!
//! `--out` decides the format: `x.gif` writes one animated GIF per episode (`x.gif` for one,
//! `x-0.gif`, `x-1.gif`, ... for several) or with `--grid` one GIF of all envs side by side; a
//! directory gets numbered PNG frames (`episode_K/00000.png`); `x.mcap` gets
//! `foxglove.CompressedImage` (PNG) messages on `/camera`, timestamped in simulation time.
//! `--from DATA.mcap --episode K` renders a recorded episode by replaying it: the initial state
//! is redrawn from the file's seed, env and episode index, and the recorded actions applied.

use crate::policy::PolicyArg;
use anyhow::{bail, Context, Result};
use std::path::PathBuf;
use wgrl_data::render::{self, Output, Rendered};
use wgrl_engine::render::{Image, Renderer};
use wgrl_engine::{Backend, BackendKind, GpuContext, View};

#[derive(clap::Args)]
pub struct Args {
    /// The env (not with --from).
    #[arg(long)]
    env: Option<String>,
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
    /// Episodes to render (the first to finish).
    #[arg(long, default_value_t = 1)]
    episodes: usize,
    /// Envs stepping (and rendering) together, one atlas tile each.
    #[arg(long, default_value_t = 1)]
    num_envs: usize,
    #[arg(long, default_value_t = 0)]
    seed: u32,
    /// Frame size, WxH.
    #[arg(long, default_value = "128x128")]
    size: String,
    /// third (the env's fixed view) or wrist (on the gripper; arm tasks).
    #[arg(long, default_value = "third")]
    camera: String,
    /// One GIF with every env side by side, for the length of one episode.
    #[arg(long)]
    grid: bool,
    /// Render episode --episode of this dataset by replaying it.
    #[arg(long)]
    from: Option<PathBuf>,
    #[arg(long, default_value_t = 0)]
    episode: usize,
    /// Where the simulation runs: cpu, gpu or auto (rendering always uses the wgpu adapter).
    #[arg(long)]
    backend: Option<String>,
    #[arg(long)]
    out: PathBuf,
}

pub fn run(args: Args) -> Result<()> {
    let (w, h) = parse_size("--size", &args.size)?;
    let view: View = args.camera.parse()?;
    let output = Output::of(&args.out, args.grid).map_err(|e| anyhow::anyhow!("--out {e}"))?;
    if args.episodes == 0 || args.num_envs == 0 {
        bail!("--episodes and --num-envs must be at least 1");
    }
    let ctx = GpuContext::get().context(
        "rendering needs a wgpu adapter (a software one will do: apt-get install mesa-vulkan-drivers libvulkan1)",
    )?;
    let started = std::time::Instant::now();
    let rendered = match &args.from {
        Some(path) => render::replay(path, args.episode, view, ctx, (w, h))?,
        None => live(&args, view, ctx, w, h)?,
    };
    let frames: usize = rendered.episodes.iter().map(|(_, f)| f.len()).sum();
    render::write(&args.out, output, &rendered)?;
    let secs = started.elapsed().as_secs_f64();
    println!(
        "{} episodes of {}, {frames} frames of {w}x{h} on {} in {secs:.2} s ({:.1} env-frames/s) -> {}",
        rendered.episodes.len(),
        rendered.env,
        ctx.info.name,
        frames as f64 / secs,
        args.out.display()
    );
    Ok(())
}

/// `WxH` given to option `flag`.
pub fn parse_size(flag: &str, s: &str) -> Result<(u32, u32)> {
    let bad = || anyhow::anyhow!("{flag} {s}: expected WxH, e.g. 128x128");
    let (a, b) = s.split_once('x').ok_or_else(bad)?;
    let (w, h): (u32, u32) = (a.parse().map_err(|_| bad())?, b.parse().map_err(|_| bad())?);
    if w == 0 || h == 0 || w > 4096 || h > 4096 {
        bail!("{flag} {s}: each side must be 1 to 4096 pixels");
    }
    Ok((w, h))
}

/// Runs a batch under a runtime policy, rendering every env every step, until enough episodes
/// have finished (or, for a grid, one episode's length has passed).
fn live(args: &Args, view: View, ctx: &'static GpuContext, w: u32, h: u32) -> Result<Rendered> {
    let name = args.env.clone().context("--env is needed (or --from a dataset)")?;
    let backend = Backend::select(BackendKind::resolve(args.backend.as_deref().map(str::parse).transpose()?)?)?;
    let policy = PolicyArg::parse(&args.policy, args.noise, &args.copilot, &name, backend, args.seed)?;
    let mut env = wgrl_envs::make(&name, args.num_envs, args.seed, backend)?;
    let (hz, limit) = (env.spec().control_hz, env.spec().max_episode_steps as usize);
    let mut renderer = Renderer::new(ctx, w, h, args.num_envs)?;
    let want = if args.grid { args.num_envs } else { args.episodes };
    let bar = progress(want as u64, "episodes");
    let mut current: Vec<Vec<Image>> = vec![Vec::new(); args.num_envs];
    let mut done = Vec::new();
    for step in 0.. {
        let images = render::render_now(&mut renderer, env.as_mut(), view)?;
        for (frames, img) in current.iter_mut().zip(images) {
            frames.push(img);
        }
        policy.with(args.num_envs, |actor| actor.step(env.as_mut()))?;
        if args.grid {
            if step + 1 >= limit {
                done = current.into_iter().enumerate().collect();
                break;
            }
            continue;
        }
        let out = env.outputs()?;
        for (i, frames) in current.iter_mut().enumerate() {
            if out.done(i) && done.len() < want {
                done.push((i, std::mem::take(frames)));
                bar.inc(1);
            } else if out.done(i) {
                frames.clear();
            }
        }
        if done.len() >= want {
            break;
        }
    }
    bar.finish_and_clear();
    Ok(Rendered { env: name, hz, episodes: done })
}

fn progress(total: u64, what: &str) -> indicatif::ProgressBar {
    let bar = indicatif::ProgressBar::new(total);
    bar.set_style(
        indicatif::ProgressStyle::with_template(&format!("{{bar:30}} {{pos}}/{{len}} {what} {{elapsed}}")).unwrap(),
    );
    bar
}
