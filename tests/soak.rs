//! `wgrl soak` in CI: every env on the CPU backend under random, bang-bang, zero and expert
//! actions stays finite (a shorter run than the note's one-off), and bad arguments are refused.

use std::process::Command;

fn wgrl(args: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_wgrl")).args(args).output().unwrap()
}

#[test]
fn every_env_stays_finite_under_every_policy() {
    let o = wgrl(&["soak", "--env", "all", "--backend", "cpu", "--num-envs", "64", "--steps", "40000"]);
    let out = String::from_utf8_lossy(&o.stdout);
    assert!(o.status.success(), "{out}{}", String::from_utf8_lossy(&o.stderr));
    // One row per env and policy, each with every step run.
    let rows: Vec<&str> = out.lines().skip(1).collect();
    assert_eq!(rows.len(), wgrl_envs::NAMES.len() * 4, "{out}");
    for row in rows {
        assert_eq!(row.split_whitespace().nth(2), Some("40000"), "{row}");
    }
}

#[test]
fn soak_refuses_what_it_cannot_run() {
    let o = wgrl(&["soak", "--env", "pendulum", "--policy", "wild", "--steps", "10"]);
    assert!(!o.status.success() && String::from_utf8_lossy(&o.stderr).contains("--policy wild"));
    let o = wgrl(&["soak", "--env", "moon", "--steps", "10"]);
    assert!(!o.status.success() && String::from_utf8_lossy(&o.stderr).contains("moon"));
}
