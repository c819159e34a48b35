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

        /// Runs `visitor` on the named env, its parameter overrides applied (see [`parse_name`]).
        pub fn visit<V: EnvVisitor>(name: &str, visitor: V) -> Result<V::Output, Error> {
            let base = parse_name(name)?.0;
            match base {
                $($name => Ok(visitor.visit(configure($env, name)?)),)*
                _ => Err(unknown(base)),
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

/// Parameter overrides of an env name, in the order given: (name, value as written).
pub type Overrides<'a> = Vec<(&'a str, &'a str)>;

/// An env name and its parameter overrides: `nav`, or `nav:site_seed=7,deploy=1` (any numeric
/// field of the env's `Params`, or a text parameter such as nav's `plan=FILE`; docs/envs.md).
/// The name is what runs and datasets record, so a dataset's env is rebuilt with the
/// parameters that made it.
pub fn parse_name(name: &str) -> Result<(&str, Overrides<'_>), Error> {
    let Some((base, list)) = name.split_once(':') else { return Ok((name, Vec::new())) };
    let bad = |reason: String| Error::Invalid { field: format!("env '{name}'"), reason };
    let mut overrides: Overrides = Vec::new();
    for item in list.split(',') {
        let (key, value) =
            item.split_once('=').ok_or_else(|| bad(format!("'{item}' is not key=value (nav:site_seed=7,deploy=1)")))?;
        if overrides.iter().any(|(k, _)| *k == key.trim()) {
            return Err(bad(format!("{key} is given twice")));
        }
        overrides.push((key.trim(), value.trim()));
    }
    Ok((base, overrides))
}

/// The env names of a comma-separated list (`pendulum,nav:site_seed=7,deploy=1`): a piece
/// that holds `=` but no `:` continues the name before it. `all` is every env.
pub fn split_names(list: &str) -> Vec<String> {
    if list == "all" {
        return NAMES.iter().map(|n| n.to_string()).collect();
    }
    let mut names: Vec<String> = Vec::new();
    for piece in list.split(',') {
        match names.last_mut() {
            Some(last) if piece.contains('=') && !piece.contains(':') => {
                last.push(',');
                last.push_str(piece);
            }
            _ => names.push(piece.to_string()),
        }
    }
    names
}

/// The name that [`make`] records for `name`: the base name and, sorted, the parameters that
/// differ from its defaults (text parameters as given), so two spellings of one env name it
/// the same.
pub fn canonical_name(name: &str) -> Result<String, Error> {
    struct Params;
    impl EnvVisitor for Params {
        type Output = Vec<(&'static str, f64)>;
        fn visit<E: Env + Clone>(self, env: E) -> Self::Output {
            use wgrl_engine::layout::WgslStruct;
            env.params().scalars()
        }
    }
    let (base, overrides) = parse_name(name)?;
    let defaults = visit(base, Params)?;
    let mut changed: std::collections::BTreeMap<&str, String> = visit(name, Params)?
        .into_iter()
        .filter(|field| !defaults.contains(field))
        // An f32 field by its shortest digits; a u32 one beyond f32's precision exactly.
        .map(|(k, v)| (k, if (v as f32) as f64 == v { (v as f32).to_string() } else { v.to_string() }))
        .collect();
    for (key, value) in overrides {
        if value.parse::<f64>().is_err() {
            changed.insert(key, value.to_string());
        }
    }
    if changed.is_empty() {
        return Ok(base.to_string());
    }
    let list: Vec<String> = changed.iter().map(|(k, v)| format!("{k}={v}")).collect();
    Ok(format!("{base}:{}", list.join(",")))
}

/// `env` with the parameter overrides of `name` (its registry name, [`parse_name`]) set and
/// checked ([`Env::check_params`]): how the registry builds an env, and how a dataset's env
/// name gives back the parameters its data was made under. A value that is no number is a
/// text parameter ([`Env::set_text_param`]). Errors name `name`.
pub fn configure<E: Env>(mut env: E, name: &str) -> Result<E, Error> {
    use wgrl_engine::layout::WgslStruct;
    let (base, overrides) = parse_name(name)?;
    let bad = |reason: String| Error::Invalid { field: format!("env '{name}'"), reason };
    if base != env.spec().name {
        return Err(bad(format!("names {base}, not {}", env.spec().name)));
    }
    for (key, value) in overrides {
        match value.parse::<f64>() {
            Ok(number) => env.params_mut().set_scalar(key, number),
            Err(_) => env.set_text_param(key, value),
        }
        .map_err(bad)?;
    }
    env.check_params().map_err(bad)?;
    Ok(env)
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
    struct Make(usize, u32, Backend, String);
    impl EnvVisitor for Make {
        type Output = Result<Box<dyn BatchEnv>, Error>;
        fn visit<E: Env + Clone>(self, env: E) -> Self::Output {
            Ok(Box::new(VecEnv::new(env, self.0, self.1, self.2)?.named(self.3)))
        }
    }
    visit(name, Make(num_envs, seed, backend, canonical_name(name)?))?
}
