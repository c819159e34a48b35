//! `train.record_episodes`: the online phase's own episodes, as the env ran them under the
//! actions it was given (the policy's, or the operator's where one took over), written to
//! `<run>/episodes.mcap` as `wgrl collect` writes its files, so later rounds can train on them.

use super::evaluation::host;
use crate::agent::LearnError;
use crate::link::Step;
use burn::tensor::Tensor;
use std::path::{Path, PathBuf};
use wgrl_data as dataset;
use wgrl_engine::BatchEnv;

/// The file a run's online episodes go to.
pub fn episodes_path(run: &Path) -> PathBuf {
    run.join("episodes.mcap")
}

/// Online episodes being recorded, one per env, each handed to the writer when it ends.
pub(crate) struct EpisodeRecorder {
    recorder: dataset::Recorder,
    running: Vec<dataset::Episode>,
    dims: (usize, usize, usize),
    /// The env's longest episode: each episode's buffers are sized for it once.
    longest: usize,
    next_index: u32,
}

impl EpisodeRecorder {
    /// Starts `episodes_path(run)` for `env`'s batch, whose observations are `obs` and `priv_obs`
    /// now (each env's first episode starts there) at global step `step`. A file an earlier
    /// segment of the run finished (a run stopped, then resumed) is carried over into the new one
    /// first, so the run keeps one file of all its episodes.
    pub(crate) fn start(
        run: &Path,
        env: &dyn BatchEnv,
        seed: u32,
        obs: Tensor<2>,
        priv_obs: Tensor<2>,
        step: u64,
    ) -> Result<Self, LearnError> {
        let path = episodes_path(run);
        let earlier = match path.exists() {
            true => dataset::read(&path)?.episodes,
            false => Vec::new(),
        };
        let info = dataset::RunInfo {
            encoding: dataset::StepEncoding::Cdr,
            ..dataset::RunInfo::new(env, seed, "training", 0.0)
        };
        let config = serde_json::json!({"recorded_by": "wgrl train", "run": run.display().to_string()});
        let mut recorder = dataset::Recorder::create(&path, info, &config)?;
        let next_index = earlier.iter().map(|e| e.index + 1).max().unwrap_or(0);
        recorder.write(earlier)?;
        let spec = env.spec();
        let mut r = Self {
            recorder,
            running: Vec::new(),
            dims: (spec.obs_dim(), spec.priv_dim(), spec.action_dim()),
            longest: spec.max_episode_steps as usize,
            next_index,
        };
        let (od, pd) = (spec.obs_dim(), spec.priv_dim());
        let (obs, priv_obs) = (host(obs), host(priv_obs));
        r.running = (0..env.num_envs())
            .map(|i| r.fresh(i, &obs[i * od..(i + 1) * od], &priv_obs[i * pd..(i + 1) * pd], step))
            .collect();
        Ok(r)
    }

    /// Env `i`'s next episode, starting from its observations `obs` and `priv_obs`.
    fn fresh(&mut self, i: usize, obs: &[f32], priv_obs: &[f32], step: u64) -> dataset::Episode {
        let ((od, pd, ad), n) = (self.dims, self.longest);
        self.next_index += 1;
        let first = |row: &[f32], width: usize| {
            let mut v = Vec::with_capacity((n + 1) * width);
            v.extend_from_slice(row);
            v
        };
        dataset::Episode {
            env_index: i as u32,
            index: self.next_index - 1,
            obs: first(obs, od),
            priv_obs: first(priv_obs, pd),
            actions: Vec::with_capacity(n * ad),
            rewards: Vec::with_capacity(n),
            success: Vec::with_capacity(n),
            terminated: false,
            start_step: step,
            frames: Vec::new(),
            scenes: Vec::new(),
        }
    }

    /// Records `step`, taken under `action` (env units), at global step `step_count` (the
    /// batch's count after it); returns the bytes this read back from the device.
    pub(crate) fn record(&mut self, action: Tensor<2>, step: &Step, step_count: u64) -> Result<u64, LearnError> {
        let (od, pd, ad) = self.dims;
        // One readback of every env's row: action, reward, mask, done, success, the
        // observations reached, then the next episode's first ones.
        let column = |t: &Tensor<1>| t.clone().unsqueeze_dim::<2>(1);
        let flags = [&step.reward, &step.mask, &step.done, &step.success].map(column);
        let mut parts = vec![action];
        parts.extend(flags);
        parts.extend([&step.next_obs, &step.next_priv_obs, &step.obs, &step.priv_obs].map(|t| t.clone()));
        let rows = host(Tensor::cat(parts, 1));
        let width = ad + 4 + 2 * (od + pd);
        let mut ended = Vec::new();
        for (i, row) in rows.chunks_exact(width).enumerate() {
            let (action, rest) = row.split_at(ad);
            let (reward, mask, done, success, rest) = (rest[0], rest[1], rest[2], rest[3], &rest[4..]);
            let (next_obs, rest) = rest.split_at(od);
            let (next_priv, rest) = rest.split_at(pd);
            let (obs, priv_obs) = rest.split_at(od);
            let e = &mut self.running[i];
            e.actions.extend_from_slice(action);
            e.rewards.push(reward);
            e.success.push(success > 0.5);
            // The observation reached: the terminal one where the episode ended.
            e.obs.extend_from_slice(next_obs);
            e.priv_obs.extend_from_slice(next_priv);
            if done > 0.5 {
                e.terminated = mask < 0.5;
                let next = self.fresh(i, obs, priv_obs, step_count);
                ended.push(std::mem::replace(&mut self.running[i], next));
            }
        }
        let bytes = 4 * rows.len() as u64;
        if !ended.is_empty() {
            self.recorder.write(ended)?;
        }
        Ok(bytes)
    }

    /// Finishes the file with every episode that ended; those still running are not written.
    pub(crate) fn finish(self) -> Result<(), LearnError> {
        self.recorder.finish()?;
        Ok(())
    }
}
