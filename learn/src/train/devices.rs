//! The learner's devices: burn's CPU backend (flex) beside the CPU simulation, burn's wgpu
//! backend on the engine's own device beside the GPU simulation.

use crate::agent::{flush_denormals, LearnError};
use burn::tensor::Device;
use wgrl_engine::Backend;

/// The learner's devices: the autodiff one for training, the plain one for everything else.
#[derive(Clone, Debug)]
pub struct Devices {
    pub train: Device,
    pub plain: Device,
}

impl Devices {
    /// burn's CPU backend (flex) beside the CPU simulation; burn's wgpu backend on the engine's
    /// own device beside the GPU simulation.
    pub fn for_backend(backend: Backend, seed: u64) -> Result<Self, LearnError> {
        let plain = match backend {
            Backend::Cpu => {
                single_threaded_flex();
                Device::flex()
            }
            Backend::Gpu(ctx) => crate::link::burn_device(ctx)?,
        };
        plain.seed(seed);
        Ok(Self { train: plain.clone().autodiff(), plain })
    }
}

/// burn's CPU backend splits kernels over rayon's global pool. For the learners' sizes (batch
/// 256, 2x256 layers) the hand-offs cost more than the second core gives: one thread measured
/// 8.0 s against 11.0 s for 1000 SAC updates on the 2-core build machine, so one thread unless
/// `RAYON_NUM_THREADS` says otherwise; the learners use the second core for whole halves of an
/// update instead ([`crate::agent::side_by_side`]). Every learner thread flushes denormals.
fn single_threaded_flex() {
    static ONCE: std::sync::Once = std::sync::Once::new();
    ONCE.call_once(|| {
        flush_denormals();
        let mut pool = rayon::ThreadPoolBuilder::new().start_handler(|_| flush_denormals());
        if std::env::var_os("RAYON_NUM_THREADS").is_none() {
            pool = pool.num_threads(1);
        }
        // Fails only if the pool already exists, which then keeps its settings.
        let _ = pool.build_global();
    });
}
