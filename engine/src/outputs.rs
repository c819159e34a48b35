//! What a batch step produces, shared by both backends and the batch around them (a leaf: the
//! runtimes and [`crate::VecEnv`] import it, it imports neither): per-env episode counters, the
//! runtime policies, and the host copies of every output.

use crate::env::{FLAG_SUCCESS, FLAG_TERMINATED, FLAG_TRUNCATED};
use crate::spec::EnvSpec;
use crate::Error;

/// The order of the GPU runtime's output buffers, of one step's bytes in a readback, and of
/// [`Outputs::fill_from`]'s parts. The kernel's bindings 4 to 10 follow it (without `actions`,
/// which is binding 3).
pub const GPU_ORDER: [&str; 8] =
    ["obs", "priv_obs", "reward", "flags", "final_obs", "final_priv_obs", "episodes", "actions"];

crate::wgsl_struct! {
/// Episode bookkeeping of one env (also `struct EpisodeCounters` of every kernel).
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq, bytemuck::Pod, bytemuck::Zeroable)]
pub struct EpisodeCounters {
    /// Index of the running episode of this env (0 for the first).
    pub index: u32,
    /// Steps taken in the running episode.
    pub length: u32,
    /// Sum of rewards of the running episode.
    pub ret: f32,
    /// Length of the last finished episode.
    pub final_length: u32,
    /// Return of the last finished episode.
    pub final_return: f32,
    /// Finished episodes that ended in success, since the last host reset.
    pub successes: u32,
}
}

/// Actions chosen by the runtime itself, next to the simulation (no host round trip).
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Policy {
    Zero,
    /// Uniform within the action bounds, from the counter RNG (identical on both backends).
    Random,
    /// The env's scripted expert, with Gaussian action noise of this scale (a fraction of the
    /// action range); both backends (the GPU runs its WGSL port).
    Expert {
        noise: f32,
    },
}

impl std::str::FromStr for Policy {
    type Err = Error;
    fn from_str(s: &str) -> Result<Self, Error> {
        match s {
            "zero" => Ok(Policy::Zero),
            "random" => Ok(Policy::Random),
            "expert" => Ok(Policy::Expert { noise: 0.0 }),
            _ => Err(Error::Invalid {
                field: "policy".into(),
                reason: format!("'{s}' is not one of zero, random, expert"),
            }),
        }
    }
}

/// When a batch starts the next episode of an env whose episode ended, in Gymnasium's terms.
/// Either way the env's state is the next episode's first at the end step (its counters are
/// advanced and `final_obs` holds the terminal observation), so both modes give the same
/// transitions: they differ only in what `obs` shows and in the step after the end.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum Autoreset {
    /// wgrl's native mode: at the end step `obs` is already the next episode's first observation.
    #[default]
    SameStep,
    /// Gymnasium's default: at the end step `obs` is the terminal observation; the next step
    /// ignores that env's action and gives the next episode's first observation, reward 0 and
    /// flags 0, advancing nothing (the env is held for one step).
    NextStep,
}

/// Host copies of every per-step output, `[N, dim]` row-major.
#[derive(Clone, Debug, Default)]
pub struct Outputs {
    /// The actions of the last step: host or device actions as given (the env clips them), or
    /// what the runtime's policy chose, within the bounds.
    pub actions: Vec<f32>,
    pub obs: Vec<f32>,
    pub priv_obs: Vec<f32>,
    pub reward: Vec<f32>,
    /// FLAG_TERMINATED | FLAG_TRUNCATED | FLAG_SUCCESS bits per env.
    pub flags: Vec<u32>,
    pub final_obs: Vec<f32>,
    /// The privileged observation of the terminal state (rows valid where an episode ended),
    /// for privileged critics bootstrapping at truncations.
    pub final_priv_obs: Vec<f32>,
    pub episodes: Vec<EpisodeCounters>,
}

impl Outputs {
    pub(crate) fn new(spec: &EnvSpec, n: usize) -> Self {
        Self {
            actions: vec![0.0; n * spec.action_dim()],
            obs: vec![0.0; n * spec.obs_dim()],
            priv_obs: vec![0.0; n * spec.priv_dim()],
            reward: vec![0.0; n],
            flags: vec![0; n],
            final_obs: vec![0.0; n * spec.obs_dim()],
            final_priv_obs: vec![0.0; n * spec.priv_dim()],
            episodes: vec![EpisodeCounters::default(); n],
        }
    }
    /// Becomes a copy of `o`, in its own buffers once they have the size (derived `clone_from`
    /// would allocate afresh).
    pub(crate) fn copy_from(&mut self, o: &Outputs) {
        self.actions.clone_from(&o.actions);
        self.obs.clone_from(&o.obs);
        self.priv_obs.clone_from(&o.priv_obs);
        self.reward.clone_from(&o.reward);
        self.flags.clone_from(&o.flags);
        self.final_obs.clone_from(&o.final_obs);
        self.final_priv_obs.clone_from(&o.final_priv_obs);
        self.episodes.clone_from(&o.episodes);
    }
    /// Overwrites every field from device bytes, in [`GPU_ORDER`] (each part at least as long
    /// as its field; padding after it is ignored).
    pub(crate) fn fill_from(&mut self, parts: &[&[u8]; 8]) {
        fn fill<T: bytemuck::Pod>(dst: &mut [T], src: &[u8]) {
            let bytes: &mut [u8] = bytemuck::cast_slice_mut(dst);
            let n = bytes.len();
            bytes.copy_from_slice(&src[..n]);
        }
        fill(&mut self.obs, parts[0]);
        fill(&mut self.priv_obs, parts[1]);
        fill(&mut self.reward, parts[2]);
        fill(&mut self.flags, parts[3]);
        fill(&mut self.final_obs, parts[4]);
        fill(&mut self.final_priv_obs, parts[5]);
        fill(&mut self.episodes, parts[6]);
        fill(&mut self.actions, parts[7]);
    }
    pub fn terminated(&self, i: usize) -> bool {
        self.flags[i] & FLAG_TERMINATED != 0
    }
    pub fn truncated(&self, i: usize) -> bool {
        self.flags[i] & FLAG_TRUNCATED != 0
    }
    pub fn success(&self, i: usize) -> bool {
        self.flags[i] & FLAG_SUCCESS != 0
    }
    pub fn done(&self, i: usize) -> bool {
        self.flags[i] & (FLAG_TERMINATED | FLAG_TRUNCATED) != 0
    }
}
