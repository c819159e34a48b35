//! Online hindsight relabeling of nav transitions on the device, held to the offline relabeler
//! (`wgrl_data::nav`, held in turn to the env by the data tests) on recorded nav episodes;
//! `Replay::future` keeps a row's future within its own episode and env; the shares hold.

use std::sync::atomic::AtomicBool;

use burn::tensor::{Bool, Device, Int, Tensor, TensorData};
use wgrl_data::nav::{poses, relabel_step};
use wgrl_data::{self as dataset, ActionSource, Episode, Recorder, RunInfo};
use wgrl_engine::{Backend, Policy};
use wgrl_learn::relabel::{relabel_rows, OnlineRelabel};
use wgrl_learn::replay::{Batch, Replay};
use wgrl_learn::train::episodes_to_batch;

static TURNS: std::sync::Mutex<()> = std::sync::Mutex::new(());

fn device() -> (std::sync::MutexGuard<'static, ()>, Device) {
    let turn = TURNS.lock().unwrap_or_else(|e| e.into_inner());
    let d = Device::flex();
    d.seed(3);
    (turn, d)
}

fn vec2(t: Tensor<2>) -> Vec<f32> {
    t.into_data().try_into_vec::<f32>().unwrap()
}

fn vec1(t: Tensor<1>) -> Vec<f32> {
    t.into_data().try_into_vec::<f32>().unwrap()
}

/// Noisy expert nav episodes, recorded as `wgrl collect` records them.
fn nav_episodes(n: usize) -> Vec<Episode> {
    let path = std::env::temp_dir().join(format!("wgrl-relabel-{}.mcap", std::process::id()));
    let mut env = wgrl_envs::make("nav", 4, 11, Backend::Cpu).unwrap();
    let mut rec =
        Recorder::create(&path, RunInfo::new(env.as_ref(), 11, "expert", 0.3), &serde_json::json!({})).unwrap();
    let policy = ActionSource::Runtime(Policy::Expert { noise: 0.3 });
    dataset::collect(env.as_mut(), policy, None, false, n, &mut rec, &AtomicBool::new(false)).unwrap();
    rec.finish().unwrap();
    let episodes = dataset::read(&path).unwrap().episodes;
    std::fs::remove_file(&path).unwrap();
    episodes
}

fn ints(v: &[i64], d: &Device) -> Tensor<1, Int> {
    Tensor::from_data(TensorData::new(v.to_vec(), [v.len()]), d)
}

/// A replay holding `episodes` one after another (one env: stride 1), each tagged by its index.
fn replay_of(episodes: &[Episode], d: &Device) -> (Replay, Vec<usize>) {
    let spec = wgrl_envs::spec("nav").unwrap();
    let rows: usize = episodes.iter().map(|e| e.len()).sum();
    let mut replay = Replay::new(rows, spec.obs_dim(), spec.priv_dim(), spec.action_dim(), d);
    let mut starts = Vec::new();
    for (e, ep) in episodes.iter().enumerate() {
        starts.push(replay.len());
        let b = episodes_to_batch(spec, std::slice::from_ref(ep), 0.99, d);
        replay.push_tagged(&b, Tensor::full([ep.len()], e as f32, d));
    }
    (replay, starts)
}

#[test]
fn relabeled_rows_match_the_offline_relabeler() {
    let (_turn, d) = device();
    let episodes = nav_episodes(6);
    let (replay, starts) = replay_of(&episodes, &d);
    let params = wgrl_envs::nav::Params::default();
    // (episode, step) of each row; its source (episode, step) and the future step of the source.
    let mut cases = Vec::new();
    for (e, ep) in episodes.iter().enumerate() {
        let n = ep.len();
        for t in [0, n / 3, n / 2, n - 2] {
            // A positive: a later state of the row's own episode.
            cases.push((e, t, e, t, (t + 7).min(n - 1)));
            // A negative: the displacement another episode made.
            let o = (e + 1) % episodes.len();
            let m = episodes[o].len();
            cases.push((e, t, o, m / 4, (m / 4 + 12).min(m - 1)));
        }
    }
    let row = |e: usize, t: usize| (starts[e] + t) as i64;
    let idx = ints(&cases.iter().map(|c| row(c.0, c.1)).collect::<Vec<_>>(), &d);
    let src = ints(&cases.iter().map(|c| row(c.2, c.3)).collect::<Vec<_>>(), &d);
    let fut = ints(&cases.iter().map(|c| row(c.2, c.4)).collect::<Vec<_>>(), &d);
    let all = Tensor::<1, Bool>::from_data(TensorData::new(vec![true; cases.len()], [cases.len()]), &d);
    let got = relabel_rows(&replay.select(idx), &replay.select(src), &replay.select(fut), all, &params);
    let (obs, priv_obs, next_obs) = (vec2(got.obs), vec2(got.priv_obs), vec2(got.next_obs));
    let (reward, mask) = (vec1(got.reward), vec1(got.mask));
    let (od, pd) = (22, 4);
    let mut worst = 0.0f32;
    for (k, &(e, t, o, j, f)) in cases.iter().enumerate() {
        let (p, q) = (poses(&episodes[e]), poses(&episodes[o]));
        // The goal: the source's displacement to the state after its future step, from here.
        let (from, to) = (q[j], q[f + 1]);
        let g = [p[t].0[0] + to.0[0] - from.0[0], p[t].0[1] + to.0[1] - from.0[1]];
        let want = relabel_step(&episodes[e], &p, t, g, p[t].1 + (to.1 - from.1), &params);
        let mut close = |a: &[f32], b: &[f32], what: &str| {
            for (x, y) in a.iter().zip(b) {
                assert!((x - y).abs() < 2e-4, "case {k} {what}: {a:?} vs {b:?}");
                worst = worst.max((x - y).abs());
            }
        };
        close(&obs[k * od..(k + 1) * od], &want.obs[..od], "obs");
        close(&next_obs[k * od..(k + 1) * od], &want.obs[od..], "next_obs");
        close(&priv_obs[k * pd..(k + 1) * pd], &want.priv_obs[..pd], "priv_obs");
        close(&[reward[k]], &want.rewards, "reward");
        assert_eq!(mask[k] == 0.0, want.terminated, "case {k}: success");
    }
    // Positives of the same step reach their goal: the goal is the state reached.
    let reached = cases.iter().enumerate().filter(|(k, c)| c.0 == c.2 && c.4 == c.1 && mask[*k] == 0.0).count();
    let same_step = cases.iter().filter(|c| c.0 == c.2 && c.4 == c.1).count();
    assert_eq!(reached, same_step);
    println!("online relabeling against the offline relabeler: {} cases, worst {worst:.2e}", cases.len());
}

#[test]
fn a_rows_future_stays_in_its_episode_and_env() {
    let (_turn, d) = device();
    let spec = wgrl_envs::spec("nav").unwrap();
    // Two envs (stride 2), 6 steps: env 0's episode ends after step 2, env 1's after step 4.
    let mut replay = Replay::new(16, spec.obs_dim(), spec.priv_dim(), spec.action_dim(), &d);
    let tags = [[0.0, 0.0], [0.0, 0.0], [0.0, 0.0], [1.0, 0.0], [1.0, 0.0], [1.0, 1.0]];
    for t in tags {
        let b = Batch::random(2, (spec.obs_dim(), spec.priv_dim(), spec.action_dim()), &d);
        replay.push_tagged(&b, Tensor::from_data(TensorData::new(t.to_vec(), [2]), &d));
    }
    let future = |rows: &[i64], steps: &[i64]| -> Vec<i64> {
        replay.future(ints(rows, &d), ints(steps, &d), 2).into_data().iter::<i64>().collect::<Vec<i64>>()
    };
    // Row r is env r % 2 at step r / 2. Env 0 step 0 (row 0): 2 steps on is still its episode
    // (row 4); 4 steps on is not, so the halving, 2 steps (row 4). Env 1 step 1 (row 3): 3 steps
    // on (row 9) is its episode; 4 (row 11) is not, so 2 (row 7).
    assert_eq!(future(&[0, 0, 0], &[2, 4, 1]), vec![4, 4, 2]);
    assert_eq!(future(&[3, 3], &[3, 4]), vec![9, 7]);
    // Beyond what was pushed (row 11 is the newest): from row 7, 8 and 4 steps are, and 2
    // (row 11) is another episode, so 1 (row 9); from row 11, only the row itself.
    assert_eq!(future(&[7, 11], &[8, 1]), vec![9, 11]);
    // Untagged rows (pushed without tags) have no future but themselves.
    let mut plain = Replay::new(8, spec.obs_dim(), spec.priv_dim(), spec.action_dim(), &d);
    plain.push(&Batch::random(8, (spec.obs_dim(), spec.priv_dim(), spec.action_dim()), &d));
    let f = plain.future(ints(&[1, 2], &d), ints(&[3, 1], &d), 1).into_data().iter::<i64>().collect::<Vec<i64>>();
    assert_eq!(f, vec![1, 2]);
}

/// Each sampled row is classified by what its goal is: the stored goal (kept), a pose its own
/// episode reaches later (a positive), or neither (a negative: another stored displacement,
/// applied from the row's pose); the three shares hold LiReN's 0.5 / 0.375 / 0.125.
#[test]
fn sampling_draws_kept_positive_and_negative_goals_at_their_shares() {
    let (_turn, d) = device();
    let episodes = nav_episodes(4);
    let (replay, _) = replay_of(&episodes, &d);
    let shares = OnlineRelabel::default();
    let params = wgrl_envs::nav::Params::default();
    let (n, od, pd) = (4096, 22, 4);
    let b = shares.sample(&replay, n, 1, &params);
    // A row is found again by what relabeling leaves alone: its rays and speeds.
    let key = |o: &[f32]| o[..16].iter().chain(&o[20..22]).map(|x| x.to_bits()).collect::<Vec<u32>>();
    let mut rows = std::collections::HashMap::<Vec<u32>, Vec<(usize, usize)>>::new();
    for (e, ep) in episodes.iter().enumerate() {
        for t in 0..ep.len() {
            rows.entry(key(&ep.obs[t * od..(t + 1) * od])).or_default().push((e, t));
        }
    }
    let poses: Vec<_> = episodes.iter().map(poses).collect();
    let (obs, priv_obs) = (vec2(b.obs), vec2(b.priv_obs));
    let (mut kept, mut positive) = (0, 0);
    for k in 0..n {
        let o = &obs[k * od..(k + 1) * od];
        let found = rows.get(&key(o)).expect("a sampled row is a stored row");
        let stored_goal = |&(e, t): &(usize, usize)| episodes[e].obs[t * od + 16..t * od + 18] == o[16..18];
        // The goal in the episode's frame (its own goal at the origin): the pose plus the
        // relabeled goal vector (world axes).
        let g = &priv_obs[k * pd..k * pd + 2];
        let reached_later = |&(e, t): &(usize, usize)| {
            let p = &poses[e];
            let goal = [p[t].0[0] + g[0], p[t].0[1] + g[1]];
            p[t + 1..].iter().any(|q| (q.0[0] - goal[0]).abs() < 1e-3 && (q.0[1] - goal[1]).abs() < 1e-3)
        };
        if found.iter().any(stored_goal) {
            kept += 1;
        } else if found.iter().any(reached_later) {
            positive += 1;
        }
    }
    let share = |c: usize| c as f64 / n as f64;
    let (kept, positive, negative) = (share(kept), share(positive), share(n - kept - positive));
    println!("kept {kept:.3}, positive {positive:.3}, negative {negative:.3} of {n}");
    let near = |got: f64, want: f64| (got - want).abs() < 0.03;
    assert!(
        near(kept, 0.5) && near(positive, 0.375) && near(negative, 0.125),
        "kept {kept}, positive {positive}, negative {negative}"
    );
    assert!(OnlineRelabel { original: 0.6, ..shares }.validate().is_err());
    assert!(OnlineRelabel { mean_offset: 0.5, ..shares }.validate().is_err());
}
