//! wgrl: batched robot-learning environments on wgpu compute shaders, with a native CPU backend.
//! This facade re-exports the engine and the environments, and holds what the CLI shares.
pub use wgrl_engine as engine;
pub use wgrl_envs as envs;

use std::io::Write;
use std::path::Path;

/// Writes a file atomically: to a temporary beside it, then renamed over it, so an interrupted
/// run never leaves a half-written file.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> std::io::Result<()> {
    let dir = path.parent().filter(|d| !d.as_os_str().is_empty()).unwrap_or(Path::new("."));
    let name =
        path.file_name().ok_or_else(|| std::io::Error::other(format!("{} is not a file path", path.display())))?;
    let tmp = dir.join(format!(".{}.tmp{}", name.to_string_lossy(), std::process::id()));
    let mut f = std::fs::File::create(&tmp)?;
    f.write_all(bytes)?;
    f.sync_all()?;
    std::fs::rename(&tmp, path)
}
