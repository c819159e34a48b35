//! The CPU backend: envs stored in blocks of `LANES` (structure of arrays within a block),
//! blocks stepped in parallel on the engine's worker pool. Nothing is allocated per step.

use crate::env::{load_lane, store_lane, Block, Env, FLAG_SUCCESS, FLAG_TERMINATED, FLAG_TRUNCATED, LANES};
use crate::math::clip;
use crate::outputs::{Autoreset, EpisodeCounters, Outputs, Policy};
use crate::pool::Pool;
use crate::rng::{Draws, STREAM_EXPERT, STREAM_POLICY};

crate::wgsl_consts! {
    pub(crate) fn declare_expert_draws("") {
        /// Draws per step reserved for the expert's noise (Box-Muller uses two per action entry).
        pub(crate) const EXPERT_DRAWS_PER_STEP: u32 = 64;
    }
}

pub(crate) struct CpuRuntime<E: Env> {
    n: usize,
    seed: u32,
    words: usize,
    /// `blocks x words x LANES`.
    state: Vec<u32>,
    pub(crate) autoreset: Autoreset,
    pub(crate) out: Outputs,
    _env: std::marker::PhantomData<E>,
}

impl<E: Env> CpuRuntime<E> {
    pub(crate) fn new(env: &E, n: usize, seed: u32) -> Self {
        let spec = env.spec();
        let words = spec.state_words();
        let blocks = n.div_ceil(LANES);
        Self {
            n,
            seed,
            words,
            state: vec![0; blocks * words * LANES],
            autoreset: Autoreset::SameStep,
            out: Outputs::new(spec, n),
            _env: std::marker::PhantomData,
        }
    }

    /// The state words of env `i`'s block.
    fn block_of(&self, i: usize) -> std::ops::Range<usize> {
        let size = self.words * LANES;
        (i / LANES) * size..(i / LANES + 1) * size
    }

    pub(crate) fn get_state(&self) -> Vec<E::State> {
        (0..self.n).map(|i| load_lane(&self.state[self.block_of(i)], i % LANES)).collect()
    }

    pub(crate) fn set_state(&mut self, env: &E, states: &[E::State]) {
        let (od, pd) = (env.spec().obs_dim(), env.spec().priv_dim());
        for (i, s) in states.iter().enumerate() {
            let block = self.block_of(i);
            store_lane(&mut self.state[block], i % LANES, s);
            env.observe(s, &mut self.out.obs[i * od..(i + 1) * od], &mut self.out.priv_obs[i * pd..(i + 1) * pd]);
        }
    }

    /// Restarts every env at episode 0 under `seed`.
    pub(crate) fn reset(&mut self, env: &E, seed: u32) {
        self.seed = seed;
        let (od, pd) = (env.spec().obs_dim(), env.spec().priv_dim());
        let state = Chunks::new(&mut self.state, self.words * LANES);
        let obs = Chunks::new(&mut self.out.obs, LANES * od);
        let priv_obs = Chunks::new(&mut self.out.priv_obs, LANES * pd);
        Pool::global().run(state.count, &|first, end| {
            for b in first..end {
                // SAFETY: the pool hands each block index to exactly one thread.
                let (state, obs, priv_obs) = unsafe { (state.get(b), obs.get(b), priv_obs.get(b)) };
                for (l, (o, p)) in obs.chunks_exact_mut(od).zip(priv_obs.chunks_exact_mut(pd)).enumerate() {
                    let s = env.reset(&mut Draws::reset(seed, (b * LANES + l) as u32, 0));
                    store_lane(state, l, &s);
                    env.observe(&s, o, p);
                }
            }
        });
        let out = &mut self.out;
        out.episodes.fill(EpisodeCounters::default());
        out.flags.fill(0);
        out.reward.fill(0.0);
    }

    /// Starts a fresh episode in every masked env (see [`crate::VecEnv::reset_envs`]).
    pub(crate) fn reset_envs(&mut self, env: &E, mask: &[bool]) {
        let (od, pd) = (env.spec().obs_dim(), env.spec().priv_dim());
        for i in (0..self.n).filter(|&i| mask[i]) {
            let block = self.block_of(i);
            let e = &mut self.out.episodes[i];
            let s = if e.length > 0 {
                next_episode(env, self.seed, i, e, &mut self.state[block], i % LANES, false)
            } else {
                load_lane(&self.state[block], i % LANES)
            };
            env.observe(&s, &mut self.out.obs[i * od..(i + 1) * od], &mut self.out.priv_obs[i * pd..(i + 1) * pd]);
            self.out.reward[i] = 0.0;
            self.out.flags[i] = 0;
        }
    }

    /// One step of every env, with `actions` (already checked) or with `policy`.
    pub(crate) fn step(&mut self, env: &E, actions: Option<&[f32]>, policy: Policy) {
        let spec = env.spec();
        let (ad, od, pd, words) = (spec.action_dim(), spec.obs_dim(), spec.priv_dim(), self.words);
        let (seed, max_steps, next_step) = (self.seed, spec.max_episode_steps, self.autoreset == Autoreset::NextStep);
        let out = &mut self.out;
        let state = Chunks::new(&mut self.state, words * LANES);
        let applied = Chunks::new(&mut out.actions, LANES * ad);
        let obs = Chunks::new(&mut out.obs, LANES * od);
        let priv_obs = Chunks::new(&mut out.priv_obs, LANES * pd);
        let reward = Chunks::new(&mut out.reward, LANES);
        let flags = Chunks::new(&mut out.flags, LANES);
        let final_obs = Chunks::new(&mut out.final_obs, LANES * od);
        let final_priv_obs = Chunks::new(&mut out.final_priv_obs, LANES * pd);
        let episodes = Chunks::new(&mut out.episodes, LANES);
        Pool::global().run(reward.count, &|first_block, end_block| {
            for b in first_block..end_block {
                // SAFETY: the pool hands each block index to exactly one thread.
                let (state, applied, obs, priv_obs, reward, flags, final_obs, final_priv_obs, episodes) = unsafe {
                    (
                        state.get(b),
                        applied.get(b),
                        obs.get(b),
                        priv_obs.get(b),
                        reward.get(b),
                        flags.get(b),
                        final_obs.get(b),
                        final_priv_obs.get(b),
                        episodes.get(b),
                    )
                };
                let first = b * LANES;
                let actions = actions.map(|a| &a[first * ad..(first + reward.len()) * ad]);
                run_block(BlockJob {
                    env,
                    policy,
                    seed,
                    max_steps,
                    next_step,
                    first,
                    actions,
                    applied,
                    state,
                    obs,
                    priv_obs,
                    reward,
                    flags,
                    final_obs,
                    final_priv_obs,
                    episodes,
                });
            }
        });
    }
}

/// Mutable access to the `chunk`-sized pieces of a slice from several threads at once, each
/// piece taken by one thread (the pool's ranges are disjoint).
/// It holds the slice's exclusive borrow for as long as it lives.
struct Chunks<'a, T> {
    ptr: *mut T,
    len: usize,
    chunk: usize,
    count: usize,
    _borrow: std::marker::PhantomData<&'a mut [T]>,
}

// SAFETY: pieces are handed to one thread each; T itself must be sendable.
unsafe impl<T: Send> Sync for Chunks<'_, T> {}

impl<'a, T> Chunks<'a, T> {
    fn new(slice: &'a mut [T], chunk: usize) -> Self {
        assert!(chunk > 0);
        let (ptr, len) = (slice.as_mut_ptr(), slice.len());
        Self { ptr, len, chunk, count: len.div_ceil(chunk), _borrow: std::marker::PhantomData }
    }

    /// Piece `k`.
    /// SAFETY: no other reference to piece `k` may be alive.
    #[allow(clippy::mut_from_ref)]
    unsafe fn get(&self, k: usize) -> &'a mut [T] {
        let start = k * self.chunk;
        assert!(start < self.len);
        let end = (start + self.chunk).min(self.len);
        unsafe { std::slice::from_raw_parts_mut(self.ptr.add(start), end - start) }
    }
}

/// One block's share of the runtime's buffers, and what its step needs.
struct BlockJob<'a, E: Env> {
    env: &'a E,
    policy: Policy,
    seed: u32,
    max_steps: u32,
    /// [`Autoreset::NextStep`]: envs whose episode ended at the last step are held for this one.
    next_step: bool,
    first: usize,
    /// Host actions of this block, or `None` to take them from `policy`.
    actions: Option<&'a [f32]>,
    /// The block's rows of `Outputs::actions`: the actions this step applies.
    applied: &'a mut [f32],
    state: &'a mut [u32],
    obs: &'a mut [f32],
    priv_obs: &'a mut [f32],
    reward: &'a mut [f32],
    flags: &'a mut [u32],
    final_obs: &'a mut [f32],
    final_priv_obs: &'a mut [f32],
    episodes: &'a mut [EpisodeCounters],
}

/// Steps one block, with the whole pass compiled a second time for AVX2 where the CPU has it:
/// the lane loops then run 8 lanes per instruction. Results are bit-identical (Rust never fuses
/// multiply-adds), so the choice is invisible but for speed.
fn run_block<E: Env>(job: BlockJob<'_, E>) {
    #[cfg(target_arch = "x86_64")]
    if std::is_x86_feature_detected!("avx2") && std::is_x86_feature_detected!("fma") {
        // SAFETY: the CPU supports the features the function is compiled for (just checked).
        return unsafe { block_pass_avx2(job) };
    }
    block_pass(job)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
unsafe fn block_pass_avx2<E: Env>(job: BlockJob<'_, E>) {
    block_pass(job)
}

// A block's held lanes are the bits of a u64.
const _: () = assert!(LANES <= 64);

/// Actions, env step, episode bookkeeping and autoreset of one block.
#[inline(always)]
fn block_pass<E: Env>(job: BlockJob<'_, E>) {
    let BlockJob {
        env,
        policy,
        seed,
        max_steps,
        next_step,
        first,
        actions,
        applied,
        state,
        obs,
        priv_obs,
        reward,
        flags,
        final_obs,
        final_priv_obs,
        episodes,
    } = job;
    let spec = env.spec();
    let (od, pd, lanes) = (spec.obs_dim(), spec.priv_dim(), reward.len());
    let done = |f: u32| f & (FLAG_TERMINATED | FLAG_TRUNCATED) != 0;
    // Lanes held this step (bit l), and their states, kept aside while the block steps.
    let held: u64 = if next_step { (0..lanes).filter(|&l| done(flags[l])).fold(0, |m, l| m | 1 << l) } else { 0 };
    let kept = (held != 0).then(|| {
        let mut kept = [<E::State as bytemuck::Zeroable>::zeroed(); LANES];
        for l in (0..lanes).filter(|l| held & 1 << l != 0) {
            kept[l] = load_lane(state, l);
        }
        kept
    });
    match actions {
        Some(a) => applied.copy_from_slice(a),
        None => choose_actions(env, policy, seed, first, state, episodes, applied),
    }
    env.step_block(Block { lanes, state, actions: applied, obs, priv_obs, reward, flags });
    if let Some(kept) = kept {
        for l in (0..lanes).filter(|l| held & 1 << l != 0) {
            store_lane(state, l, &kept[l]);
            env.observe(&kept[l], &mut obs[l * od..(l + 1) * od], &mut priv_obs[l * pd..(l + 1) * pd]);
            reward[l] = 0.0;
            flags[l] = 0;
        }
    }
    for (l, ((e, r), f)) in episodes.iter_mut().zip(reward.iter()).zip(flags.iter_mut()).enumerate() {
        if held & 1 << l != 0 {
            continue;
        }
        e.length += 1;
        e.ret += *r;
        if *f & FLAG_TERMINATED == 0 && e.length >= max_steps {
            *f |= FLAG_TRUNCATED;
        }
    }
    // Same-step autoreset of the (few) envs whose episode ended.
    for l in 0..lanes {
        if !done(flags[l]) {
            continue;
        }
        final_obs[l * od..(l + 1) * od].copy_from_slice(&obs[l * od..(l + 1) * od]);
        final_priv_obs[l * pd..(l + 1) * pd].copy_from_slice(&priv_obs[l * pd..(l + 1) * pd]);
        let e = &mut episodes[l];
        e.final_length = e.length;
        e.final_return = e.ret;
        e.successes += (flags[l] & FLAG_SUCCESS != 0) as u32;
        let s = next_episode(env, seed, first + l, e, state, l, true);
        // Under NextStep `obs` keeps the terminal observation until the held step.
        if !next_step {
            env.observe(&s, &mut obs[l * od..(l + 1) * od], &mut priv_obs[l * pd..(l + 1) * pd]);
        }
    }
}

/// Moves env `i` (lane `l` of its block's `state`) on to its next episode: counters advanced, an
/// initial state drawn (on autoreset, `carry`, from where the last one ended: [`Env::reset_from`])
/// and stored. Returns that state.
#[inline(always)]
fn next_episode<E: Env>(
    env: &E,
    seed: u32,
    i: usize,
    e: &mut EpisodeCounters,
    state: &mut [u32],
    l: usize,
    carry: bool,
) -> E::State {
    e.index += 1;
    e.length = 0;
    e.ret = 0.0;
    let mut draws = Draws::reset(seed, i as u32, e.index);
    let s = if carry { env.reset_from(&load_lane(state, l), &mut draws) } else { env.reset(&mut draws) };
    store_lane(state, l, &s);
    s
}

/// Fills `actions` with the block's actions under a runtime policy.
#[inline(always)]
fn choose_actions<E: Env>(
    env: &E,
    policy: Policy,
    seed: u32,
    first: usize,
    state: &[u32],
    episodes: &[EpisodeCounters],
    actions: &mut [f32],
) {
    let bounds = env.spec().actions;
    let ad = bounds.len();
    match policy {
        Policy::Zero => actions.fill(0.0),
        Policy::Random => {
            for (l, e) in episodes.iter().enumerate() {
                let mut d = Draws::new(seed, STREAM_POLICY, (first + l) as u32, e.index);
                d.next = e.length * ad as u32;
                for (k, b) in bounds.iter().enumerate() {
                    actions[l * ad + k] = d.uniform(b.low, b.high);
                }
            }
        }
        Policy::Expert { noise } => {
            for (l, e) in episodes.iter().enumerate() {
                let s: E::State = load_lane(state, l);
                let mut d = Draws::new(seed, STREAM_EXPERT, (first + l) as u32, e.index);
                d.next = e.length * EXPERT_DRAWS_PER_STEP;
                let a = &mut actions[l * ad..(l + 1) * ad];
                env.expert(&s, noise, &mut d, a);
                for (x, b) in a.iter_mut().zip(bounds) {
                    *x = clip(*x, b.low, b.high);
                }
            }
        }
    }
}
