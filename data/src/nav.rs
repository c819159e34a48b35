//! Hindsight goal relabeling for `nav` datasets, as [LiReN] does it: every
//! transition is relabeled with goals that are future states of its own trajectory (positives,
//! at an exponentially distributed offset) or displacements taken from other trajectories
//! (negatives), and its reward and success are recomputed for the new goal.
//!
//! A `nav` step records no world pose, but the privileged goal vector g − p and the goal in the
//! robot frame give the robot's position (relative to the goal) and heading at every step; the
//! terminal observation gives them after the last one. Rewards are recomputed with `nav`'s
//! default weights: the progress term toward the new goal plus the recorded penalties
//! (collision, keepout), which do not depend on the goal.
//!
//! Relabeled transitions are written as one-step episodes (their observation, the next one as
//! the terminal observation, terminated where the new goal is reached, else truncated so that
//! learners bootstrap from the next observation).

use crate::Episode;
use wgrl_engine::rng::{Draws, STREAM_DATA};
use wgrl_envs::nav;

use nav::{OBS_GOAL as GOAL_ROBOT, OBS_GOAL_HEADING as GOAL_COS, PRIV_GOAL};
const GOAL_SIN: usize = GOAL_COS + 1;

#[derive(Clone, Copy, Debug)]
pub struct RelabelConfig {
    /// Relabeled samples per transition.
    pub per_step: usize,
    /// Mean offset (in steps) of positive goals into the future: geometric with this mean.
    pub mean_offset: f64,
    /// Share of samples that are negatives.
    pub negatives: f64,
    pub seed: u32,
    /// The env's parameters the data was made under (its reward weights and success rule),
    /// from the dataset's env name.
    pub params: nav::Params,
}

impl Default for RelabelConfig {
    fn default() -> Self {
        Self { per_step: 2, mean_offset: 20.0, negatives: 0.3, seed: 0, params: nav::Params::default() }
    }
}

/// A robot pose: position and heading.
pub type Pose = ([f32; 2], f32);

/// An episode's robot poses relative to its goal: position p_t (goal at the origin, world axes)
/// and heading h_t, for t = 0..=len.
pub fn poses(ep: &Episode) -> Vec<Pose> {
    let (od, pd, n) = (nav::SPEC.obs_dim(), nav::SPEC.priv_dim(), ep.len());
    let heading = |t: usize, world: [f32; 2]| {
        let o = &ep.obs[t * od..(t + 1) * od];
        world[1].atan2(world[0]) - o[GOAL_ROBOT + 1].atan2(o[GOAL_ROBOT])
    };
    let mut out = Vec::with_capacity(n + 1);
    for t in 0..n {
        let g = [ep.priv_obs[t * pd + PRIV_GOAL], ep.priv_obs[t * pd + PRIV_GOAL + 1]];
        out.push(([-g[0], -g[1]], heading(t, g)));
    }
    // After the last step: the goal heading (fixed in the world) from the first observation,
    // then the heading and position from the terminal observation.
    let rel = |t: usize| {
        let o = &ep.obs[t * od..(t + 1) * od];
        o[GOAL_SIN].atan2(o[GOAL_COS])
    };
    let goal_heading = out[0].1 + rel(0);
    let h = goal_heading - rel(n);
    let o = &ep.obs[n * od..(n + 1) * od];
    let (s, c) = h.sin_cos();
    let g = [c * o[GOAL_ROBOT] - s * o[GOAL_ROBOT + 1], s * o[GOAL_ROBOT] + c * o[GOAL_ROBOT + 1]];
    out.push(([-g[0], -g[1]], h));
    out
}

/// Observation and privileged observation of pose (p, h) toward goal (g, gh), from a recorded
/// pair (whose rays, speeds, clearance and keepout depth are kept).
fn toward(obs: &[f32], priv_obs: &[f32], (p, h): ([f32; 2], f32), g: [f32; 2], gh: f32) -> (Vec<f32>, Vec<f32>) {
    let (mut o, mut q) = (obs.to_vec(), priv_obs.to_vec());
    let (d, (s, c)) = ([g[0] - p[0], g[1] - p[1]], h.sin_cos());
    o[GOAL_ROBOT] = c * d[0] + s * d[1];
    o[GOAL_ROBOT + 1] = -s * d[0] + c * d[1];
    o[GOAL_COS] = (gh - h).cos();
    o[GOAL_SIN] = (gh - h).sin();
    q[PRIV_GOAL] = d[0];
    q[PRIV_GOAL + 1] = d[1];
    (o, q)
}

fn dist(a: [f32; 2], b: [f32; 2]) -> f32 {
    ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2)).sqrt()
}

/// Transition t of `ep` (with its poses) relabeled toward goal (g, gh), as a one-step episode.
pub fn relabel_step(ep: &Episode, poses: &[Pose], t: usize, g: [f32; 2], gh: f32, p: &nav::Params) -> Episode {
    let (od, pd, ad) = (nav::SPEC.obs_dim(), nav::SPEC.priv_dim(), nav::SPEC.action_dim());
    let (now, next) = (poses[t], poses[t + 1]);
    let (o0, q0) = toward(&ep.obs[t * od..(t + 1) * od], &ep.priv_obs[t * pd..(t + 1) * pd], now, g, gh);
    let (o1, q1) = toward(&ep.obs[(t + 1) * od..(t + 2) * od], &ep.priv_obs[(t + 1) * pd..(t + 2) * pd], next, g, gh);
    // The recorded reward less its progress term toward the recorded goal (at the origin) is
    // the penalties, which stay.
    let penalty = ep.rewards[t] - p.w_progress * (dist(now.0, [0.0; 2]) - dist(next.0, [0.0; 2]));
    let reward = p.w_progress * (dist(now.0, g) - dist(next.0, g)) + penalty;
    let success = dist(next.0, g) < p.goal_radius && (next.1 - gh).cos() >= p.goal_cos_tol;
    Episode {
        env_index: ep.env_index,
        index: ep.index,
        obs: [o0, o1].concat(),
        priv_obs: [q0, q1].concat(),
        actions: ep.actions[t * ad..(t + 1) * ad].to_vec(),
        rewards: vec![reward],
        success: vec![success],
        terminated: success,
        start_step: ep.start_step + t as u64,
        frames: Vec::new(),
        scenes: Vec::new(),
    }
}

/// Every transition of every episode relabeled `per_step` times (module docs). Only for `nav`
/// episodes.
pub fn relabel(episodes: &[Episode], cfg: &RelabelConfig) -> Result<Vec<Episode>, String> {
    cfg.check()?;
    let all: Vec<Vec<Pose>> = episodes.iter().map(poses).collect();
    Ok(episodes.iter().enumerate().flat_map(|(e, ep)| relabel_episode(e, ep, &all, cfg)).collect())
}

impl RelabelConfig {
    pub fn check(&self) -> Result<(), String> {
        if self.mean_offset < 1.0 || !(0.0..=1.0).contains(&self.negatives) || self.per_step == 0 {
            return Err(format!(
                "mean offset must be >= 1 step, negatives in [0, 1], per step >= 1 (got {}, {}, {})",
                self.mean_offset, self.negatives, self.per_step
            ));
        }
        Ok(())
    }
}

/// The relabeled transitions of episode `e` of a dataset, `ep`, given every episode's poses
/// (`all`, in the dataset's order): what [`relabel`] makes of it, so that a file can be relabeled
/// an episode at a time, with only the poses of the others in memory.
pub fn relabel_episode(e: usize, ep: &Episode, all: &[Vec<Pose>], cfg: &RelabelConfig) -> Vec<Episode> {
    let below = |d: &mut Draws, n: usize| d.u32() as usize % n;
    let (p, n) = (&all[e], ep.len());
    let mut out = Vec::with_capacity(n * cfg.per_step);
    // The engine's counter RNG: a key per dataset episode.
    let mut d = Draws::new(cfg.seed, STREAM_DATA, e as u32, 0);
    for t in 0..n {
        for _ in 0..cfg.per_step {
            let other = below(&mut d, all.len());
            let (g, gh) = if (d.uniform(0.0, 1.0) as f64) < cfg.negatives && all.len() > 1 && other != e {
                // A displacement another trajectory made, applied from here.
                let q = &all[other];
                let (j, k) = (below(&mut d, q.len()), below(&mut d, q.len()));
                let (dx, dy) = (q[k].0[0] - q[j].0[0], q[k].0[1] - q[j].0[1]);
                ([p[t].0[0] + dx, p[t].0[1] + dy], p[t].1 + (q[k].1 - q[j].1))
            } else {
                // A future state of this trajectory, offset 1 + Geometric.
                let stop = 1.0 / cfg.mean_offset;
                let u = 1.0 - d.uniform(0.0, 1.0) as f64; // (0, 1]
                let offset = 1 + (u.ln() / (1.0 - stop).ln().min(-1e-12)).floor() as usize;
                let k = (t + offset).min(n);
                (p[k].0, p[k].1)
            };
            out.push(relabel_step(ep, p, t, g, gh, &cfg.params));
        }
    }
    out
}
