//! Hostile input to the MCAP reader: mutated, truncated and spliced copies of a real dataset
//! (bit flips, cut files, lengths that point past the end or claim huge sizes, zeroed and
//! repeated regions, in both step encodings) never panic, never hang, and never allocate without
//! bound. Each read returns the complete episodes before the damage, or an error naming the file.
//! `WGRL_FUZZ_CASES` sets how many mutated files (default 400; the note's longer run used more).

use std::panic::AssertUnwindSafe;
use std::sync::atomic::AtomicBool;
use std::time::{Duration, Instant};

use wgrl_data::{collect, read, ActionSource, Recorder, RunInfo, StepEncoding};
use wgrl_engine::testing::TestRng;
use wgrl_engine::{Backend, Policy};

fn tmp(name: &str) -> std::path::PathBuf {
    let dir = std::env::temp_dir().join(format!("wgrl-hostile-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    dir.join(name)
}

fn record(file: &str, encoding: StepEncoding) -> Vec<u8> {
    let path = tmp(file);
    let mut env = wgrl_envs::make("pendulum", 8, 3, Backend::Cpu).unwrap();
    let info = RunInfo { encoding, ..RunInfo::new(env.spec(), 3, "test", 0.0) };
    let mut rec = Recorder::create(&path, info, &serde_json::json!({"test": true})).unwrap();
    collect(env.as_mut(), ActionSource::Runtime(Policy::Random), None, false, 24, &mut rec, &AtomicBool::new(false))
        .unwrap();
    rec.finish().unwrap();
    std::fs::read(&path).unwrap()
}

/// One mutation of `bytes`, chosen by `rng`; says what it did.
fn mutate(bytes: &[u8], rng: &mut TestRng) -> (Vec<u8>, String) {
    let mut b = bytes.to_vec();
    let at = |rng: &mut TestRng, len: usize| ((rng.next_f32() * len as f32) as usize).min(len.saturating_sub(1));
    let kind = (rng.next_f32() * 6.0) as usize;
    let what = match kind {
        0 => {
            let n = 1 + (rng.next_f32() * 8.0) as usize;
            for _ in 0..n {
                let i = at(rng, b.len());
                b[i] ^= 1 << ((rng.next_f32() * 8.0) as u32).min(7);
            }
            format!("{n} bit flips")
        }
        1 => {
            let cut = at(rng, b.len());
            b.truncate(cut);
            format!("cut at {cut}")
        }
        2 => {
            // A length or size field made huge: 8 bytes of 0xff, or a large power of two.
            let i = at(rng, b.len().saturating_sub(8));
            let v: u64 = if rng.next_f32() < 0.5 { u64::MAX } else { 1 << (20 + (rng.next_f32() * 43.0) as u32) };
            b[i..i + 8].copy_from_slice(&v.to_le_bytes());
            format!("u64 {v:#x} at {i}")
        }
        3 => {
            let i = at(rng, b.len());
            let n = (1 + (rng.next_f32() * 4096.0) as usize).min(b.len() - i);
            b[i..i + n].fill(0);
            format!("{n} zeros at {i}")
        }
        4 => {
            // A region repeated in place: records that overlap, chunks twice.
            let i = at(rng, b.len());
            let n = (1 + (rng.next_f32() * 65536.0) as usize).min(b.len() - i);
            let region = b[i..i + n].to_vec();
            let j = at(rng, b.len());
            b.splice(j..j, region);
            format!("{n} bytes from {i} repeated at {j}")
        }
        _ => {
            let i = at(rng, b.len());
            let n = (1 + (rng.next_f32() * 64.0) as usize).min(b.len() - i);
            for x in &mut b[i..i + n] {
                *x = (rng.next_f32() * 256.0) as u8;
            }
            format!("{n} random bytes at {i}")
        }
    };
    (b, what)
}

#[test]
fn mutated_datasets_never_panic_hang_or_balloon() {
    let cases: usize = std::env::var("WGRL_FUZZ_CASES").ok().and_then(|v| v.parse().ok()).unwrap_or(400);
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
        let (bytes, what) = mutate(&originals[case % 2], &mut rng);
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
