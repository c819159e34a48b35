//! Pendulum against Gymnasium's own Pendulum-v1 (tests/data/pendulum_trace.json, from Gymnasium 1.4.0), on both
//! backends. Gymnasium integrates in float64 and this engine in f32: one step from every recorded
//! state must agree at f32 precision; whole 200-step rollouts drift and are held to looser bounds.

use serde_json::Value;
use wgrl_engine::{BatchEnv, VecEnv};
use wgrl_envs::pendulum::{Pendulum, State};

const TRACE: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/tests/data/pendulum_trace.json");

struct Trace {
    label: String,
    initial: (f64, f64),
    actions: Vec<f32>,
    obs: Vec<[f64; 3]>,
    reward: Vec<f64>,
    theta: Vec<f64>,
    theta_dot: Vec<f64>,
    truncated: Vec<bool>,
}

fn traces() -> Vec<Trace> {
    let text = std::fs::read_to_string(TRACE).unwrap_or_else(|e| panic!("{TRACE}: {e}"));
    let v: Value = serde_json::from_str(&text).unwrap();
    let f = |x: &Value| x.as_f64().unwrap();
    let list = v["traces"].as_array().unwrap().iter().chain(v["extra_traces"].as_array().unwrap());
    list.map(|t| Trace {
        label: t["label"].as_str().unwrap().to_string(),
        initial: (f(&t["initial_theta"]), f(&t["initial_thetadot"])),
        actions: t["actions"].as_array().unwrap().iter().map(|a| f(a) as f32).collect(),
        obs: t["obs"].as_array().unwrap().iter().map(|o| [f(&o[0]), f(&o[1]), f(&o[2])]).collect(),
        reward: t["reward"].as_array().unwrap().iter().map(f).collect(),
        theta: t["theta"].as_array().unwrap().iter().map(f).collect(),
        theta_dot: t["thetadot"].as_array().unwrap().iter().map(f).collect(),
        truncated: t["truncated"].as_array().unwrap().iter().map(|b| b.as_bool().unwrap()).collect(),
    })
    .collect()
}

#[test]
fn one_step_from_every_recorded_state_matches_gymnasium() {
    let traces = traces();
    assert_eq!(traces.len(), 7);
    let mut states = Vec::new();
    let mut actions = Vec::new();
    let mut want_obs = Vec::new();
    let mut want_reward = Vec::new();
    for t in &traces {
        for k in 0..t.actions.len() {
            let (th, thd) = if k == 0 { t.initial } else { (t.theta[k - 1], t.theta_dot[k - 1]) };
            states.push(State { theta: th as f32, theta_dot: thd as f32 });
            actions.push(t.actions[k]);
            want_obs.push(t.obs[k]);
            want_reward.push(t.reward[k]);
        }
    }
    for backend in wgrl_engine::testing::backends("pendulum one step vs gymnasium") {
        let mut env = VecEnv::new(Pendulum::default(), states.len(), 0, backend).unwrap();
        env.set_state(&states).unwrap();
        env.step(&actions).unwrap();
        let out = env.outputs().unwrap();
        let (mut obs_err, mut rew_err) = (0.0f64, 0.0f64);
        for i in 0..states.len() {
            for (k, want) in want_obs[i].iter().enumerate() {
                obs_err = obs_err.max((out.obs[3 * i + k] as f64 - want).abs());
            }
            let r = want_reward[i];
            rew_err = rew_err.max((out.reward[i] as f64 - r).abs() / r.abs().max(1.0));
        }
        println!("{}: one-step max |obs err| {obs_err:.2e}, max reward rel err {rew_err:.2e}", backend.adapter_name());
        assert!(obs_err < 1e-5, "{}: obs error {obs_err}", backend.name());
        assert!(rew_err < 1e-5, "{}: reward error {rew_err}", backend.name());
    }
}

#[test]
fn whole_rollouts_stay_close_to_gymnasium() {
    let traces = traces();
    let n = traces.len();
    let states: Vec<State> =
        traces.iter().map(|t| State { theta: t.initial.0 as f32, theta_dot: t.initial.1 as f32 }).collect();
    for backend in wgrl_engine::testing::backends("pendulum rollout vs gymnasium") {
        let mut env = VecEnv::new(Pendulum::default(), n, 0, backend).unwrap();
        env.set_state(&states).unwrap();
        let (mut obs_err, mut rew_err) = (0.0f64, 0.0f64);
        for k in 0..200 {
            let actions: Vec<f32> = traces.iter().map(|t| t.actions[k]).collect();
            env.step(&actions).unwrap();
            let out = env.outputs().unwrap();
            for (i, t) in traces.iter().enumerate() {
                assert!(!out.terminated(i), "{}: pendulum never terminates", t.label);
                assert_eq!(out.truncated(i), t.truncated[k], "{} step {k}: truncated", t.label);
                // At the last step obs is already the next episode's; the terminal one is final_obs.
                let obs = if out.truncated(i) { &out.final_obs } else { &out.obs };
                for c in 0..3 {
                    obs_err = obs_err.max((obs[3 * i + c] as f64 - t.obs[k][c]).abs());
                }
                rew_err = rew_err.max((out.reward[i] as f64 - t.reward[k]).abs());
            }
        }
        println!(
            "{}: 200-step rollouts max |obs err| {obs_err:.2e}, max |reward err| {rew_err:.2e}",
            backend.adapter_name()
        );
        assert!(obs_err < 1e-2, "{}: rollout obs error {obs_err}", backend.name());
        assert!(rew_err < 5e-2, "{}: rollout reward error {rew_err}", backend.name());
    }
}
