//! The environment contract. An environment is a plain state value with pure functions over it
//! (Brax style); vectorization, autoreset, episode bookkeeping and RNG keys belong to the runtime.

use crate::layout::{Preamble, WgslStruct};
use crate::rng::Draws;
use crate::spec::EnvSpec;

/// Envs are stored on the CPU backend in blocks of `LANES` envs, each block field-major
/// (structure of arrays), so a block's step is a loop over contiguous lanes that vectorizes.
pub const LANES: usize = 64;

crate::wgsl_consts! {
    pub fn declare_flags("") {
        /// Flag bits of the per-env `flags` output (`terminated`, `truncated`, `success`).
        pub const FLAG_TERMINATED: u32 = 1;
        pub const FLAG_TRUNCATED: u32 = 2;
        pub const FLAG_SUCCESS: u32 = 4;
        /// Set by the GPU kernel when a device-resident action was NaN/Inf; it was replaced by 0.
        pub const FLAG_NONFINITE_ACTION: u32 = 8;
    }
}

/// What one step of one env yields besides its new state.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct StepResult {
    pub reward: f32,
    pub terminated: bool,
    /// The env ended the episode without a terminal state (nav's supervisor declaring the
    /// robot stuck); the runtime also truncates at the spec's time limit.
    pub truncated: bool,
    pub success: bool,
}

/// One block of up to `LANES` consecutive envs, handed to [`Env::step_block`].
pub struct Block<'a> {
    /// Envs in this block (the last block of a batch may be partial).
    pub lanes: usize,
    /// `state_words x LANES`, field-major: word w of lane l is `state[w * LANES + l]`.
    pub state: &'a mut [u32],
    /// `lanes x action_dim`, row-major, finite (the runtime checks), not yet clipped.
    pub actions: &'a [f32],
    /// `lanes x obs_dim`, written by the step: the observation of the new state.
    pub obs: &'a mut [f32],
    /// `lanes x priv_dim`, written by the step.
    pub priv_obs: &'a mut [f32],
    pub reward: &'a mut [f32],
    /// Written by the step: FLAG_TERMINATED, FLAG_SUCCESS and (an env's own) FLAG_TRUNCATED
    /// bits; the runtime adds the time limit's truncation.
    pub flags: &'a mut [u32],
}

/// A batched environment: the CPU implementation and the WGSL kernel of the same equations.
pub trait Env: Send + Sync + 'static {
    /// The whole state of one env, all fields 4-byte words. Declared with
    /// [`wgsl_struct!`](crate::wgsl_struct), it is also `struct State` of the kernel.
    type State: bytemuck::Pod + WgslStruct + Send + Sync + std::fmt::Debug;
    /// Physical parameters and randomization ranges (`struct Params`, the kernel's uniform).
    type Params: bytemuck::Pod + WgslStruct;

    fn spec(&self) -> &'static EnvSpec;
    fn params(&self) -> Self::Params;
    /// Where a config's parameter overrides go (`nav:site_seed=7`, in wgrl-envs' registry).
    fn params_mut(&mut self) -> &mut Self::Params;
    /// Whether the params make a valid env (counts within the state's arrays, ranges ordered),
    /// as an error naming what is wrong; checked when a batch is made.
    fn check_params(&self) -> Result<(), String> {
        Ok(())
    }
    /// Sets a parameter whose value is text, not a number (nav's `plan=FILE`, a floor plan);
    /// an error says why it cannot. The default knows none.
    fn set_text_param(&mut self, key: &str, value: &str) -> Result<(), String> {
        Err(format!("{key}: '{value}' is not a number"))
    }
    /// The env's WGSL source (with `#import` lines): `action_bounds`, `env_reset`, `env_step`,
    /// `env_observe` and `env_expert`. The runtime ([`Env::gpu_threads`]) does the rest; `State`,
    /// `Params`, the widths and [`Env::wgsl_consts`] are generated ahead of it.
    fn wgsl(&self) -> &'static str;
    /// Declares the env's constants and variant flags in its kernel's preamble (those its
    /// Rust and WGSL both use).
    fn wgsl_consts(&self, _out: &mut Preamble) {}
    /// Invocations per env on the GPU backend. 1 (the default): one invocation steps each env,
    /// `env_step(i, s: ptr<function, State>)`, under `shaders/common/runtime.wgsl`. More: one
    /// workgroup of that many steps each env on the workgroup's `state`, under
    /// `shaders/common/runtime_group.wgsl` (the kernel sees it as `GROUP_THREADS`); the env's
    /// WGSL then defines `env_load`, `env_store`, `env_reset` and `env_step` with a `lane`
    /// argument, and `env_observe(i)` and `env_expert(noise, r)` without a state (that file
    /// says which lanes call what).
    fn gpu_threads(&self) -> u32 {
        1
    }

    /// A fresh randomized initial state.
    fn reset(&self, draws: &mut Draws) -> Self::State;
    /// The initial state of the episode that follows one ending in `last`, on autoreset. The
    /// default starts afresh; a reset-free env (nav deployed at a site) carries the robot's pose
    /// on. The WGSL twin is `env_reset_from(i, episode, last)`, generated as `env_reset` where
    /// the env's source has none. Explicit resets (`reset`, `reset_envs`) always start afresh,
    /// and the grouped runtime (`gpu_threads` > 1) has no carry-over.
    fn reset_from(&self, _last: &Self::State, draws: &mut Draws) -> Self::State {
        self.reset(draws)
    }
    /// Observation and privileged observation of a state.
    fn observe(&self, state: &Self::State, obs: &mut [f32], priv_obs: &mut [f32]);
    /// Advances every lane of the block once and writes obs, priv_obs, reward and flags.
    fn step_block(&self, block: Block<'_>);
    /// The scripted expert's action for a state; `noise` scales Gaussian action noise.
    fn expert(&self, state: &Self::State, noise: f32, draws: &mut Draws, action: &mut [f32]);
    /// What the state looks like, as primitives appended to `out` (for rendering and logs).
    fn scene(&self, state: &Self::State, out: &mut Vec<crate::scene::Primitive>);
    /// The camera of `view` for a state; `None` where the env has no such camera.
    fn camera(&self, state: &Self::State, view: crate::scene::View) -> Option<crate::scene::Camera>;
    /// What every reachable state keeps (positions inside the workspace, speeds and joint angles
    /// within their limits), as an error naming what broke: `wgrl soak` checks it on every
    /// state it visits. The default asserts nothing.
    fn invariant(&self, _state: &Self::State) -> Result<(), String> {
        Ok(())
    }
    /// Statistics of a batch's states that a run logs beside its returns (nav at a site: the
    /// supervisor's events and the site's coverage), by name; none by default.
    fn summary(&self, _states: &[Self::State]) -> Vec<(&'static str, f64)> {
        Vec::new()
    }
    /// Whether [`Env::summary`] has anything to say, so that a batch reads its states back
    /// only then.
    fn summarizes(&self) -> bool {
        false
    }
}

/// Lane `l` of a block's field-major state words, as a state value.
#[inline]
pub fn load_lane<S: bytemuck::Pod>(state: &[u32], l: usize) -> S {
    let mut s: S = bytemuck::Zeroable::zeroed();
    for (w, word) in bytemuck::cast_slice_mut::<S, u32>(std::slice::from_mut(&mut s)).iter_mut().enumerate() {
        *word = state[w * LANES + l];
    }
    s
}

/// Writes a state value into lane `l` of a block's field-major state words.
#[inline]
pub fn store_lane<S: bytemuck::Pod>(state: &mut [u32], l: usize, s: &S) {
    for (w, word) in bytemuck::cast_slice::<S, u32>(std::slice::from_ref(s)).iter().enumerate() {
        state[w * LANES + l] = *word;
    }
}

/// Runs a per-env step over a block: transposes the block's states into values (one pass over
/// the block, on the stack), lets `step` advance each and write its observations, and
/// transposes them back. For envs whose step does not vectorize across lanes anyway.
#[inline(always)]
pub fn step_lanes<E: Env>(
    env: &E,
    block: Block<'_>,
    step: impl Fn(&mut E::State, &[f32], &mut [f32], &mut [f32]) -> StepResult,
) {
    let spec = env.spec();
    let (ad, od, pd, n) = (spec.action_dim(), spec.obs_dim(), spec.priv_dim(), block.lanes);
    let words = std::mem::size_of::<E::State>() / 4;
    let mut values: [E::State; LANES] = bytemuck::Zeroable::zeroed();
    let flat: &mut [u32] = bytemuck::cast_slice_mut(&mut values[..]);
    for (w, field) in block.state.chunks_exact(LANES).enumerate() {
        for (value, &x) in flat.chunks_exact_mut(words).zip(&field[..n]) {
            value[w] = x;
        }
    }
    let lanes = values[..n].iter_mut().zip(block.actions.chunks_exact(ad));
    let outs = block.obs.chunks_exact_mut(od).zip(block.priv_obs.chunks_exact_mut(pd));
    let results = block.reward.iter_mut().zip(block.flags.iter_mut());
    for (((state, a), (obs, priv_obs)), (reward, flags)) in lanes.zip(outs).zip(results) {
        let r = step(state, a, obs, priv_obs);
        *reward = r.reward;
        *flags = ((r.terminated as u32) * FLAG_TERMINATED)
            | ((r.truncated as u32) * FLAG_TRUNCATED)
            | ((r.success as u32) * FLAG_SUCCESS);
    }
    // Most words (an episode's layout) do not change in a step: writing only those that did
    // keeps their cache lines clean, which at large N saves memory bandwidth.
    let flat: &[u32] = bytemuck::cast_slice(&values[..]);
    for (w, field) in block.state.chunks_exact_mut(LANES).enumerate() {
        for (value, x) in flat.chunks_exact(words).zip(&mut field[..n]) {
            if *x != value[w] {
                *x = value[w];
            }
        }
    }
}
