//! Hostile `wgrl replay` input: valid requests, mutated (flipped and random
//! bytes, cuts, repeats, huge and non-finite numbers spliced in), end in a result or a one-line
//! error with exit code 1, never a panic or a signal. `WGRL_FUZZ_CASES` sets the count (default
//! 150; each case is a process).

use std::io::Write;
use std::process::{Command, Stdio};
use wgrl_engine::testing::{count_from_env, mutate, TestRng};

const REQUESTS: [(&str, &str); 3] = [
    ("pendulum", r#"{"state": {"theta": 0.5, "theta_dot": 0.0}, "actions": [[1.0], [-2.0], [0.5]]}"#),
    (
        "pendulum",
        r#"[{"state": {"theta": 3.0, "theta_dot": 1.0}, "actions": [[2.0]]}, {"state": {"theta": -1.0, "theta_dot": 0.2}, "actions": [[0.0], [1.0]]}]"#,
    ),
    ("pendulum", r#"{"state": {"theta": 0.0, "theta_dot": 8.0}, "actions": [[100.0], [-100.0], [0.0]]}"#),
];

/// Values spliced into the text: out of range, non-finite, of the wrong type.
const NUMBERS: [&[u8]; 10] =
    [b"1e39", b"-1e39", b"NaN", b"Infinity", b"1e400", b"99999999999999999999", b"null", b"[]", b"{}", b"-0"];

#[test]
fn mutated_replay_requests_end_in_a_result_or_a_clear_error() {
    let cases = count_from_env("WGRL_FUZZ_CASES", 150);
    let dir = std::env::temp_dir().join(format!("wgrl-hostile-replay-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let input = dir.join("in.json");
    let mut rng = TestRng(0x7e91);
    let (mut ran, mut refused) = (0, 0);
    for case in 0..cases {
        let (env, text) = REQUESTS[case % REQUESTS.len()];
        let bad = String::from_utf8_lossy(&mutate(text.as_bytes(), &NUMBERS, &mut rng).0).to_string();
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
