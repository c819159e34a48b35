//! Offscreen rendering: golden frames per env (on whatever adapter exists; lavapipe in CI), and
//! `wgrl render`'s GIF, PNG, MCAP and replay outputs.
//!
//! The golden frames are `tests/data/golden/<env>.png`; `WGRL_BLESS=1` rewrites them.

use base64::Engine as _;
use std::process::{Command, Output};
use wgrl_engine::render::{Image, Renderer};
use wgrl_engine::{Backend, Policy, View};

const GOLDEN: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/tests/data/golden");

fn decode_png(bytes: &[u8]) -> Image {
    let mut dec = png::Decoder::new(std::io::Cursor::new(bytes)).read_info().unwrap();
    let mut buf = vec![0; dec.output_buffer_size().unwrap()];
    let info = dec.next_frame(&mut buf).unwrap();
    assert_eq!(info.color_type, png::ColorType::Rgba);
    Image { width: info.width, height: info.height, rgba: buf[..info.buffer_size()].to_vec() }
}

fn encode_png(img: &Image) -> Vec<u8> {
    let mut out = Vec::new();
    let mut enc = png::Encoder::new(&mut out, img.width, img.height);
    enc.set_color(png::ColorType::Rgba);
    enc.set_depth(png::BitDepth::Eight);
    enc.write_header().unwrap().write_image_data(&img.rgba).unwrap();
    out
}

/// A fixed state of each env (seed 0, 12 expert steps on the CPU) rendered at 96x72.
fn frame(ctx: &'static wgrl_engine::GpuContext, name: &str, view: View) -> Image {
    let mut env = wgrl_envs::make(name, 1, 0, Backend::Cpu).unwrap();
    env.step_policy(Policy::Expert { noise: 0.0 }, 12).unwrap();
    let (scenes, cameras) = env.views(view).unwrap();
    let cameras: Vec<_> = cameras.into_iter().map(Option::unwrap).collect();
    let mut r = Renderer::new(ctx, 96, 72, 1).unwrap();
    r.render(&scenes, &cameras).unwrap().remove(0)
}

/// Per-pixel comparison as wgpu's examples do it: drivers differ at triangle edges, so a few
/// pixels may differ a lot and the rest a little.
fn compare(name: &str, got: &Image, want: &Image) {
    assert_eq!((got.width, got.height), (want.width, want.height), "{name}: size");
    let px = got.rgba.len() / 4;
    let diffs: Vec<u8> = got
        .rgba
        .chunks(4)
        .zip(want.rgba.chunks(4))
        .map(|(a, b)| (0..3).map(|k| a[k].abs_diff(b[k])).max().unwrap())
        .collect();
    let far = diffs.iter().filter(|&&d| d > 24).count();
    let mean = diffs.iter().map(|&d| d as f64).sum::<f64>() / px as f64;
    println!("{name}: {far} of {px} pixels differ by more than 24, mean difference {mean:.2}");
    assert!(
        far * 50 <= px && mean <= 3.0,
        "{name}: frame differs from {GOLDEN}/{name}.png ({far} far pixels, mean {mean:.2})"
    );
}

#[test]
fn frames_match_the_golden_images() {
    let Some(Backend::Gpu(ctx)) = wgrl_engine::testing::gpu("golden frames") else { return };
    let bless = std::env::var("WGRL_BLESS").is_ok_and(|v| v == "1");
    for name in wgrl_envs::NAMES {
        let got = frame(ctx, name, View::Third);
        // Not blank: at least 1 % of the frame is something other than the background.
        let px = got.rgba.len() / 4;
        let background = got.rgba.chunks(4).filter(|p| p[..3] == got.rgba[..3]).count();
        assert!((px - background) * 100 > px, "{name}: frame is almost all background");
        let path = format!("{GOLDEN}/{name}.png");
        if bless {
            std::fs::create_dir_all(GOLDEN).unwrap();
            std::fs::write(&path, encode_png(&got)).unwrap();
            continue;
        }
        let want = decode_png(&std::fs::read(&path).unwrap_or_else(|e| panic!("{path}: {e} (WGRL_BLESS=1 writes it)")));
        compare(name, &got, &want);
    }
}

#[test]
fn wrist_cameras_exist_for_arm_tasks_only() {
    let Some(Backend::Gpu(ctx)) = wgrl_engine::testing::gpu("wrist camera") else { return };
    for name in ["insert-top", "insert-side", "drawer", "handover", "belt"] {
        let img = frame(ctx, name, View::Wrist);
        let background = img.rgba.chunks(4).filter(|p| p[..3] == img.rgba[..3]).count();
        assert!(background < img.rgba.len() / 4, "{name}: the wrist camera sees nothing");
    }
    for name in ["pendulum", "nav", "quadruped", "quadruped-nav"] {
        let mut env = wgrl_envs::make(name, 1, 0, Backend::Cpu).unwrap();
        assert_eq!(env.views(View::Wrist).unwrap().1, vec![None], "{name}");
    }
}

#[test]
fn a_batch_renders_each_env_in_its_own_tile() {
    let Some(Backend::Gpu(ctx)) = wgrl_engine::testing::gpu("tiled batch") else { return };
    // Tile k of a batch equals the same scene rendered alone.
    let mut env = wgrl_envs::make("insert-top", 5, 0, Backend::Cpu).unwrap();
    env.step_policy(Policy::Expert { noise: 0.0 }, 15).unwrap();
    let (scenes, cameras) = env.views(View::Third).unwrap();
    assert_eq!(scenes, env.scenes().unwrap());
    let cameras: Vec<_> = cameras.into_iter().map(Option::unwrap).collect();
    let mut batch = Renderer::new(ctx, 40, 30, 5).unwrap();
    let tiles = batch.render(&scenes, &cameras).unwrap();
    let mut single = Renderer::new(ctx, 40, 30, 1).unwrap();
    for k in 0..5 {
        let alone = single.render(&scenes[k..k + 1], &cameras[k..k + 1]).unwrap().remove(0);
        compare(&format!("tile {k}"), &tiles[k], &alone);
    }
    assert_ne!(tiles[0], tiles[1], "different envs, different frames");
    let err = batch.render(&vec![scenes[0].clone(); 10], &vec![cameras[0]; 10]).unwrap_err();
    assert!(err.to_string().contains("room for"), "{err}");
}

fn wgrl(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_wgrl")).args(args).output().expect("run wgrl")
}

fn tmp(name: &str) -> std::path::PathBuf {
    let dir = std::env::temp_dir().join(format!("wgrl-render-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    dir.join(name)
}

fn ok(o: &Output) {
    assert!(o.status.success(), "wgrl failed: {}", String::from_utf8_lossy(&o.stderr));
}

/// Lengths of the first `n` episodes of env 0 of a one-env batch under the expert.
fn expert_lengths(name: &str, n: usize) -> Vec<usize> {
    let mut env = wgrl_envs::make(name, 1, 0, Backend::Cpu).unwrap();
    let mut out = Vec::new();
    while out.len() < n {
        env.step_policy(Policy::Expert { noise: 0.0 }, 1).unwrap();
        let o = env.outputs().unwrap();
        if o.done(0) {
            out.push(o.episodes[0].final_length as usize);
        }
    }
    out
}

#[test]
fn gifs_hold_one_frame_per_step_of_each_episode() {
    if wgrl_engine::testing::gpu("render gif").is_none() {
        return;
    }
    let path = tmp("ep.gif");
    let o = wgrl(
        &["render", "--env", "drawer", "--episodes", "2", "--size", "48x32", "--backend", "cpu", "--out"]
            .into_iter()
            .chain([path.to_str().unwrap()])
            .collect::<Vec<_>>(),
    );
    ok(&o);
    for (k, len) in expert_lengths("drawer", 2).into_iter().enumerate() {
        let file = std::fs::File::open(tmp(&format!("ep-{k}.gif"))).unwrap();
        let mut dec = gif::DecodeOptions::new().read_info(file).unwrap();
        assert_eq!((dec.width(), dec.height()), (48, 32));
        let mut frames = 0;
        while let Some(f) = dec.read_next_frame().unwrap() {
            assert_eq!(f.delay, 10, "10 Hz control: 10 cs a frame");
            frames += 1;
        }
        assert_eq!(frames, len, "episode {k}");
    }
    // A grid of 4 envs: 2x2 tiles.
    let grid = tmp("grid.gif");
    ok(&wgrl(&[
        "render",
        "--env",
        "nav",
        "--num-envs",
        "4",
        "--grid",
        "--size",
        "20x10",
        "--out",
        grid.to_str().unwrap(),
    ]));
    let dec = gif::DecodeOptions::new().read_info(std::fs::File::open(&grid).unwrap()).unwrap();
    assert_eq!((dec.width(), dec.height()), (40, 20));
}

#[test]
fn mcap_frames_are_foxglove_compressed_images() {
    if wgrl_engine::testing::gpu("render mcap").is_none() {
        return;
    }
    let path = tmp("cam.mcap");
    ok(&wgrl(&["render", "--env", "handover", "--size", "32x24", "--backend", "cpu", "--out", path.to_str().unwrap()]));
    let bytes = std::fs::read(&path).unwrap();
    let schema_text = wgrl_cli_schema(&bytes);
    let schema: serde_json::Value = serde_json::from_str(&schema_text).unwrap();
    assert_eq!(schema["title"], "foxglove.CompressedImage");
    let props = schema["properties"].as_object().unwrap();
    let mut count = 0;
    let mut last = None;
    for msg in mcap::MessageStream::new(&bytes).unwrap() {
        let msg = msg.unwrap();
        assert_eq!(msg.channel.topic, "/camera");
        assert_eq!(msg.channel.message_encoding, "json");
        let schema = msg.channel.schema.as_ref().unwrap();
        assert_eq!((schema.name.as_str(), schema.encoding.as_str()), ("foxglove.CompressedImage", "jsonschema"));
        let v: serde_json::Value = serde_json::from_slice(&msg.data).unwrap();
        let img = check_image_message(&v, props);
        assert_eq!((img.width, img.height), (32, 24));
        let t = v["timestamp"]["sec"].as_u64().unwrap() * 1_000_000_000 + v["timestamp"]["nsec"].as_u64().unwrap();
        assert_eq!(t, msg.log_time);
        if let Some(prev) = last {
            assert!(t > prev, "timestamps increase");
        }
        last = Some(t);
        count += 1;
    }
    assert_eq!(count, expert_lengths("handover", 1)[0]);
}

/// Checks a message against the `foxglove.CompressedImage` schema's properties (every field
/// there with its type, nothing else) and decodes its PNG.
fn check_image_message(v: &serde_json::Value, props: &serde_json::Map<String, serde_json::Value>) -> Image {
    {
        let obj = v.as_object().unwrap();
        assert_eq!(obj.len(), props.len(), "{v}");
        for (k, p) in props {
            let x = &obj[k];
            match p["type"].as_str().unwrap() {
                "string" => assert!(x.is_string(), "{k}"),
                "object" => {
                    for (sub, sp) in p["properties"].as_object().unwrap() {
                        assert_eq!(sp["type"], "integer");
                        let n = x[sub].as_u64().unwrap();
                        assert!(sp.get("maximum").is_none_or(|m| n <= m.as_u64().unwrap()));
                    }
                }
                t => panic!("unexpected schema type {t}"),
            }
        }
    }
    assert_eq!(v["format"], "png");
    let png = base64::engine::general_purpose::STANDARD.decode(v["data"].as_str().unwrap()).unwrap();
    decode_png(&png)
}

#[test]
fn collected_datasets_carry_camera_frames_beside_the_steps() {
    if wgrl_engine::testing::gpu("collect with a camera").is_none() {
        return;
    }
    let path = tmp("with-camera.mcap");
    ok(&wgrl(
        &["collect", "--env", "insert-top", "--episodes", "3", "--num-envs", "2", "--camera", "wrist"]
            .into_iter()
            .chain(["--size", "24x16", "--backend", "cpu", "--out", path.to_str().unwrap()])
            .collect::<Vec<_>>(),
    ));
    let bytes = std::fs::read(&path).unwrap();
    let schema: serde_json::Value = serde_json::from_str(wgrl_data::foxglove::COMPRESSED_IMAGE_SCHEMA).unwrap();
    let props = schema["properties"].as_object().unwrap();
    let (mut steps, mut frames) = (std::collections::BTreeSet::new(), std::collections::BTreeSet::new());
    for msg in mcap::MessageStream::new(&bytes).unwrap() {
        let msg = msg.unwrap();
        let v: serde_json::Value = serde_json::from_slice(&msg.data).unwrap();
        match msg.channel.topic.as_str() {
            "/rl/step" => {
                steps.insert((v["env"].as_u64().unwrap(), msg.log_time));
            }
            "/camera" => {
                assert_eq!(msg.channel.schema.as_ref().unwrap().name, "foxglove.CompressedImage");
                let img = check_image_message(&v, props);
                assert_eq!((img.width, img.height), (24, 16));
                let env: u64 = v["frame_id"].as_str().unwrap().trim_start_matches("env").parse().unwrap();
                frames.insert((env, msg.log_time));
            }
            _ => {}
        }
    }
    assert!(!steps.is_empty());
    assert_eq!(frames, steps, "one frame per step, at the step's time, of the step's env");
    // The dataset reads back as before.
    assert_eq!(wgrl_data::read(&path).unwrap().episodes.len(), 3);
}

/// The schema text of the file's first schema record.
fn wgrl_cli_schema(bytes: &[u8]) -> String {
    for rec in mcap::read::LinearReader::new(bytes).unwrap() {
        if let mcap::records::Record::Schema { data, .. } = rec.unwrap() {
            return String::from_utf8(data.into_owned()).unwrap();
        }
    }
    panic!("no schema record");
}

#[test]
fn a_recorded_episode_replays_into_frames() {
    if wgrl_engine::testing::gpu("render from a dataset").is_none() {
        return;
    }
    let data = tmp("data.mcap");
    ok(&wgrl(
        &["collect", "--env", "insert-side", "--policy", "expert", "--noise", "0.05", "--episodes", "3"]
            .into_iter()
            .chain(["--num-envs", "2", "--seed", "4", "--backend", "cpu", "--out", data.to_str().unwrap()])
            .collect::<Vec<_>>(),
    ));
    let dataset = wgrl_data::read(&data).unwrap();
    let dir = tmp("replay");
    let o = wgrl(&[
        "render",
        "--from",
        data.to_str().unwrap(),
        "--episode",
        "2",
        "--size",
        "16x16",
        "--out",
        dir.to_str().unwrap(),
    ]);
    ok(&o);
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert!(!stderr.contains("drifted"), "the replay left the recording: {stderr}");
    let frames = std::fs::read_dir(dir.join("episode_0")).unwrap().count();
    assert_eq!(frames, dataset.episodes[2].len());
    let o = wgrl(&["render", "--from", data.to_str().unwrap(), "--episode", "9", "--out", dir.to_str().unwrap()]);
    assert!(String::from_utf8_lossy(&o.stderr).contains("holds 3 episodes"));
    let o = wgrl(&["render", "--env", "nav", "--camera", "wrist", "--out", dir.to_str().unwrap()]);
    assert!(String::from_utf8_lossy(&o.stderr).contains("nav has no Wrist camera"));
}
