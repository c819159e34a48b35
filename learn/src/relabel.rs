//! Online hindsight goal relabeling of `nav` transitions ([LiReN]'s online phase): each sampled
//! transition keeps its commanded goal, or takes as its goal a pose its own episode reached
//! later (a positive, at a geometric offset), or a displacement another stored episode made,
//! applied from where it stands (a negative), at the paper's proportions (0.5, 0.375, 0.125).
//! Rewards and success are recomputed for the new goal, all on the device the replay lives on.
//!
//! No world pose is stored, but within one episode the goal is fixed, so two of its states'
//! privileged goal vectors (goal − robot, world axes) differ by the robot's displacement, and
//! their relative goal headings by its turn. The robot frame's rotation comes from the goal
//! seen in it and in the world: R(−h) = goal_robot · conj(goal_world) / |goal_world|² (complex
//! numbers). The same algebra as `wgrl_data::nav`'s offline relabeling, held to it by the tests.

use burn::tensor::{Bool, Distribution, Tensor};
use serde::{Deserialize, Serialize};
use wgrl_envs::nav::{self, OBS_GOAL, OBS_GOAL_HEADING, PRIV_GOAL};

use crate::replay::{Batch, Replay};

/// The shares of sampled transitions that keep their goal, take a positive and take a
/// negative, and the mean offset (in steps) of positives.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct OnlineRelabel {
    pub original: f64,
    pub positive: f64,
    pub negative: f64,
    pub mean_offset: f64,
}

impl Default for OnlineRelabel {
    /// [LiReN]'s Table 3: original goal 0.5, positive 0.375, negative 0.125; positives at a
    /// mean of 20 steps ahead, as its offline sampling's.
    fn default() -> Self {
        Self { original: 0.5, positive: 0.375, negative: 0.125, mean_offset: 20.0 }
    }
}

impl OnlineRelabel {
    pub fn validate(&self) -> Result<(), String> {
        let shares = [self.original, self.positive, self.negative];
        if shares.iter().any(|s| !(0.0..=1.0).contains(s)) || (shares.iter().sum::<f64>() - 1.0).abs() > 1e-9 {
            return Err(format!("original, positive and negative must be shares summing to 1 (got {shares:?})"));
        }
        if !(self.mean_offset >= 1.0 && self.mean_offset.is_finite()) {
            return Err(format!("mean_offset must be at least 1 step (got {})", self.mean_offset));
        }
        Ok(())
    }

    /// `count` transitions of `replay` (pushed `stride` rows per step, tagged by episode),
    /// relabeled at these proportions under the env's `params`.
    pub fn sample(&self, replay: &Replay, count: usize, stride: usize, params: &nav::Params) -> Batch {
        let idx = replay.sample_index(count);
        let device = idx.device();
        let u = Tensor::<1>::random([count], Distribution::Uniform(0.0, 1.0), &device);
        let relabel = u.clone().greater_equal_elem(self.original);
        let negative = u.greater_equal_elem(self.original + self.positive);
        let source = idx.clone().mask_where(negative, replay.sample_index(count));
        // Geometric offsets k ≥ 0 with mean `mean_offset` − 1 (the goal is the state after
        // k further steps' transition: 1 + k steps ahead).
        let unit = Tensor::<1>::random([count], Distribution::Uniform(0.0, 1.0), &device).neg().add_scalar(1.0);
        let stop = (1.0 - 1.0 / self.mean_offset).ln().min(-1e-12);
        let steps = unit.log().div_scalar(stop).floor().clamp(0.0, 1e6).int();
        let future = replay.future(source.clone(), steps, stride);
        relabel_rows(&replay.select(idx), &replay.select(source), &replay.select(future), relabel, params)
    }
}

/// Rows `b` relabeled, where `relabel` says, with the goal the displacement from `source`'s
/// state to the state after `future`'s transition (rows of one episode) makes, applied from
/// each row's state; elsewhere, and where a row's robot stands within a millimetre of its goal
/// (whose frame the rotation cannot be read from), the rows are left as they are.
pub fn relabel_rows(b: &Batch, source: &Batch, future: &Batch, relabel: Tensor<1, Bool>, p: &nav::Params) -> Batch {
    let col = |t: &Tensor<2>, k: usize| -> Tensor<1> { t.clone().narrow(1, k, 1).squeeze_dim(1) };
    let pair = |t: &Tensor<2>, k: usize| (col(t, k), col(t, k + 1));
    let norm = |(x, y): &(Tensor<1>, Tensor<1>)| (x.clone().square() + y.clone().square()).sqrt();
    // Goal vectors (world axes), the goal in the robot frame, cos/sin of the relative goal heading.
    let (gd0, gd1) = (pair(&b.priv_obs, PRIV_GOAL), pair(&b.next_priv_obs, PRIV_GOAL));
    let (gr0, gr1) = (pair(&b.obs, OBS_GOAL), pair(&b.next_obs, OBS_GOAL));
    let (rel0, rel1) = (pair(&b.obs, OBS_GOAL_HEADING), pair(&b.next_obs, OBS_GOAL_HEADING));
    let (gd_s, rel_s) = (pair(&source.priv_obs, PRIV_GOAL), pair(&source.obs, OBS_GOAL_HEADING));
    let (gd_f, rel_f) = (pair(&future.next_priv_obs, PRIV_GOAL), pair(&future.next_obs, OBS_GOAL_HEADING));
    // cos/sin of a − b from those of a and b.
    let diff = |(ca, sa): &(Tensor<1>, Tensor<1>), (cb, sb): &(Tensor<1>, Tensor<1>)| {
        (ca.clone() * cb.clone() + sa.clone() * sb.clone(), sa.clone() * cb.clone() - ca.clone() * sb.clone())
    };
    let sub = |(ax, ay): &(Tensor<1>, Tensor<1>), (bx, by): &(Tensor<1>, Tensor<1>)| {
        (ax.clone() - bx.clone(), ay.clone() - by.clone())
    };
    // The new goal from the row's state (v0) and from its next state (v1), world axes; its
    // heading relative to the robot's there (turn0, turn1).
    let v0 = sub(&gd_s, &gd_f);
    let v1 = sub(&v0, &sub(&gd0, &gd1));
    let turn0 = diff(&rel_s, &rel_f);
    let turn1 = diff(&turn0, &diff(&rel0, &rel1));
    // R(−h) v, with R(−h) = gr · conj(gd) / |gd|².
    let rotate =
        |(grx, gry): &(Tensor<1>, Tensor<1>), (gx, gy): &(Tensor<1>, Tensor<1>), (vx, vy): &(Tensor<1>, Tensor<1>)| {
            let n2 = gx.clone().square() + gy.clone().square();
            let re = (grx.clone() * gx.clone() + gry.clone() * gy.clone()) / n2.clone();
            let im = (gry.clone() * gx.clone() - grx.clone() * gy.clone()) / n2;
            (re.clone() * vx.clone() - im.clone() * vy.clone(), re * vy.clone() + im * vx.clone())
        };
    let (robot0, robot1) = (rotate(&gr0, &gd0, &v0), rotate(&gr1, &gd1, &v1));
    let ok = relabel.bool_and(norm(&gd0).greater_elem(1e-3)).bool_and(norm(&gd1).greater_elem(1e-3));
    // The recorded reward less its progress term toward the recorded goal is the penalties.
    let w = p.w_progress as f64;
    let penalty = b.reward.clone() - (norm(&gd0) - norm(&gd1)).mul_scalar(w);
    let reward = penalty + (norm(&v0) - norm(&v1)).mul_scalar(w);
    let success = norm(&v1).lower_elem(p.goal_radius).bool_and(turn1.0.clone().greater_equal_elem(p.goal_cos_tol));
    let mask = success.bool_not().float();
    let put = |t: &Tensor<2>, at: usize, (x, y): &(Tensor<1>, Tensor<1>)| {
        let d = t.dims()[1];
        let old = pair(t, at);
        let new = [old.0.mask_where(ok.clone(), x.clone()), old.1.mask_where(ok.clone(), y.clone())];
        let mut cols: Vec<Tensor<2>> = (at > 0).then(|| t.clone().narrow(1, 0, at)).into_iter().collect();
        cols.extend(new.map(|c| c.unsqueeze_dim::<2>(1)));
        cols.extend((at + 2 < d).then(|| t.clone().narrow(1, at + 2, d - at - 2)));
        Tensor::cat(cols, 1)
    };
    let obs = put(&put(&b.obs, OBS_GOAL, &robot0), OBS_GOAL_HEADING, &turn0);
    let next_obs = put(&put(&b.next_obs, OBS_GOAL, &robot1), OBS_GOAL_HEADING, &turn1);
    Batch {
        obs,
        priv_obs: put(&b.priv_obs, PRIV_GOAL, &v0),
        next_obs,
        next_priv_obs: put(&b.next_priv_obs, PRIV_GOAL, &v1),
        reward: b.reward.clone().mask_where(ok.clone(), reward),
        mask: b.mask.clone().mask_where(ok, mask),
        ..b.clone()
    }
}
