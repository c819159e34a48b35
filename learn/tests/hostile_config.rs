//! Hostile configs: every shipped `configs/*.toml`, mutated byte by byte (flips, cuts, repeated
//! and random regions, huge numbers spliced in), parsed as every learner's config. Each ends in
//! a config or an error, never a panic. `WGRL_FUZZ_CASES` sets the count (default 2000).

use std::panic::AssertUnwindSafe;
use wgrl_engine::testing::{count_from_env, mutate, TestRng};
use wgrl_learn::algo::Algo;
use wgrl_learn::train::config::RunBackend;
use wgrl_learn::train::RunConfig;

/// Values spliced into the text: out of range, non-finite, of the wrong type.
const NUMBERS: [&[u8]; 10] =
    [b"18446744073709551616", b"-1", b"1e309", b"nan", b"inf", b"9223372036854775807", b"0", b"[]", b"{}", b"\"\""];

#[test]
fn mutated_configs_end_in_a_config_or_an_error() {
    let cases = count_from_env("WGRL_FUZZ_CASES", 2000);
    let dir = format!("{}/../configs", env!("CARGO_MANIFEST_DIR"));
    let mut files: Vec<(String, String)> = std::fs::read_dir(&dir)
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|x| x == "toml"))
        .map(|p| (p.display().to_string(), std::fs::read_to_string(&p).unwrap()))
        .collect();
    files.sort();
    assert!(files.len() >= 5, "{files:?}");
    let mut rng = TestRng(0xc0f1);
    let (mut accepted, mut refused) = (0, 0);
    for case in 0..cases {
        let (name, text) = &files[case % files.len()];
        let bad = String::from_utf8_lossy(&mutate(text.as_bytes(), &NUMBERS, &mut rng).0).to_string();
        let algo = Algo::ALL[case % Algo::ALL.len()];
        let env = ["pendulum", "nav", "drawer"][case % 3];
        let r =
            std::panic::catch_unwind(AssertUnwindSafe(|| RunConfig::from_toml(env, algo, RunBackend::Cpu, Some(&bad))));
        match r {
            Err(_) => panic!("case {case} ({name}, {algo:?}): parsing panicked on\n{bad}"),
            Ok(Ok(_)) => accepted += 1,
            Ok(Err(e)) => {
                assert!(!e.to_string().trim().is_empty(), "case {case}: an empty error");
                refused += 1;
            }
        }
    }
    eprintln!("{cases} mutated configs: {accepted} accepted, {refused} refused with an error");
    assert!(refused > cases / 4);
}
