//! Hostile configs: every shipped `configs/*.toml`, mutated byte by byte (flips, cuts, repeated
//! and random regions, huge numbers spliced in), parsed as every learner's config. Each ends in
//! a config or an error, never a panic. `WGRL_FUZZ_CASES` sets the count (default 2000).

use std::panic::AssertUnwindSafe;
use wgrl_engine::testing::TestRng;
use wgrl_learn::algo::Algo;
use wgrl_learn::train::config::RunBackend;
use wgrl_learn::train::RunConfig;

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
            let n = (1 + (rng.next_f32() * 40.0) as usize).min(b.len() - i);
            let region = b[i..i + n].to_vec();
            let j = at(rng, b.len());
            b.splice(j..j, region);
        }
        3 => {
            let big =
                ["18446744073709551616", "-1", "1e309", "nan", "inf", "9223372036854775807", "0", "[]", "{}", "\"\""];
            let i = at(rng, b.len());
            let s = big[(rng.next_f32() * big.len() as f32) as usize % big.len()];
            b.splice(i..i, s.bytes());
        }
        _ => {
            let i = at(rng, b.len());
            b[i] = (rng.next_f32() * 128.0) as u8;
        }
    }
    String::from_utf8_lossy(&b).to_string()
}

#[test]
fn mutated_configs_end_in_a_config_or_an_error() {
    let cases: usize = std::env::var("WGRL_FUZZ_CASES").ok().and_then(|v| v.parse().ok()).unwrap_or(2000);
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
        let bad = mutate(text, &mut rng);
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
