//! `kill -9` anywhere in an offline `wgrl train` loses nothing. After every kill the run
//! directory holds a whole checkpoint or none yet, `--resume` goes on from it, and the run ends
//! bit for bit where an uninterrupted run ends: the same losses at every logged update (each
//! logged once), the same normalizer statistics and position, the same summary. `WGRL_KILLS` sets the kills (default 6;
//! the note's longer run used more).

use std::path::Path;
use std::process::{Command, Stdio};
use std::time::Duration;

use serde_json::Value;

const CONFIG: &str = r#"
[train]
env_steps = 0
offline_updates = 3000
dataset_policy = "expert"
dataset_noise = 0.3
dataset_episodes = 8
eval_every = 1000
eval_episodes = 2
log_every = 100
checkpoint_every = 100
normalize_obs = true

[td3bc]
hidden = [32, 32]
batch_size = 64
"#;

fn train(dir: &Path, config: &Path) -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_wgrl"));
    if dir.join("checkpoint").is_dir() {
        c.args(["train", "--env", "pendulum", "--algo", "td3bc", "--resume"]).arg(dir);
    } else {
        let _ = std::fs::remove_dir_all(dir);
        c.args(["train", "--env", "pendulum", "--algo", "td3bc", "--seed", "3", "--config"])
            .arg(config)
            .arg("--out")
            .arg(dir);
    }
    c.stdout(Stdio::null()).stderr(Stdio::null());
    c
}

/// A JSON file without its wall-clock fields.
fn without_wall(text: &str) -> Value {
    let mut v: Value = serde_json::from_str(text).unwrap();
    if let Some(m) = v.as_object_mut() {
        m.remove("wall_seconds");
    }
    v
}

fn metrics(dir: &Path) -> Vec<Value> {
    std::fs::read_to_string(dir.join("metrics.jsonl")).unwrap().lines().map(without_wall).collect()
}

/// The checkpoint's progress (position, normalizer statistics) without its wall time.
fn progress(dir: &Path) -> Value {
    without_wall(&std::fs::read_to_string(dir.join("checkpoint/progress.json")).unwrap())
}

#[test]
fn an_offline_run_killed_anywhere_resumes_to_the_uninterrupted_result() {
    let kills: usize = wgrl_engine::testing::count_from_env("WGRL_KILLS", 6);
    let base = std::env::temp_dir().join(format!("wgrl-crash-{}", std::process::id()));
    std::fs::create_dir_all(&base).unwrap();
    let config = base.join("run.toml");
    std::fs::write(&config, CONFIG).unwrap();
    let (whole, killed) = (base.join("whole"), base.join("killed"));
    assert!(train(&whole, &config).status().unwrap().success());
    let whole_run = std::time::Instant::now();
    assert!(train(&base.join("timing"), &config).status().unwrap().success());
    let run_ms = whole_run.elapsed().as_millis() as u64;

    // Kills at moments spread over a run's length (a small LCG: the same moments every time).
    let mut x: u64 = 0x2545_f491_4f6c_dd1d;
    let mut killed_at = Vec::new();
    for _ in 0..kills {
        x = x.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
        let after = 50 + (x >> 33) % (run_ms / 3).max(100);
        let mut child = train(&killed, &config).spawn().unwrap();
        std::thread::sleep(Duration::from_millis(after));
        let _ = child.kill(); // SIGKILL
        let _ = child.wait();
        // Whatever the moment: a whole checkpoint, or none yet.
        if killed.join("checkpoint").is_dir() {
            let p: Value =
                serde_json::from_str(&std::fs::read_to_string(killed.join("checkpoint/progress.json")).unwrap())
                    .expect("the checkpoint's progress is whole");
            killed_at.push(p["updates"].as_u64().unwrap());
        }
    }
    // Then let it finish (resumed once more, or it had already finished before a kill).
    if !killed.join("summary.json").exists() {
        assert!(train(&killed, &config).status().unwrap().success());
    }
    eprintln!("{kills} kills; checkpoints at kill time: {killed_at:?}");
    assert!(killed_at.iter().any(|&u| u > 0 && u < 3000), "some kill landed mid-run: {killed_at:?}");
    assert_eq!(metrics(&killed), metrics(&whole), "every update logged once, with the same numbers");
    let summary = |d: &Path| without_wall(&std::fs::read_to_string(d.join("summary.json")).unwrap());
    assert_eq!(summary(&killed), summary(&whole));
    // The network files themselves differ in burn's per-process parameter ids; the losses logged
    // every 100 updates above, equal to the last bit, are what holds them to each other.
    assert_eq!(progress(&killed), progress(&whole), "the same position and normalizer statistics");
}

fn wgrl(args: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_wgrl")).args(args).output().unwrap()
}

/// Episodes of a finished MCAP file, or `None` where it is not there.
fn episodes_in(path: &Path) -> Option<usize> {
    path.exists().then(|| {
        let d = wgrl_data::read(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
        assert!(d.damage.is_none(), "{} is damaged: {:?}", path.display(), d.damage);
        d.episodes.len()
    })
}

/// `kill -9` at moments spread over each dataset command's run: its output is then absent or the
/// whole new file (never a part under the final name), the `.partial` it leaves reads up to its
/// damage, and the rerun (taking over the dead process's lock) writes the whole output.
#[test]
fn dataset_commands_killed_anywhere_leave_no_half_output() {
    let kills: usize = wgrl_engine::testing::count_from_env("WGRL_KILLS", 6) / 2 + 1;
    let base = std::env::temp_dir().join(format!("wgrl-crash-data-{}", std::process::id()));
    std::fs::create_dir_all(&base).unwrap();
    let p = |name: &str| base.join(name).display().to_string();
    for (env, kind) in [("nav", "mixed"), ("drawer", "medium")] {
        let o = wgrl(&["dataset", "make", "--env", env, "--kind", kind, "--out", &p(&format!("{env}.mcap"))]);
        assert!(o.status.success());
    }
    let (nav, drawer) = (p("nav.mcap"), p("drawer.mcap"));
    let out = p("out.mcap");
    let commands: Vec<(&str, Vec<String>)> = vec![
        (
            "collect",
            ["collect", "--env", "nav", "--policy", "random", "--episodes", "400", "--num-envs", "16"]
                .map(String::from)
                .to_vec(),
        ),
        ("filter", vec!["dataset".into(), "filter".into(), nav.clone(), "--success".into()]),
        ("merge", vec!["dataset".into(), "merge".into(), nav.clone(), nav.clone()]),
        ("annotate", vec!["dataset".into(), "annotate".into(), drawer.clone(), "--dense-stage".into()]),
        ("relabel", vec!["dataset".into(), "relabel".into(), nav.clone()]),
    ];
    let mut x: u64 = 0x9e37_79b9_7f4a_7c15;
    for (name, args) in &commands {
        let args: Vec<&str> = args.iter().map(String::as_str).chain(["--out", &out]).collect();
        let _ = std::fs::remove_file(&out);
        let start = std::time::Instant::now();
        assert!(wgrl(&args).status.success(), "{name}");
        let took = start.elapsed().as_millis() as u64;
        let whole = episodes_in(Path::new(&out)).unwrap();
        for _ in 0..kills {
            let _ = std::fs::remove_file(&out);
            x = x.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
            let mut child = Command::new(env!("CARGO_BIN_EXE_wgrl"))
                .args(&args)
                .stdout(Stdio::null())
                .stderr(Stdio::null())
                .spawn()
                .unwrap();
            std::thread::sleep(Duration::from_millis(5 + (x >> 33) % took.max(20)));
            let _ = child.kill();
            let _ = child.wait();
            match episodes_in(Path::new(&out)) {
                None => {}
                Some(n) => assert_eq!(n, whole, "{name}: a finished output is the whole output"),
            }
            let partial = format!("{out}.partial");
            if Path::new(&partial).exists() {
                let d = wgrl_data::read(Path::new(&partial));
                // Cut before its first channel it is refused with a clear error; else it reads.
                if let Ok(d) = d {
                    assert!(d.episodes.len() <= whole, "{name}");
                }
            }
            let o = wgrl(&args);
            assert!(o.status.success(), "{name} after a kill: {}", String::from_utf8_lossy(&o.stderr));
            assert_eq!(episodes_in(Path::new(&out)), Some(whole), "{name}: the rerun writes the whole output");
        }
    }
    // Export, its own format: absent or whole.
    let npz = p("out.npz");
    for _ in 0..kills {
        let _ = std::fs::remove_file(&npz);
        let mut child = Command::new(env!("CARGO_BIN_EXE_wgrl"))
            .args(["dataset", "export", &nav, "--format", "npz", "--out", &npz])
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .unwrap();
        x = x.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
        std::thread::sleep(Duration::from_millis(5 + (x >> 33) % 400));
        let _ = child.kill();
        let _ = child.wait();
        if Path::new(&npz).exists() {
            let zip = zip::ZipArchive::new(std::fs::File::open(&npz).unwrap()).expect("a finished npz is a whole zip");
            assert!(zip.file_names().any(|n| n == "episode_lengths.npy"));
        }
    }
}

/// A second writer of the same output fails at once, naming the lock; the first one's file is
/// whole.
#[test]
fn two_writers_of_one_output_do_not_interleave() {
    let base = std::env::temp_dir().join(format!("wgrl-crash-two-{}", std::process::id()));
    std::fs::create_dir_all(&base).unwrap();
    let out = base.join("two.mcap").display().to_string();
    let args =
        ["collect", "--env", "nav", "--policy", "random", "--episodes", "4000", "--num-envs", "16", "--out", &out];
    let first = Command::new(env!("CARGO_BIN_EXE_wgrl"))
        .args(args)
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    let lock = format!("{out}.lock");
    let start = std::time::Instant::now();
    while !Path::new(&lock).exists() {
        assert!(start.elapsed() < Duration::from_secs(60), "the first writer never took its lock");
        std::thread::sleep(Duration::from_millis(5));
    }
    let second = wgrl(&args);
    let err = String::from_utf8_lossy(&second.stderr);
    assert!(
        !second.status.success() && err.contains("being written by another process") && err.contains("two.mcap.lock"),
        "{err}"
    );
    assert!(first.wait_with_output().unwrap().status.success());
    assert_eq!(episodes_in(Path::new(&out)), Some(4000));
    assert!(!Path::new(&lock).exists(), "the lock goes with its writer");
    // A run directory too: a second `wgrl train` into it is refused.
    let run = base.join("run");
    let cfg = base.join("slow.toml");
    std::fs::write(
        &cfg,
        "[train]\nenv_steps = 100000000\nlearning_starts = 50\n[sac]\nhidden = [16]\nbatch_size = 16\n",
    )
    .unwrap();
    let r = run.display().to_string();
    let c = cfg.display().to_string();
    let mut trainer = Command::new(env!("CARGO_BIN_EXE_wgrl"))
        .args(["train", "--env", "pendulum", "--algo", "sac", "--config", &c, "--out", &r])
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    while !run.join("train.lock").exists() {
        std::thread::sleep(Duration::from_millis(5));
    }
    let o = wgrl(&["train", "--env", "pendulum", "--algo", "sac", "--resume", &r]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success() && err.contains("being written by another process"), "{err}");
    let _ = trainer.kill();
    let _ = trainer.wait();
}

/// Every checkpoint file cut short or with bytes flipped: `wgrl eval` and `wgrl train --resume`
/// refuse it with an error naming the file (exit code 1), never a panic.
#[test]
fn damaged_checkpoints_are_refused_by_name() {
    let base = std::env::temp_dir().join(format!("wgrl-crash-ck-{}", std::process::id()));
    std::fs::create_dir_all(&base).unwrap();
    let cfg = base.join("sac.toml");
    // Online SAC, so the checkpoint holds the replay buffer too.
    std::fs::write(
        &cfg,
        "[train]\nenv_steps = 300\nlearning_starts = 100\neval_episodes = 1\n[sac]\nhidden = [16]\nbatch_size = 16\n",
    )
    .unwrap();
    let run = base.join("run");
    let (r, c) = (run.display().to_string(), cfg.display().to_string());
    assert!(wgrl(&["train", "--env", "pendulum", "--algo", "sac", "--config", &c, "--out", &r]).status.success());
    let ck = run.join("checkpoint");
    let mut names: Vec<String> =
        std::fs::read_dir(&ck).unwrap().map(|e| e.unwrap().file_name().to_string_lossy().to_string()).collect();
    names.sort();
    assert!(names.contains(&"replay.bin".to_string()) && names.iter().any(|n| n.ends_with(".bpk")), "{names:?}");
    let mut cases = 0;
    for name in &names {
        let path = ck.join(name);
        let good = std::fs::read(&path).unwrap();
        let mut flipped = good.clone();
        for k in [3, good.len() / 3, good.len() / 2] {
            flipped[k] ^= 0xa5;
        }
        for bad in [good[..good.len() / 2].to_vec(), good[..7.min(good.len())].to_vec(), flipped] {
            std::fs::write(&path, &bad).unwrap();
            for args in [
                vec!["eval", "--env", "pendulum", "--checkpoint", &r, "--episodes", "1"],
                vec!["train", "--env", "pendulum", "--algo", "sac", "--resume", &r, "--steps", "310"],
            ] {
                let o = wgrl(&args);
                let err = String::from_utf8_lossy(&o.stderr);
                // Flipped bits in a tensor's data (no checksum) may still load: that is not a panic.
                if o.status.success() {
                    continue;
                }
                assert_eq!(o.status.code(), Some(1), "{name} {:?}: {err}", args[0]);
                assert!(err.contains(name.as_str()) || err.contains("checkpoint"), "{name} {:?}: {err}", args[0]);
                cases += 1;
            }
            std::fs::write(&path, &good).unwrap();
        }
    }
    eprintln!("{cases} damaged-checkpoint cases refused by name, of {} tried", names.len() * 6);
    assert!(cases >= names.len() * 4, "every cut file is refused ({cases})");
}

/// A full disk (a 2 MiB tmpfs, where this process may mount one): `collect`, `dataset export`
/// and `train`'s checkpoints fail with an error that says so, nothing appears under a final
/// name, no temporary is left behind, and a collection's `.partial` keeps its complete episodes.
#[test]
fn a_full_disk_fails_clearly_and_leaves_no_half_file() {
    let disk = std::env::temp_dir().join(format!("wgrl-full-{}", std::process::id()));
    std::fs::create_dir_all(&disk).unwrap();
    let d = disk.display().to_string();
    if !Command::new("mount").args(["-t", "tmpfs", "-o", "size=2m", "tmpfs", &d]).status().is_ok_and(|s| s.success()) {
        eprintln!("SKIP a_full_disk_fails_clearly_and_leaves_no_half_file: cannot mount a tmpfs (not root?)");
        return;
    }
    struct Unmount(String);
    impl Drop for Unmount {
        fn drop(&mut self) {
            let _ = Command::new("umount").arg(&self.0).status();
        }
    }
    let _unmount = Unmount(d.clone());
    let full = |o: &std::process::Output, what: &str| {
        let err = String::from_utf8_lossy(&o.stderr);
        assert!(!o.status.success(), "{what} succeeded on a full disk");
        assert!(err.contains("No space left on device"), "{what}: {err}");
        assert_eq!(err.matches("No space left on device").count(), 1, "{what} says it once: {err}");
    };
    let out = disk.join("nav.mcap");
    let o = wgrl(&[
        "collect",
        "--env",
        "nav",
        "--policy",
        "random",
        "--episodes",
        "400",
        "--num-envs",
        "16",
        "--out",
        out.to_str().unwrap(),
    ]);
    full(&o, "collect");
    assert!(!out.exists());
    let kept = wgrl_data::read(&disk.join("nav.mcap.partial")).unwrap();
    assert!(!kept.episodes.is_empty() && kept.damage.is_some(), "the partial keeps its complete episodes");
    std::fs::remove_file(disk.join("nav.mcap.partial")).unwrap();

    let source = std::env::temp_dir().join(format!("wgrl-full-src-{}.mcap", std::process::id()));
    assert!(wgrl(&["dataset", "make", "--env", "nav", "--kind", "mixed", "--out", source.to_str().unwrap()])
        .status
        .success());
    let npz = disk.join("nav.npz");
    full(
        &wgrl(&["dataset", "export", source.to_str().unwrap(), "--format", "npz", "--out", npz.to_str().unwrap()]),
        "export",
    );
    let left: Vec<_> = std::fs::read_dir(&disk).unwrap().map(|e| e.unwrap().file_name()).collect();
    assert!(left.is_empty(), "export left {left:?}");

    let cfg = std::env::temp_dir().join(format!("wgrl-full-{}.toml", std::process::id()));
    std::fs::write(&cfg, "[train]\nenv_steps = 300\nlearning_starts = 100\neval_episodes = 1\ncheckpoint_every = 100\n[sac]\nhidden = [256, 256]\nbatch_size = 16\n").unwrap();
    let run = disk.join("run");
    let o = wgrl(&[
        "train",
        "--env",
        "pendulum",
        "--algo",
        "sac",
        "--config",
        cfg.to_str().unwrap(),
        "--out",
        run.to_str().unwrap(),
    ]);
    full(&o, "train");
    assert!(!run.join("checkpoint").exists() && !run.join("summary.json").exists());
    let stray: Vec<_> = std::fs::read_dir(run.join("checkpoint.tmp"))
        .map(|d| {
            d.map(|e| e.unwrap().file_name().to_string_lossy().to_string()).filter(|n| n.contains(".tmp")).collect()
        })
        .unwrap_or_default();
    assert!(stray.is_empty(), "temporaries left: {stray:?}");
}

/// `kill -9` during `wgrl render` (on whatever adapter exists): a GIF is absent or whole, a
/// directory of PNG frames is absent or holds every frame; a rerun writes the whole output.
#[test]
fn a_killed_render_leaves_whole_output_or_none() {
    if wgrl_engine::testing::gpu_or_skip("a_killed_render_leaves_whole_output_or_none").is_none() {
        return;
    }
    let kills: usize = wgrl_engine::testing::count_from_env("WGRL_KILLS", 6) / 2 + 1;
    let base = std::env::temp_dir().join(format!("wgrl-crash-render-{}", std::process::id()));
    std::fs::create_dir_all(&base).unwrap();
    let (gif, pngs) = (base.join("r.gif"), base.join("frames"));
    let render = |out: &Path| {
        let mut c = Command::new(env!("CARGO_BIN_EXE_wgrl"));
        c.args([
            "render",
            "--env",
            "pendulum",
            "--policy",
            "random",
            "--episodes",
            "2",
            "--num-envs",
            "2",
            "--size",
            "32x32",
        ]);
        if out.extension().is_some_and(|e| e == "gif") {
            c.arg("--grid"); // one GIF of both envs
        }
        c.arg("--out").arg(out).stdout(Stdio::null()).stderr(Stdio::null());
        c
    };
    let whole_gif = |p: &Path| {
        let d = gif::DecodeOptions::new().read_info(std::fs::File::open(p).unwrap());
        let mut d = d.expect("a finished GIF decodes");
        let mut frames = 0;
        while d.read_next_frame().unwrap().is_some() {
            frames += 1;
        }
        frames
    };
    let frames_in = |p: &Path| -> usize {
        (0..2).map(|k| std::fs::read_dir(p.join(format!("episode_{k}"))).map_or(0, |d| d.count())).sum()
    };
    let start = std::time::Instant::now();
    assert!(render(&gif).status().unwrap().success() && render(&pngs).status().unwrap().success());
    let took = (start.elapsed().as_millis() as u64 / 2).max(20);
    let (gif_frames, png_frames) = (whole_gif(&gif), frames_in(&pngs));
    assert_eq!(png_frames, 400);
    let mut x: u64 = 0x1234_5678_9abc_def1;
    for _ in 0..kills {
        for out in [&gif, &pngs] {
            let _ = std::fs::remove_file(out);
            let _ = std::fs::remove_dir_all(out);
            x = x.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
            let mut child = render(out).spawn().unwrap();
            std::thread::sleep(Duration::from_millis(5 + (x >> 33) % took));
            let _ = child.kill();
            let _ = child.wait();
            if out.exists() {
                match out == &gif {
                    true => assert_eq!(whole_gif(out), gif_frames, "a GIF under its name is whole"),
                    false => assert_eq!(frames_in(out), png_frames, "a frames directory under its name is whole"),
                }
            }
            assert!(render(out).status().unwrap().success(), "the rerun after a kill");
        }
    }
    assert_eq!((whole_gif(&gif), frames_in(&pngs)), (gif_frames, png_frames));
}

/// A GPU device lost mid-run (`WGRL_INJECT_DEVICE_LOSS`: wgpu's `Device::destroy`, a real loss
/// as a driver reset makes one, at the 100th batched env step): `wgrl train` stops with an error
/// saying so and exit code 1, not a panic; the last checkpoint (env step 200 of 4 envs) is intact
/// and `--resume` on a fresh device finishes the run.
#[test]
fn a_lost_gpu_device_is_an_error_and_the_checkpoint_survives() {
    if wgrl_engine::testing::gpu_or_skip("a_lost_gpu_device_is_an_error_and_the_checkpoint_survives").is_none() {
        return;
    }
    let base = std::env::temp_dir().join(format!("wgrl-device-lost-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&base);
    std::fs::create_dir_all(&base).unwrap();
    let config = base.join("sac.toml");
    std::fs::write(
        &config,
        "[train]\nenv_steps = 600\nnum_envs = 4\nlearning_starts = 100\nupdates_per_step = 0.25\n\
         eval_every = 600\neval_episodes = 2\nlog_every = 100\ncheckpoint_every = 200\n\
         [sac]\nhidden = [8]\nbatch_size = 16\n",
    )
    .unwrap();
    let run = base.join("run");
    let train = || {
        let mut c = Command::new(env!("CARGO_BIN_EXE_wgrl"));
        c.args(["train", "--env", "pendulum", "--algo", "sac", "--backend", "gpu"]);
        c
    };
    let lost = train()
        .arg("--config")
        .arg(&config)
        .arg("--out")
        .arg(&run)
        .env("WGRL_INJECT_DEVICE_LOSS", "100")
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&lost.stderr);
    assert_eq!(lost.status.code(), Some(1), "{err}");
    assert!(err.contains("GPU device lost") && !err.contains("panicked"), "{err}");
    assert_eq!(progress(&run)["env_steps"], 200, "the last checkpoint");
    let resumed = train().arg("--resume").arg(&run).output().unwrap();
    assert!(resumed.status.success(), "{}", String::from_utf8_lossy(&resumed.stderr));
    let summary: Value = serde_json::from_str(&std::fs::read_to_string(run.join("summary.json")).unwrap()).unwrap();
    assert_eq!(summary["env_steps"], 600);
    std::fs::remove_dir_all(&base).unwrap();
}
