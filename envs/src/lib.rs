//! wgrl-envs: one module per environment, each paired with `shaders/envs/<name>.wgsl`, and the
//! registry that names them. Vector helpers every env uses are in [`vec3`]; the arm model the
//! manipulation envs share is in [`arm`].

pub mod arm;
pub mod belt;
pub mod drawer;
pub mod handover;
pub mod insert;
pub mod nav;
pub mod pendulum;
pub mod quadruped;
pub mod vec3;

pub use belt::Belt;
pub use drawer::Drawer;
pub use handover::Handover;
pub use insert::Insert;
pub use nav::Nav;
pub use pendulum::Pendulum;
pub use quadruped::Quadruped;

use wgrl_engine::{Backend, BatchEnv, Env, EnvSpec, Error, VecEnv};

/// Something to do with an env of any type, picked by name with [`visit`]: the one place that
/// maps names to env types, so an env is added by one line in [`registry!`] and every
/// registry-driven test (contract, layouts, no allocation) picks it up.
pub trait EnvVisitor {
    type Output;
    fn visit<E: Env + Clone>(self, env: E) -> Self::Output;
}

/// The registry: each env's name as the CLI takes it, and the value that builds it.
macro_rules! registry {
    ($($name:literal => $env:expr,)*) => {
        /// Names of every environment, as the CLI takes them.
        pub const NAMES: &[&str] = &[$($name),*];

        /// Runs `visitor` on the named env.
        pub fn visit<V: EnvVisitor>(name: &str, visitor: V) -> Result<V::Output, Error> {
            match name {
                $($name => Ok(visitor.visit($env)),)*
                _ => Err(unknown(name)),
            }
        }
    };
}

registry! {
    "pendulum" => Pendulum::default(),
    "nav" => Nav::default(),
    "insert-top" => Insert::top(),
    "insert-side" => Insert::side(),
    "drawer" => Drawer::default(),
    "handover" => Handover::default(),
    "belt" => Belt::default(),
    "quadruped" => Quadruped::default(),
    "quadruped-nav" => Quadruped::nav(),
}

fn unknown(name: &str) -> Error {
    Error::Invalid { field: "env".into(), reason: format!("unknown env '{name}' (known: {})", NAMES.join(", ")) }
}

/// The spec of the named env.
pub fn spec(name: &str) -> Result<&'static EnvSpec, Error> {
    struct Spec;
    impl EnvVisitor for Spec {
        type Output = &'static EnvSpec;
        fn visit<E: Env + Clone>(self, env: E) -> &'static EnvSpec {
            env.spec()
        }
    }
    visit(name, Spec)
}

/// The named env's composed WGSL kernel: its generated preamble, its source and the runtime,
/// validated by naga.
pub fn kernel(name: &str) -> Result<String, Error> {
    struct Kernel;
    impl EnvVisitor for Kernel {
        type Output = Result<String, Error>;
        fn visit<E: Env + Clone>(self, env: E) -> Result<String, Error> {
            wgrl_engine::env_kernel(&env)
        }
    }
    visit(name, Kernel)?
}

/// A batch of `num_envs` envs of the named kind, reset to episode 0 under `seed`.
pub fn make(name: &str, num_envs: usize, seed: u32, backend: Backend) -> Result<Box<dyn BatchEnv>, Error> {
    struct Make(usize, u32, Backend);
    impl EnvVisitor for Make {
        type Output = Result<Box<dyn BatchEnv>, Error>;
        fn visit<E: Env + Clone>(self, env: E) -> Self::Output {
            Ok(Box::new(VecEnv::new(env, self.0, self.1, self.2)?))
        }
    }
    visit(name, Make(num_envs, seed, backend))?
}
