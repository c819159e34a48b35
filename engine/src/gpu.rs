//! The GPU backend: the env's WGSL kernel composed with its runtime, one invocation per env
//! (`shaders/common/runtime.wgsl`) or one workgroup per env (`runtime_group.wgsl`, for envs
//! with [`Env::gpu_threads`] > 1); step, bookkeeping and autoreset in one dispatch. Nothing is
//! read back unless asked for.

use crate::backend::GpuContext;
use crate::env::Env;
use crate::layout::Preamble;
use crate::outputs::{Autoreset, EpisodeCounters, Outputs, Policy, GPU_ORDER};
use crate::shader;
use crate::Error;
use wgpu::util::DeviceExt;

/// Envs per workgroup under the one-invocation-per-env runtime.
const WORKGROUP: u32 = 64;

crate::wgsl_struct! {
/// The kernel's uniform `rt`.
#[repr(C)]
#[derive(Clone, Copy, Debug, bytemuck::Pod, bytemuck::Zeroable)]
struct Runtime {
    num_envs: u32,
    seed: u32,
    max_steps: u32,
    /// Where actions come from: one of the `POLICY_*` codes.
    policy: u32,
    /// Threads per row of a 2-D dispatch (batches over 65535 workgroups).
    row_threads: u32,
    /// Action noise of the expert policy.
    noise: f32,
    /// One of the `AUTORESET_*` codes.
    autoreset: u32,
    _pad: u32,
}
}

crate::wgsl_consts! {
    fn declare_policies("") {
        /// Actions from the actions buffer (the host's or a learner's).
        const POLICY_BUFFER: u32 = 0;
        const POLICY_ZERO: u32 = 1;
        const POLICY_RANDOM: u32 = 2;
        const POLICY_EXPERT: u32 = 3;
        /// [`Autoreset`] modes.
        const AUTORESET_SAME_STEP: u32 = 0;
        const AUTORESET_NEXT_STEP: u32 = 1;
    }
}

/// The device buffers of a batch on the GPU backend, for device-to-device copies (a learner's
/// tensors in, actions out) with no host round trip. Layouts are those of [`Outputs`]
/// (`[N, dim]` row-major f32; flags u32; episodes as [`EpisodeCounters`]); `actions` is `[N, action_dim]`
/// f32, read by [`BatchEnv::step_device_actions`](crate::BatchEnv::step_device_actions).
/// Buffers may be padded past their `N x dim` values.
pub struct GpuBuffers<'a> {
    pub states: &'a wgpu::Buffer,
    pub actions: &'a wgpu::Buffer,
    pub obs: &'a wgpu::Buffer,
    pub priv_obs: &'a wgpu::Buffer,
    pub reward: &'a wgpu::Buffer,
    pub flags: &'a wgpu::Buffer,
    pub final_obs: &'a wgpu::Buffer,
    pub final_priv_obs: &'a wgpu::Buffer,
    pub episodes: &'a wgpu::Buffer,
}

pub(crate) struct GpuRuntime<E: Env> {
    ctx: &'static GpuContext,
    n: usize,
    uniform: Runtime,
    runtime_buf: wgpu::Buffer,
    states: wgpu::Buffer,
    actions: wgpu::Buffer,
    /// The outputs in [`GPU_ORDER`] (all but `actions`).
    outputs: [wgpu::Buffer; 7],
    staging: wgpu::Buffer,
    /// Every step's outputs of [`GpuRuntime::step_policy_history`], back to back; grown on demand.
    history: Option<wgpu::Buffer>,
    /// The envs [`GpuRuntime::reset_envs`] restarts (binding 11), and its host words.
    reset_mask: wgpu::Buffer,
    mask_words: Vec<u32>,
    bind_group: wgpu::BindGroup,
    step_pipe: wgpu::ComputePipeline,
    reset_pipe: wgpu::ComputePipeline,
    observe_pipe: wgpu::ComputePipeline,
    reset_masked_pipe: wgpu::ComputePipeline,
    workgroups: (u32, u32),
    out: Outputs,
    _env: std::marker::PhantomData<E>,
}

/// The runtime uniform's `policy` and `noise` for a runtime policy.
fn policy_code(policy: Policy) -> (u32, f32) {
    match policy {
        Policy::Zero => (POLICY_ZERO, 0.0),
        Policy::Random => (POLICY_RANDOM, 0.0),
        Policy::Expert { noise } => (POLICY_EXPERT, noise),
    }
}

fn storage(ctx: &GpuContext, label: &str, bytes: u64, extra: wgpu::BufferUsages) -> wgpu::Buffer {
    ctx.device.create_buffer(&wgpu::BufferDescriptor {
        label: Some(label),
        size: bytes.max(16).next_multiple_of(4),
        usage: wgpu::BufferUsages::STORAGE | wgpu::BufferUsages::COPY_SRC | wgpu::BufferUsages::COPY_DST | extra,
        mapped_at_creation: false,
    })
}

/// What is generated from Rust ahead of an env's WGSL: the runtime's constants and structs,
/// the env's widths, `State` and `Params`, and the env's own constants.
pub fn env_preamble<E: Env>(env: &E) -> Preamble {
    let mut p = Preamble::for_spec(env.spec());
    crate::env::declare_flags(&mut p);
    crate::rng::declare_streams(&mut p);
    crate::cpu::declare_expert_draws(&mut p);
    declare_policies(&mut p);
    p.declare::<Runtime>();
    p.declare::<EpisodeCounters>();
    p.declare::<E::State>();
    p.declare::<E::Params>();
    env.wgsl_consts(&mut p);
    if env.gpu_threads() > 1 {
        p.constant("GROUP_THREADS", &env.gpu_threads());
    }
    p
}

/// Compiles (naga-validates) an env's kernel without a device.
pub fn env_kernel<E: Env>(env: &E) -> Result<String, Error> {
    let name = env.spec().name;
    let wgsl = shader::compose_env(name, env_preamble(env).text(), env.wgsl(), env.gpu_threads() > 1)?;
    shader::validate(name, &wgsl)?;
    Ok(wgsl)
}

impl<E: Env> GpuRuntime<E> {
    pub(crate) fn new(env: &E, ctx: &'static GpuContext, n: usize, seed: u32) -> Result<Self, Error> {
        let spec = env.spec();
        let wgsl = env_kernel(env)?;
        let device = &ctx.device;
        let limits = device.limits();
        let (groups, group_size) = match env.gpu_threads() {
            1 => ((n as u32).div_ceil(WORKGROUP), WORKGROUP),
            t => (n as u32, t),
        };
        let max_x = limits.max_compute_workgroups_per_dimension;
        let workgroups = if groups <= max_x { (groups, 1) } else { (max_x, groups.div_ceil(max_x)) };
        let uniform = Runtime {
            num_envs: n as u32,
            seed,
            max_steps: spec.max_episode_steps,
            policy: 0,
            row_threads: workgroups.0 * group_size,
            noise: 0.0,
            autoreset: AUTORESET_SAME_STEP,
            _pad: 0,
        };
        let f = 4u64;
        let n64 = n as u64;
        // `VecEnv::new` has checked that every buffer fits the adapter's binding limit.
        let state_bytes = n64 * std::mem::size_of::<E::State>() as u64;
        let runtime_buf = device.create_buffer_init(&wgpu::util::BufferInitDescriptor {
            label: Some("runtime"),
            contents: bytemuck::bytes_of(&uniform),
            usage: wgpu::BufferUsages::UNIFORM | wgpu::BufferUsages::COPY_DST,
        });
        let params_buf = device.create_buffer_init(&wgpu::util::BufferInitDescriptor {
            label: Some("params"),
            contents: bytemuck::bytes_of(&env.params()),
            usage: wgpu::BufferUsages::UNIFORM,
        });
        let states = storage(ctx, "states", state_bytes, wgpu::BufferUsages::empty());
        let reset_mask = storage(ctx, "reset_mask", n64 * f, wgpu::BufferUsages::empty());
        let actions = storage(ctx, "actions", n64 * spec.action_dim() as u64 * f, wgpu::BufferUsages::empty());
        let sizes = [
            n64 * spec.obs_dim() as u64 * f,
            n64 * spec.priv_dim() as u64 * f,
            n64 * f,
            n64 * f,
            n64 * spec.obs_dim() as u64 * f,
            n64 * spec.priv_dim() as u64 * f,
            n64 * std::mem::size_of::<EpisodeCounters>() as u64,
        ];
        // The buffers of GPU_ORDER but its last (`actions`, made above: the kernel's input too).
        let outputs: [wgpu::Buffer; 7] =
            std::array::from_fn(|k| storage(ctx, GPU_ORDER[k], sizes[k], wgpu::BufferUsages::empty()));
        let staging = device.create_buffer(&wgpu::BufferDescriptor {
            label: Some("staging"),
            // Buffers are padded (see `storage`), so the staging size comes from their real sizes.
            size: (outputs.iter().map(|b| b.size()).sum::<u64>() + actions.size()).max(states.size()),
            usage: wgpu::BufferUsages::MAP_READ | wgpu::BufferUsages::COPY_DST,
            mapped_at_creation: false,
        });

        let module = device.create_shader_module(wgpu::ShaderModuleDescriptor {
            label: Some(spec.name),
            source: wgpu::ShaderSource::Wgsl(wgsl.into()),
        });
        let entry = |binding: u32, ty: wgpu::BufferBindingType| wgpu::BindGroupLayoutEntry {
            binding,
            visibility: wgpu::ShaderStages::COMPUTE,
            ty: wgpu::BindingType::Buffer { ty, has_dynamic_offset: false, min_binding_size: None },
            count: None,
        };
        let rw = wgpu::BufferBindingType::Storage { read_only: false };
        let mut entries = vec![
            entry(0, wgpu::BufferBindingType::Uniform),
            entry(1, wgpu::BufferBindingType::Uniform),
            entry(2, rw),
            entry(3, rw),
        ];
        entries.extend((0..7).map(|k| entry(4 + k, rw)));
        entries.push(entry(11, wgpu::BufferBindingType::Storage { read_only: true }));
        let layout =
            device.create_bind_group_layout(&wgpu::BindGroupLayoutDescriptor { label: Some("env"), entries: &entries });
        let mut bufs: Vec<&wgpu::Buffer> = vec![&runtime_buf, &params_buf, &states, &actions];
        bufs.extend(outputs.iter());
        bufs.push(&reset_mask);
        let bind_entries: Vec<wgpu::BindGroupEntry> = bufs
            .iter()
            .enumerate()
            .map(|(k, b)| wgpu::BindGroupEntry { binding: k as u32, resource: b.as_entire_binding() })
            .collect();
        let bind_group = device.create_bind_group(&wgpu::BindGroupDescriptor {
            label: Some("env"),
            layout: &layout,
            entries: &bind_entries,
        });
        let pipeline_layout = device.create_pipeline_layout(&wgpu::PipelineLayoutDescriptor {
            label: Some("env"),
            bind_group_layouts: &[Some(&layout)],
            immediate_size: 0,
        });
        let pipe = |entry: &str| {
            device.create_compute_pipeline(&wgpu::ComputePipelineDescriptor {
                label: Some(entry),
                layout: Some(&pipeline_layout),
                module: &module,
                entry_point: Some(entry),
                compilation_options: Default::default(),
                cache: None,
            })
        };
        Ok(Self {
            ctx,
            n,
            uniform,
            runtime_buf,
            states,
            actions,
            step_pipe: pipe("step_main"),
            reset_pipe: pipe("reset_main"),
            observe_pipe: pipe("observe_main"),
            reset_masked_pipe: pipe("reset_masked_main"),
            outputs,
            staging,
            history: None,
            reset_mask,
            mask_words: vec![0; n],
            bind_group,
            workgroups,
            out: Outputs::new(spec, n),
            _env: std::marker::PhantomData,
        })
    }

    fn dispatch(&self, pipe: &wgpu::ComputePipeline, times: u32) {
        let mut enc = self.ctx.device.create_command_encoder(&Default::default());
        self.encode(&mut enc, pipe, times);
        self.ctx.queue.submit([enc.finish()]);
    }

    /// `times` dispatches of `pipe` over the batch, in one compute pass of `enc`.
    fn encode(&self, enc: &mut wgpu::CommandEncoder, pipe: &wgpu::ComputePipeline, times: u32) {
        let mut pass = enc.begin_compute_pass(&Default::default());
        pass.set_pipeline(pipe);
        pass.set_bind_group(0, &self.bind_group, &[]);
        for _ in 0..times {
            pass.dispatch_workgroups(self.workgroups.0, self.workgroups.1, 1);
        }
    }

    /// Changes the runtime uniform, uploading it only when it differs.
    fn set_uniform(&mut self, change: impl FnOnce(&mut Runtime)) {
        let mut u = self.uniform;
        change(&mut u);
        if bytemuck::bytes_of(&u) != bytemuck::bytes_of(&self.uniform) {
            self.uniform = u;
            self.ctx.queue.write_buffer(&self.runtime_buf, 0, bytemuck::bytes_of(&u));
        }
    }

    fn set_policy(&mut self, policy: u32, noise: f32) {
        self.set_uniform(|u| (u.policy, u.noise) = (policy, noise));
    }

    pub(crate) fn set_autoreset(&mut self, mode: Autoreset) {
        let code = match mode {
            Autoreset::SameStep => AUTORESET_SAME_STEP,
            Autoreset::NextStep => AUTORESET_NEXT_STEP,
        };
        self.set_uniform(|u| u.autoreset = code);
    }

    /// Starts a fresh episode in every masked env (see [`crate::VecEnv::reset_envs`]).
    pub(crate) fn reset_envs(&mut self, mask: &[bool]) {
        for (w, &m) in self.mask_words.iter_mut().zip(mask) {
            *w = m as u32;
        }
        self.ctx.queue.write_buffer(&self.reset_mask, 0, bytemuck::cast_slice(&self.mask_words));
        self.dispatch(&self.reset_masked_pipe, 1);
    }

    /// Restarts every env at episode 0 under `seed`.
    pub(crate) fn reset(&mut self, seed: u32) {
        self.set_uniform(|u| u.seed = seed);
        // Episode counters back to zero (episode 0 of every env), on the device.
        let mut enc = self.ctx.device.create_command_encoder(&Default::default());
        enc.clear_buffer(self.buffers().episodes, 0, None);
        self.ctx.queue.submit([enc.finish()]);
        self.dispatch(&self.reset_pipe, 1);
    }

    pub(crate) fn step_actions(&mut self, actions: &[f32]) {
        self.ctx.queue.write_buffer(&self.actions, 0, bytemuck::cast_slice(actions));
        self.step_device_actions();
    }

    /// One step with the actions already in the device buffer.
    pub(crate) fn step_device_actions(&mut self) {
        self.set_policy(POLICY_BUFFER, 0.0);
        self.dispatch(&self.step_pipe, 1);
        self.count_step();
    }

    /// Counts the process's batched steps on the device, for `WGRL_INJECT_DEVICE_LOSS`.
    fn count_step(&self) {
        if let Some(at) = crate::backend::injected_loss_step() {
            static STEPS: std::sync::atomic::AtomicU64 = std::sync::atomic::AtomicU64::new(0);
            if STEPS.fetch_add(1, std::sync::atomic::Ordering::Relaxed) + 1 == at {
                self.ctx.inject_loss();
            }
        }
    }

    pub(crate) fn buffers(&self) -> GpuBuffers<'_> {
        let [obs, priv_obs, reward, flags, final_obs, final_priv_obs, episodes] = &self.outputs;
        GpuBuffers {
            states: &self.states,
            actions: &self.actions,
            obs,
            priv_obs,
            reward,
            flags,
            final_obs,
            final_priv_obs,
            episodes,
        }
    }

    pub(crate) fn step_policy(&mut self, policy: Policy, steps: u32) -> Result<(), Error> {
        let (code, noise) = policy_code(policy);
        self.set_policy(code, noise);
        self.dispatch(&self.step_pipe, steps);
        Ok(())
    }

    /// `history.len()` steps under `policy`, each followed by a copy of its outputs (and
    /// actions) into the history buffer: one submit and one readback per as many steps as a
    /// buffer holds.
    pub(crate) fn step_policy_history(&mut self, policy: Policy, history: &mut [Outputs]) -> Result<(), Error> {
        let (code, noise) = policy_code(policy);
        self.set_policy(code, noise);
        let stride: u64 = self.output_sources().iter().map(|b| b.size()).sum();
        let fit = (self.ctx.device.limits().max_buffer_size / stride).max(1) as usize;
        for block in history.chunks_mut(fit) {
            self.step_block(block, stride)?;
        }
        Ok(())
    }

    fn step_block(&mut self, history: &mut [Outputs], stride: u64) -> Result<(), Error> {
        let bytes = stride * history.len() as u64;
        if self.history.as_ref().is_none_or(|h| h.size() < bytes) {
            self.history = Some(self.ctx.device.create_buffer(&wgpu::BufferDescriptor {
                label: Some("history"),
                size: bytes,
                usage: wgpu::BufferUsages::MAP_READ | wgpu::BufferUsages::COPY_DST,
                mapped_at_creation: false,
            }));
        }
        let hist = self.history.as_ref().expect("just made");
        let sources = self.output_sources();
        let mut enc = self.ctx.device.create_command_encoder(&Default::default());
        for j in 0..history.len() as u64 {
            self.encode(&mut enc, &self.step_pipe, 1);
            let mut offset = j * stride;
            for b in &sources {
                enc.copy_buffer_to_buffer(b, 0, hist, offset, b.size());
                offset += b.size();
            }
        }
        self.ctx.queue.submit([enc.finish()]);
        let template = &self.out;
        self.map_read(hist, bytes, |data| {
            for (j, out) in history.iter_mut().enumerate() {
                let mut parts = [&[][..]; 8];
                let mut offset = j as u64 * stride;
                for (part, b) in parts.iter_mut().zip(&sources) {
                    *part = &data[offset as usize..(offset + b.size()) as usize];
                    offset += b.size();
                }
                if out.obs.len() != template.obs.len() {
                    // A fresh (or another batch's) entry: shaped once, then refilled in place.
                    *out = template.clone();
                }
                out.fill_from(&parts);
            }
        })
    }

    /// Maps `buffer[..bytes]` once the submitted work is done and hands its bytes to `f`.
    fn map_read<R>(&self, buffer: &wgpu::Buffer, bytes: u64, f: impl FnOnce(&[u8]) -> R) -> Result<R, Error> {
        let slice = buffer.slice(..bytes);
        let (tx, rx) = std::sync::mpsc::channel();
        slice.map_async(wgpu::MapMode::Read, move |r| {
            let _ = tx.send(r);
        });
        self.sync()?;
        rx.recv().map_err(|e| Error::Gpu(e.to_string()))?.map_err(|e| Error::Gpu(e.to_string()))?;
        let data = slice.get_mapped_range().map_err(|e| Error::Gpu(format!("{e:?}")))?;
        let r = f(&data);
        drop(data);
        buffer.unmap();
        Ok(r)
    }

    pub(crate) fn sync(&self) -> Result<(), Error> {
        self.ctx.check()?;
        let polled = self.ctx.device.poll(wgpu::PollType::wait_indefinitely());
        self.ctx.check()?;
        polled.map(|_| ()).map_err(|e| Error::Gpu(e.to_string()))
    }

    /// The buffers of one step's outputs in the order of [`Outputs::fill_from`]: the outputs,
    /// then the actions.
    fn output_sources(&self) -> [&wgpu::Buffer; 8] {
        std::array::from_fn(|k| self.outputs.get(k).unwrap_or(&self.actions))
    }

    /// Copies `buffers` (at most 8) into the staging buffer back to back, maps it once and hands
    /// `f` each buffer's bytes.
    fn read_back<R>(&self, buffers: &[&wgpu::Buffer], f: impl FnOnce(&[&[u8]]) -> R) -> Result<R, Error> {
        assert!(buffers.len() <= 8, "read_back takes at most 8 buffers");
        let mut enc = self.ctx.device.create_command_encoder(&Default::default());
        let mut spans = [(0u64, 0u64); 8];
        let mut offset = 0;
        for (span, b) in spans.iter_mut().zip(buffers) {
            enc.copy_buffer_to_buffer(b, 0, &self.staging, offset, b.size());
            *span = (offset, b.size());
            offset += b.size();
        }
        self.ctx.queue.submit([enc.finish()]);
        self.map_read(&self.staging, offset, |data| {
            let parts: [&[u8]; 8] =
                std::array::from_fn(|k| &data[spans[k].0 as usize..(spans[k].0 + spans[k].1) as usize]);
            f(&parts[..buffers.len()])
        })
    }

    /// Reads the last step's outputs back into the runtime's own [`Outputs`] (no allocation).
    pub(crate) fn outputs(&mut self) -> Result<&Outputs, Error> {
        let mut out = std::mem::take(&mut self.out);
        let read = self.read_back(&self.output_sources(), |parts| {
            out.fill_from(parts.try_into().expect("eight parts"));
        });
        self.out = out;
        read?;
        Ok(&self.out)
    }

    pub(crate) fn get_state(&self) -> Result<Vec<E::State>, Error> {
        let mut v: Vec<E::State> = self.read_back(&[&self.states], |parts| bytemuck::pod_collect_to_vec(parts[0]))?;
        v.truncate(self.n);
        Ok(v)
    }

    pub(crate) fn set_state(&mut self, states: &[E::State]) {
        self.ctx.queue.write_buffer(&self.states, 0, bytemuck::cast_slice(states));
        self.dispatch(&self.observe_pipe, 1);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The smallest env the runtime accepts.
    const TINY: &str = "
fn action_bounds(k: u32) -> vec2<f32> { return vec2<f32>(-1.0, 1.0); }
fn env_reset(i: u32, episode: u32) -> State { return State(0.0); }
fn env_step(i: u32, s: ptr<function, State>) -> StepResult {
    (*s).x = (*s).x + action(i, 0u);
    return StepResult(0.0, false, false, false);
}
fn env_observe(i: u32, s: State) { obs[i] = s.x; priv_obs[i] = s.x; }
fn env_expert(s: State, noise: f32, r: ptr<function, Rng>) -> array<f32, ACT_DIM> { return array<f32, 1>(0.0); }
";

    #[test]
    fn generated_structs_have_rust_layouts() {
        crate::shader::check_layouts(&env_preamble(&Tiny::default()), &env_kernel(&Tiny::default()).unwrap()).unwrap();
    }

    /// Tiny's `State` and `Params` (the names every kernel uses).
    mod tiny {
        crate::wgsl_struct! {
            #[repr(C)]
            #[derive(Clone, Copy, Debug, Default, bytemuck::Pod, bytemuck::Zeroable)]
            pub struct State {
                pub x: f32,
            }
        }

        crate::wgsl_struct! {
            #[repr(C)]
            #[derive(Clone, Copy, Debug, Default, bytemuck::Pod, bytemuck::Zeroable)]
            pub struct Params {
                pub k: f32,
                pub _pad0: f32,
                pub _pad1: f32,
                pub _pad2: f32,
            }
        }
    }
    use tiny::{Params as TinyParams, State as TinyState};

    #[derive(Default)]
    struct Tiny {
        params: TinyParams,
    }

    const TINY_SPEC: crate::EnvSpec = crate::EnvSpec {
        name: "tiny",
        obs: &["x"],
        priv_obs: &["x"],
        actions: &[crate::ActionBound { name: "dx", low: -1.0, high: 1.0 }],
        control_hz: 1.0,
        max_episode_steps: 100,
        state: &[crate::StateField::f32("x")],
    };

    impl Env for Tiny {
        type State = TinyState;
        type Params = TinyParams;
        fn spec(&self) -> &'static crate::EnvSpec {
            &TINY_SPEC
        }
        fn params(&self) -> TinyParams {
            self.params
        }
        fn params_mut(&mut self) -> &mut TinyParams {
            &mut self.params
        }
        fn wgsl(&self) -> &'static str {
            TINY
        }
        fn reset(&self, _: &mut crate::rng::Draws) -> TinyState {
            TinyState::default()
        }
        fn observe(&self, s: &TinyState, obs: &mut [f32], priv_obs: &mut [f32]) {
            obs[0] = s.x;
            priv_obs[0] = s.x;
        }
        fn step_block(&self, _: crate::Block<'_>) {
            unreachable!("GPU only")
        }
        fn expert(&self, _: &TinyState, _: f32, _: &mut crate::rng::Draws, _: &mut [f32]) {}
        fn scene(&self, s: &TinyState, out: &mut Vec<crate::Primitive>) {
            out.push(crate::Primitive::sphere([s.x, 0.0, 0.0], 0.1, [1.0; 4]));
        }
        fn camera(&self, _: &TinyState, _: crate::scene::View) -> Option<crate::scene::Camera> {
            None
        }
    }

    /// Actions that reach the kernel from a device buffer (a learner's, not checked on the host)
    /// and are NaN/Inf are replaced by 0 and reported in that env's flags.
    #[test]
    fn device_nonfinite_actions_are_zeroed_and_flagged() {
        let Some(ctx) = crate::testing::gpu_or_skip("device non-finite actions") else { return };
        let mut rt = GpuRuntime::new(&Tiny::default(), ctx, 3, 0).unwrap();
        rt.reset(0);
        // Written straight into the device buffer, as a learner's actions would be.
        ctx.queue.write_buffer(rt.buffers().actions, 0, bytemuck::cast_slice(&[0.5f32, f32::NAN, f32::NEG_INFINITY]));
        rt.step_device_actions();
        let flags = rt.outputs().unwrap().flags.clone();
        let x: Vec<f32> = rt.get_state().unwrap().iter().map(|s| s.x).collect();
        assert_eq!(x, vec![0.5, 0.0, 0.0]);
        assert_eq!(
            flags.iter().map(|f| f & crate::FLAG_NONFINITE_ACTION != 0).collect::<Vec<_>>(),
            [false, true, true]
        );
    }
}
