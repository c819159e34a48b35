//! WGSL composition and validation. A shader names the shared modules it uses with lines
//! `#import common/rng`; they are spliced in once each, in order, at load time, and the composed
//! source is validated with naga before any pipeline is built (and in tests, with no adapter).

use crate::Error;

/// The shared WGSL modules under `shaders/common/`, by import path.
pub const COMMON: &[(&str, &str)] = &[
    ("common/rng", include_str!("../../shaders/common/rng.wgsl")),
    ("common/math", include_str!("../../shaders/common/math.wgsl")),
    ("common/geometry", include_str!("../../shaders/common/geometry.wgsl")),
    ("common/arm", include_str!("../../shaders/common/arm.wgsl")),
    ("common/batch", include_str!("../../shaders/common/batch.wgsl")),
    ("common/runtime", include_str!("../../shaders/common/runtime.wgsl")),
    ("common/runtime_group", include_str!("../../shaders/common/runtime_group.wgsl")),
];

fn module(path: &str) -> Option<&'static str> {
    COMMON.iter().find(|(p, _)| *p == path).map(|(_, s)| *s)
}

/// Splices the `#import`s of `source` (recursively, each module once) ahead of its own lines.
pub fn compose(name: &str, source: &str) -> Result<String, Error> {
    let mut done = Vec::new();
    let mut out = String::new();
    splice(name, source, &mut done, &mut out)?;
    Ok(out)
}

/// An env kernel: the preamble generated from Rust (widths, structs, constants), the env's
/// source, and the runtime's entry points: `common/runtime` (one invocation per env) or, with
/// `grouped`, `common/runtime_group` (one workgroup per env).
pub fn compose_env(name: &str, preamble: &str, env_source: &str, grouped: bool) -> Result<String, Error> {
    let runtime = if grouped { "common/runtime_group" } else { "common/runtime" };
    // The default of `Env::reset_from`: the next episode starts afresh.
    let reset_from = if grouped || env_source.contains("fn env_reset_from(") {
        ""
    } else {
        "fn env_reset_from(i: u32, episode: u32, last: State) -> State {\n    return env_reset(i, episode);\n}\n"
    };
    compose(
        name,
        &format!("// generated from Rust\n{preamble}// {name}'s source\n{env_source}\n{reset_from}#import {runtime}\n"),
    )
}

fn splice(name: &str, source: &str, done: &mut Vec<String>, out: &mut String) -> Result<(), Error> {
    let mut body = String::new();
    for (n, line) in source.lines().enumerate() {
        match line.trim().strip_prefix("#import") {
            Some(path) => {
                let path = path.trim();
                if done.iter().any(|d| d == path) {
                    continue;
                }
                let src = module(path).ok_or_else(|| Error::Shader {
                    name: name.to_string(),
                    message: format!("line {}: unknown import '{path}'", n + 1),
                })?;
                done.push(path.to_string());
                splice(path, src, done, out)?;
            }
            None => {
                body.push_str(line);
                body.push('\n');
            }
        }
    }
    out.push_str(&format!("// ---- {name}\n"));
    out.push_str(&body);
    Ok(())
}

/// Parses and validates composed WGSL with naga; errors carry naga's annotated message.
pub fn validate(name: &str, wgsl: &str) -> Result<naga::Module, Error> {
    let module = naga::front::wgsl::parse_str(wgsl)
        .map_err(|e| Error::Shader { name: name.into(), message: e.emit_to_string(wgsl) })?;
    naga::valid::Validator::new(naga::valid::ValidationFlags::all(), naga::valid::Capabilities::default())
        .validate(&module)
        .map_err(|e| Error::Shader { name: name.into(), message: e.emit_to_string(wgsl) })?;
    Ok(module)
}

/// Size and member offsets (in bytes) of a WGSL struct, from naga's own layout.
pub fn struct_layout(module: &naga::Module, name: &str) -> Option<(u32, Vec<(String, u32)>)> {
    module.types.iter().find_map(|(_, ty)| match &ty.inner {
        naga::TypeInner::Struct { members, span } if ty.name.as_deref() == Some(name) => {
            Some((*span, members.iter().map(|m| (m.name.clone().unwrap_or_default(), m.offset)).collect()))
        }
        _ => None,
    })
}

/// Checks that naga lays out every struct of `preamble` in the composed `wgsl` as Rust does.
/// An error names the struct and what differs.
pub fn check_layouts(preamble: &crate::layout::Preamble, wgsl: &str) -> Result<(), String> {
    let module = validate("layout check", wgsl).map_err(|e| e.to_string())?;
    for rust in preamble.structs() {
        let (size, members) = struct_layout(&module, rust.name).ok_or(format!("no WGSL struct {}", rust.name))?;
        let wgsl: Vec<(String, usize)> = members.into_iter().map(|(m, o)| (m, o as usize)).collect();
        let want: Vec<(String, usize)> = rust.fields.iter().map(|(f, o)| (f.to_string(), *o)).collect();
        if size as usize != rust.size || wgsl != want {
            return Err(format!(
                "{}: WGSL size {size}, members {wgsl:?}; Rust size {}, fields {want:?}",
                rust.name, rust.size
            ));
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_common_module_validates_on_its_own() {
        // The runtimes and the arm model use constants and structs generated from Rust: they
        // are validated inside every env kernel (wgrl-envs' shader tests).
        let generic = |p: &str| p.starts_with("common/runtime") || matches!(p, "common/batch" | "common/arm");
        for (path, src) in COMMON.iter().filter(|(p, _)| !generic(p)) {
            let wgsl = compose(path, src).unwrap();
            validate(path, &wgsl).unwrap();
        }
    }

    #[test]
    fn unknown_import_is_an_error_naming_it() {
        let e = compose("x", "#import common/nope\n").unwrap_err().to_string();
        assert!(e.contains("common/nope") && e.contains("line 1"), "{e}");
    }

    #[test]
    fn imports_are_spliced_once() {
        let s = compose("x", "#import common/math\n#import common/math\nfn f() {}\n").unwrap();
        assert_eq!(s.matches("// ---- common/math").count(), 1);
    }
}
