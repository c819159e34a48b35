//! `wgrl soak`: every env run for a long time under random actions, actions pinned at the bounds
//! (bang-bang), zero actions and the scripted expert, with every step's observations, privileged
//! observations and rewards, and the state every `--check-every` steps, checked to be finite;
//! every `--check-every` steps each env's state is also held to the env's invariant
//! (`Env::invariant`: workspace, speed, joint and length limits). A non-finite value or a broken
//! invariant is a physics bug, named with its env, policy, step and field. Exits non-zero when
//! any is found.

use anyhow::{bail, Result};
use std::time::Instant;
use wgrl_engine::{rng, Backend, BackendKind, FieldKind, Outputs, Policy};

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
    let envs = wgrl_envs::split_names(&args.env);
    println!(
        "{:<14} {:<7} {:>12} {:>10} {:>12} {:>10} {:>8}",
        "env", "policy", "env steps", "episodes", "max |obs|", "max |r|", "seconds"
    );
    let mut bad = Vec::new();
    for name in &envs {
        for policy in &args.policy {
            let mut env = wgrl_envs::make(name, args.num_envs, args.seed, backend)?;
            let spec = env.spec();
            let (od, pd, ad, n) = (spec.obs_dim(), spec.priv_dim(), spec.action_dim(), args.num_envs);
            // Each state word's field, and whether it is a float (the rest are counters and flags).
            let words_of: Vec<(&str, bool)> = spec
                .state
                .iter()
                .flat_map(|f| std::iter::repeat_n((f.name, matches!(f.kind, FieldKind::F32)), f.len))
                .collect();
            let runtime = match policy.as_str() {
                "random" => Some(Policy::Random),
                "zero" => Some(Policy::Zero),
                "expert" => Some(Policy::Expert { noise: 0.1 }),
                "bang" => None,
                other => bail!("--policy {other}: expected random, bang, zero or expert"),
            };
            let mut actions = vec![0.0f32; n * ad];
            let batched = args.steps.div_ceil(n as u64);
            let (mut max_obs, mut max_r, mut episodes) = (0.0f32, 0.0f32, 0u64);
            let start = Instant::now();
            let mut failure = None;
            for t in 0..batched {
                match runtime {
                    Some(p) => env.step_policy(p, 1)?,
                    None => {
                        // A bound per action entry, picked by the counter RNG (reproducible).
                        for (k, a) in actions.iter_mut().enumerate() {
                            let b = &spec.actions[k % ad];
                            let bits =
                                rng::hash(args.seed, rng::STREAM_POLICY, (k / ad) as u32, t as u32, (k % ad) as u32);
                            *a = if bits & 1 == 0 { b.low } else { b.high };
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
                episodes += (0..n).filter(|&i| out.done(i)).count() as u64;
                if (t + 1) % args.check_every == 0 || t + 1 == batched {
                    let words = env.state_words()?;
                    let w = words_of.len();
                    let bad = |(k, x): (usize, &u32)| words_of[k % w].1 && !f32::from_bits(*x).is_finite();
                    if let Some(k) = words.iter().enumerate().position(bad) {
                        let field = words_of[k % w].0;
                        failure = Some(format!("{name} {policy}: step {t}: non-finite state {field} in env {}", k / w));
                        break;
                    }
                    if let Some((i, why)) = env.broken_invariant(&words)? {
                        failure = Some(format!("{name} {policy}: step {t}: env {i} broke its invariant: {why}"));
                        break;
                    }
                }
            }
            println!(
                "{name:<14} {policy:<7} {:>12} {episodes:>10} {max_obs:>12.4e} {max_r:>10.4e} {:>8.1}",
                batched * n as u64,
                start.elapsed().as_secs_f64()
            );
            // The env's own statistics over the run (nav deployed: the supervisor's events).
            let summary: Vec<String> = env.summary()?.iter().map(|(k, v)| format!("{k} {v}")).collect();
            if !summary.is_empty() {
                println!("  {}: {}", env.name(), summary.join(", "));
            }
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
