//! A pilot for issue 25: can one `#[cube]` source serve both of wgrl's backends? `pendulum`'s
//! step, written once in CubeCL with the batched runtime around it (episode counters, truncation,
//! same-step autoreset, `final_obs`, the random policy), held to the native CPU backend and to
//! the hand-written WGSL kernel (tests/parity.rs), and timed against both (`cargo run --release
//! -p wgrl-cube-pilot`). The verdict is in docs/benchmarks.md.
//!
//! Every operation keeps the order of engine/src/math.rs, engine/src/rng.rs and
//! envs/src/pendulum.rs. Even so the floats agree only to rounding, not bit for bit: CubeCL's
//! WGSL compiler fuses every `a * b + c` into `fma` (cubecl-wgpu's `InstCombinePass`), which the
//! native backend does not do.

use cubecl::prelude::*;
use cubecl::server::Handle;
use cubecl::wgpu::{AutoCompiler, WgpuDevice, WgpuRuntime, WgpuSetup};
use cubecl_runtime::runtime::Runtime;
use wgrl_engine::rng::{STREAM_POLICY, STREAM_RESET};
use wgrl_engine::{EpisodeCounters, GpuContext, Outputs, FLAG_NONFINITE_ACTION, FLAG_TRUNCATED};
use wgrl_envs::pendulum::{Params, SPEC};

const OBS: usize = 3;
const PRIV: usize = 2;
/// Words of one `EpisodeCounters` (`ret` and `final_return` are f32 bits).
const EPISODE_WORDS: usize = std::mem::size_of::<EpisodeCounters>() / 4;
const WORKGROUP: u32 = 64;

use wgrl_engine::math::{C1, C2, C3, FRAC_2_PI, PIO2_HI, PIO2_LO, PIO2_MID, S1, S2, S3};
const PI: f32 = std::f32::consts::PI;
const TAU: f32 = std::f32::consts::TAU;

/// lowbias32, as engine/src/rng.rs.
#[cube]
fn rng_mix(x_in: u32) -> u32 {
    let mut x = x_in;
    x ^= x >> 16u32;
    x *= 0x7feb_352du32;
    x ^= x >> 15u32;
    x *= 0x846c_a68bu32;
    x ^= x >> 16u32;
    x
}

#[cube]
fn rng_hash(seed: u32, stream: u32, env: u32, counter: u32, draw: u32) -> u32 {
    let mut h = rng_mix(seed ^ 0x9e37_79b9u32);
    h = rng_mix(h ^ stream);
    h = rng_mix(h ^ env);
    h = rng_mix(h ^ counter);
    rng_mix(h ^ draw)
}

#[cube]
fn rng_unit(bits: u32) -> f32 {
    f32::cast_from(bits >> 8u32) * (1.0f32 / 16_777_216.0f32)
}

#[cube]
fn sin_cos(x: f32) -> (f32, f32) {
    let k = f32::floor(x * FRAC_2_PI + 0.5f32);
    let r = ((x - k * PIO2_HI) - k * PIO2_MID) - k * PIO2_LO;
    let q = i32::cast_from(k) & 3i32;
    let z = r * r;
    let s = r + r * z * (S1 + z * (S2 + z * S3));
    let c = 1.0f32 - 0.5f32 * z + z * z * (C1 + z * (C2 + z * C3));
    let odd = (q & 1i32) == 1i32;
    let s1 = select(odd, c, s);
    let c1 = select(odd, s, c);
    (select((q & 2i32) == 2i32, -s1, s1), select(((q + 1i32) & 2i32) == 2i32, -c1, c1))
}

#[cube]
fn angle_normalize(x: f32) -> f32 {
    let y = x + PI;
    y - TAU * f32::floor(y / TAU) - PI
}

/// Clamp that maps NaN to `lo`.
#[cube]
fn clip(x: f32, lo: f32, hi: f32) -> f32 {
    let y = select(x > lo, x, lo);
    select(y < hi, y, hi)
}

#[cube]
fn is_finite(x: f32) -> bool {
    (u32::reinterpret(x) & 0x7f80_0000u32) != 0x7f80_0000u32
}

/// The constants of `Params` a kernel reads, as launch scalars.
#[derive(CubeLaunch, CubeType, Clone, Copy)]
pub struct Physics {
    g: f32,
    m: f32,
    l: f32,
    dt: f32,
    max_speed: f32,
    max_torque: f32,
}

#[cube]
fn observe(i: usize, theta: f32, theta_dot: f32, obs: &mut [f32], priv_obs: &mut [f32]) {
    let (sn, cs) = sin_cos(theta);
    obs[i * OBS] = cs;
    obs[i * OBS + 1] = sn;
    obs[i * OBS + 2] = theta_dot;
    priv_obs[i * PRIV] = angle_normalize(theta);
    priv_obs[i * PRIV + 1] = theta_dot;
}

/// Writes episode `episode`'s initial state of env `i` and its observation.
#[cube]
fn reset_env(i: usize, seed: u32, episode: u32, states: &mut [f32], obs: &mut [f32], priv_obs: &mut [f32]) {
    let env = u32::cast_from(i);
    let theta = -PI + (PI - -PI) * rng_unit(rng_hash(seed, STREAM_RESET, env, episode, 0u32));
    let theta_dot = -1.0f32 + (1.0f32 - -1.0f32) * rng_unit(rng_hash(seed, STREAM_RESET, env, episode, 1u32));
    states[i * 2] = theta;
    states[i * 2 + 1] = theta_dot;
    observe(i, theta, theta_dot, obs, priv_obs);
}

/// Resets every env to the episode index in `episodes` (0 after a host reset).
#[cube(launch_unchecked)]
pub fn reset_kernel(
    states: &mut [f32],
    obs: &mut [f32],
    priv_obs: &mut [f32],
    reward: &mut [f32],
    flags: &mut [u32],
    episodes: &[u32],
    seed: u32,
    num_envs: usize,
) {
    let i = ABSOLUTE_POS;
    if i < num_envs {
        reset_env(i, seed, episodes[i * EPISODE_WORDS], states, obs, priv_obs);
        reward[i] = 0.0f32;
        flags[i] = 0u32;
    }
}

/// One step of every env, as shaders/common/runtime.wgsl's `step_main` around pendulum.wgsl:
/// actions from the buffer (`random` false; NaN/Inf becomes 0 and is flagged) or from the
/// counter RNG (`random` true, written back to the buffer).
#[cube(launch_unchecked)]
#[allow(clippy::too_many_arguments)]
pub fn step_kernel(
    states: &mut [f32],
    actions: &mut [f32],
    obs: &mut [f32],
    priv_obs: &mut [f32],
    reward: &mut [f32],
    flags: &mut [u32],
    final_obs: &mut [f32],
    final_priv_obs: &mut [f32],
    episodes: &mut [u32],
    p: Physics,
    seed: u32,
    max_steps: u32,
    num_envs: usize,
    #[comptime] random: bool,
) {
    let i = ABSOLUTE_POS;
    if i < num_envs {
        let e = i * EPISODE_WORDS;
        let index = episodes[e];
        let length = episodes[e + 1];
        let mut f = 0u32;
        let a = if random {
            let lo = -p.max_torque;
            lo + (p.max_torque - lo) * rng_unit(rng_hash(seed, STREAM_POLICY, u32::cast_from(i), index, length))
        } else {
            let raw = actions[i];
            if !is_finite(raw) {
                f |= FLAG_NONFINITE_ACTION;
            }
            select(is_finite(raw), raw, 0.0f32)
        };
        // pendulum's dynamics (envs/src/pendulum.rs).
        let u = clip(a, -p.max_torque, p.max_torque);
        let th = states[i * 2];
        let thd = states[i * 2 + 1];
        let thn = angle_normalize(th);
        let cost = thn * thn + 0.1f32 * (thd * thd) + 0.001f32 * (u * u);
        let gain = 3.0f32 * p.g / (2.0f32 * p.l);
        let inv = 3.0f32 / (p.m * p.l * p.l);
        let (sn, _cs) = sin_cos(th);
        let nthd = clip(thd + (gain * sn + inv * u) * p.dt, -p.max_speed, p.max_speed);
        let nth = th + nthd * p.dt;
        observe(i, nth, nthd, obs, priv_obs);
        if random {
            actions[i] = u;
        }
        // The runtime's bookkeeping: pendulum never terminates, so only the time limit ends it.
        let new_length = length + 1u32;
        let ret = f32::reinterpret(episodes[e + 2]) + -cost;
        reward[i] = -cost;
        if new_length >= max_steps {
            f |= FLAG_TRUNCATED;
            for k in 0..OBS {
                final_obs[i * OBS + k] = obs[i * OBS + k];
            }
            for k in 0..PRIV {
                final_priv_obs[i * PRIV + k] = priv_obs[i * PRIV + k];
            }
            episodes[e] = index + 1u32;
            episodes[e + 1] = 0u32;
            episodes[e + 2] = u32::reinterpret(0.0f32);
            episodes[e + 3] = new_length;
            episodes[e + 4] = u32::reinterpret(ret);
            reset_env(i, seed, index + 1u32, states, obs, priv_obs);
        } else {
            episodes[e + 1] = new_length;
            episodes[e + 2] = u32::reinterpret(ret);
            states[i * 2] = nth;
            states[i * 2 + 1] = nthd;
        }
        flags[i] = f;
    }
}

/// N pendulums stepped by the `#[cube]` kernels on the engine's wgpu device.
pub struct CubePendulum {
    client: Client,
    n: usize,
    seed: u32,
    physics: Params,
    states: Handle,
    actions: Handle,
    obs: Handle,
    priv_obs: Handle,
    reward: Handle,
    flags: Handle,
    final_obs: Handle,
    final_priv_obs: Handle,
    episodes: Handle,
}

/// CubeCL's device on the engine's wgpu device, registered once per process.
pub fn cube_device(ctx: &'static GpuContext) -> WgpuDevice {
    static DEVICE: std::sync::OnceLock<WgpuDevice> = std::sync::OnceLock::new();
    DEVICE
        .get_or_init(|| {
            let setup = WgpuSetup {
                instance: ctx.instance.clone(),
                adapter: ctx.adapter.clone(),
                device: ctx.device.clone(),
                queue: ctx.queue.clone(),
                backend: ctx.info.backend,
            };
            cubecl::wgpu::init_device(setup, Default::default())
        })
        .clone()
}

impl CubePendulum {
    /// `n` envs, reset to their first episodes under `seed`.
    pub fn new(ctx: &'static GpuContext, n: usize, seed: u32) -> Self {
        let client = WgpuRuntime::<AutoCompiler>::client(&cube_device(ctx));
        let zeros = |words: usize| client.create_from_slice(bytemuck::cast_slice(&vec![0u32; words.max(1)]));
        let mut env = Self {
            n,
            seed,
            physics: Params::default(),
            states: zeros(2 * n),
            actions: zeros(n),
            obs: zeros(OBS * n),
            priv_obs: zeros(PRIV * n),
            reward: zeros(n),
            flags: zeros(n),
            final_obs: zeros(OBS * n),
            final_priv_obs: zeros(PRIV * n),
            episodes: zeros(EPISODE_WORDS * n),
            client,
        };
        env.reset();
        env
    }

    fn dispatch(&self) -> (CubeCount, CubeDim) {
        (CubeCount::Static((self.n as u32).div_ceil(WORKGROUP), 1, 1), CubeDim::new_1d(WORKGROUP))
    }

    /// # Safety
    /// `h` holds at least `len` 4-byte words.
    unsafe fn arg(h: &Handle, len: usize) -> BufferArg {
        unsafe { BufferArg::from_raw_parts(h.clone(), len) }
    }

    pub fn reset(&mut self) {
        let n = self.n;
        self.episodes = self.client.create_from_slice(bytemuck::cast_slice(&vec![0u32; EPISODE_WORDS * n]));
        let (count, dim) = self.dispatch();
        // SAFETY: every buffer holds at least `n` rows of its width; the kernel checks `i < n`.
        unsafe {
            reset_kernel::launch_unchecked(
                &self.client,
                count,
                dim,
                Self::arg(&self.states, 2 * n),
                Self::arg(&self.obs, OBS * n),
                Self::arg(&self.priv_obs, PRIV * n),
                Self::arg(&self.reward, n),
                Self::arg(&self.flags, n),
                Self::arg(&self.episodes, EPISODE_WORDS * n),
                self.seed,
                n,
            )
        }
    }

    fn launch(&self, random: bool) {
        let n = self.n;
        let p = &self.physics;
        let (count, dim) = self.dispatch();
        // SAFETY: as in `reset`.
        unsafe {
            step_kernel::launch_unchecked(
                &self.client,
                count,
                dim,
                Self::arg(&self.states, 2 * n),
                Self::arg(&self.actions, n),
                Self::arg(&self.obs, OBS * n),
                Self::arg(&self.priv_obs, PRIV * n),
                Self::arg(&self.reward, n),
                Self::arg(&self.flags, n),
                Self::arg(&self.final_obs, OBS * n),
                Self::arg(&self.final_priv_obs, PRIV * n),
                Self::arg(&self.episodes, EPISODE_WORDS * n),
                PhysicsLaunch::new(p.g, p.m, p.l, p.dt, p.max_speed, p.max_torque),
                self.seed,
                SPEC.max_episode_steps,
                n,
                random,
            )
        }
    }

    /// One step with host actions (`[N]` torques).
    pub fn step(&mut self, actions: &[f32]) {
        assert_eq!(actions.len(), self.n, "one torque per env");
        self.actions = self.client.create_from_slice(bytemuck::cast_slice(actions));
        self.launch(false);
    }

    /// `steps` steps under the random policy, queued without waiting.
    pub fn step_random(&mut self, steps: u32) {
        for _ in 0..steps {
            self.launch(true);
        }
    }

    /// One step under the random policy, waited for (the first compiles the kernel).
    pub fn step_random_once_and_sync(&self) {
        self.launch(true);
        self.sync();
    }

    /// Waits for the queued steps.
    pub fn sync(&self) {
        cubecl::future::block_on(self.client.sync()).expect("cubecl sync");
    }

    /// The states (θ, θ̇ per env) and the step's outputs, as the engine's [`Outputs`].
    pub fn read(&self) -> (Vec<f32>, Outputs) {
        let read = |h: &Handle| self.client.read_one_unchecked(h.clone());
        let f = |h: &Handle| bytemuck::pod_collect_to_vec::<u8, f32>(&read(h));
        let out = Outputs {
            actions: f(&self.actions),
            obs: f(&self.obs),
            priv_obs: f(&self.priv_obs),
            reward: f(&self.reward),
            flags: bytemuck::pod_collect_to_vec(&read(&self.flags)),
            final_obs: f(&self.final_obs),
            final_priv_obs: f(&self.final_priv_obs),
            episodes: bytemuck::pod_collect_to_vec(&read(&self.episodes)),
        };
        (f(&self.states), out)
    }
}
