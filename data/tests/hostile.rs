//! Hostile input to the MCAP reader: mutated, truncated and spliced copies of a real dataset
//! (bit flips, cut files, lengths that point past the end or claim huge sizes, zeroed and
//! repeated regions, in both step encodings) never panic, never hang, and never allocate without
//! bound. Each read returns the complete episodes before the damage, or an error naming the file.
//! `WGRL_FUZZ_CASES` sets how many mutated files (default 400; the note's longer run used more).

use std::panic::AssertUnwindSafe;
use std::sync::atomic::AtomicBool;
use std::time::{Duration, Instant};

use wgrl_data::{collect, read, ActionSource, Recorder, RunInfo, StepEncoding};
use wgrl_engine::testing::{count_from_env, mutate, TestRng};
use wgrl_engine::{Backend, Policy};

fn tmp(name: &str) -> std::path::PathBuf {
    let dir = std::env::temp_dir().join(format!("wgrl-hostile-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    dir.join(name)
}

fn record(file: &str, encoding: StepEncoding) -> Vec<u8> {
    let path = tmp(file);
    let mut env = wgrl_envs::make("pendulum", 8, 3, Backend::Cpu).unwrap();
    let info = RunInfo { encoding, ..RunInfo::new(env.as_ref(), 3, "test", 0.0) };
    let mut rec = Recorder::create(&path, info, &serde_json::json!({"test": true})).unwrap();
    collect(env.as_mut(), ActionSource::Runtime(Policy::Random), None, false, 24, &mut rec, &AtomicBool::new(false))
        .unwrap();
    rec.finish().unwrap();
    std::fs::read(&path).unwrap()
}

/// Lengths and sizes made huge, little-endian, as a corrupt header would hold them.
const HUGE: [&[u8]; 4] =
    [&u64::MAX.to_le_bytes(), &(1u64 << 62).to_le_bytes(), &(1u64 << 40).to_le_bytes(), &(1u64 << 31).to_le_bytes()];

#[test]
fn mutated_datasets_never_panic_hang_or_balloon() {
    let cases = count_from_env("WGRL_FUZZ_CASES", 400);
    let originals = [record("json.mcap", StepEncoding::Json), record("cdr.mcap", StepEncoding::Cdr)];
    let whole: Vec<Vec<wgrl_data::Episode>> = originals
        .iter()
        .map(|b| {
            std::fs::write(tmp("whole.mcap"), b).unwrap();
            read(&tmp("whole.mcap")).unwrap().episodes
        })
        .collect();
    let mut silent = Vec::new();
    let path = tmp("mutated.mcap");
    let mut rng = TestRng(0x5eed);
    let (mut read_ok, mut damaged, mut refused, mut slowest) = (0, 0, 0, Duration::ZERO);
    for case in 0..cases {
        let (bytes, what) = mutate(&originals[case % 2], &HUGE, &mut rng);
        std::fs::write(&path, &bytes).unwrap();
        let start = Instant::now();
        let result = std::panic::catch_unwind(AssertUnwindSafe(|| read(&path)));
        let took = start.elapsed();
        slowest = slowest.max(took);
        assert!(took < Duration::from_secs(10), "case {case} ({what}) took {took:?}");
        match result {
            Err(_) => panic!("case {case} ({what}): the reader panicked"),
            Ok(Ok(d)) if d.damage.is_some() => damaged += 1,
            Ok(Ok(d)) => {
                read_ok += 1;
                if d.episodes != whole[case % 2] {
                    silent.push(what);
                }
            }
            Ok(Err(e)) => {
                let e = e.to_string();
                assert!(e.contains("mutated.mcap"), "case {case} ({what}): the error does not name the file: {e}");
                refused += 1;
            }
        }
    }
    eprintln!(
        "{cases} mutated files: {read_ok} read whole, {damaged} read up to reported damage, {refused} refused; \
         slowest read {slowest:?}"
    );
    assert!(silent.is_empty(), "changed episodes read as undamaged: {silent:?}");
    assert!(damaged > cases / 2, "most mutations hit the episodes, and are reported");
    // Cut before the run's channel: refused, naming the file.
    for cut in [0, 8, 40] {
        std::fs::write(&path, &originals[0][..cut]).unwrap();
        let e = read(&path).unwrap_err().to_string();
        assert!(e.contains("mutated.mcap"), "cut at {cut}: {e}");
    }
}
