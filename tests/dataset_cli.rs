//! `wgrl dataset` and `wgrl collect` on files: Ctrl-C leaves a valid file, annotate rewrites a
//! collected dataset's rewards, merge keeps every episode and where it came from.

use serde_json::Value;
use wgrl_data::read;

fn tmp(name: &str) -> std::path::PathBuf {
    let dir = std::env::temp_dir().join(format!("wgrl-dataset-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    dir.join(name)
}

#[test]
fn ctrl_c_leaves_a_valid_file() {
    let path = tmp("interrupted.mcap");
    let child = std::process::Command::new(env!("CARGO_BIN_EXE_wgrl"))
        .args(["collect", "--env", "nav", "--policy", "random", "--episodes", "100000000", "--num-envs", "256"])
        .args(["--backend", "cpu", "--out", path.to_str().unwrap()])
        .stdout(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    // The `.partial` file appears after the Ctrl-C handler is installed; then let it record a while.
    let partial = std::path::PathBuf::from(format!("{}.partial", path.display()));
    let start = std::time::Instant::now();
    while !partial.exists() && start.elapsed() < std::time::Duration::from_secs(60) {
        std::thread::sleep(std::time::Duration::from_millis(20));
    }
    std::thread::sleep(std::time::Duration::from_millis(1500));
    let status = std::process::Command::new("kill").args(["-INT", &child.id().to_string()]).status().unwrap();
    assert!(status.success());
    let out = child.wait_with_output().unwrap();
    assert!(out.status.success(), "collect after Ctrl-C: {:?}", out.status);
    assert!(String::from_utf8_lossy(&out.stdout).starts_with("interrupted: "));
    let d = read(&path).unwrap();
    assert!(d.damage.is_none() && !d.episodes.is_empty(), "{:?}, {} episodes", d.damage, d.episodes.len());
}

#[test]
fn annotate_rewrites_rewards_of_a_collected_dataset() {
    let dir = std::env::temp_dir().join(format!("wgrl-annotate-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let (raw, dense, added) = (dir.join("raw.mcap"), dir.join("dense.mcap"), dir.join("added.mcap"));
    let run = |args: &[&str]| {
        let o = std::process::Command::new(env!("CARGO_BIN_EXE_wgrl")).args(args).output().unwrap();
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    };
    let p = |x: &std::path::Path| x.to_str().unwrap().to_string();
    run(&["collect", "--env", "drawer", "--episodes", "4", "--num-envs", "2", "--backend", "cpu", "--out", &p(&raw)]);
    run(&["dataset", "annotate", &p(&raw), "--dense-stage", "--sigma", "0.25", "--out", &p(&dense)]);
    run(&["dataset", "annotate", &p(&raw), "--dense-stage", "--add", "--out", &p(&added)]);
    let shaped = dir.join("shaped.mcap");
    run(&["dataset", "annotate", &p(&raw), "--dense-stage", "--potential", "--gamma", "0.95", "--out", &p(&shaped)]);
    let shaped = read(&shaped).unwrap();
    let spec = wgrl_envs::spec("drawer").unwrap();
    for ep in &shaped.episodes {
        let (s, t) = (ep.succeeded(), ep.terminated);
        let want = wgrl_envs::arm::shaped_stage_rewards(spec, &ep.obs, &ep.priv_obs, 0.25, "", s, t, 0.95).unwrap();
        assert_eq!(ep.rewards, want, "--potential writes the shaping terms");
    }
    let (raw, dense, added) = (read(&raw).unwrap(), read(&dense).unwrap(), read(&added).unwrap());
    assert_eq!(dense.episodes.len(), 4);
    for ((a, b), c) in raw.episodes.iter().zip(&dense.episodes).zip(&added.episodes) {
        assert_eq!((a.obs.clone(), a.actions.clone()), (b.obs.clone(), b.actions.clone()), "only rewards change");
        assert!(b.rewards.iter().all(|&r| r > 0.0 && r <= 2.0));
        let last = *b.rewards.last().unwrap();
        assert!((last - 2.0).abs() < 1e-5, "the last step reaches the last stage's end: {last}");
        for ((x, y), z) in a.rewards.iter().zip(&b.rewards).zip(&c.rewards) {
            assert!((x + y - z).abs() < 1e-5);
        }
    }
}

#[test]
fn merge_keeps_every_episode_and_where_it_came_from() {
    let dir = std::env::temp_dir().join(format!("wgrl-merge-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let run = |args: &[&str]| std::process::Command::new(env!("CARGO_BIN_EXE_wgrl")).args(args).output().unwrap();
    let ok = |args: &[&str]| {
        let o = run(args);
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    };
    let p = |x: &std::path::Path| x.to_str().unwrap().to_string();
    let (expert, random, nav) = (dir.join("expert.mcap"), dir.join("random.mcap"), dir.join("nav.mcap"));
    let (merged, twice, bad) = (dir.join("merged.mcap"), dir.join("twice.mcap"), dir.join("bad.mcap"));
    let collect = |policy: &str, n: &str, out: &std::path::Path| {
        ok(&[
            "collect",
            "--env",
            "drawer",
            "--policy",
            policy,
            "--episodes",
            n,
            "--num-envs",
            "2",
            "--backend",
            "cpu",
            "--out",
            &p(out),
        ])
    };
    collect("expert", "6", &expert);
    collect("random", "5", &random);
    ok(&["dataset", "merge", &p(&expert), &p(&random), "--out", &p(&merged)]);
    // Both runs used seed 0: the same (env, episode) indices occur in both, in one file.
    let (a, b, m) = (read(&expert).unwrap(), read(&random).unwrap(), read(&merged).unwrap());
    assert_eq!(m.episodes.len(), 11);
    let same = |x: &wgrl_data::Episode, y: &wgrl_data::Episode| {
        (x.env_index, x.index, &x.obs, &x.priv_obs, &x.actions, &x.rewards, &x.success, x.terminated)
            == (y.env_index, y.index, &y.obs, &y.priv_obs, &y.actions, &y.rewards, &y.success, y.terminated)
    };
    for (x, y) in a.episodes.iter().chain(&b.episodes).zip(&m.episodes) {
        assert!(same(x, y), "episode (env {}, {}) changed in the merge", x.env_index, x.index);
    }
    // The second input's simulation time follows the first's.
    let end_a = a.episodes.iter().map(|e| e.start_step + e.len() as u64).max().unwrap();
    assert!(m.episodes[6..].iter().all(|e| e.start_step >= end_a));
    // Each episode keeps its run: policy per episode, and per source in `info`.
    let mut policies = Vec::new();
    wgrl_data::stream(&merged, |run, _| {
        policies.push(run.policy.clone());
        Ok(())
    })
    .unwrap();
    assert_eq!(policies, [vec!["expert"; 6], vec!["random"; 5]].concat());
    let info: Value = serde_json::from_slice(&run(&["dataset", "info", &p(&merged), "--json"]).stdout).unwrap();
    let sources: Vec<(String, u64)> = info["sources"]
        .as_array()
        .unwrap()
        .iter()
        .map(|s| (s["policy"].as_str().unwrap().to_string(), s["episodes"].as_u64().unwrap()))
        .collect();
    assert_eq!(sources, [("expert".to_string(), 6), ("random".to_string(), 5)]);
    // A merged file merges again; equal runs share a channel.
    ok(&["dataset", "merge", &p(&merged), &p(&expert), "--out", &p(&twice)]);
    let info: Value = serde_json::from_slice(&run(&["dataset", "info", &p(&twice), "--json"]).stdout).unwrap();
    assert_eq!(info["episodes"], 17);
    assert_eq!(info["sources"].as_array().unwrap().len(), 2, "{}", info["sources"]);
    // Another env's dataset is refused, by name, and no output is left behind.
    ok(&["collect", "--env", "nav", "--episodes", "2", "--backend", "cpu", "--out", &p(&nav)]);
    let o = run(&["dataset", "merge", &p(&expert), &p(&nav), "--out", &p(&bad)]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success() && err.contains("holds nav") && err.contains("drawer"), "{err}");
    assert!(!bad.exists() && !dir.join("bad.mcap.partial").exists());
    let o = run(&["dataset", "merge", &p(&expert), &p(&random), "--out", &p(&expert)]);
    assert!(String::from_utf8_lossy(&o.stderr).contains("also an input"));
}

/// The metadata a dataset file carries about what made it (its `config.json` attachment).
fn made_by(path: &std::path::Path) -> Value {
    let bytes = std::fs::read(path).unwrap();
    let summary = mcap::Summary::read(&bytes).unwrap().expect("a summary section");
    let index = summary.attachment_indexes.iter().find(|a| a.name == "config.json").expect("config.json");
    serde_json::from_slice(&mcap::read::attachment(&bytes, index).unwrap().data).unwrap()
}

#[test]
fn standard_datasets_are_made_deterministically_and_say_what_made_them() {
    let run = |args: &[&str]| std::process::Command::new(env!("CARGO_BIN_EXE_wgrl")).args(args).output().unwrap();
    let make = |kind: &str, seed: &str, out: &std::path::Path| {
        let o = run(&[
            "dataset",
            "make",
            "--env",
            "drawer",
            "--kind",
            kind,
            "--seed",
            seed,
            "--out",
            out.to_str().unwrap(),
        ]);
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    };
    let (a, b, c) = (tmp("mixed-a.mcap"), tmp("mixed-b.mcap"), tmp("mixed-seed1.mcap"));
    make("mixed", "0", &a);
    make("mixed", "0", &b);
    make("mixed", "1", &c);
    assert!(std::fs::read(&a).unwrap() == std::fs::read(&b).unwrap(), "the same command gave different bytes");
    assert!(std::fs::read(&a).unwrap() != std::fs::read(&c).unwrap(), "another seed gave the same bytes");
    // Mixed: a third each of expert, medium and random episodes, their runs kept apart.
    let recipe = wgrl_data::standard::recipe("drawer").unwrap();
    let d = read(&a).unwrap();
    assert_eq!(d.episodes.len(), recipe.episodes);
    let mut sources = Vec::new();
    wgrl_data::stream(&a, |run, _| {
        sources.push((run.policy.clone(), run.noise));
        Ok(())
    })
    .unwrap();
    sources.dedup();
    let expected = [("expert", recipe.expert_noise), ("expert", recipe.medium_noise), ("random", 0.0)];
    assert_eq!(sources, expected.map(|(p, n)| (p.to_string(), n)));
    let meta = &made_by(&a)["wgrl dataset make"];
    assert_eq!(
        (meta["env"].as_str(), meta["kind"].as_str(), meta["seed"].as_u64()),
        (Some("drawer"), Some("mixed"), Some(0))
    );
    assert_eq!(meta["parts"].as_array().unwrap().len(), 3, "{meta}");
    // No part files are left behind.
    let left: Vec<_> = std::fs::read_dir(a.parent().unwrap())
        .unwrap()
        .filter_map(|e| e.ok()?.file_name().into_string().ok())
        .filter(|n| n.starts_with("mixed-a.mcap."))
        .collect();
    assert!(left.is_empty(), "{left:?}");
    // Bad input names what was wrong.
    let o = run(&["dataset", "make", "--env", "drawer", "--kind", "meduim", "--out", tmp("x.mcap").to_str().unwrap()]);
    assert!(String::from_utf8_lossy(&o.stderr).contains("'meduim' is not a dataset kind"));
    let o = run(&["dataset", "make", "--env", "pendulm", "--kind", "expert", "--out", tmp("x.mcap").to_str().unwrap()]);
    assert!(String::from_utf8_lossy(&o.stderr).contains("no standard datasets for env 'pendulm'"));
}

#[test]
fn every_env_has_standard_datasets_whose_mixed_parts_sum_to_its_size() {
    use wgrl_data::standard::{recipe, Kind};
    for env in wgrl_envs::NAMES {
        let r = recipe(env).unwrap_or_else(|e| panic!("{e}"));
        for kind in Kind::ALL {
            let parts = r.parts(kind);
            assert_eq!(parts.iter().map(|p| p.episodes).sum::<usize>(), r.episodes, "{env} {}", kind.name());
        }
        let offsets: Vec<u32> = Kind::ALL.iter().flat_map(|&k| r.parts(k)).map(|p| p.seed_offset).collect();
        let mut unique = offsets.clone();
        unique.sort();
        unique.dedup();
        assert_eq!(unique.len(), offsets.len(), "{env}: two parts share a seed");
        assert!(r.expert_noise < r.medium_noise, "{env}");
    }
}

/// The reference scores that normalize baseline scores are the standard `expert` and `random`
/// datasets' (seed 0): a change to an env or its expert that moves them fails here.
#[test]
fn reference_scores_are_those_of_the_standard_datasets() {
    for r in &wgrl_data::standard::RECIPES {
        for (kind, declared) in [("expert", r.expert_score), ("random", r.random_score)] {
            let out = tmp(&format!("ref-{}-{kind}.mcap", r.env));
            let o = std::process::Command::new(env!("CARGO_BIN_EXE_wgrl"))
                .args(["dataset", "make", "--env", r.env, "--kind", kind, "--out", out.to_str().unwrap()])
                .output()
                .unwrap();
            assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
            let s = wgrl_data::summarize(&out).unwrap();
            let (made, tolerance) = match r.by_return {
                true => (s["return"]["mean"].as_f64().unwrap(), 0.01),
                false => (s["success_rate"].as_f64().unwrap(), 0.001),
            };
            assert!((made - declared).abs() <= tolerance, "{} {kind}: declared {declared}, made {made}", r.env);
            std::fs::remove_file(&out).unwrap();
        }
    }
}

/// `annotate` and `relabel` stream their input an episode at a time. Their output equals what
/// the in-memory transforms make of the whole file, and every episode keeps its run (a `mixed`
/// dataset's parts keep their policies and noise).
#[test]
fn annotate_and_relabel_stream_to_what_the_whole_file_gives() {
    let dir = std::env::temp_dir().join(format!("wgrl-stream-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let run = |args: &[&str]| {
        let o = std::process::Command::new(env!("CARGO_BIN_EXE_wgrl")).args(args).output().unwrap();
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    };
    let p = |x: &std::path::Path| x.to_str().unwrap().to_string();
    let runs_of = |path: &std::path::Path| {
        let mut v = Vec::new();
        wgrl_data::stream(path, |r, e| {
            v.push((r.policy.clone(), r.noise, e.index, e.env_index));
            Ok(())
        })
        .unwrap();
        v
    };
    let (mixed, dense) = (dir.join("mixed.mcap"), dir.join("mixed-dense.mcap"));
    run(&["dataset", "make", "--env", "drawer", "--kind", "mixed", "--out", &p(&mixed)]);
    run(&["dataset", "annotate", &p(&mixed), "--dense-stage", "--out", &p(&dense)]);
    let before = runs_of(&mixed);
    assert!(before.iter().any(|r| r.0 == "random") && before.iter().any(|r| r.0 == "expert"), "a mixed dataset");
    assert_eq!(runs_of(&dense), before, "each episode keeps its run");
    let (a, b) = (read(&mixed).unwrap(), read(&dense).unwrap());
    let spec = wgrl_envs::spec("drawer").unwrap();
    for (x, y) in a.episodes.iter().zip(&b.episodes) {
        let want = wgrl_envs::arm::dense_stage_rewards(spec, &x.obs, &x.priv_obs, 0.25, "", x.succeeded()).unwrap();
        assert_eq!((&x.obs, &y.rewards), (&y.obs, &want));
    }
    let (nav, relabeled) = (dir.join("nav.mcap"), dir.join("nav-relabeled.mcap"));
    run(&["collect", "--env", "nav", "--episodes", "6", "--num-envs", "3", "--backend", "cpu", "--out", &p(&nav)]);
    run(&["dataset", "relabel", &p(&nav), "--per-step", "2", "--seed", "5", "--out", &p(&relabeled)]);
    let cfg = wgrl_data::nav::RelabelConfig { per_step: 2, seed: 5, ..Default::default() };
    let whole = wgrl_data::nav::relabel(&read(&nav).unwrap().episodes, &cfg).unwrap();
    let streamed = read(&relabeled).unwrap().episodes;
    assert_eq!(streamed.len(), whole.len());
    for (s, w) in streamed.iter().zip(&whole) {
        assert_eq!((&s.obs, &s.rewards, s.terminated), (&w.obs, &w.rewards, w.terminated));
    }
    std::fs::remove_dir_all(&dir).unwrap();
}
