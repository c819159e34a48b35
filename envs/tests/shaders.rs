//! Every WGSL file parses and validates with naga (no adapter needed), every registered env's
//! kernel composes, and every struct its preamble generates from Rust is laid out by naga
//! exactly as Rust lays it out (sizes and field offsets).

use wgrl_engine::layout::WgslStruct;
use wgrl_engine::{env_preamble, shader, Env, EnvSpec};
use wgrl_envs::{EnvVisitor, NAMES};

const SHADERS: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/../shaders");

#[test]
fn every_wgsl_file_validates_or_belongs_to_an_env() {
    let kernels: Vec<String> = NAMES.iter().map(|n| wgrl_envs::kernel(n).unwrap_or_else(|e| panic!("{e}"))).collect();
    let mut seen = 0;
    for dir in ["common", "envs", "render"] {
        for entry in std::fs::read_dir(format!("{SHADERS}/{dir}")).unwrap() {
            let path = entry.unwrap().path();
            let name = path.file_stem().unwrap().to_str().unwrap().to_string();
            let src = std::fs::read_to_string(&path).unwrap();
            match (dir, name.as_str()) {
                // Standalone modules validate on their own.
                ("common", "rng" | "math" | "geometry") | ("render", _) => {
                    let wgsl = shader::compose(&name, &src).unwrap();
                    shader::validate(&name, &wgsl).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
                    seen += 1;
                }
                // The runtime, the arm model and env sources need their preamble: they are
                // validated inside the kernels that use them.
                _ => {
                    let body: String = src.lines().filter(|l| !l.starts_with("#import")).collect::<Vec<_>>().join("\n");
                    assert!(
                        kernels.iter().any(|k| k.contains(&body)),
                        "shaders/{dir}/{name}.wgsl belongs to no env kernel"
                    );
                }
            }
        }
    }
    assert!(seen >= 4, "found only {seen} standalone shaders under {SHADERS}");
}

/// Checks every registered env's generated layouts against naga's, and its spec against its
/// state value.
struct Layouts;

impl EnvVisitor for Layouts {
    type Output = ();
    fn visit<E: Env + Clone>(self, env: E) {
        let spec: &EnvSpec = env.spec();
        let preamble = env_preamble(&env);
        let kernel = wgrl_engine::env_kernel(&env).unwrap();
        shader::check_layouts(&preamble, &kernel).unwrap_or_else(|e| panic!("{}: {e}", spec.name));
        let names: Vec<&str> = preamble.structs().iter().map(|s| s.name).collect();
        for want in ["Runtime", "EpisodeCounters", "State", "Params"] {
            assert!(names.contains(&want), "{}: the preamble declares no {want} ({names:?})", spec.name);
        }
        for (constant, value) in
            [("OBS_DIM", spec.obs_dim()), ("PRIV_DIM", spec.priv_dim()), ("ACT_DIM", spec.action_dim())]
        {
            assert!(kernel.contains(&format!("const {constant}: u32 = {value}u;")), "{}: {constant}", spec.name);
        }
        // The spec's state fields name the state value's words in order: as many words, and the
        // same top-level fields (a nested struct's words are named `field.member`).
        let state = E::State::rust_layout();
        assert_eq!(spec.state_words() * 4, state.size, "{}: spec.state words vs State's size", spec.name);
        let mut named: Vec<&str> = spec.state.iter().map(|f| f.name.split('.').next().unwrap()).collect();
        named.dedup();
        let fields: Vec<&str> = state.fields.iter().map(|(f, _)| *f).collect();
        assert_eq!(named, fields, "{}: spec.state names vs State's fields", spec.name);
    }
}

#[test]
fn every_env_kernel_has_its_rust_layouts() {
    for name in NAMES {
        wgrl_envs::visit(name, Layouts).unwrap();
    }
}

#[test]
fn registry_names_and_specs_agree() {
    for name in NAMES {
        assert_eq!(wgrl_envs::spec(name).unwrap().name, *name);
    }
    let e = wgrl_envs::spec("nope").unwrap_err().to_string();
    assert!(e.contains("unknown env 'nope'") && e.contains("pendulum"), "{e}");
}
