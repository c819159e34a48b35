//! wgrl-engine: the batched runtime every environment runs on.
//!
//! - [`backend`]: picks the CPU backend or a wgpu adapter (`--backend`, `WGRL_BACKEND`,
//!   `WGRL_ADAPTER`) and holds the one wgpu device of the process.
//! - [`env`]: the [`Env`] trait an environment implements (state as a plain value, a batched CPU
//!   step over structure-of-arrays blocks, a WGSL kernel).
//! - [`VecEnv`]: N environments stepping together on either backend, with same-step (or
//!   Gymnasium's next-step) autoreset, masked resets,
//!   `final_obs`, `terminated` vs `truncated`, and per-episode return, length and success.
//! - [`rng`]: the counter-based RNG, bit-identical on both backends.
//! - [`shader`]: WGSL composition (`#import`) and naga validation.
//! - [`layout`]: Rust structs and constants that declare their WGSL twins (a kernel's preamble).
//! - [`render`]: offscreen rendering of scenes, a batch of envs per submit into a tiled atlas.
//! - [`scene`]: scene descriptions (coloured primitives with poses) for rendering and logs.

pub mod backend;
mod cpu;
pub mod env;
mod error;
mod gpu;
pub mod layout;
pub mod lock;
pub mod math;
pub mod outputs;
mod pool;
pub mod render;
pub mod rng;
pub mod scene;
pub mod shader;
pub mod spec;
pub mod testing;
mod vec_env;

pub use backend::{Backend, BackendKind, GpuContext};
pub use env::{
    step_lanes, Block, Env, StepResult, FLAG_NONFINITE_ACTION, FLAG_SUCCESS, FLAG_TERMINATED, FLAG_TRUNCATED, LANES,
};
pub use error::Error;
pub use gpu::{env_kernel, env_preamble, GpuBuffers};
pub use layout::{Preamble, WgslStruct, WgslType};
pub use lock::WriteLock;
pub use outputs::{Autoreset, EpisodeCounters, Outputs, Policy};
pub use scene::{Camera, Primitive, Shape, View};
pub use spec::{ActionBound, EnvSpec, FieldKind, StateField};
pub use vec_env::{BatchEnv, VecEnv, Views};

/// Threads the process computes on: `WGRL_THREADS` (a sweep sets it from Slurm's
/// `SLURM_CPUS_PER_TASK`), else one per available core.
pub fn threads() -> usize {
    pool::Pool::global().threads()
}

/// Writes a file atomically: to a temporary beside it, then renamed over it, so an interrupted
/// run never leaves a half-written file.
pub fn write_atomic(path: &std::path::Path, bytes: &[u8]) -> std::io::Result<()> {
    use std::io::Write;
    use std::path::Path;
    let dir = path.parent().filter(|d| !d.as_os_str().is_empty()).unwrap_or(Path::new("."));
    let name =
        path.file_name().ok_or_else(|| std::io::Error::other(format!("{} is not a file path", path.display())))?;
    let tmp = dir.join(format!(".{}.tmp{}", name.to_string_lossy(), std::process::id()));
    let written = std::fs::File::create(&tmp).and_then(|mut f| {
        f.write_all(bytes)?;
        f.sync_all()
    });
    let done = written.and_then(|()| std::fs::rename(&tmp, path));
    if done.is_err() {
        // A full disk must not leave the temporary behind as well.
        let _ = std::fs::remove_file(&tmp);
    }
    done
}
