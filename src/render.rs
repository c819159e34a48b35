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
use std::path::{Path, PathBuf};
use wgrl_engine::render::{Image, Renderer};
use wgrl_engine::{Backend, BackendKind, BatchEnv, GpuContext, View};
use wgrl_learn::dataset::{camera_message, CAMERA_TOPIC, COMPRESSED_IMAGE_SCHEMA};

#[derive(clap::Args)]
pub struct Args {
    /// The env (not with --from).
    #[arg(long)]
    env: Option<String>,
    /// expert, random, zero, or checkpoint:DIR (a `wgrl train` run's policy).
    #[arg(long, default_value = "expert")]
    policy: String,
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

/// What `--out` asks for.
enum Format {
    Gif,
    Pngs,
    Mcap,
}

pub fn run(args: Args) -> Result<()> {
    let (w, h) = parse_size("--size", &args.size)?;
    let view: View = args.camera.parse()?;
    let format = match args.out.extension().and_then(|e| e.to_str()) {
        Some("gif") => Format::Gif,
        Some("mcap") => Format::Mcap,
        Some(other) => bail!("--out {}: .{other} is not .gif, .mcap or a directory", args.out.display()),
        None => Format::Pngs,
    };
    if args.episodes == 0 || args.num_envs == 0 {
        bail!("--episodes and --num-envs must be at least 1");
    }
    let ctx = GpuContext::get().context(
        "rendering needs a wgpu adapter (a software one will do: apt-get install mesa-vulkan-drivers libvulkan1)",
    )?;
    let started = std::time::Instant::now();
    let (episodes, hz, name) = match &args.from {
        Some(path) => replay(path, args.episode, view, ctx, w, h)?,
        None => live(&args, view, ctx, w, h)?,
    };
    let frames: usize = episodes.iter().map(|(_, f)| f.len()).sum();
    let delay = (100.0 / hz).round().max(2.0) as u16;
    match format {
        Format::Gif if args.grid => write_gif(&args.out, &grid(&episodes), delay)?,
        Format::Gif if episodes.len() == 1 => write_gif(&args.out, &episodes[0].1, delay)?,
        Format::Gif => {
            for (k, (_, f)) in episodes.iter().enumerate() {
                write_gif(&numbered(&args.out, k), f, delay)?;
            }
        }
        Format::Pngs => {
            for (k, (_, f)) in episodes.iter().enumerate() {
                let dir = args.out.join(format!("episode_{k}"));
                std::fs::create_dir_all(&dir).with_context(|| format!("creating {}", dir.display()))?;
                for (t, img) in f.iter().enumerate() {
                    wgrl::write_atomic(&dir.join(format!("{t:05}.png")), &png_bytes(img)?)
                        .with_context(|| format!("writing {}", dir.display()))?;
                }
            }
        }
        Format::Mcap => write_mcap(&args.out, &name, &episodes, hz)?,
    }
    let secs = started.elapsed().as_secs_f64();
    println!(
        "{} episodes of {name}, {frames} frames of {w}x{h} on {} in {secs:.2} s ({:.1} env-frames/s) -> {}",
        episodes.len(),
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

/// `x.gif` -> `x-k.gif`.
fn numbered(path: &Path, k: usize) -> PathBuf {
    let stem = path.file_stem().and_then(|s| s.to_str()).unwrap_or("episode");
    path.with_file_name(format!("{stem}-{k}.gif"))
}

/// (env index, frames) per episode, in the order they finished.
type Episodes = Vec<(usize, Vec<Image>)>;

/// Every env of `env` as it is now, through its `view` camera, in one render.
pub fn render_now(r: &mut Renderer, env: &mut dyn BatchEnv, view: View) -> Result<Vec<Image>> {
    let name = env.spec().name;
    let (scenes, cameras) = env.views(view)?;
    let cameras = cameras
        .into_iter()
        .map(|c| c.ok_or_else(|| anyhow::anyhow!("{name} has no {view:?} camera (try --camera third)")))
        .collect::<Result<Vec<_>>>()?;
    Ok(r.render(&scenes, &cameras)?)
}

/// Runs a batch under a runtime policy, rendering every env every step, until enough episodes
/// have finished (or, for a grid, one episode's length has passed).
fn live(args: &Args, view: View, ctx: &'static GpuContext, w: u32, h: u32) -> Result<(Episodes, f32, String)> {
    let name = args.env.clone().context("--env is needed (or --from a dataset)")?;
    let backend = Backend::select(BackendKind::resolve(args.backend.as_deref().map(str::parse).transpose()?)?)?;
    let policy = PolicyArg::parse(&args.policy, args.noise, &name, backend, args.seed)?;
    let mut env = wgrl_envs::make(&name, args.num_envs, args.seed, backend)?;
    let (hz, limit) = (env.spec().control_hz, env.spec().max_episode_steps as usize);
    let mut renderer = Renderer::new(ctx, w, h, args.num_envs)?;
    let want = if args.grid { args.num_envs } else { args.episodes };
    let bar = progress(want as u64, "episodes");
    let mut current: Vec<Vec<Image>> = vec![Vec::new(); args.num_envs];
    let mut done: Episodes = Vec::new();
    for step in 0.. {
        let images = render_now(&mut renderer, env.as_mut(), view)?;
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
    Ok((done, hz, name))
}

/// Renders a recorded episode by replaying its actions from its redrawn initial state.
fn replay(
    path: &Path,
    k: usize,
    view: View,
    ctx: &'static GpuContext,
    w: u32,
    h: u32,
) -> Result<(Episodes, f32, String)> {
    let data = wgrl_learn::dataset::read(path)?;
    if let Some(damage) = &data.damage {
        eprintln!("warning: {}: {damage}", path.display());
    }
    let n = data.episodes.len();
    let ep = data.episodes.get(k).with_context(|| format!("--episode {k}: {} holds {n} episodes", path.display()))?;
    let mut env = wgrl_envs::make(&data.info.env, 1, data.info.seed, Backend::Cpu)?;
    let start = env.initial_state_words(ep.env_index, ep.index);
    env.set_state_words(&start)?;
    let (od, ad) = (data.info.obs_dim, data.info.action_dim);
    let mut renderer = Renderer::new(ctx, w, h, 1)?;
    let mut frames = Vec::with_capacity(ep.len());
    let mut worst = 0.0f32;
    for t in 0..ep.len() {
        let obs = &env.outputs()?.obs;
        let drift = obs.iter().zip(&ep.obs[t * od..(t + 1) * od]).map(|(a, b)| (a - b).abs()).fold(0.0, f32::max);
        worst = worst.max(drift);
        frames.extend(render_now(&mut renderer, env.as_mut(), view)?);
        env.step(&ep.actions[t * ad..(t + 1) * ad])?;
    }
    if worst > 1e-3 {
        eprintln!(
            "warning: the replay drifted from the recorded observations by up to {worst:.2e} \
             (recorded on another backend?); the frames show the replay"
        );
    }
    Ok((vec![(ep.env_index as usize, frames)], data.info.control_hz, data.info.env))
}

fn progress(total: u64, what: &str) -> indicatif::ProgressBar {
    let bar = indicatif::ProgressBar::new(total);
    bar.set_style(
        indicatif::ProgressStyle::with_template(&format!("{{bar:30}} {{pos}}/{{len}} {what} {{elapsed}}")).unwrap(),
    );
    bar
}

/// Each frame of the episodes side by side (as square a grid as fits), for the shortest one.
fn grid(episodes: &Episodes) -> Vec<Image> {
    let n = episodes.len();
    let cols = (n as f64).sqrt().ceil() as usize;
    let rows = n.div_ceil(cols);
    let (w, h) = (episodes[0].1[0].width as usize, episodes[0].1[0].height as usize);
    let len = episodes.iter().map(|(_, f)| f.len()).min().unwrap_or(0);
    (0..len)
        .map(|t| {
            let mut rgba = vec![0u8; cols * w * rows * h * 4];
            for (k, (_, f)) in episodes.iter().enumerate() {
                let (x0, y0) = ((k % cols) * w, (k / cols) * h);
                for y in 0..h {
                    let dst = ((y0 + y) * cols * w + x0) * 4;
                    rgba[dst..dst + w * 4].copy_from_slice(&f[t].rgba[y * w * 4..(y + 1) * w * 4]);
                }
            }
            Image { width: (cols * w) as u32, height: (rows * h) as u32, rgba }
        })
        .collect()
}

pub fn png_bytes(img: &Image) -> Result<Vec<u8>> {
    let mut out = Vec::new();
    let mut enc = png::Encoder::new(&mut out, img.width, img.height);
    enc.set_color(png::ColorType::Rgba);
    enc.set_depth(png::BitDepth::Eight);
    enc.write_header()?.write_image_data(&img.rgba)?;
    Ok(out)
}

fn write_gif(path: &Path, frames: &[Image], delay: u16) -> Result<()> {
    let Some(first) = frames.first() else { bail!("no frames to write to {}", path.display()) };
    let (w, h) = (u16::try_from(first.width)?, u16::try_from(first.height)?);
    let mut bytes = Vec::new();
    {
        let mut enc = gif::Encoder::new(&mut bytes, w, h, &[])?;
        enc.set_repeat(gif::Repeat::Infinite)?;
        for img in frames {
            let mut rgba = img.rgba.clone();
            let mut frame = gif::Frame::from_rgba_speed(w, h, &mut rgba, 10);
            frame.delay = delay;
            enc.write_frame(&frame)?;
        }
    }
    wgrl::write_atomic(path, &bytes).with_context(|| format!("writing {}", path.display()))
}

/// Frames as `foxglove.CompressedImage` messages, episode after episode, in simulation time;
/// `frame_id` names the env. Written to `<path>.partial`, then renamed into place.
fn write_mcap(path: &Path, env: &str, episodes: &Episodes, hz: f32) -> Result<()> {
    let partial = PathBuf::from(format!("{}.partial", path.display()));
    let file = std::fs::File::create(&partial).with_context(|| format!("creating {}", partial.display()))?;
    let mut w = wgrl_learn::mcap_writer::McapWriter::create(file, "wgrl")?;
    let schema = w.add_schema("foxglove.CompressedImage", "jsonschema", COMPRESSED_IMAGE_SCHEMA.as_bytes());
    let meta = std::collections::BTreeMap::from([("env".to_string(), env.to_string())]);
    let channel = w.add_channel(schema, CAMERA_TOPIC, "json", &meta);
    let (mut sequence, mut step) = (0u32, 0u64);
    for (k, (env_index, frames)) in episodes.iter().enumerate() {
        for img in frames {
            let nanos = (step as f64 * 1e9 / hz as f64) as u64;
            let msg = camera_message(&png_bytes(img)?, nanos, &format!("env{env_index}"));
            w.write_message(channel, sequence, nanos, &msg)?;
            sequence += 1;
            step += 1;
        }
        let metadata = std::collections::BTreeMap::from([
            ("env".to_string(), env.to_string()),
            ("env_index".to_string(), env_index.to_string()),
            ("episode".to_string(), k.to_string()),
            ("frames".to_string(), frames.len().to_string()),
        ]);
        w.write_metadata("episode", &metadata)?;
    }
    w.finish()?;
    std::fs::rename(&partial, path).with_context(|| format!("renaming into {}", path.display()))?;
    Ok(())
}
