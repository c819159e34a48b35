//! Episodes rendered to files, for any caller (`wgrl render` is one): every env of a batch drawn
//! in one render ([`render_now`]), a recorded episode replayed from its redrawn initial state
//! ([`replay`]), and the frames written as animated GIFs, numbered PNGs or an MCAP camera
//! channel ([`write`]). Every file is written atomically.

use crate::foxglove::{camera_message, COMPRESSED_IMAGE_SCHEMA};
use crate::mcap_writer::McapWriter;
use crate::{DatasetError, CAMERA_TOPIC};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use wgrl_engine::render::{Image, Renderer};
use wgrl_engine::{Backend, BatchEnv, GpuContext, View};

/// Rendered episodes: (env index, frames) per episode in the order they finished, with the
/// env's name and control rate (the frame rate).
pub struct Rendered {
    pub env: String,
    pub hz: f32,
    pub episodes: Vec<(usize, Vec<Image>)>,
}

/// The files frames go to.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Output {
    /// One animated GIF per episode (`x.gif` for one, `x-0.gif`, `x-1.gif`, ... for several).
    Gif,
    /// One GIF with every episode side by side, as long as the shortest.
    GridGif,
    /// A directory of numbered PNG frames, `episode_K/00000.png`.
    Pngs,
    /// `foxglove.CompressedImage` (PNG) messages on `/camera`, timestamped in simulation time.
    Mcap,
}

impl Output {
    /// What a path asks for: `.gif` (with `grid`, one GIF of all episodes), `.mcap`, or (no
    /// extension) a directory of PNGs.
    pub fn of(path: &Path, grid: bool) -> Result<Self, String> {
        match path.extension().and_then(|e| e.to_str()) {
            Some("gif") if grid => Ok(Output::GridGif),
            Some("gif") => Ok(Output::Gif),
            Some("mcap") => Ok(Output::Mcap),
            None => Ok(Output::Pngs),
            Some(other) => Err(format!("{}: .{other} is not .gif, .mcap or a directory", path.display())),
        }
    }
}

/// Every env of `env` as it is now, through its `view` camera, in one render.
pub fn render_now(r: &mut Renderer, env: &mut dyn BatchEnv, view: View) -> Result<Vec<Image>, DatasetError> {
    let name = env.spec().name;
    let (scenes, cameras) = env.views(view)?;
    let cameras = cameras
        .into_iter()
        .map(|c| c.ok_or_else(|| DatasetError::Camera(format!("{name} has no {view:?} camera (try the third view)"))))
        .collect::<Result<Vec<_>, _>>()?;
    Ok(r.render(&scenes, &cameras)?)
}

/// Renders episode `k` of the dataset at `path` by replaying its recorded actions from its
/// initial state, redrawn from the file's seed, env and episode index on the CPU backend. A
/// replay that drifts from the recorded observations (recorded on another backend) is said so
/// on stderr; the frames show the replay.
pub fn replay(
    path: &Path,
    k: usize,
    view: View,
    ctx: &'static GpuContext,
    size: (u32, u32),
) -> Result<Rendered, DatasetError> {
    let data = crate::read(path)?;
    if let Some(damage) = &data.damage {
        eprintln!("warning: {}: {damage}", path.display());
    }
    let n = data.episodes.len();
    let format = |message: String| DatasetError::Format { path: path.to_path_buf(), message };
    let ep = data.episodes.get(k).ok_or_else(|| format(format!("episode {k}: the file holds {n} episodes")))?;
    let mut env = wgrl_envs::make(&data.info.env, 1, data.info.seed, Backend::Cpu)?;
    let start = env.initial_state_words(ep.env_index, ep.index);
    env.set_state_words(&start)?;
    let (od, ad) = (data.info.obs_dim, data.info.action_dim);
    let mut renderer = Renderer::new(ctx, size.0, size.1, 1)?;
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
    Ok(Rendered {
        env: data.info.env.clone(),
        hz: data.info.control_hz,
        episodes: vec![(ep.env_index as usize, frames)],
    })
}

/// Writes `rendered` to `path` as `output`.
pub fn write(path: &Path, output: Output, rendered: &Rendered) -> Result<(), DatasetError> {
    let _lock = wgrl_engine::WriteLock::beside(path)?;
    let delay = (100.0 / rendered.hz).round().max(2.0) as u16;
    let episodes = &rendered.episodes;
    match output {
        Output::GridGif => write_gif(path, &grid(episodes), delay),
        Output::Gif if episodes.len() == 1 => write_gif(path, &episodes[0].1, delay),
        Output::Gif => {
            for (k, (_, frames)) in episodes.iter().enumerate() {
                write_gif(&numbered(path, k), frames, delay)?;
            }
            Ok(())
        }
        Output::Pngs => {
            // Into `<path>.partial/`, renamed into place when every frame is written: a killed
            // render leaves no directory of some of the frames under the final name.
            let io = DatasetError::io;
            let partial = PathBuf::from(format!("{}.partial", path.display()));
            let _ = std::fs::remove_dir_all(&partial);
            for (k, (_, frames)) in episodes.iter().enumerate() {
                let dir = partial.join(format!("episode_{k}"));
                std::fs::create_dir_all(&dir).map_err(io(&dir))?;
                for (t, img) in frames.iter().enumerate() {
                    let file = dir.join(format!("{t:05}.png"));
                    let bytes = png_bytes(img).map_err(|e| encoding(&file, e))?;
                    std::fs::write(&file, &bytes).map_err(io(&file))?;
                }
            }
            if path.exists() {
                std::fs::remove_dir_all(path).map_err(io(path))?;
            }
            std::fs::rename(&partial, path).map_err(io(path))
        }
        Output::Mcap => write_mcap(path, rendered),
    }
}

fn encoding(path: &Path, e: impl std::fmt::Display) -> DatasetError {
    DatasetError::Format { path: path.to_path_buf(), message: format!("encoding: {e}") }
}

/// `x.gif` -> `x-k.gif`.
fn numbered(path: &Path, k: usize) -> PathBuf {
    let stem = path.file_stem().and_then(|s| s.to_str()).unwrap_or("episode");
    path.with_file_name(format!("{stem}-{k}.gif"))
}

/// Each frame of the episodes side by side (as square a grid as fits), for the shortest one.
pub fn grid(episodes: &[(usize, Vec<Image>)]) -> Vec<Image> {
    let n = episodes.len();
    if n == 0 || episodes[0].1.is_empty() {
        return Vec::new();
    }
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

/// An RGBA image as PNG bytes.
pub fn png_bytes(img: &Image) -> Result<Vec<u8>, png::EncodingError> {
    let mut out = Vec::new();
    let mut enc = png::Encoder::new(&mut out, img.width, img.height);
    enc.set_color(png::ColorType::Rgba);
    enc.set_depth(png::BitDepth::Eight);
    enc.write_header()?.write_image_data(&img.rgba)?;
    Ok(out)
}

fn write_gif(path: &Path, frames: &[Image], delay: u16) -> Result<(), DatasetError> {
    let Some(first) = frames.first() else { return Err(encoding(path, "no frames to write")) };
    let side = |x: u32| u16::try_from(x).map_err(|_| encoding(path, format!("{x} pixels is too large for a GIF")));
    let (w, h) = (side(first.width)?, side(first.height)?);
    let mut bytes = Vec::new();
    {
        let mut enc = gif::Encoder::new(&mut bytes, w, h, &[]).map_err(|e| encoding(path, e))?;
        enc.set_repeat(gif::Repeat::Infinite).map_err(|e| encoding(path, e))?;
        for img in frames {
            let mut rgba = img.rgba.clone();
            let mut frame = gif::Frame::from_rgba_speed(w, h, &mut rgba, 10);
            frame.delay = delay;
            enc.write_frame(&frame).map_err(|e| encoding(path, e))?;
        }
    }
    wgrl_engine::write_atomic(path, &bytes).map_err(|source| DatasetError::Io { path: path.to_path_buf(), source })
}

/// Frames as `foxglove.CompressedImage` messages, episode after episode, in simulation time;
/// `frame_id` names the env. Written to `<path>.partial`, then renamed into place.
fn write_mcap(path: &Path, rendered: &Rendered) -> Result<(), DatasetError> {
    let partial = PathBuf::from(format!("{}.partial", path.display()));
    let io = DatasetError::io;
    let file = std::fs::File::create(&partial).map_err(io(&partial))?;
    let mut w = McapWriter::create(file, "wgrl").map_err(io(&partial))?;
    let schema = w.add_schema("foxglove.CompressedImage", "jsonschema", COMPRESSED_IMAGE_SCHEMA.as_bytes());
    let env = rendered.env.as_str();
    let meta = BTreeMap::from([("env".to_string(), env.to_string())]);
    let channel = w.add_channel(schema, CAMERA_TOPIC, "json", &meta);
    let (mut sequence, mut step) = (0u32, 0u64);
    for (k, (env_index, frames)) in rendered.episodes.iter().enumerate() {
        for img in frames {
            let nanos = (step as f64 * 1e9 / rendered.hz as f64) as u64;
            let png = png_bytes(img).map_err(|e| encoding(path, e))?;
            let msg = camera_message(&png, nanos, &format!("env{env_index}"));
            w.write_message(channel, sequence, nanos, &msg).map_err(io(&partial))?;
            sequence += 1;
            step += 1;
        }
        let metadata = BTreeMap::from([
            ("env".to_string(), env.to_string()),
            ("env_index".to_string(), env_index.to_string()),
            ("episode".to_string(), k.to_string()),
            ("frames".to_string(), frames.len().to_string()),
        ]);
        w.write_metadata("episode", &metadata).map_err(io(&partial))?;
    }
    w.finish().map_err(io(&partial))?;
    std::fs::rename(&partial, path).map_err(io(path))
}
