//! Transforms of whole datasets: summaries, returns-to-go, filters (successful episodes, the
//! top fraction by return), writing a filtered set, merging files, and mapping every episode of
//! a file into another (annotation, relabeling), streaming.

use crate::format::*;
use crate::read::*;
use crate::record::*;
use serde_json::{json, Value};
use std::path::{Path, PathBuf};

/// `wgrl dataset info`: counts, success rate and return statistics.
pub fn summary(d: &Dataset) -> Value {
    let stats: Vec<EpisodeStats> = d.episodes.iter().map(EpisodeStats::of).collect();
    summary_of(&d.info, &stats, &d.damage, &[(d.info.clone(), d.episodes.len())])
}

/// [`summary`] of a file, streamed (for files larger than memory), with the episodes of each
/// run a merged file holds.
pub fn summarize(path: &Path) -> Result<Value, DatasetError> {
    let mut stats = Vec::new();
    let mut sources: Vec<(RunInfo, usize)> = Vec::new();
    let (info, damage) = stream(path, |run, ep| {
        stats.push(EpisodeStats::of(&ep));
        match sources.iter_mut().find(|(r, _)| r == run) {
            Some((_, n)) => *n += 1,
            None => sources.push((run.clone(), 1)),
        }
        Ok(())
    })?;
    Ok(summary_of(&info, &stats, &damage, &sources))
}

/// What a summary needs of an episode.
struct EpisodeStats {
    ret: f64,
    len: usize,
    success: bool,
    terminated: bool,
}

impl EpisodeStats {
    fn of(e: &Episode) -> Self {
        Self { ret: e.ret(), len: e.len(), success: e.succeeded(), terminated: e.terminated }
    }
}

fn summary_of(
    info: &RunInfo,
    episodes: &[EpisodeStats],
    damage: &Option<String>,
    sources: &[(RunInfo, usize)],
) -> Value {
    let n = episodes.len().max(1) as f64;
    let mean = episodes.iter().map(|e| e.ret).sum::<f64>() / n;
    let std = (episodes.iter().map(|e| (e.ret - mean).powi(2)).sum::<f64>() / n).sqrt();
    let successes = episodes.iter().filter(|e| e.success).count();
    let terminated = episodes.iter().filter(|e| e.terminated).count();
    json!({
        "env": info.env,
        "policy": info.policy,
        "noise": info.noise,
        "seed": info.seed,
        "episodes": episodes.len(),
        "steps": episodes.iter().map(|e| e.len).sum::<usize>(),
        "success_rate": successes as f64 / n,
        "terminated": terminated,
        "truncated": episodes.len() - terminated,
        "return": {
            "mean": mean,
            "std": std,
            "min": episodes.iter().map(|e| e.ret).fold(f64::INFINITY, f64::min),
            "max": episodes.iter().map(|e| e.ret).fold(f64::NEG_INFINITY, f64::max),
        },
        "per_task": { info.env.clone(): episodes.len() },
        "sources": sources
            .iter()
            .map(|(r, n)| json!({"policy": r.policy, "noise": r.noise, "seed": r.seed, "episodes": n}))
            .collect::<Vec<_>>(),
        "damage": damage,
    })
}

/// Discounted returns-to-go of one episode, `G_t = r_t + γ G_{t+1}` with `G` = 0 after its last
/// step: episodes are already split at terminations and truncations, and a truncated episode's
/// tail is not estimated (Cal-QL's Monte-Carlo lower bound uses these).
pub fn returns_to_go(episode: &Episode, gamma: f32) -> Vec<f32> {
    let mut g = 0.0f64;
    let mut out = vec![0.0f32; episode.len()];
    for (o, &r) in out.iter_mut().zip(&episode.rewards).rev() {
        g = r as f64 + gamma as f64 * g;
        *o = g as f32;
    }
    out
}

/// [FBC]'s success filter: the episodes that end in success (y = 1).
pub fn successful(episodes: &[Episode]) -> Vec<Episode> {
    episodes.iter().filter(|e| e.succeeded()).cloned().collect()
}

/// %BC: the top `fraction` of episodes (at least one when there are any) by discounted return
/// `G_0`, kept in their original order; ties keep the earlier episode.
pub fn top_fraction(episodes: &[Episode], fraction: f64, gamma: f32) -> Result<Vec<Episode>, String> {
    let returns: Vec<f32> = episodes.iter().map(|e| first_return(e, gamma)).collect();
    Ok(top_indices(&returns, fraction)?.into_iter().map(|i| episodes[i].clone()).collect())
}

fn first_return(e: &Episode, gamma: f32) -> f32 {
    returns_to_go(e, gamma).first().copied().unwrap_or(0.0)
}

/// The indices, in order, of the top `fraction` of `returns` (at least one); ties keep the
/// earlier.
fn top_indices(returns: &[f32], fraction: f64) -> Result<Vec<usize>, String> {
    if !(fraction > 0.0 && fraction <= 1.0) {
        return Err(format!("top fraction {fraction} is not in (0, 1]"));
    }
    let keep = ((returns.len() as f64 * fraction).ceil() as usize).min(returns.len());
    let mut order: Vec<(usize, f32)> = returns.iter().copied().enumerate().collect();
    order.sort_by(|a, b| b.1.total_cmp(&a.1).then(a.0.cmp(&b.0)));
    let mut chosen: Vec<usize> = order[..keep].iter().map(|&(i, _)| i).collect();
    chosen.sort_unstable();
    Ok(chosen)
}

/// Which episodes [`filter_file`] keeps.
#[derive(Clone, Copy, Debug)]
pub enum Keep {
    Success,
    /// [`top_fraction`]'s rule.
    TopFraction {
        fraction: f64,
        gamma: f32,
    },
}

/// What [`filter_file`] did.
#[derive(Debug)]
pub struct Filtered {
    pub kept: usize,
    pub of: usize,
    /// The input's damage, where it is damaged (its complete episodes were filtered).
    pub damage: Option<String>,
}

/// [`successful`] or [`top_fraction`] from file to file, streaming: a first pass over `path`
/// decides (a flag or a return per episode), a second writes what it keeps. Memory stays a few
/// chunks and the episodes being assembled, whatever the file's size. `config(kept, of)` is the
/// output's metadata.
pub fn filter_file(
    path: &Path,
    out: &Path,
    keep: Keep,
    config: impl FnOnce(usize, usize) -> Value,
) -> Result<Filtered, DatasetError> {
    if let Keep::TopFraction { fraction, .. } = keep {
        top_indices(&[], fraction).map_err(|message| DatasetError::Format { path: path.into(), message })?;
    }
    // First pass: what each episode is judged by.
    let (mut succeeded, mut returns) = (Vec::new(), Vec::new());
    let (info, damage) = stream(path, |_, e| {
        succeeded.push(e.succeeded());
        if let Keep::TopFraction { gamma, .. } = keep {
            returns.push(first_return(&e, gamma));
        }
        Ok(())
    })?;
    let chosen = match keep {
        Keep::Success => succeeded,
        Keep::TopFraction { fraction, .. } => {
            let top = top_indices(&returns, fraction)
                .map_err(|message| DatasetError::Format { path: path.into(), message })?;
            let mut c = vec![false; returns.len()];
            top.into_iter().for_each(|i| c[i] = true);
            c
        }
    };
    let kept = chosen.iter().filter(|&&c| c).count();
    let mut recorder = Recorder::create(out, info.clone(), &config(kept, chosen.len()))?;
    let mut k = 0;
    stream(path, |_, e| {
        let take = chosen.get(k).copied().unwrap_or(false);
        k += 1;
        if take {
            recorder.write(vec![e])?;
        }
        Ok(())
    })?;
    recorder.finish()?;
    Ok(Filtered { kept, of: chosen.len(), damage })
}

/// Writes `episodes` of a dataset's run to a new file (a filtered or merged dataset).
pub fn write(path: &Path, info: &RunInfo, episodes: Vec<Episode>, config: &Value) -> Result<u64, DatasetError> {
    let mut recorder = Recorder::create(path, info.clone(), config)?;
    recorder.write(episodes)?;
    recorder.finish()
}

/// Episodes into a new file, each under its own run (a merged or mixed dataset keeps its parts):
/// the file is opened under the first episode's run, and later runs get channels of their own.
/// Dropped before [`Sink::finish`] (an error part-way), it leaves nothing under `out`.
struct Sink<'a> {
    out: &'a Path,
    config: &'a Value,
    open: Option<(Recorder, RunInfo)>,
}

impl<'a> Sink<'a> {
    fn new(out: &'a Path, config: &'a Value) -> Self {
        Self { out, config, open: None }
    }

    /// The run the file was opened under, once it is.
    fn head(&self) -> Option<&RunInfo> {
        self.open.as_ref().map(|(_, run)| run)
    }

    fn put(&mut self, run: &RunInfo, episodes: Vec<Episode>) -> Result<(), DatasetError> {
        let (r, head) = match &mut self.open {
            Some(open) => open,
            None => self.open.insert((Recorder::create(self.out, run.clone(), self.config)?, run.clone())),
        };
        if run == head {
            r.write(episodes)
        } else {
            r.write_from(run, episodes)
        }
    }

    /// Writes what it was given and renames the file into place; an error if it got nothing.
    fn finish(mut self) -> Result<u64, DatasetError> {
        let (r, _) = self.open.take().ok_or_else(|| DatasetError::Format {
            path: self.out.into(),
            message: "no complete episode in the input: nothing to write".into(),
        })?;
        r.finish()
    }
}

impl Drop for Sink<'_> {
    fn drop(&mut self) {
        // Unfinished: the recorder would finish what it has, so remove it.
        if let Some((r, _)) = self.open.take() {
            drop(r);
            let _ = std::fs::remove_file(self.out);
        }
    }
}

/// Every episode of `path` through `f` (its run, its index in the file, the episode) into `out`,
/// streaming, each output episode under its input's run; `config` is the output's metadata.
/// Memory stays a few chunks and the episode at hand. Returns the episodes read and the input's
/// damage, where it is damaged (its complete episodes were mapped).
pub fn map_file(
    path: &Path,
    out: &Path,
    config: &Value,
    mut f: impl FnMut(&RunInfo, usize, Episode) -> Result<Vec<Episode>, DatasetError>,
) -> Result<(usize, Option<String>), DatasetError> {
    let mut sink = Sink::new(out, config);
    let mut n = 0;
    let (_, damage) = stream(path, |run, ep| {
        let mapped = f(run, n, ep)?;
        n += 1;
        sink.put(run, mapped)
    })?;
    sink.finish()?;
    Ok((n, damage))
}

/// Merges datasets of one env into `out` (e.g. expert demonstrations and policy rollouts, as
/// CopRL's offline buffers are built), streaming: each input's episodes keep their run's policy,
/// noise and seed (a step channel per run) and their env and episode indices; later inputs'
/// simulation times follow the earlier ones'. Damaged inputs contribute their complete episodes
/// (the returned notes say so). `config` goes into the file's metadata (what made it). Returns the
/// episodes taken from each input and the notes.
pub fn merge(inputs: &[PathBuf], out: &Path, config: &Value) -> Result<(Vec<usize>, Vec<String>), DatasetError> {
    // Opened at the first episode, under its run (the file-level run of the merged file).
    let mut sink = Sink::new(out, config);
    let mut first: Option<PathBuf> = None;
    let (mut counts, mut notes) = (Vec::new(), Vec::new());
    let mut offset = 0u64;
    for path in inputs {
        let (mut n, mut end) = (0usize, offset);
        let (_, damage) = stream(path, |run, mut ep| {
            let first = first.get_or_insert_with(|| path.clone());
            let head = sink.head().unwrap_or(run);
            let dims = |r: &RunInfo| (r.env.clone(), r.obs_dim, r.priv_dim, r.action_dim);
            if dims(run) != dims(head) {
                return Err(DatasetError::Format {
                    path: path.clone(),
                    message: format!(
                        "holds {} ({}/{}/{} obs/priv/action dims) but {} holds {} ({}/{}/{}): only one env's datasets merge",
                        run.env,
                        run.obs_dim,
                        run.priv_dim,
                        run.action_dim,
                        first.display(),
                        head.env,
                        head.obs_dim,
                        head.priv_dim,
                        head.action_dim
                    ),
                });
            }
            ep.start_step += offset;
            end = end.max(ep.start_step + ep.len() as u64);
            n += 1;
            sink.put(run, vec![ep])
        })?;
        if let Some(d) = damage {
            notes.push(format!("{}: {d}", path.display()));
        }
        counts.push(n);
        offset = end;
    }
    sink.finish()?;
    Ok((counts, notes))
}
