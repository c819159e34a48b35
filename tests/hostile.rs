//! Hostile `wgrl replay` input: valid requests, mutated (flipped and random
//! bytes, cuts, repeats, huge and non-finite numbers spliced in), end in a result or a one-line
//! error with exit code 1, never a panic or a signal. `WGRL_FUZZ_CASES` sets the count (default
//! 150; each case is a process).

use std::io::Write;
use std::process::{Command, Stdio};
use wgrl_engine::testing::TestRng;

const REQUESTS: [(&str, &str); 3] = [
    ("pendulum", r#"{"state": {"theta": 0.5, "theta_dot": 0.0}, "actions": [[1.0], [-2.0], [0.5]]}"#),
    (
        "pendulum",
        r#"[{"state": {"theta": 3.0, "theta_dot": 1.0}, "actions": [[2.0]]}, {"state": {"theta": -1.0, "theta_dot": 0.2}, "actions": [[0.0], [1.0]]}]"#,
    ),
    ("pendulum", r#"{"state": {"theta": 0.0, "theta_dot": 8.0}, "actions": [[100.0], [-100.0], [0.0]]}"#),
];

fn mutate(text: &str, rng: &mut TestRng) -> String {
    let mut b = text.as_bytes().to_vec();
    let at = |rng: &mut TestRng, len: usize| ((rng.next_f32() * len as f32) as usize).min(len.saturating_sub(1));
    match (rng.next_f32() * 5.0) as usize {
        0 => {
            let i = at(rng, b.len());
            b[i] ^= 1 << ((rng.next_f32() * 8.0) as u32).min(7);
        }
        1 => b.truncate(at(rng, b.len())),
        2 => {
            let i = at(rng, b.len());
            let n = (1 + (rng.next_f32() * 30.0) as usize).min(b.len() - i);
            let region = b[i..i + n].to_vec();
            b.splice(i..i, region);
        }
        3 => {
            let spliced =
                ["1e39", "-1e39", "NaN", "Infinity", "1e400", "99999999999999999999", "null", "[]", "{}", "-0"];
            let i = at(rng, b.len());
            let s = spliced[(rng.next_f32() * spliced.len() as f32) as usize % spliced.len()];
            b.splice(i..i, s.bytes());
        }
        _ => {
            let i = at(rng, b.len());
            b[i] = 32 + (rng.next_f32() * 95.0) as u8;
        }
    }
    String::from_utf8_lossy(&b).to_string()
}

#[test]
fn mutated_replay_requests_end_in_a_result_or_a_clear_error() {
    let cases: usize = std::env::var("WGRL_FUZZ_CASES").ok().and_then(|v| v.parse().ok()).unwrap_or(150);
    let dir = std::env::temp_dir().join(format!("wgrl-hostile-replay-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let input = dir.join("in.json");
    let mut rng = TestRng(0x7e91);
    let (mut ran, mut refused) = (0, 0);
    for case in 0..cases {
        let (env, text) = REQUESTS[case % REQUESTS.len()];
        let bad = mutate(text, &mut rng);
        std::fs::File::create(&input).unwrap().write_all(bad.as_bytes()).unwrap();
        let o = Command::new(env!("CARGO_BIN_EXE_wgrl"))
            .args(["replay", "--env", env, "--backend", "cpu", "--input"])
            .arg(&input)
            .stdin(Stdio::null())
            .output()
            .unwrap();
        let err = String::from_utf8_lossy(&o.stderr);
        match o.status.code() {
            Some(0) => ran += 1,
            Some(1) => {
                assert_eq!(err.trim().lines().count(), 1, "case {case}: not one line: {err}\n{bad}");
                assert!(err.starts_with("error: "), "case {case}: {err}");
                refused += 1;
            }
            other => panic!("case {case} ({env}): exit {other:?}: {err}\n{bad}"),
        }
    }
    eprintln!("{cases} mutated replay requests: {ran} ran, {refused} refused in one line");
    assert!(ran > 0 && refused > 0);
}
