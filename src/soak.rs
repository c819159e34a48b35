//! `wgrl soak`: every env run for a long time under random actions, actions pinned at the bounds
//! (bang-bang), zero actions and the scripted expert, with every step's observations, privileged
//! observations and rewards, and the state every `--check-every` steps, checked to be finite.
//! Nothing else is asserted here; a non-finite value is a physics bug, named with its env,
//! policy, step and field. Exits non-zero when any is found.

use anyhow::{bail, Result};
use std::time::Instant;
use wgrl_engine::testing::TestRng;
use wgrl_engine::{Backend, BackendKind, FieldKind, Outputs, Policy};

#[derive(clap::Args)]
pub struct Args {
    /// Env name, a comma list, or `all`.
    #[arg(long, default_value = "all")]
    env: String,
    /// cpu, gpu or auto (default: WGRL_BACKEND, else auto).
    #[arg(long)]
    backend: Option<String>,
    #[arg(long, default_value_t = 1024)]
    num_envs: usize,
    /// Env steps per env and policy (batched steps × envs).
    #[arg(long, default_value_t = 1_000_000)]
    steps: u64,
    /// Policies, comma separated: random, bang (each action at a bound, random sign), zero,
    /// expert.
    #[arg(long, default_value = "random,bang,zero,expert", value_delimiter = ',')]
    policy: Vec<String>,
    /// Batched steps between checks of the state.
    #[arg(long, default_value_t = 100)]
    check_every: u64,
    #[arg(long, default_value_t = 0)]
    seed: u32,
}

/// The first non-finite value in `out`, as (field, env).
fn nonfinite(out: &Outputs, od: usize, pd: usize) -> Option<(&'static str, usize)> {
    let find = |v: &[f32], w: usize| v.iter().position(|x| !x.is_finite()).map(|k| k / w.max(1));
    find(&out.obs, od)
        .map(|i| ("obs", i))
        .or_else(|| find(&out.priv_obs, pd).map(|i| ("priv_obs", i)))
        .or_else(|| find(&out.reward, 1).map(|i| ("reward", i)))
        .or_else(|| find(&out.final_obs, od).map(|i| ("final_obs", i)))
}

pub fn run(args: Args) -> Result<()> {
    let kind = BackendKind::resolve(args.backend.as_deref().map(str::parse).transpose()?)?;
    let backend = Backend::select(kind)?;
    if args.num_envs == 0 || args.check_every == 0 {
        bail!("--num-envs and --check-every must be at least 1");
    }
    let envs: Vec<&str> = if args.env == "all" { wgrl_envs::NAMES.to_vec() } else { args.env.split(',').collect() };
    println!(
        "{:<14} {:<7} {:>12} {:>10} {:>12} {:>10} {:>8}",
        "env", "policy", "env steps", "episodes", "max |obs|", "max |r|", "seconds"
    );
    let mut bad = Vec::new();
    for name in envs {
        for policy in &args.policy {
            let mut env = wgrl_envs::make(name, args.num_envs, args.seed, backend)?;
            let spec = env.spec();
            let (od, pd, ad, n) = (spec.obs_dim(), spec.priv_dim(), spec.action_dim(), args.num_envs);
            // Which state words are floats (the rest are counters and flags).
            let float_words: Vec<bool> =
                spec.state.iter().flat_map(|f| std::iter::repeat_n(matches!(f.kind, FieldKind::F32), f.len)).collect();
            let runtime = match policy.as_str() {
                "random" => Some(Policy::Random),
                "zero" => Some(Policy::Zero),
                "expert" => Some(Policy::Expert { noise: 0.1 }),
                "bang" => None,
                other => bail!("--policy {other}: expected random, bang, zero or expert"),
            };
            let mut rng = TestRng(0x50a4 ^ args.seed as u64);
            let mut actions = vec![0.0f32; n * ad];
            let batched = args.steps.div_ceil(n as u64);
            let (mut max_obs, mut max_r, mut episodes) = (0.0f32, 0.0f32, 0u64);
            let start = Instant::now();
            let mut failure = None;
            for t in 0..batched {
                match runtime {
                    Some(p) => env.step_policy(p, 1)?,
                    None => {
                        for (k, a) in actions.iter_mut().enumerate() {
                            let b = &spec.actions[k % ad];
                            *a = if rng.next_f32() < 0.5 { b.low } else { b.high };
                        }
                        env.step(&actions)?;
                    }
                }
                let out = env.outputs()?;
                if let Some((field, i)) = nonfinite(out, od, pd) {
                    failure = Some(format!("{name} {policy}: step {t}: non-finite {field} in env {i}"));
                    break;
                }
                max_obs = out.obs.iter().fold(max_obs, |m, x| m.max(x.abs()));
                max_r = out.reward.iter().fold(max_r, |m, x| m.max(x.abs()));
                episodes += out
                    .flags
                    .iter()
                    .filter(|&&f| f & (wgrl_engine::FLAG_TERMINATED | wgrl_engine::FLAG_TRUNCATED) != 0)
                    .count() as u64;
                if (t + 1) % args.check_every == 0 || t + 1 == batched {
                    let words = env.state_words()?;
                    let w = float_words.len();
                    if let Some(k) = words
                        .iter()
                        .enumerate()
                        .position(|(k, &x)| float_words[k % w] && !f32::from_bits(x).is_finite())
                    {
                        let field = spec
                            .state
                            .iter()
                            .scan(0, |at, f| {
                                *at += f.len;
                                Some((*at, f.name))
                            })
                            .find(|(end, _)| k % w < *end)
                            .map_or("?", |(_, name)| name);
                        failure = Some(format!("{name} {policy}: step {t}: non-finite state {field} in env {}", k / w));
                        break;
                    }
                }
            }
            println!(
                "{name:<14} {policy:<7} {:>12} {episodes:>10} {max_obs:>12.4e} {max_r:>10.4e} {:>8.1}",
                batched * n as u64,
                start.elapsed().as_secs_f64()
            );
            if let Some(f) = failure {
                eprintln!("error: {f}");
                bad.push(f);
            }
        }
    }
    if !bad.is_empty() {
        bail!("{} soak failures: {}", bad.len(), bad.join("; "));
    }
    Ok(())
}
