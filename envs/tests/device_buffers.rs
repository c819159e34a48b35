//! The GPU backend's buffers serve device-to-device copies: what a learner copies out of them is
//! what `outputs()` reads back, and actions copied into them on the device step the envs exactly
//! as host actions do.

use wgrl_engine::testing::read_f32;
use wgrl_engine::{Backend, BatchEnv, GpuContext, Policy, VecEnv};
use wgrl_envs::Nav;

/// A learner-side buffer, filled from or read into the host for the test's checks only.
fn user_buffer(ctx: &GpuContext, bytes: u64) -> wgpu::Buffer {
    ctx.device.create_buffer(&wgpu::BufferDescriptor {
        label: Some("learner"),
        size: bytes,
        usage: wgpu::BufferUsages::STORAGE | wgpu::BufferUsages::COPY_SRC | wgpu::BufferUsages::COPY_DST,
        mapped_at_creation: false,
    })
}

#[test]
fn device_copies_match_host_readback_and_host_actions() {
    let Some(Backend::Gpu(ctx)) = wgrl_engine::testing::gpu("device buffers") else { return };
    let n = 300;
    let (od, ad) = (22u64, 2u64);
    let mut host = VecEnv::new(Nav::default(), n, 4, Backend::Gpu(ctx)).unwrap();
    let mut device = VecEnv::new(Nav::default(), n, 4, Backend::Gpu(ctx)).unwrap();
    host.step_policy(Policy::Random, 3).unwrap();
    device.step_policy(Policy::Random, 3).unwrap();

    // Observations out, device to device.
    let obs_bytes = n as u64 * od * 4;
    let learner_obs = user_buffer(ctx, obs_bytes);
    let mut enc = ctx.device.create_command_encoder(&Default::default());
    enc.copy_buffer_to_buffer(device.gpu_buffers().unwrap().obs, 0, &learner_obs, 0, obs_bytes);
    ctx.queue.submit([enc.finish()]);
    assert_eq!(read_f32(ctx, &learner_obs, obs_bytes), device.outputs().unwrap().obs);

    // Actions in, device to device.
    let actions: Vec<f32> = (0..n * 2).map(|k| if k % 2 == 0 { 0.8 } else { (k as f32 * 0.37).sin() }).collect();
    let learner_actions = user_buffer(ctx, n as u64 * ad * 4);
    ctx.queue.write_buffer(&learner_actions, 0, bytemuck::cast_slice(&actions));
    let mut enc = ctx.device.create_command_encoder(&Default::default());
    enc.copy_buffer_to_buffer(&learner_actions, 0, device.gpu_buffers().unwrap().actions, 0, n as u64 * ad * 4);
    ctx.queue.submit([enc.finish()]);
    device.step_device_actions().unwrap();
    host.step(&actions).unwrap();
    let (h, d) = (host.outputs().unwrap().clone(), device.outputs().unwrap().clone());
    assert_eq!(h.obs, d.obs);
    assert_eq!(h.reward, d.reward);
    assert_eq!(h.flags, d.flags);
    assert_eq!(host.state_words().unwrap(), device.state_words().unwrap());
}

#[test]
fn the_cpu_backend_has_no_device_buffers() {
    let mut v = VecEnv::new(Nav::default(), 4, 0, Backend::Cpu).unwrap();
    assert!(v.gpu_buffers().is_none());
    let e = v.step_device_actions().unwrap_err().to_string();
    assert!(e.contains("gpu backend only"), "{e}");
}
