//! Between a batch of envs and the learner's tensors. On the CPU backend the env's host outputs
//! become tensors on burn's CPU device. On the GPU backend burn runs on the engine's own wgpu
//! device, and observations, rewards and flags go from the simulation's buffers into learner
//! tensors by device-to-device copy, and actions back the same way: nothing is read back to the
//! host per step.

use std::sync::OnceLock;

use burn::tensor::{Device, Int, Tensor, TensorData};
use wgrl_engine::{Backend, BatchEnv, GpuContext, FLAG_SUCCESS, FLAG_TERMINATED, FLAG_TRUNCATED};

use crate::agent::LearnError;
use crate::replay::Batch;

/// What one step of N envs gives the learner, all `[N]` or `[N, dim]` tensors on its plain
/// device.
pub struct Step {
    /// The observation after the step (of the next episode where one ended).
    pub obs: Tensor<2>,
    pub priv_obs: Tensor<2>,
    pub reward: Tensor<1>,
    /// 1 − terminated.
    pub mask: Tensor<1>,
    /// The observation the step reached: the terminal one where an episode ended.
    pub next_obs: Tensor<2>,
    /// The privileged observation the step reached (the terminal one where an episode ended).
    pub next_priv_obs: Tensor<2>,
    /// 1 where an episode ended (terminated or truncated).
    pub done: Tensor<1>,
    pub success: Tensor<1>,
    /// The finished episode's return where `done`.
    pub final_return: Tensor<1>,
}

impl Step {
    /// The transitions this step completes: from `obs`/`priv_obs` (what the policy saw) under
    /// `action` (as stored: in `[-1, 1]`).
    pub fn transition(&self, obs: Tensor<2>, priv_obs: Tensor<2>, action: Tensor<2>, mc_return: Tensor<1>) -> Batch {
        Batch {
            obs,
            priv_obs,
            action,
            reward: self.reward.clone(),
            mask: self.mask.clone(),
            next_obs: self.next_obs.clone(),
            next_priv_obs: self.next_priv_obs.clone(),
            demo: Tensor::zeros([self.reward.dims()[0]], &self.reward.device()),
            mc_return,
        }
    }
}

/// Moves observations and actions between a batch of envs and the learner's device.
pub enum Link {
    Host(HostLink),
    Device(Box<DeviceLink>),
}

impl Link {
    pub fn new(env: &mut dyn BatchEnv, device: &Device) -> Result<Self, LearnError> {
        Ok(match env.backend() {
            Backend::Cpu => Link::Host(HostLink { device: device.clone() }),
            Backend::Gpu(_) => Link::Device(Box::new(DeviceLink::new(env, device)?)),
        })
    }

    /// The current observation and privileged observation.
    pub fn observe(&mut self, env: &mut dyn BatchEnv) -> Result<(Tensor<2>, Tensor<2>), LearnError> {
        match self {
            Link::Host(h) => h.observe(env),
            Link::Device(d) => d.observe(env),
        }
    }

    /// Steps every env with `action` (`[N, action_dim]`, in env units) and returns what it gave.
    pub fn step(&mut self, env: &mut dyn BatchEnv, action: Tensor<2>) -> Result<Step, LearnError> {
        match self {
            Link::Host(h) => h.step(env, action),
            Link::Device(d) => d.step(env, action),
        }
    }
}

pub struct HostLink {
    device: Device,
}

fn t2(v: Vec<f32>, n: usize, device: &Device) -> Tensor<2> {
    let d = v.len() / n;
    Tensor::from_data(TensorData::new(v, [n, d]), device)
}

fn t1(v: Vec<f32>, device: &Device) -> Tensor<1> {
    let n = v.len();
    Tensor::from_data(TensorData::new(v, [n]), device)
}

impl HostLink {
    fn observe(&mut self, env: &mut dyn BatchEnv) -> Result<(Tensor<2>, Tensor<2>), LearnError> {
        let n = env.num_envs();
        let out = env.outputs()?;
        Ok((t2(out.obs.clone(), n, &self.device), t2(out.priv_obs.clone(), n, &self.device)))
    }

    fn step(&mut self, env: &mut dyn BatchEnv, action: Tensor<2>) -> Result<Step, LearnError> {
        let (n, od, pd) = (env.num_envs(), env.spec().obs_dim(), env.spec().priv_dim());
        let actions = action.into_data().try_into_vec::<f32>().expect("f32 actions");
        env.step(&actions)?;
        let out = env.outputs()?;
        let (mut next_obs, mut next_priv_obs) = (out.obs.clone(), out.priv_obs.clone());
        for i in (0..n).filter(|&i| out.done(i)) {
            next_obs[i * od..(i + 1) * od].copy_from_slice(&out.final_obs[i * od..(i + 1) * od]);
            next_priv_obs[i * pd..(i + 1) * pd].copy_from_slice(&out.final_priv_obs[i * pd..(i + 1) * pd]);
        }
        let d = &self.device;
        let flag = |bit: u32| out.flags.iter().map(|&f| if f & bit != 0 { 1.0 } else { 0.0 }).collect::<Vec<f32>>();
        Ok(Step {
            obs: t2(out.obs.clone(), n, d),
            priv_obs: t2(out.priv_obs.clone(), n, d),
            reward: t1(out.reward.clone(), d),
            mask: t1(flag(FLAG_TERMINATED).into_iter().map(|t| 1.0 - t).collect(), d),
            next_obs: t2(next_obs, n, d),
            next_priv_obs: t2(next_priv_obs, n, d),
            done: t1(flag(FLAG_TERMINATED | FLAG_TRUNCATED), d),
            success: t1(flag(FLAG_SUCCESS), d),
            final_return: t1(out.episodes.iter().map(|e| e.final_return).collect(), d),
        })
    }
}

/// burn's device on the engine's wgpu device, registered once per process.
pub fn burn_device(ctx: &'static GpuContext) -> Result<Device, LearnError> {
    static DEVICE: OnceLock<Result<Device, String>> = OnceLock::new();
    DEVICE
        .get_or_init(|| {
            let setup = burn::backend::wgpu::WgpuSetup {
                instance: ctx.instance.clone(),
                adapter: ctx.adapter.clone(),
                device: ctx.device.clone(),
                queue: ctx.queue.clone(),
                backend: ctx.info.backend,
            };
            Device::wgpu_options().setup(setup).init().map_err(|e| format!("{e:?}"))
        })
        .clone()
        .map_err(|e| LearnError::Config(format!("backend: registering the engine's device with burn failed: {e}")))
}

type Resource = cubecl_runtime::storage::ManagedResource<cubecl::wgpu::WgpuResource>;

/// The buffer range behind a tensor on burn's wgpu device, after burn's queued work is
/// submitted (so that a later submit of ours is ordered after it on the shared queue).
fn resource_of(prim: burn::backend::wgpu::CubeTensor) -> Resource {
    prim.client.flush().expect("flush burn's queue");
    prim.client
        .get_resource::<cubecl::wgpu::WgpuServer<cubecl::wgpu::AutoCompiler>>(prim.handle.clone())
        .expect("wgpu resource of a tensor")
}

fn resource<const D: usize>(t: &Tensor<D>) -> Resource {
    resource_of(t.clone().try_into_primitive::<burn::backend::Wgpu>().expect("tensor on burn's wgpu device"))
}

fn resource_int(t: &Tensor<1, Int>) -> Resource {
    resource_of(t.clone().try_into_primitive::<burn::backend::Wgpu>().expect("tensor on burn's wgpu device"))
}

/// 4-byte words of the engine's `EpisodeCounters` (index, length, ret, final_length, final_return,
/// successes).
const EPISODE_WORDS: usize = std::mem::size_of::<wgrl_engine::EpisodeCounters>() / 4;
/// Column of `final_return` in it.
const FINAL_RETURN: usize = std::mem::offset_of!(wgrl_engine::EpisodeCounters, final_return) / 4;

/// Persistent tensors the env's outputs are copied into each step, with their buffers.
pub struct DeviceLink {
    ctx: &'static GpuContext,
    n: usize,
    obs: (Tensor<2>, Resource),
    priv_obs: (Tensor<2>, Resource),
    reward: (Tensor<1>, Resource),
    flags: (Tensor<1, Int>, Resource),
    final_obs: (Tensor<2>, Resource),
    final_priv_obs: (Tensor<2>, Resource),
    /// `[N, EPISODE_WORDS]`: the engine's `EpisodeCounters`s; only `final_return` is read.
    episodes: (Tensor<2>, Resource),
}

impl DeviceLink {
    fn new(env: &mut dyn BatchEnv, device: &Device) -> Result<Self, LearnError> {
        let Backend::Gpu(ctx) = env.backend() else { unreachable!("device link on the gpu backend") };
        let (n, spec) = (env.num_envs(), env.spec().clone());
        let f2 = |d: usize| {
            let t = Tensor::<2>::zeros([n, d], device);
            let r = resource(&t);
            (t, r)
        };
        let reward = Tensor::<1>::zeros([n], device);
        let flags = Tensor::<1, Int>::zeros([n], device);
        // The env's flags are u32 words copied bit for bit: the tensor must hold 4-byte ints.
        if flags.dtype().size() != 4 || reward.dtype().size() != 4 {
            return Err(LearnError::Config(format!(
                "backend: burn's wgpu device uses {:?} / {:?}; the device link needs 4-byte floats and ints",
                reward.dtype(),
                flags.dtype()
            )));
        }
        let (rr, fr) = (resource(&reward), resource_int(&flags));
        Ok(Self {
            ctx,
            n,
            obs: f2(spec.obs_dim()),
            priv_obs: f2(spec.priv_dim()),
            reward: (reward, rr),
            flags: (flags, fr),
            final_obs: f2(spec.obs_dim()),
            final_priv_obs: f2(spec.priv_dim()),
            episodes: f2(EPISODE_WORDS),
        })
    }

    /// Copies the env's current outputs into the persistent tensors (one submit). Sizes are the
    /// values' own (`N x dim x 4` bytes): the env's buffers and burn's may both be padded.
    fn pull(&mut self, env: &mut dyn BatchEnv) {
        let (n, spec) = (self.n as u64, env.spec().clone());
        let (od, pd) = (spec.obs_dim() as u64, spec.priv_dim() as u64);
        let b = env.gpu_buffers().expect("gpu backend");
        let mut enc = self.ctx.device.create_command_encoder(&Default::default());
        let copy = |enc: &mut wgpu::CommandEncoder, src: &wgpu::Buffer, dst: &Resource, words: u64| {
            let r = dst.resource();
            enc.copy_buffer_to_buffer(src, 0, &r.buffer, r.offset, words * 4);
        };
        copy(&mut enc, b.obs, &self.obs.1, n * od);
        copy(&mut enc, b.priv_obs, &self.priv_obs.1, n * pd);
        copy(&mut enc, b.reward, &self.reward.1, n);
        copy(&mut enc, b.flags, &self.flags.1, n);
        copy(&mut enc, b.final_obs, &self.final_obs.1, n * od);
        copy(&mut enc, b.final_priv_obs, &self.final_priv_obs.1, n * pd);
        copy(&mut enc, b.episodes, &self.episodes.1, n * EPISODE_WORDS as u64);
        self.ctx.queue.submit([enc.finish()]);
    }

    fn observe(&mut self, env: &mut dyn BatchEnv) -> Result<(Tensor<2>, Tensor<2>), LearnError> {
        self.pull(env);
        // Copies of the persistent tensors, so the next pull cannot change what was handed out.
        Ok((self.obs.0.clone().add_scalar(0.0), self.priv_obs.0.clone().add_scalar(0.0)))
    }

    fn step(&mut self, env: &mut dyn BatchEnv, action: Tensor<2>) -> Result<Step, LearnError> {
        let [rows, cols] = action.dims();
        assert_eq!((rows, cols), (self.n, env.spec().action_dim()), "action shape");
        // A lost device is reported before burn is asked for anything (its flush would panic).
        self.ctx.check()?;
        let a = resource(&action);
        {
            let b = env.gpu_buffers().expect("gpu backend");
            let r = a.resource();
            let mut enc = self.ctx.device.create_command_encoder(&Default::default());
            enc.copy_buffer_to_buffer(&r.buffer, r.offset, b.actions, 0, (rows * cols * 4) as u64);
            self.ctx.queue.submit([enc.finish()]);
        }
        env.step_device_actions()?;
        drop(a);
        self.ctx.check()?;
        self.pull(env);
        let flags = self.flags.0.clone();
        let bit = |b: u32| flags.clone().bitwise_and_scalar(b as i64).greater_elem(0).float();
        let done = bit(FLAG_TERMINATED | FLAG_TRUNCATED);
        let obs = self.obs.0.clone().add_scalar(0.0);
        let done_rows = done.clone().unsqueeze_dim::<2>(1).expand(obs.shape()).greater_elem(0.5);
        let next_obs = obs.clone().mask_where(done_rows, self.final_obs.0.clone());
        let priv_obs = self.priv_obs.0.clone().add_scalar(0.0);
        let done_rows = done.clone().unsqueeze_dim::<2>(1).expand(priv_obs.shape()).greater_elem(0.5);
        let next_priv_obs = priv_obs.clone().mask_where(done_rows, self.final_priv_obs.0.clone());
        let n = self.n;
        Ok(Step {
            obs,
            priv_obs,
            next_priv_obs,
            reward: self.reward.0.clone().add_scalar(0.0),
            mask: bit(FLAG_TERMINATED).neg().add_scalar(1.0),
            next_obs,
            done,
            success: bit(FLAG_SUCCESS),
            final_return: self.episodes.0.clone().narrow(1, FINAL_RETURN, 1).reshape([n]),
        })
    }
}
