use thiserror::Error;

/// Everything the engine can refuse, each naming what was wrong.
#[derive(Debug, Error)]
pub enum Error {
    #[error("action batch has {got} values, expected {expected} ({num_envs} envs x {action_dim} action dims)")]
    ActionLength { got: usize, expected: usize, num_envs: usize, action_dim: usize },
    #[error("non-finite action {value} at env {env}, action index {index} ({name}): nothing was stepped")]
    NonFiniteAction { env: usize, index: usize, name: &'static str, value: f32 },
    #[error("state batch has {got} states, expected {expected}")]
    StateLength { got: usize, expected: usize },
    #[error("invalid {field}: {reason}")]
    Invalid { field: String, reason: String },
    #[error("no GPU adapter: {0}")]
    NoAdapter(String),
    #[error("GPU error: {0}")]
    Gpu(String),
    #[error("GPU device lost ({0}): its buffers are gone; a run continues from its last checkpoint with --resume")]
    DeviceLost(String),
    #[error("shader {name}: {message}")]
    Shader { name: String, message: String },
    #[error("unknown backend '{0}' (expected cpu, gpu or auto)")]
    UnknownBackend(String),
    #[error("{what} is being written by another process ({holder}; lock {lock}): wait for it, or remove the lock if that process is gone")]
    Busy { what: String, holder: String, lock: String },
}
