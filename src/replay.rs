//! `wgrl replay`: steps envs from given states with given actions and writes every output, so a
//! user can compare this engine with another simulator step by step.
//!
//! Input: `{"state": {<field>: number or array, ...}, "actions": [[...], ...]}`, or a JSON array
//! of such objects (each runs in its own env of one batch; results keep the order). The state
//! fields are the env's (`theta` and `theta_dot` for pendulum; `wgrl replay --env E --fields`
//! lists them). Output per input: `{"obs": [[...] per step], "reward": [...], "terminated": [...],
//! "truncated": [...], "success": [...]}`. Where an episode ends, `obs` is its terminal
//! observation (the engine's `final_obs`); later steps belong to the next, freshly reset episode.

use anyhow::{anyhow, bail, Context, Result};
use serde_json::{json, Map, Value};
use wgrl_engine::{Backend, BackendKind, EnvSpec, FieldKind};

#[derive(clap::Args)]
pub struct Args {
    #[arg(long)]
    env: String,
    /// JSON file with the state(s) and actions.
    #[arg(long, required_unless_present = "fields")]
    input: Option<std::path::PathBuf>,
    /// cpu, gpu or auto (default: WGRL_BACKEND, else auto).
    #[arg(long)]
    backend: Option<String>,
    /// Write the output here instead of stdout.
    #[arg(long)]
    json: Option<std::path::PathBuf>,
    /// Seed of the episodes that start after an input's episode ends.
    #[arg(long, default_value_t = 0)]
    seed: u32,
    /// Print the env's state fields and exit.
    #[arg(long)]
    fields: bool,
}

struct Case {
    words: Vec<u32>,
    actions: Vec<Vec<f32>>,
}

pub fn run(args: Args) -> Result<()> {
    let kind = BackendKind::resolve(args.backend.as_deref().map(str::parse).transpose()?)?;
    let backend = Backend::select(kind)?;
    let spec = wgrl_envs::spec(&args.env)?;
    if args.fields {
        for f in spec.state {
            println!("{} {:?}{}", f.name, f.kind, if f.len > 1 { format!("[{}]", f.len) } else { String::new() });
        }
        return Ok(());
    }
    let path = args.input.as_ref().expect("clap requires --input");
    let text = std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
    let value: Value = serde_json::from_str(&text).with_context(|| format!("{} is not valid JSON", path.display()))?;
    let (items, single) = match value {
        Value::Array(v) => (v, false),
        v => (vec![v], true),
    };
    if items.is_empty() {
        bail!("{}: the input array is empty", path.display());
    }
    let cases = items
        .iter()
        .enumerate()
        .map(|(k, v)| parse_case(v, spec).with_context(|| format!("input {k}")))
        .collect::<Result<Vec<_>>>()?;
    let results = replay(&args.env, spec, &cases, args.seed, backend)?;
    let out = if single { results.into_iter().next().unwrap() } else { Value::Array(results) };
    let text = serde_json::to_string(&out)? + "\n";
    match &args.json {
        Some(p) => wgrl::write_atomic(p, text.as_bytes()).with_context(|| format!("writing {}", p.display()))?,
        None => print!("{text}"),
    }
    Ok(())
}

fn parse_case(v: &Value, spec: &EnvSpec) -> Result<Case> {
    let obj = v.as_object().ok_or_else(|| anyhow!("expected an object with \"state\" and \"actions\""))?;
    for key in obj.keys() {
        if key != "state" && key != "actions" {
            bail!("unknown key \"{key}\" (expected \"state\" and \"actions\")");
        }
    }
    let state = obj.get("state").and_then(Value::as_object).ok_or_else(|| anyhow!("missing object \"state\""))?;
    let words = state_words(state, spec)?;
    let actions = obj.get("actions").and_then(Value::as_array).ok_or_else(|| anyhow!("missing array \"actions\""))?;
    let ad = spec.action_dim();
    let actions = actions
        .iter()
        .enumerate()
        .map(|(t, a)| {
            let a = a.as_array().ok_or_else(|| anyhow!("actions[{t}] is not an array"))?;
            if a.len() != ad {
                bail!("actions[{t}] has {} values, {} takes {ad}", a.len(), spec.name);
            }
            a.iter()
                .map(|x| x.as_f64().map(|x| x as f32).ok_or_else(|| anyhow!("actions[{t}] holds a non-number")))
                .collect()
        })
        .collect::<Result<Vec<Vec<f32>>>>()?;
    Ok(Case { words, actions })
}

/// The state value's words from named JSON fields; every field is required (except padding).
fn state_words(state: &Map<String, Value>, spec: &EnvSpec) -> Result<Vec<u32>> {
    for key in state.keys() {
        if !spec.state.iter().any(|f| f.name == key) {
            let names: Vec<&str> = spec.state.iter().map(|f| f.name).filter(|n| !n.starts_with('_')).collect();
            bail!("unknown state field \"{key}\" for {} (fields: {})", spec.name, names.join(", "));
        }
    }
    let mut words = Vec::with_capacity(spec.state_words());
    for f in spec.state {
        let Some(v) = state.get(f.name) else {
            if f.name.starts_with('_') {
                words.extend(std::iter::repeat_n(0, f.len));
                continue;
            }
            bail!("state field \"{}\" is missing", f.name);
        };
        let values: Vec<&Value> = match (v, f.len) {
            (Value::Array(a), n) if a.len() == n && n > 1 => a.iter().collect(),
            (v, 1) if !v.is_array() => vec![v],
            _ => bail!(
                "state field \"{}\" must be {}",
                f.name,
                if f.len > 1 { format!("an array of {}", f.len) } else { "a number".into() }
            ),
        };
        for x in values {
            words.push(match f.kind {
                FieldKind::F32 => {
                    let v = x.as_f64().ok_or_else(|| anyhow!("state field \"{}\" holds a non-number", f.name))?;
                    (v as f32).to_bits()
                }
                FieldKind::U32 => x
                    .as_u64()
                    .and_then(|u| u32::try_from(u).ok())
                    .ok_or_else(|| anyhow!("state field \"{}\" must hold non-negative 32-bit integers", f.name))?,
            });
        }
    }
    Ok(words)
}

fn replay(name: &str, spec: &EnvSpec, cases: &[Case], seed: u32, backend: Backend) -> Result<Vec<Value>> {
    let n = cases.len();
    let (ad, od) = (spec.action_dim(), spec.obs_dim());
    let mut env = wgrl_envs::make(name, n, seed, backend)?;
    env.set_state_words(&cases.iter().flat_map(|c| c.words.iter().copied()).collect::<Vec<_>>())?;
    let steps = cases.iter().map(|c| c.actions.len()).max().unwrap_or(0);
    let mut results: Vec<[Vec<Value>; 5]> = vec![Default::default(); n];
    let mut actions = vec![0.0f32; n * ad];
    for t in 0..steps {
        for (i, c) in cases.iter().enumerate() {
            let a = c.actions.get(t).map(Vec::as_slice).unwrap_or(&[]);
            for k in 0..ad {
                actions[i * ad + k] = a.get(k).copied().unwrap_or(0.0);
            }
        }
        env.step(&actions).with_context(|| format!("step {t}"))?;
        let out = env.outputs()?;
        for (i, c) in cases.iter().enumerate() {
            if t >= c.actions.len() {
                continue;
            }
            let obs = if out.done(i) { &out.final_obs } else { &out.obs };
            let r = &mut results[i];
            r[0].push(json!(obs[i * od..(i + 1) * od]));
            r[1].push(json!(out.reward[i]));
            r[2].push(json!(out.terminated(i)));
            r[3].push(json!(out.truncated(i)));
            r[4].push(json!(out.success(i)));
        }
    }
    Ok(results
        .into_iter()
        .map(|[obs, reward, terminated, truncated, success]| {
            json!({"obs": obs, "reward": reward, "terminated": terminated, "truncated": truncated, "success": success})
        })
        .collect())
}
