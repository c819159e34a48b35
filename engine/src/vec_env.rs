//! [`VecEnv`]: N envs of one kind stepping together on the CPU or the GPU backend.
//!
//! Autoreset is same-step: at the step where an episode ends, `obs` already holds the first
//! observation of the next episode, `final_obs` the terminal observation (rows valid where the
//! env's `terminated` or `truncated` flag is set), and `episodes[i].final_return/final_length`
//! the finished episode ([`Autoreset::NextStep`] defers the new observation by one step, as
//! Gymnasium's default does). `terminated` is an MDP terminal (bootstrap mask 0); `truncated` is the
//! time limit (bootstrap from `final_obs`). Every reset draws a fresh state from the counter RNG
//! keyed by (seed, env index, episode index).

use crate::backend::Backend;
use crate::cpu::CpuRuntime;
use crate::env::Env;
use crate::gpu::{GpuBuffers, GpuRuntime};
use crate::layout::WgslStruct;
use crate::outputs::{Autoreset, Outputs, Policy};
use crate::scene::{Camera, Primitive, View};
use crate::spec::EnvSpec;
use crate::Error;

// One per batch of thousands of envs: the variants' sizes do not matter.
#[allow(clippy::large_enum_variant)]
enum Inner<E: Env> {
    Cpu(CpuRuntime<E>),
    Gpu(GpuRuntime<E>),
}

/// N envs of type `E` on one backend.
pub struct VecEnv<E: Env> {
    env: E,
    name: String,
    backend: Backend,
    num_envs: usize,
    seed: u32,
    autoreset: Autoreset,
    inner: Inner<E>,
}

/// Refuses a batch that cannot fit, before anything is allocated, naming the limit and the
/// largest batch that fits: on the GPU, each per-env buffer against the adapter's storage
/// binding limit; on the host, the outputs (and on the CPU backend the states) against the
/// memory the kernel says is available (a batch beyond it would be killed, not refused).
fn check_fits(spec: &EnvSpec, n: usize, backend: Backend) -> Result<(), Error> {
    let (od, pd, ad) = (spec.obs_dim() as u64, spec.priv_dim() as u64, spec.action_dim() as u64);
    let state = 4 * spec.state_words() as u64;
    let episodes = std::mem::size_of::<crate::EpisodeCounters>() as u64;
    let too_many = |what: String, per: u64, limit: u64| Error::Invalid {
        field: "num_envs".into(),
        reason: format!(
            "{n} {} envs need {} bytes of {what}, over {limit} bytes: at most {} fit",
            spec.name,
            n as u64 * per,
            limit / per.max(1)
        ),
    };
    if let Backend::Gpu(ctx) = backend {
        let limit = ctx.device.limits().max_storage_buffer_binding_size;
        let buffers =
            [("states", state), ("obs", 4 * od), ("priv_obs", 4 * pd), ("actions", 4 * ad), ("episodes", episodes)];
        let (name, per) = buffers.into_iter().max_by_key(|b| b.1).expect("buffers");
        if n as u64 * per > limit {
            return Err(too_many(format!("{name} (this adapter's storage binding limit)"), per, limit));
        }
    }
    // The host's copy of the outputs, both backends: actions, obs, priv_obs, final ones, reward,
    // flags and episode counters.
    let cpu_state = if matches!(backend, Backend::Cpu) { state } else { 0 };
    let host = 4 * (ad + 2 * od + 2 * pd + 2) + episodes + cpu_state;
    if let Some(available) = mem_available() {
        if n as u64 * host > available {
            return Err(too_many("host memory (MemAvailable)".into(), host, available));
        }
    }
    Ok(())
}

/// The kernel's estimate of the memory available to a new allocation, where it gives one.
fn mem_available() -> Option<u64> {
    let text = std::fs::read_to_string("/proc/meminfo").ok()?;
    let line = text.lines().find(|l| l.starts_with("MemAvailable:"))?;
    let kib: u64 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kib * 1024)
}

impl<E: Env> VecEnv<E> {
    /// Creates `num_envs` envs and resets them all to episode 0 under `seed`.
    pub fn new(env: E, num_envs: usize, seed: u32, backend: Backend) -> Result<Self, Error> {
        if num_envs == 0 {
            return Err(Error::Invalid { field: "num_envs".into(), reason: "must be at least 1".into() });
        }
        let spec = env.spec();
        assert_eq!(
            spec.state_words() * 4,
            std::mem::size_of::<E::State>(),
            "{}: spec.state disagrees with State",
            spec.name
        );
        assert!(spec.priv_dim() > 0 && spec.obs_dim() > 0 && spec.action_dim() > 0);
        env.check_params().map_err(|reason| Error::Invalid { field: format!("{} params", spec.name), reason })?;
        check_fits(spec, num_envs, backend)?;
        let inner = match backend {
            Backend::Cpu => Inner::Cpu(CpuRuntime::new(&env, num_envs, seed)),
            Backend::Gpu(ctx) => Inner::Gpu(GpuRuntime::new(&env, ctx, num_envs, seed)?),
        };
        let name = spec.name.to_string();
        let mut v = Self { env, name, backend, num_envs, seed, autoreset: Autoreset::SameStep, inner };
        v.reset();
        Ok(v)
    }

    pub fn env(&self) -> &E {
        &self.env
    }

    /// Names the batch as the registry made it (`nav:site_seed=7`: the env and the parameters
    /// it was given), what datasets and runs record; the spec's name by default.
    pub fn named(mut self, name: String) -> Self {
        self.name = name;
        self
    }

    /// Restarts every env at episode 0 (the same initial states as a new `VecEnv`).
    pub fn reset(&mut self) {
        self.reset_seed(self.seed);
    }

    /// Restarts every env at episode 0 under a new seed (the states of a new `VecEnv` with it).
    pub fn reset_seed(&mut self, seed: u32) {
        self.seed = seed;
        match &mut self.inner {
            Inner::Cpu(r) => r.reset(&self.env, seed),
            Inner::Gpu(r) => r.reset(seed),
        }
    }

    /// Starts a fresh episode in every env where `mask` is true, now, without stepping: an
    /// episode that has taken steps is abandoned (not counted as finished) for the next episode
    /// index; an env at its episode's start keeps it. Masked envs get their first observation,
    /// reward 0 and flags 0; the others are untouched.
    pub fn reset_envs(&mut self, mask: &[bool]) -> Result<(), Error> {
        if mask.len() != self.num_envs {
            return Err(Error::Invalid {
                field: "reset_mask".into(),
                reason: format!("{} entries for {} envs", mask.len(), self.num_envs),
            });
        }
        match &mut self.inner {
            Inner::Cpu(r) => r.reset_envs(&self.env, mask),
            Inner::Gpu(r) => r.reset_envs(mask),
        }
        Ok(())
    }

    pub fn autoreset(&self) -> Autoreset {
        self.autoreset
    }

    /// Sets the autoreset mode of the next steps (the default is [`Autoreset::SameStep`]).
    pub fn set_autoreset(&mut self, mode: Autoreset) {
        self.autoreset = mode;
        match &mut self.inner {
            Inner::Cpu(r) => r.autoreset = mode,
            Inner::Gpu(r) => r.set_autoreset(mode),
        }
    }

    /// The state of every env.
    fn scenes_of(&self, states: &[E::State]) -> Vec<Vec<Primitive>> {
        states
            .iter()
            .map(|st| {
                let mut out = Vec::new();
                self.env.scene(st, &mut out);
                out
            })
            .collect()
    }

    pub fn get_state(&mut self) -> Result<Vec<E::State>, Error> {
        match &mut self.inner {
            Inner::Cpu(r) => Ok(r.get_state()),
            Inner::Gpu(r) => r.get_state(),
        }
    }

    /// Replaces the state of every env and recomputes the observations; episode bookkeeping
    /// (index, length, return) is kept.
    pub fn set_state(&mut self, states: &[E::State]) -> Result<(), Error> {
        if states.len() != self.num_envs {
            return Err(Error::StateLength { got: states.len(), expected: self.num_envs });
        }
        match &mut self.inner {
            Inner::Cpu(r) => r.set_state(&self.env, states),
            Inner::Gpu(r) => r.set_state(states),
        }
        Ok(())
    }

    /// Checks a host action batch: length, then finiteness, before anything is stepped.
    fn check_actions(&self, actions: &[f32]) -> Result<(), Error> {
        let spec = self.env.spec();
        let ad = spec.action_dim();
        if actions.len() != self.num_envs * ad {
            return Err(Error::ActionLength {
                got: actions.len(),
                expected: self.num_envs * ad,
                num_envs: self.num_envs,
                action_dim: ad,
            });
        }
        if let Some(p) = actions.iter().position(|a| !a.is_finite()) {
            return Err(Error::NonFiniteAction {
                env: p / ad,
                index: p % ad,
                name: spec.actions[p % ad].name,
                value: actions[p],
            });
        }
        Ok(())
    }
}

/// Every env's scene, and its camera of a view (`None` where the env has none).
pub type Views = (Vec<Vec<Primitive>>, Vec<Option<Camera>>);

/// The object-safe face of a [`VecEnv`], for code that picks the env at run time (the CLI, the
/// Python package, which hands it between threads).
pub trait BatchEnv: Send + Sync {
    fn spec(&self) -> &'static EnvSpec;
    /// See [`VecEnv::named`].
    fn name(&self) -> &str;
    /// Every numeric parameter of the env and its value (what a dataset records).
    fn params(&self) -> Vec<(&'static str, f64)>;
    /// [`Env::summary`] of every env's current state (on the GPU, one readback of the states,
    /// and none where the env has no summary).
    fn summary(&mut self) -> Result<Vec<(&'static str, f64)>, Error>;
    fn num_envs(&self) -> usize;
    fn seed(&self) -> u32;
    fn backend(&self) -> Backend;
    fn reset(&mut self);
    /// See [`VecEnv::reset_seed`].
    fn reset_seed(&mut self, seed: u32);
    /// See [`VecEnv::reset_envs`].
    fn reset_envs(&mut self, mask: &[bool]) -> Result<(), Error>;
    fn autoreset(&self) -> Autoreset;
    /// See [`VecEnv::set_autoreset`].
    fn set_autoreset(&mut self, mode: Autoreset);
    /// One step of every env with host actions `[N, action_dim]`. Out-of-range values are clipped
    /// to the spec's bounds; a NaN/Inf anywhere is an error naming the env, and nothing steps.
    fn step(&mut self, actions: &[f32]) -> Result<(), Error>;
    /// `steps` steps with actions chosen next to the simulation; on the GPU one submit.
    fn step_policy(&mut self, policy: Policy, steps: u32) -> Result<(), Error>;
    /// `history.len()` steps with actions chosen next to the simulation, keeping every step's
    /// outputs: `history[j]` is what [`BatchEnv::outputs`] would give after step j. On the GPU
    /// one submit and one readback for them all, so a recorder does not wait on the device
    /// every step. Entries are reshaped to this batch on first use, then refilled in place.
    fn step_policy_history(&mut self, policy: Policy, history: &mut [Outputs]) -> Result<(), Error>;
    /// One step with the actions already in [`GpuBuffers::actions`] (put there on the device, e.g.
    /// by a learner's copy). NaN/Inf entries are replaced by 0 and flagged with
    /// `FLAG_NONFINITE_ACTION` in that env's flags; out-of-range ones are clipped. GPU only.
    fn step_device_actions(&mut self) -> Result<(), Error>;
    /// The device buffers on the GPU backend (`None` on the CPU).
    fn gpu_buffers(&self) -> Option<GpuBuffers<'_>>;
    /// Waits until submitted work is done (a no-op on the CPU).
    fn sync(&mut self) -> Result<(), Error>;
    /// The outputs of the last step (read back from the GPU when on it).
    fn outputs(&mut self) -> Result<&Outputs, Error>;
    /// The scripted expert's action for every env's current state, `[N, action_dim]` within the
    /// bounds, its Gaussian `noise` as [`Policy::Expert`]'s but drawn from the operator stream
    /// keyed by `step`: what a simulated teleoperator means to do (on the GPU, one readback of
    /// the states). Nothing steps.
    fn expert_actions(&mut self, noise: f32, step: u32) -> Result<Vec<f32>, Error>;
    /// Every env's state as 4-byte words, `[N, state_words]`.
    fn state_words(&mut self) -> Result<Vec<u32>, Error>;
    fn set_state_words(&mut self, words: &[u32]) -> Result<(), Error>;
    /// The scene of every env's current state (on the GPU, one readback of the states).
    fn scenes(&mut self) -> Result<Vec<Vec<Primitive>>, Error>;
    /// The initial state (as words) of episode `episode` of env `env_index` under this batch's
    /// seed, as a reset draws it: with the recorded actions, any logged episode can be replayed.
    fn initial_state_words(&self, env_index: u32, episode: u32) -> Vec<u32>;
    /// Every env's scene and camera of `view` (`None` where the env has none), from one
    /// readback of the states: what a renderer needs for a frame.
    fn views(&mut self, view: View) -> Result<Views, Error>;
    /// The scene of one state given as its words (a recorded or hand-made state).
    fn scene_of(&self, words: &[u32]) -> Result<Vec<Primitive>, Error>;
    /// Of every env's state given as words (`state_words`' layout), the first that breaks the
    /// env's [`Env::invariant`], with what broke; `None` when every state keeps it.
    fn broken_invariant(&self, words: &[u32]) -> Result<Option<(usize, String)>, Error>;
}

impl<E: Env> BatchEnv for VecEnv<E> {
    fn spec(&self) -> &'static EnvSpec {
        self.env.spec()
    }
    fn name(&self) -> &str {
        &self.name
    }
    fn params(&self) -> Vec<(&'static str, f64)> {
        self.env.params().scalars()
    }
    fn summary(&mut self) -> Result<Vec<(&'static str, f64)>, Error> {
        if !self.env.summarizes() {
            return Ok(Vec::new());
        }
        let states = self.get_state()?;
        Ok(self.env.summary(&states))
    }
    fn num_envs(&self) -> usize {
        self.num_envs
    }
    fn seed(&self) -> u32 {
        self.seed
    }
    fn backend(&self) -> Backend {
        self.backend
    }
    fn reset(&mut self) {
        VecEnv::reset(self)
    }
    fn reset_seed(&mut self, seed: u32) {
        VecEnv::reset_seed(self, seed)
    }
    fn reset_envs(&mut self, mask: &[bool]) -> Result<(), Error> {
        VecEnv::reset_envs(self, mask)
    }
    fn autoreset(&self) -> Autoreset {
        self.autoreset
    }
    fn set_autoreset(&mut self, mode: Autoreset) {
        VecEnv::set_autoreset(self, mode)
    }
    fn step(&mut self, actions: &[f32]) -> Result<(), Error> {
        self.check_actions(actions)?;
        match &mut self.inner {
            Inner::Cpu(r) => r.step(&self.env, Some(actions), Policy::Zero),
            Inner::Gpu(r) => r.step_actions(actions),
        }
        Ok(())
    }
    fn step_policy(&mut self, policy: Policy, steps: u32) -> Result<(), Error> {
        match &mut self.inner {
            Inner::Cpu(r) => {
                for _ in 0..steps {
                    r.step(&self.env, None, policy);
                }
                Ok(())
            }
            Inner::Gpu(r) => r.step_policy(policy, steps),
        }
    }
    fn step_policy_history(&mut self, policy: Policy, history: &mut [Outputs]) -> Result<(), Error> {
        match &mut self.inner {
            Inner::Cpu(r) => {
                for out in history {
                    r.step(&self.env, None, policy);
                    out.copy_from(&r.out);
                }
                Ok(())
            }
            Inner::Gpu(r) => r.step_policy_history(policy, history),
        }
    }
    fn step_device_actions(&mut self) -> Result<(), Error> {
        match &mut self.inner {
            Inner::Cpu(_) => Err(Error::Invalid {
                field: "backend".into(),
                reason: "device-resident actions exist on the gpu backend only; use step() on the cpu".into(),
            }),
            Inner::Gpu(r) => {
                r.step_device_actions();
                Ok(())
            }
        }
    }
    fn gpu_buffers(&self) -> Option<GpuBuffers<'_>> {
        match &self.inner {
            Inner::Cpu(_) => None,
            Inner::Gpu(r) => Some(r.buffers()),
        }
    }
    fn sync(&mut self) -> Result<(), Error> {
        match &mut self.inner {
            Inner::Cpu(_) => Ok(()),
            Inner::Gpu(r) => r.sync(),
        }
    }
    fn outputs(&mut self) -> Result<&Outputs, Error> {
        match &mut self.inner {
            Inner::Cpu(r) => Ok(&r.out),
            Inner::Gpu(r) => r.outputs(),
        }
    }
    fn state_words(&mut self) -> Result<Vec<u32>, Error> {
        Ok(bytemuck::cast_slice(&self.get_state()?).to_vec())
    }
    fn expert_actions(&mut self, noise: f32, step: u32) -> Result<Vec<f32>, Error> {
        let bounds = self.env.spec().actions;
        let states = self.get_state()?;
        let mut actions = vec![0.0; states.len() * bounds.len()];
        for (i, (s, a)) in states.iter().zip(actions.chunks_exact_mut(bounds.len())).enumerate() {
            let mut draws = crate::rng::Draws::new(self.seed, crate::rng::STREAM_OPERATOR, i as u32, step);
            self.env.expert(s, noise, &mut draws, a);
            for (x, b) in a.iter_mut().zip(bounds) {
                *x = x.clamp(b.low, b.high);
            }
        }
        Ok(actions)
    }
    fn broken_invariant(&self, words: &[u32]) -> Result<Option<(usize, String)>, Error> {
        let w = self.env.spec().state_words();
        if words.len() != self.num_envs * w {
            return Err(Error::StateLength { got: words.len() / w.max(1), expected: self.num_envs });
        }
        let states: Vec<E::State> = bytemuck::pod_collect_to_vec(words);
        Ok(states.iter().enumerate().find_map(|(i, s)| self.env.invariant(s).err().map(|e| (i, e))))
    }
    fn set_state_words(&mut self, words: &[u32]) -> Result<(), Error> {
        let w = self.env.spec().state_words();
        if words.len() != self.num_envs * w {
            return Err(Error::StateLength { got: words.len() / w.max(1), expected: self.num_envs });
        }
        let states: Vec<E::State> = bytemuck::pod_collect_to_vec(words);
        self.set_state(&states)
    }
    fn scenes(&mut self) -> Result<Vec<Vec<Primitive>>, Error> {
        let states = self.get_state()?;
        Ok(self.scenes_of(&states))
    }
    fn initial_state_words(&self, env_index: u32, episode: u32) -> Vec<u32> {
        let s = self.env.reset(&mut crate::rng::Draws::reset(self.seed, env_index, episode));
        bytemuck::cast_slice(std::slice::from_ref(&s)).to_vec()
    }
    fn views(&mut self, view: View) -> Result<Views, Error> {
        let states = self.get_state()?;
        let cameras = states.iter().map(|st| self.env.camera(st, view)).collect();
        Ok((self.scenes_of(&states), cameras))
    }
    fn scene_of(&self, words: &[u32]) -> Result<Vec<Primitive>, Error> {
        let w = self.env.spec().state_words();
        if words.len() != w {
            return Err(Error::Invalid {
                field: "state".into(),
                reason: format!("{} words given, {} has {w}", words.len(), self.env.spec().name),
            });
        }
        let state: E::State = bytemuck::pod_read_unaligned(bytemuck::cast_slice(words));
        let mut out = Vec::new();
        self.env.scene(&state, &mut out);
        Ok(out)
    }
}
