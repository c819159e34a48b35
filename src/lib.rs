//! wgrl: batched robot-learning environments on wgpu compute shaders, with a native CPU backend.
//! This facade re-exports the engine and the environments, and holds what the CLI shares.
pub use wgrl_engine as engine;
pub use wgrl_envs as envs;

pub mod plot;
pub mod stats;

pub use wgrl_engine::write_atomic;

/// A short stable hash of `text` (8 hex digits of FNV-1a): sweep trial ids and the config
/// names `wgrl aggregate` gives a learner's variants.
pub fn short_hash(text: &str) -> String {
    let h = text.bytes().fold(0xcbf2_9ce4_8422_2325u64, |h, b| (h ^ b as u64).wrapping_mul(0x0100_0000_01b3));
    format!("{:08x}", h as u32)
}
