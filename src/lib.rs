//! wgrl: batched robot-learning environments on wgpu compute shaders, with a native CPU backend.
//! This facade re-exports the engine and the environments, and holds what the CLI shares.
pub use wgrl_engine as engine;
pub use wgrl_envs as envs;

pub mod plot;
pub mod stats;

pub use wgrl_engine::write_atomic;
