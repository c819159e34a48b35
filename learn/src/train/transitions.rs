//! Episodes to transitions: one-step transitions and Q-chunking's windows, from datasets
//! (host episodes) and from online collection (device steps).

use crate::replay::Batch;
use burn::tensor::{Device, Tensor};
use wgrl_data as dataset;
use wgrl_engine::EnvSpec;

/// Env-unit actions back to `[-1, 1]` (dataset actions).
pub(crate) fn unscale_actions(spec: &EnvSpec, a: &mut [f32]) {
    let d = spec.action_dim();
    for row in a.chunks_mut(d) {
        for (x, b) in row.iter_mut().zip(spec.actions) {
            *x = ((*x - b.low) / (b.high - b.low) * 2.0 - 1.0).clamp(-1.0, 1.0);
        }
    }
}

/// Chunked transitions for Q-chunking: for every window of `h` steps inside an episode, the
/// observation at its start, the `h` actions concatenated, R = Σ_{k<h} γ^k r_{t+k}, the mask
/// (0 where the window ends at a termination), the observation after it (the terminal one at an
/// episode's end) and the MC return-to-go from its start. Windows that would cross the
/// episode's end are dropped (episodes shorter than `h` contribute none).
pub fn episodes_to_chunks(
    spec: &EnvSpec,
    episodes: &[dataset::Episode],
    h: usize,
    gamma: f32,
    device: &Device,
) -> Batch {
    let (od, pd, ad) = (spec.obs_dim(), spec.priv_dim(), spec.action_dim());
    let rows: usize = episodes.iter().map(|e| (e.len() + 1).saturating_sub(h)).sum();
    let mut cols = [od, pd, h * ad, 1, 1, od, pd, 1].map(|width| Vec::with_capacity(rows * width));
    for e in episodes {
        let n = e.len();
        if n < h {
            continue;
        }
        let mut a = e.actions.clone();
        unscale_actions(spec, &mut a);
        let rtg = dataset::returns_to_go(e, gamma);
        for t in 0..=n - h {
            cols[0].extend_from_slice(&e.obs[t * od..(t + 1) * od]);
            cols[1].extend_from_slice(&e.priv_obs[t * pd..(t + 1) * pd]);
            cols[2].extend_from_slice(&a[t * ad..(t + h) * ad]);
            let mut r = 0.0f32;
            for k in (0..h).rev() {
                r = e.rewards[t + k] + gamma * r;
            }
            cols[3].push(r);
            cols[4].push(if t + h == n && e.terminated { 0.0 } else { 1.0 });
            cols[5].extend_from_slice(&e.obs[(t + h) * od..(t + h + 1) * od]);
            cols[6].extend_from_slice(&e.priv_obs[(t + h) * pd..(t + h + 1) * pd]);
            cols[7].push(rtg[t]);
        }
    }
    let [obs, priv_obs, action, reward, mask, next_obs, next_priv_obs, mc_return] = cols;
    Batch::from_host(device, obs, priv_obs, action, reward, mask, next_obs, next_priv_obs, mc_return)
}

/// Turns complete episodes into transitions on `device`: mask 0 only at a terminated episode's
/// last step; `next_obs` and `next_priv_obs` of a last step are the terminal ones; MC returns-to-go
/// per episode (split at terminations and truncations alike).
pub fn episodes_to_batch(spec: &EnvSpec, episodes: &[dataset::Episode], gamma: f32, device: &Device) -> Batch {
    let (od, pd, ad) = (spec.obs_dim(), spec.priv_dim(), spec.action_dim());
    // Sized up front: grown by doubling, the columns of a large dataset were allocated (and
    // page-faulted in) about twice over.
    let rows: usize = episodes.iter().map(|e| e.len()).sum();
    let mut cols = [od, pd, ad, 1, 1, od, pd, 1].map(|width| Vec::with_capacity(rows * width));
    for e in episodes {
        let n = e.len();
        cols[0].extend_from_slice(&e.obs[..n * od]);
        cols[1].extend_from_slice(&e.priv_obs[..n * pd]);
        let at = cols[2].len();
        cols[2].extend_from_slice(&e.actions);
        unscale_actions(spec, &mut cols[2][at..]);
        cols[3].extend_from_slice(&e.rewards);
        cols[4].extend((0..n).map(|t| if t + 1 == n && e.terminated { 0.0 } else { 1.0 }));
        cols[5].extend_from_slice(&e.obs[od..(n + 1) * od]);
        cols[6].extend_from_slice(&e.priv_obs[pd..(n + 1) * pd]);
        cols[7].extend(dataset::returns_to_go(e, gamma));
    }
    let [obs, priv_obs, action, reward, mask, next_obs, next_priv_obs, mc_return] = cols;
    Batch::from_host(device, obs, priv_obs, action, reward, mask, next_obs, next_priv_obs, mc_return)
}

/// Cal-QL's Monte-Carlo returns-to-go of online episodes, on the device the replay lives on:
/// every recorded step adds its reward, discounted, to the return of each earlier step of the
/// same episode; once an episode ends its steps' returns are final. Steps of an episode still
/// running carry [`crate::losses::NO_MC_RETURN`] (Cal-QL's reference inserts an online episode
/// only once it has ended; here its steps are sampled before that, without the bound). As in the
/// offline datasets ([`dataset::returns_to_go`]), a truncated episode's return stops at its last
/// step (its tail is not estimated). Only the last `horizon` steps are tracked: the env's longest
/// episode, so every older step's episode has ended.
pub(crate) struct OnlineReturns {
    gamma: f32,
    horizon: usize,
    /// Per tracked step (oldest first) and env: Σ_k γ^k r over the step and those after it.
    sum: Tensor<2>,
    /// γ^(steps since) while the step's episode runs, 0 once it has ended.
    weight: Tensor<2>,
    /// Steps recorded so far, up to `horizon`.
    steps: usize,
    /// A joining step's row of `sum` and of `weight`, and what a running episode's steps read.
    empty_row: Tensor<2>,
    full_row: Tensor<2>,
    unknown: Tensor<2>,
}

impl OnlineReturns {
    pub(crate) fn new(gamma: f32, horizon: usize, n: usize, device: &Device) -> Self {
        // At least two, so that a step's shift keeps one.
        let horizon = horizon.max(2);
        let zeros = Tensor::<2>::zeros([horizon, n], device);
        Self {
            gamma,
            horizon,
            sum: zeros.clone(),
            weight: zeros,
            steps: 0,
            empty_row: Tensor::zeros([1, n], device),
            full_row: Tensor::ones([1, n], device),
            unknown: Tensor::full([horizon, n], crate::losses::NO_MC_RETURN as f64, device),
        }
    }

    /// Accounts for a step of every env (`reward`, `done`: `[n]`) and returns the Monte-Carlo
    /// returns of the tracked steps' transitions, `[steps · n]` in the order they were pushed.
    pub(crate) fn record(&mut self, reward: &Tensor<1>, done: &Tensor<1>) -> Tensor<1> {
        let (h, n) = (self.horizon, reward.dims()[0]);
        // The oldest tracked step leaves; the new one joins, its return still empty.
        let shift = |t: &Tensor<2>, row: &Tensor<2>| Tensor::cat(vec![t.clone().narrow(0, 1, h - 1), row.clone()], 0);
        self.sum = shift(&self.sum, &self.empty_row);
        self.weight = shift(&self.weight, &self.full_row);
        self.sum = self.sum.clone() + self.weight.clone() * reward.clone().unsqueeze_dim::<2>(0);
        let running = done.clone().neg().add_scalar(1.0).unsqueeze_dim::<2>(0);
        self.weight = self.weight.clone() * running * self.gamma;
        self.steps = (self.steps + 1).min(h);
        let rows = self.steps * n;
        let ended = self.weight.clone().equal_elem(0.0);
        self.unknown.clone().mask_where(ended, self.sum.clone()).reshape([h * n]).narrow(0, (h - self.steps) * n, rows)
    }
}

/// Q-chunking's online windows: every `h` env steps all envs plan a chunk together; at the
/// chunk's end its transition (the observation it started from, the chunk, Σ_{k<h} γ^k r, the
/// observation after it, the last step's mask) is kept for the envs whose episode did not end
/// before the chunk's last step (the others' chunks crossed an episode end and are dropped).
pub(crate) struct ChunkWindow {
    pub(crate) h: usize,
    pub(crate) gamma: f32,
    /// Steps of the current chunk taken so far.
    pub(crate) k: usize,
    pub(crate) plan: Option<Tensor<2>>,
    pub(crate) start: Option<(Tensor<2>, Tensor<2>)>,
    pub(crate) ret: Tensor<1>,
    /// 1 while the env's episode has not ended inside the chunk.
    pub(crate) alive: Tensor<1>,
}

impl ChunkWindow {
    pub(crate) fn new(h: usize, gamma: f32, n: usize, device: &Device) -> Self {
        let zeros = Tensor::<1>::zeros([n], device);
        Self { h, gamma, k: 0, plan: None, start: None, ret: zeros.clone(), alive: zeros + 1.0 }
    }

    pub(crate) fn begin(&mut self, plan: Tensor<2>, obs: Tensor<2>, priv_obs: Tensor<2>) {
        self.plan = Some(plan);
        self.start = Some((obs, priv_obs));
        // Without chunks every step is its own transition: nothing to accumulate.
        if self.h > 1 {
            self.ret = self.ret.zeros_like();
            self.alive = self.alive.ones_like();
        }
    }

    /// The current step's actions (stored units, `[n, ad]`).
    pub(crate) fn action(&self, ad: usize) -> Tensor<2> {
        self.plan.as_ref().expect("a planned chunk").clone().narrow(1, self.k * ad, ad)
    }

    /// Accounts for `step`; at the chunk's end, the transitions to store (`None` before it, or
    /// when every env's chunk crossed an episode end).
    pub(crate) fn record(&mut self, step: &crate::link::Step, mc_return: Tensor<1>) -> Option<Batch> {
        let (obs, priv_obs) = self.start.clone().expect("a started chunk");
        let plan = self.plan.clone().expect("a planned chunk");
        if self.h == 1 {
            return Some(step.transition(obs, priv_obs, plan, mc_return));
        }
        self.ret = self.ret.clone() + step.reward.clone() * self.alive.clone() * self.gamma.powi(self.k as i32);
        self.k += 1;
        if self.k < self.h {
            self.alive = self.alive.clone() * (step.done.clone().neg() + 1.0);
            return None;
        }
        self.k = 0;
        let mut b = step.transition(obs, priv_obs, plan, mc_return);
        b.reward = self.ret.clone();
        // An episode that ends at the chunk's last step keeps it; earlier, the chunk is dropped.
        let kept = self.alive.clone().sum().into_scalar::<f32>().round() as usize;
        let n = b.len();
        if kept == n {
            return Some(b);
        }
        if kept == 0 {
            return None;
        }
        let order = self.alive.clone().argsort_descending(0);
        Some(b.select(order).rows(0, kept))
    }
}
