//! Goal-conditioned BC ([LiReN]'s GCBC baseline: BC on hindsight-relabeled data) against
//! hand-made data with a known answer. A robot in an empty arena drives arcs of a fixed turn
//! rate, one rate per collection (left, straight, right), while its commanded goals are random.
//! Relabeled with goals from each trajectory's own future, the data says "to reach a goal on
//! this arc, turn at this rate": GCBC learns to turn toward the goal, left for a goal on the
//! left arc and right for one on the right, from a standstill where only the goal tells them
//! apart. BC on the same data with the commanded goals cannot.

use std::sync::atomic::AtomicBool;
use wgrl_data::nav::{poses, relabel, relabel_step, RelabelConfig};
use wgrl_data::{self as dataset, ActionSource, Episode, Recorder, RunInfo};
use wgrl_engine::Backend;
use wgrl_learn::algo::Algo;
use wgrl_learn::train::config::RunBackend;
use wgrl_learn::train::{CheckpointPolicy, Quiet, RunConfig, Trainer};

/// An empty arena: walls only, no obstacles or keepouts.
const ENV: &str = "nav:keep_r_max=0,keep_r_min=0,max_obstacles=0,min_obstacles=0";
const SPEED: f32 = 0.5;
const TURNS: [f32; 3] = [1.0, 0.0, -1.0];

fn temp(name: &str) -> std::path::PathBuf {
    std::env::temp_dir().join(format!("wgrl-gcbc-{}-{name}", std::process::id()))
}

/// `episodes` episodes of each turn rate, under `seed`.
fn arcs(episodes: usize, seed: u32) -> Vec<Episode> {
    let mut all = Vec::new();
    for (k, turn) in TURNS.into_iter().enumerate() {
        let path = temp(&format!("arcs-{seed}-{k}.mcap"));
        let mut env = wgrl_envs::make(ENV, episodes, seed + k as u32, Backend::Cpu).unwrap();
        let mut rec =
            Recorder::create(&path, RunInfo::new(env.as_ref(), seed, "arcs", 0.0), &serde_json::json!({})).unwrap();
        let od = env.spec().obs_dim();
        let drive = move |obs: &[f32]| (0..obs.len() / od).flat_map(|_| [SPEED, turn]).collect::<Vec<f32>>();
        let policy = ActionSource::Host(&drive);
        dataset::collect(env.as_mut(), policy, None, false, episodes, &mut rec, &AtomicBool::new(false)).unwrap();
        rec.finish().unwrap();
        all.extend(dataset::read(&path).unwrap().episodes);
        std::fs::remove_file(&path).unwrap();
    }
    all
}

/// BC on `episodes` written to a dataset, 1500 updates; the trained policy.
fn bc_on(name: &str, episodes: Vec<Episode>) -> (CheckpointPolicy, std::path::PathBuf) {
    let data = temp(&format!("{name}.mcap"));
    let env = wgrl_envs::make(ENV, 1, 0, Backend::Cpu).unwrap();
    let mut rec = Recorder::create(&data, RunInfo::new(env.as_ref(), 0, name, 0.0), &serde_json::json!({})).unwrap();
    rec.write(episodes).unwrap();
    rec.finish().unwrap();
    let toml = format!(
        "[train]\nenv_steps = 0\noffline_updates = 1500\neval_every = 1500\neval_episodes = 1\nlog_every = 1500\n\
         dataset = {:?}\n[bc]\nhidden = [64, 64]\nbatch_size = 256\nlr = 1e-3\n",
        data.display().to_string()
    );
    let cfg = RunConfig::from_toml(ENV, Algo::Bc, RunBackend::Cpu, Some(&toml)).unwrap();
    let dir = temp(&format!("{name}-run"));
    let _ = std::fs::remove_dir_all(&dir);
    Trainer::new(cfg, &dir, Backend::Cpu, false).unwrap().run(&mut Quiet).unwrap();
    std::fs::remove_file(&data).unwrap();
    (CheckpointPolicy::load(&dir, Backend::Cpu, 0).unwrap(), dir)
}

#[test]
fn gcbc_on_hand_made_arcs_turns_toward_the_goal() {
    let params = wgrl_envs::configure(wgrl_envs::Nav::default(), ENV).unwrap().params;
    let episodes = arcs(24, 1);
    let cfg = RelabelConfig { per_step: 2, mean_offset: 10.0, negatives: 0.0, seed: 3, params };
    let (gcbc, gcbc_dir) = bc_on("gcbc", relabel(&episodes, &cfg).unwrap());
    let (bc, bc_dir) = bc_on("bc", episodes);
    // Probes from held-out arcs: a standstill at an episode's first step, the goal 10 steps on
    // along its arc (as relabeling makes it), each rate's probe in its own robot's frame.
    let held_out = arcs(2, 101);
    let od = wgrl_envs::spec("nav").unwrap().obs_dim();
    let turn_of = |policy: &CheckpointPolicy, k: usize| {
        let ep = &held_out[k * 2];
        let p = poses(ep);
        let probe = relabel_step(ep, &p, 0, p[10].0, p[10].1, &params);
        assert_eq!(probe.obs[od - 2..od], [0.0, 0.0], "a standstill: the speeds say nothing");
        policy.act(&probe.obs[..od], 1)[1]
    };
    let (gl, gs, gr) = (turn_of(&gcbc, 0), turn_of(&gcbc, 1), turn_of(&gcbc, 2));
    let (bl, br) = (turn_of(&bc, 0), turn_of(&bc, 2));
    println!(
        "GCBC turn rates toward left / straight / right goals: {gl:.2} / {gs:.2} / {gr:.2}; BC: {bl:.2} / {br:.2}"
    );
    assert!(gl > 0.3 && gr < -0.3 && gs.abs() < 0.25 && gl - gr > 0.8, "GCBC turns toward its goal: {gl} {gs} {gr}");
    assert!((bl - br).abs() < 0.5, "BC on the commanded goals cannot tell the arcs apart: {bl} {br}");
    for dir in [gcbc_dir, bc_dir] {
        std::fs::remove_dir_all(dir).unwrap();
    }
}
