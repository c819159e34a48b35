//! wgrl-envs: one module per environment, each paired with `shaders/envs/<name>.wgsl`.

pub mod arm;
pub mod belt;
pub mod drawer;
pub mod handover;
pub mod insert;
pub mod nav;
pub mod pendulum;
pub mod quadruped;

pub use belt::Belt;
pub use drawer::Drawer;
pub use handover::Handover;
pub use insert::Insert;
pub use nav::Nav;
pub use pendulum::Pendulum;
pub use quadruped::Quadruped;

use wgrl_engine::{Backend, BatchEnv, EnvSpec, Error, VecEnv};

/// Names of every environment, as the CLI takes them.
pub const NAMES: &[&str] =
    &["pendulum", "nav", "insert-top", "insert-side", "drawer", "handover", "belt", "quadruped", "quadruped-nav"];

/// The spec of the named env.
pub fn spec(name: &str) -> Result<&'static EnvSpec, Error> {
    match name {
        "pendulum" => Ok(&pendulum::SPEC),
        "nav" => Ok(&nav::SPEC),
        "insert-top" => Ok(&insert::SPEC_TOP),
        "insert-side" => Ok(&insert::SPEC_SIDE),
        "drawer" => Ok(&drawer::SPEC),
        "handover" => Ok(&handover::SPEC),
        "belt" => Ok(&belt::SPEC),
        "quadruped" => Ok(&quadruped::SPEC),
        "quadruped-nav" => Ok(&quadruped::SPEC_NAV),
        _ => Err(unknown(name)),
    }
}

fn unknown(name: &str) -> Error {
    Error::Invalid { field: "env".into(), reason: format!("unknown env '{name}' (known: {})", NAMES.join(", ")) }
}

/// The WGSL source of the named env's kernel (before composition).
pub fn wgsl(name: &str) -> Result<&'static str, Error> {
    use wgrl_engine::Env;
    Ok(match name {
        "pendulum" => Pendulum::default().wgsl(),
        "nav" => Nav::default().wgsl(),
        "insert-top" => Insert::top().wgsl(),
        "insert-side" => Insert::side().wgsl(),
        "drawer" => Drawer::default().wgsl(),
        "handover" => Handover::default().wgsl(),
        "belt" => Belt::default().wgsl(),
        "quadruped" => Quadruped::default().wgsl(),
        "quadruped-nav" => Quadruped::nav().wgsl(),
        _ => return Err(unknown(name)),
    })
}

/// A batch of `num_envs` envs of the named kind, reset to episode 0 under `seed`.
pub fn make(name: &str, num_envs: usize, seed: u32, backend: Backend) -> Result<Box<dyn BatchEnv>, Error> {
    Ok(match name {
        "pendulum" => Box::new(VecEnv::new(Pendulum::default(), num_envs, seed, backend)?),
        "nav" => Box::new(VecEnv::new(Nav::default(), num_envs, seed, backend)?),
        "insert-top" => Box::new(VecEnv::new(Insert::top(), num_envs, seed, backend)?),
        "insert-side" => Box::new(VecEnv::new(Insert::side(), num_envs, seed, backend)?),
        "drawer" => Box::new(VecEnv::new(Drawer::default(), num_envs, seed, backend)?),
        "handover" => Box::new(VecEnv::new(Handover::default(), num_envs, seed, backend)?),
        "belt" => Box::new(VecEnv::new(Belt::default(), num_envs, seed, backend)?),
        "quadruped" => Box::new(VecEnv::new(Quadruped::default(), num_envs, seed, backend)?),
        "quadruped-nav" => Box::new(VecEnv::new(Quadruped::nav(), num_envs, seed, backend)?),
        _ => return Err(unknown(name)),
    })
}
