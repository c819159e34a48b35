//! MCAP datasets: collect -> read gives back exactly the transitions the envs produced, every
//! message validates against its declared schema, damaged files keep their complete episodes,
//! transforms and exports keep what they say, and outside readers (NumPy, h5py and Minari, the
//! official `mcap` reader with its ROS 2 decoder) read the files.

use serde_json::Value;
use std::sync::atomic::AtomicBool;
use wgrl_data::cdr::STEP_MSG;
use wgrl_data::{collect, read, summary, ActionSource, Recorder, RunInfo, StepEncoding, EPISODE_SCHEMA, STEP_SCHEMA};
use wgrl_engine::{Backend, Policy};

fn tmp(name: &str) -> std::path::PathBuf {
    let dir = std::env::temp_dir().join(format!("wgrl-dataset-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    dir.join(name)
}

/// Records `episodes` episodes of `name` under `policy` and returns the file.
fn record(name: &str, file: &str, n: usize, episodes: usize, policy: Policy) -> std::path::PathBuf {
    record_as(name, file, n, episodes, policy, StepEncoding::Json)
}

fn record_as(
    name: &str,
    file: &str,
    n: usize,
    episodes: usize,
    policy: Policy,
    encoding: StepEncoding,
) -> std::path::PathBuf {
    let path = tmp(file);
    let mut env = wgrl_envs::make(name, n, 3, Backend::Cpu).unwrap();
    let info = RunInfo { encoding, ..RunInfo::new(env.as_ref(), 3, "test", 0.0) };
    let mut rec = Recorder::create(&path, info, &serde_json::json!({"test": true})).unwrap();
    let stats =
        collect(env.as_mut(), ActionSource::Runtime(policy), None, false, episodes, &mut rec, &AtomicBool::new(false))
            .unwrap();
    assert_eq!(stats.episodes, episodes);
    rec.finish().unwrap();
    path
}

/// The same run, stepped by hand: per (env, episode), the observations (the terminal ones
/// included), actions and rewards.
struct Expected {
    obs: Vec<f32>,
    priv_obs: Vec<f32>,
    actions: Vec<f32>,
    rewards: Vec<f32>,
}

fn rerun(name: &str, n: usize, steps: usize, policy: Policy) -> std::collections::HashMap<(u32, u32), Expected> {
    let mut env = wgrl_envs::make(name, n, 3, Backend::Cpu).unwrap();
    let (od, pd, ad) = (env.spec().obs_dim(), env.spec().priv_dim(), env.spec().action_dim());
    let mut runs: Vec<Expected> = (0..n)
        .map(|i| Expected {
            obs: env.outputs().unwrap().obs[i * od..(i + 1) * od].to_vec(),
            priv_obs: env.outputs().unwrap().priv_obs[i * pd..(i + 1) * pd].to_vec(),
            actions: vec![],
            rewards: vec![],
        })
        .collect();
    let mut done = std::collections::HashMap::new();
    for _ in 0..steps {
        env.step_policy(policy, 1).unwrap();
        let out = env.outputs().unwrap();
        for (i, r) in runs.iter_mut().enumerate() {
            r.actions.extend_from_slice(&out.actions[i * ad..(i + 1) * ad]);
            r.rewards.push(out.reward[i]);
            if out.done(i) {
                r.obs.extend_from_slice(&out.final_obs[i * od..(i + 1) * od]);
                r.priv_obs.extend_from_slice(&out.final_priv_obs[i * pd..(i + 1) * pd]);
                let next = Expected {
                    obs: out.obs[i * od..(i + 1) * od].to_vec(),
                    priv_obs: out.priv_obs[i * pd..(i + 1) * pd].to_vec(),
                    actions: vec![],
                    rewards: vec![],
                };
                done.insert((i as u32, out.episodes[i].index - 1), std::mem::replace(r, next));
            } else {
                r.obs.extend_from_slice(&out.obs[i * od..(i + 1) * od]);
                r.priv_obs.extend_from_slice(&out.priv_obs[i * pd..(i + 1) * pd]);
            }
        }
    }
    done
}

#[test]
fn collect_then_read_gives_back_the_exact_transitions() {
    for (name, policy) in [("pendulum", Policy::Random), ("nav", Policy::Expert { noise: 0.3 })] {
        let path = record(name, &format!("{name}.mcap"), 8, 20, policy);
        let d = read(&path).unwrap();
        assert!(d.damage.is_none(), "{:?}", d.damage);
        assert_eq!(d.episodes.len(), 20);
        assert_eq!(d.info.env, name);
        let longest = d.episodes.iter().map(|e| e.start_step as usize + e.len()).max().unwrap();
        let want = rerun(name, 8, longest, policy);
        for e in &d.episodes {
            let w = &want[&(e.env_index, e.index)];
            // Bit-exact: JSON carries the shortest representation that round-trips f32.
            assert_eq!(e.obs, w.obs, "{name} env {} episode {}: obs", e.env_index, e.index);
            assert_eq!(e.priv_obs, w.priv_obs, "{name}: privileged obs, the terminal one included");
            assert_eq!(e.actions, w.actions, "{name}: actions");
            assert_eq!(e.rewards, w.rewards, "{name}: rewards");
            assert_eq!(e.obs.len(), (e.len() + 1) * d.info.obs_dim);
            assert_eq!(e.priv_obs.len(), (e.len() + 1) * d.info.priv_dim);
        }
        let s = summary(&d);
        assert_eq!(s["episodes"], 20);
        assert_eq!(s["steps"].as_u64().unwrap() as usize, d.steps());
    }
}

/// The subset of JSON Schema the declared schemas use: `type`, `properties` (and nothing
/// else: every key must be declared), `required`, `items`, `enum`, `minimum`, `maximum` and
/// `$ref` into the root's `$defs`.
fn validate(schema: &Value, v: &Value) {
    if let Err(e) = conforms(schema, schema, v, "$") {
        panic!("{e}");
    }
}

fn conforms(root: &Value, schema: &Value, v: &Value, at: &str) -> Result<(), String> {
    if let Some(r) = schema["$ref"].as_str() {
        let name = r.strip_prefix("#/$defs/").ok_or(format!("{at}: $ref {r}"))?;
        return conforms(root, &root["$defs"][name], v, at);
    }
    let ok = match schema["type"].as_str().ok_or(format!("{at}: no type in {schema}"))? {
        "object" => v.is_object(),
        "array" => v.is_array(),
        "string" => v.is_string(),
        "integer" => v.is_u64() || v.is_i64(),
        "number" => v.is_number(),
        "boolean" => v.is_boolean(),
        t => return Err(format!("{at}: schema type {t}")),
    };
    if !ok {
        return Err(format!("{at} = {v} is not of type {}", schema["type"]));
    }
    if let Some(allowed) = schema["enum"].as_array() {
        if !allowed.contains(v) {
            return Err(format!("{at} = {v} is not one of {allowed:?}"));
        }
    }
    let x = v.as_f64();
    if let (Some(x), Some(lo)) = (x, schema["minimum"].as_f64()) {
        if x < lo {
            return Err(format!("{at} = {x} < {lo}"));
        }
    }
    if let (Some(x), Some(hi)) = (x, schema["maximum"].as_f64()) {
        if x > hi {
            return Err(format!("{at} = {x} > {hi}"));
        }
    }
    if let Some(obj) = v.as_object() {
        for r in schema["required"].as_array().into_iter().flatten() {
            if !obj.contains_key(r.as_str().unwrap()) {
                return Err(format!("{at}: missing {r}"));
            }
        }
        let props = schema["properties"].as_object().ok_or(format!("{at}: no properties"))?;
        for (k, x) in obj {
            let p = props.get(k).ok_or(format!("{at}.{k} is not in the schema"))?;
            conforms(root, p, x, &format!("{at}.{k}"))?;
        }
    }
    if let (Some(items), Some(list)) = (schema.get("items"), v.as_array()) {
        for (i, x) in list.iter().enumerate() {
            conforms(root, items, x, &format!("{at}[{i}]"))?;
        }
    }
    Ok(())
}

#[test]
fn every_envs_scene_conforms_to_the_scene_schema_and_broken_ones_do_not() {
    let schema: Value = serde_json::from_str(wgrl_data::foxglove::SCENE_UPDATE_SCHEMA).unwrap();
    // Every env's first scene conforms; together they hold every kind of primitive wgrl writes.
    let (mut kinds, mut belt) = (std::collections::BTreeSet::new(), Value::Null);
    for name in wgrl_envs::NAMES {
        let scene = wgrl_envs::make(name, 1, 0, Backend::Cpu).unwrap().scenes().unwrap().remove(0);
        let msg = wgrl_data::foxglove::scene_message(&scene, "env0", [0.0; 3], 1_500_000_000);
        let msg: Value = serde_json::from_slice(&msg).unwrap();
        assert_eq!(conforms(&schema, &schema, &msg, "$"), Ok(()), "{name}");
        for kind in ["cubes", "spheres", "cylinders", "lines"] {
            if !msg["entities"][0][kind].as_array().unwrap().is_empty() {
                kinds.insert(kind);
            }
        }
        if *name == "belt" {
            belt = msg;
        }
    }
    assert_eq!(kinds.len(), 4, "{kinds:?}");
    // Belt's scene has cubes and its belt, a line strip.
    let broken = |edit: &dyn Fn(&mut Value)| {
        let mut m = belt.clone();
        edit(&mut m);
        conforms(&schema, &schema, &m, "$").unwrap_err()
    };
    let e = broken(&|m| drop(m["entities"][0].as_object_mut().unwrap().remove("lifetime")));
    assert_eq!(e, "$.entities[0]: missing \"lifetime\"");
    let e = broken(&|m| m["entities"][0]["timestamp"]["nsec"] = 1_000_000_000.into());
    assert!(e.contains("$.entities[0].timestamp.nsec = 1000000000 > 999999999"), "{e}");
    let e = broken(&|m| m["entities"][0]["cubes"][0]["color"]["r"] = "red".into());
    assert!(e.contains("$.entities[0].cubes[0].color.r = \"red\" is not of type"), "{e}");
    let e = broken(&|m| m["entities"][0]["cubes"][0]["size"]["w"] = 1.0.into());
    assert!(e.contains("size.w is not in the schema"), "{e}");
    let e = broken(&|m| m["entities"][0]["lines"][0]["type"] = 3.into());
    assert!(e.contains("$.entities[0].lines[0].type = 3 is not one of"), "{e}");
}

#[test]
fn every_message_validates_against_its_schema() {
    let path = record("nav", "schema.mcap", 4, 6, Policy::Random);
    let bytes = std::fs::read(&path).unwrap();
    let (step, episode): (Value, Value) =
        (serde_json::from_str(STEP_SCHEMA).unwrap(), serde_json::from_str(EPISODE_SCHEMA).unwrap());
    let mut seen = 0;
    for m in mcap::MessageStream::new(&bytes).unwrap() {
        let m = m.unwrap();
        let schema = m.channel.schema.as_ref().unwrap();
        assert_eq!(schema.encoding, "jsonschema");
        assert_eq!(m.channel.message_encoding, "json");
        let declared: Value = serde_json::from_slice(&schema.data).unwrap();
        let v: Value = serde_json::from_slice(&m.data).unwrap();
        validate(&declared, &v);
        assert_eq!(&declared, if schema.name == "wgrl.Step" { &step } else { &episode });
        seen += 1;
    }
    let summary = mcap::Summary::read(&bytes).unwrap().unwrap();
    assert_eq!(seen as u64, summary.stats.unwrap().message_count);
    assert_eq!(summary.metadata_indexes.len(), 6, "one Metadata record per episode");
    assert_eq!(summary.attachment_indexes[0].name, "config.json");
}

#[test]
fn gpu_collection_in_blocks_records_what_stepping_one_at_a_time_does() {
    let Some(backend) = wgrl_engine::testing::gpu("collect in blocks") else { return };
    // With scenes the collector steps one at a time (it looks at every state); without, a
    // runtime policy on the GPU runs blocks of steps per readback. Same run, same episodes.
    let run = |scenes: bool| {
        let path = tmp(&format!("gpu-blocks-{scenes}.mcap"));
        let mut env = wgrl_envs::make("nav", 16, 5, backend).unwrap();
        let mut rec =
            Recorder::create(&path, RunInfo::new(env.as_ref(), 5, "test", 0.3), &serde_json::json!({})).unwrap();
        let policy = ActionSource::Runtime(Policy::Expert { noise: 0.3 });
        let stats = collect(env.as_mut(), policy, None, scenes, 40, &mut rec, &AtomicBool::new(false)).unwrap();
        assert_eq!(stats.episodes, 40);
        rec.finish().unwrap();
        read(&path).unwrap().episodes
    };
    let (single, blocks) = (run(true), run(false));
    assert_eq!(single.len(), blocks.len());
    for (a, b) in single.iter().zip(&blocks) {
        assert_eq!((a.env_index, a.index, a.start_step), (b.env_index, b.index, b.start_step));
        assert_eq!((&a.obs, &a.priv_obs, &a.actions), (&b.obs, &b.priv_obs, &b.actions), "env {}", a.env_index);
        assert_eq!((&a.rewards, &a.success, a.terminated), (&b.rewards, &b.success, b.terminated));
    }
}

#[test]
fn a_truncated_file_keeps_its_complete_episodes() {
    // Random nav episodes run to the time limit: several 4 MiB chunks of messages.
    let path = record("nav", "whole.mcap", 16, 128, Policy::Random);
    let whole = read(&path).unwrap();
    let bytes = std::fs::read(&path).unwrap();
    for cut in [bytes.len() * 3 / 4, bytes.len() / 2] {
        let damaged = tmp("cut.mcap");
        std::fs::write(&damaged, &bytes[..cut]).unwrap();
        let d = read(&damaged).unwrap();
        let why = d.damage.clone().expect("damage reported");
        assert!(why.contains("complete episodes"), "{why}");
        assert!(
            !d.episodes.is_empty() && d.episodes.len() < whole.episodes.len(),
            "{} of {}",
            d.episodes.len(),
            whole.episodes.len()
        );
        assert_eq!(d.episodes[..], whole.episodes[..d.episodes.len()], "kept episodes are the whole file's first ones");
    }
    // One flipped bit inside a chunk's compressed data: the chunk's CRC catches it before any of
    // its records are used; the episodes completed in the chunks before it are kept.
    let chunks = mcap::Summary::read(&bytes).unwrap().unwrap().chunk_indexes;
    assert!(chunks.len() >= 3, "{} chunks", chunks.len());
    let hit = &chunks[chunks.len() - 2];
    let mut flipped = bytes.clone();
    flipped[(hit.chunk_start_offset + hit.chunk_length / 2) as usize] ^= 0x10;
    let damaged = tmp("flipped.mcap");
    std::fs::write(&damaged, &flipped).unwrap();
    let d = read(&damaged).unwrap();
    let why = d.damage.clone().expect("a flipped bit is reported");
    assert!(why.contains("complete episodes"), "{why}");
    assert!(d.episodes.len() < whole.episodes.len(), "{why}");
    assert_eq!(d.episodes[..], whole.episodes[..d.episodes.len()], "kept episodes are the whole file's first ones");
    // Intact data under a wrong CRC (the chunk header's `uncompressed_crc`, after the opcode,
    // the length and three u64 fields) is refused as well: the CRC is checked, not assumed.
    let mut wrong_crc = bytes.clone();
    wrong_crc[hit.chunk_start_offset as usize + 1 + 8 + 24] ^= 0x01;
    std::fs::write(&damaged, &wrong_crc).unwrap();
    let d = read(&damaged).unwrap();
    let why = d.damage.clone().expect("a wrong CRC is reported");
    assert!(why.contains("CRC") && why.contains("complete episodes"), "{why}");
    assert_eq!(d.episodes[..], whole.episodes[..d.episodes.len()]);
    assert!(d.episodes.len() < whole.episodes.len());
    let junk = tmp("junk.mcap");
    std::fs::write(&junk, b"not an mcap file").unwrap();
    let e = read(&junk).unwrap_err().to_string();
    assert!(e.contains("junk.mcap") && e.contains("MCAP"), "{e}");
}

fn synthetic(rewards: &[f32], success: bool) -> wgrl_data::Episode {
    let n = rewards.len();
    let mut s = vec![false; n];
    s[n - 1] = success;
    wgrl_data::Episode {
        env_index: 0,
        index: 0,
        obs: vec![0.0; n + 1],
        priv_obs: vec![0.0; n + 1],
        actions: vec![0.0; n],
        rewards: rewards.to_vec(),
        success: s,
        terminated: success,
        start_step: 0,
        frames: Vec::new(),
        scenes: Vec::new(),
    }
}

#[test]
fn returns_to_go_by_hand() {
    use wgrl_data::returns_to_go;
    // G2 = 3, G1 = 2 + 0.5 * 3 = 3.5, G0 = 1 + 0.5 * 3.5 = 2.75.
    assert_eq!(returns_to_go(&synthetic(&[1.0, 2.0, 3.0], false), 0.5), vec![2.75, 3.5, 3.0]);
    assert_eq!(returns_to_go(&synthetic(&[-1.0], true), 0.9), vec![-1.0]);
}

#[test]
fn filters_keep_exactly_what_they_say() {
    use wgrl_data::{successful, top_fraction, write};
    let eps: Vec<_> =
        [(&[1.0f32, 1.0][..], true), (&[5.0][..], false), (&[0.0, 0.0, 9.0][..], true), (&[2.0][..], false)]
            .iter()
            .enumerate()
            .map(|(k, (r, s))| wgrl_data::Episode { index: k as u32, ..synthetic(r, *s) })
            .collect();
    let idx = |v: Vec<wgrl_data::Episode>| v.iter().map(|e| e.index).collect::<Vec<_>>();
    assert_eq!(idx(successful(&eps)), [0, 2]);
    // Undiscounted returns 2, 5, 9, 2: the top half is episodes 1 and 2, in file order.
    assert_eq!(idx(top_fraction(&eps, 0.5, 1.0).unwrap()), [1, 2]);
    // With gamma 0.5 episode 2 is worth 9 / 4 = 2.25: the top quarter is episode 1 alone.
    assert_eq!(idx(top_fraction(&eps, 0.25, 0.5).unwrap()), [1]);
    assert!(top_fraction(&eps, 0.0, 1.0).is_err() && top_fraction(&eps, 1.5, 1.0).is_err());

    // On a real dataset, the filtered file holds exactly the successful episodes.
    let path = record("nav", "noisy.mcap", 16, 40, Policy::Expert { noise: 1.5 });
    let d = read(&path).unwrap();
    let wins = successful(&d.episodes);
    assert!(!wins.is_empty() && wins.len() < d.episodes.len(), "{} of {}", wins.len(), d.episodes.len());
    let out = tmp("wins.mcap");
    write(&out, &d.info, wins.clone(), &serde_json::json!({})).unwrap();
    assert_eq!(read(&out).unwrap().episodes, wins);
}

/// An `.npy` member of an `.npz`: (header dict, data bytes).
fn npy(zip: &mut zip::ZipArchive<std::fs::File>, name: &str) -> (String, Vec<u8>) {
    use std::io::Read;
    let mut bytes = Vec::new();
    zip.by_name(&format!("{name}.npy")).unwrap().read_to_end(&mut bytes).unwrap();
    assert_eq!(&bytes[..8], b"\x93NUMPY\x01\x00");
    let len = u16::from_le_bytes([bytes[8], bytes[9]]) as usize;
    assert_eq!((10 + len) % 64, 0, "header not 64-byte aligned");
    (String::from_utf8(bytes[10..10 + len].to_vec()).unwrap(), bytes[10 + len..].to_vec())
}

fn f32s(b: &[u8]) -> Vec<f32> {
    b.chunks_exact(4).map(|c| f32::from_le_bytes(c.try_into().unwrap())).collect()
}

#[test]
fn npz_export_holds_the_episodes() {
    let path = record("nav", "export.mcap", 8, 12, Policy::Expert { noise: 0.5 });
    let d = read(&path).unwrap();
    let out = tmp("export.npz");
    wgrl_data::export_npz(&d, &out).unwrap();
    let mut z = zip::ZipArchive::new(std::fs::File::open(&out).unwrap()).unwrap();
    let steps = d.steps();
    let (header, obs) = npy(&mut z, "observations");
    assert!(
        header.contains("'descr': '<f4'") && header.contains(&format!("'shape': ({}, 22)", steps + 12)),
        "{header}"
    );
    assert_eq!(f32s(&obs), d.episodes.iter().flat_map(|e| e.obs.clone()).collect::<Vec<_>>());
    let (header, actions) = npy(&mut z, "actions");
    assert!(header.contains(&format!("'shape': ({steps}, 2)")), "{header}");
    assert_eq!(f32s(&actions), d.episodes.iter().flat_map(|e| e.actions.clone()).collect::<Vec<_>>());
    let (_, rewards) = npy(&mut z, "rewards");
    assert_eq!(f32s(&rewards), d.episodes.iter().flat_map(|e| e.rewards.clone()).collect::<Vec<_>>());
    let (header, terminations) = npy(&mut z, "terminations");
    assert!(header.contains("'descr': '|b1'") && terminations.len() == steps);
    assert_eq!(terminations.iter().filter(|&&b| b == 1).count(), d.episodes.iter().filter(|e| e.terminated).count());
    let (_, lengths) = npy(&mut z, "episode_lengths");
    let lengths: Vec<i64> = lengths.chunks_exact(8).map(|c| i64::from_le_bytes(c.try_into().unwrap())).collect();
    assert_eq!(lengths, d.episodes.iter().map(|e| e.len() as i64).collect::<Vec<_>>());

    // NumPy itself reads it (CI installs it and sets WGRL_REQUIRE_PYTHON=1).
    let check = format!(
        "import numpy as np; z = np.load('{}'); L = z['episode_lengths']; \
         assert z['observations'].shape == (L.sum() + len(L), 22); assert z['actions'].dtype == np.float32",
        out.display()
    );
    if wgrl_engine::testing::python_has("numpy", "the numpy check of the npz export") {
        let s = std::process::Command::new("python3").args(["-c", &check]).status().unwrap();
        assert!(s.success(), "numpy could not read the export");
    }
}

#[test]
fn scenes_are_recorded_as_foxglove_scene_updates_beside_the_steps() {
    let path = tmp("scene.mcap");
    let mut env = wgrl_envs::make("insert-top", 4, 0, Backend::Cpu).unwrap();
    let mut rec =
        Recorder::create(&path, RunInfo::new(env.as_ref(), 0, "expert", 0.0), &serde_json::json!({})).unwrap();
    let expert = ActionSource::Runtime(Policy::Expert { noise: 0.0 });
    collect(env.as_mut(), expert, None, true, 3, &mut rec, &AtomicBool::new(false)).unwrap();
    rec.finish().unwrap();
    let bytes = std::fs::read(&path).unwrap();
    let (mut steps, mut scenes) = (std::collections::BTreeSet::new(), std::collections::BTreeSet::new());
    let mut first_cube = std::collections::BTreeMap::new();
    let num = |v: &serde_json::Value| v.as_f64().unwrap_or_else(|| panic!("not a number: {v}"));
    for msg in mcap::MessageStream::new(&bytes).unwrap() {
        let msg = msg.unwrap();
        let v: serde_json::Value = serde_json::from_slice(&msg.data).unwrap();
        match msg.channel.topic.as_str() {
            "/rl/step" => {
                steps.insert((v["env"].as_u64().unwrap(), msg.log_time));
            }
            "/scene" => {
                let schema = msg.channel.schema.as_ref().unwrap();
                assert_eq!((schema.name.as_str(), schema.encoding.as_str()), ("foxglove.SceneUpdate", "jsonschema"));
                validate(&serde_json::from_slice(&schema.data).unwrap(), &v);
                assert_eq!(v["deletions"], serde_json::json!([]));
                let entities = v["entities"].as_array().unwrap();
                assert_eq!(entities.len(), 1);
                let e = &entities[0];
                assert_eq!(e["frame_id"], "world");
                let t =
                    e["timestamp"]["sec"].as_u64().unwrap() * 1_000_000_000 + e["timestamp"]["nsec"].as_u64().unwrap();
                assert_eq!(t, msg.log_time);
                // insert-top draws 10 boxes: the table, five container parts, the cube, the gripper's three.
                let cubes = e["cubes"].as_array().unwrap();
                assert_eq!(cubes.len(), 10);
                for c in cubes.iter().chain(e["spheres"].as_array().unwrap()).chain(e["cylinders"].as_array().unwrap())
                {
                    let q = &c["pose"]["orientation"];
                    let norm: f64 = ["x", "y", "z", "w"].iter().map(|k| num(&q[k]).powi(2)).sum();
                    assert!((norm - 1.0).abs() < 1e-4);
                    assert!(["x", "y", "z"]
                        .iter()
                        .all(|k| num(&c["size"][k]) > 0.0 && num(&c["pose"]["position"][k]).is_finite()));
                    assert!(["r", "g", "b", "a"].iter().all(|k| (0.0..=1.0).contains(&num(&c["color"][k]))));
                }
                let env: u64 = e["id"].as_str().unwrap().trim_start_matches("env").parse().unwrap();
                let at = &cubes[0]["pose"]["position"];
                first_cube.entry(env).or_insert((num(&at["x"]), num(&at["y"])));
                scenes.insert((env, msg.log_time));
            }
            _ => {}
        }
    }
    assert!(!steps.is_empty());
    assert_eq!(scenes, steps, "one scene per step, at the step's time, of the step's env");
    // The envs are laid out apart: their tables are at least a grid cell (1 m or more) apart.
    let tables: Vec<_> = first_cube.values().collect();
    assert!(tables.len() >= 2, "{first_cube:?}");
    let (a, b) = (tables[0], tables[1]);
    assert!((a.0 - b.0).abs().max((a.1 - b.1).abs()) >= 1.0, "{first_cube:?}");
    assert_eq!(read(&path).unwrap().episodes.len(), 3);
}

#[test]
fn dense_stage_rewards_follow_the_papers_equations() {
    use wgrl_envs::arm::dense_stage_rewards;
    let spec = wgrl_envs::spec("insert-top").unwrap();
    let (od, pd) = (spec.obs_dim(), spec.priv_dim());
    let stage = spec.priv_obs.iter().position(|n| *n == "stage").unwrap();
    // TCP (x, y, z, yaw) before each of 3 steps and after the last; stages 0, 0, 1.
    let poses = [[0.0, 0.0, 0.0, 0.0], [0.1, 0.0, 0.0, 0.0], [0.2, 0.0, 0.0, 0.5], [0.2, 0.1, 0.0, 0.5]];
    let mut obs = vec![0.0; 4 * od];
    for (t, p) in poses.iter().enumerate() {
        obs[t * od..t * od + 4].copy_from_slice(p);
    }
    let mut priv_obs = vec![0.0; 4 * pd];
    priv_obs[2 * pd + stage] = 1.0;
    priv_obs[3 * pd + stage] = 1.0;
    let mut ep = wgrl_data::Episode { obs, priv_obs, ..synthetic(&[0.0, 0.0, 1.0], false) };
    // The env's own sub-goal in the terminal observation: (0.2, 0.3, 0) at yaw 0.5.
    let goal = |k: &str| spec.priv_obs.iter().position(|n| *n == k).unwrap();
    ep.priv_obs[3 * pd + goal("subgoal_y")] = 0.3;
    ep.priv_obs[3 * pd + goal("subgoal_x")] = 0.2;
    ep.priv_obs[3 * pd + goal("subgoal_yaw")] = 0.5;
    let r = dense_stage_rewards(spec, &ep.obs, &ep.priv_obs, 0.25, "", true).unwrap();
    // Step 0 reaches (0.1, 0, 0) at yaw 0; stage 0's sub-goal is where it ends, (0.2, 0, 0) at
    // yaw 0.5: d_p = 0.1, d_theta = 0.5, r = e^-0.4 (1 + e^-2). Steps 1 and 2 reach their
    // sub-goals: r = 2.
    let want = (-0.4f32).exp() * (1.0 + (-2.0f32).exp());
    assert!((r[0] - want).abs() < 2e-4, "{} vs {want}", r[0]);
    assert!(r[1..].iter().all(|x| (x - 2.0).abs() < 1e-5), "{r:?}");
    // Failed, the episode never finished stage 1: its sub-goal is the env's, not where the
    // episode stopped. Step 2 ends at (0.2, 0.1, 0), 0.2 from it, at its yaw: r = 2 e^-0.8.
    // Stage 0 ended, so it keeps its recorded end.
    let failed = dense_stage_rewards(spec, &ep.obs, &ep.priv_obs, 0.25, "", false).unwrap();
    assert_eq!(failed[..2], r[..2]);
    assert!((failed[2] - 2.0 * (-0.8f32).exp()).abs() < 1e-5, "{failed:?}");
    // Belt's sub-goal is a position: a failed episode's last run is rewarded for position only
    // (the end effector's own orientation at the end stands in), here 0.1 short of it.
    let belt = wgrl_envs::spec("belt").unwrap();
    let (bo, bp) = (belt.obs_dim(), belt.priv_dim());
    let idx = |names: &[&str], k: &str| names.iter().position(|n| *n == k).unwrap();
    let (mut obs, mut priv_obs) = (vec![0.0; 2 * bo], vec![0.0; 2 * bp]);
    obs[bo + idx(belt.obs, "tcp_yaw")] = 0.7;
    priv_obs[bp + idx(belt.priv_obs, "subgoal_x")] = 0.1;
    let r = dense_stage_rewards(belt, &obs, &priv_obs, 0.25, "", false).unwrap();
    assert!((r[0] - 2.0 * (-0.4f32).exp()).abs() < 1e-5, "{r:?}");
    let nav = wgrl_envs::spec("nav").unwrap();
    let err = dense_stage_rewards(nav, &ep.obs, &ep.priv_obs, 0.25, "", true).unwrap_err();
    assert!(err.contains("no observation 'tcp_x'"), "{err}");
    assert!(dense_stage_rewards(spec, &ep.obs, &ep.priv_obs, 0.0, "", true).unwrap_err().contains("sigma"));
}

/// The stage reward as potential-based shaping: γ·Φ(s′) − Φ(s) with Φ = 2·stage + the stage
/// reward toward the stage's sub-goal (the env's after the last step), hand-computed; Φ(s′) = 0
/// after a terminating step; the discounted sum telescopes to γ^n·Φ(s_n) − Φ(s_0).
#[test]
fn shaped_stage_rewards_are_differences_of_a_potential() {
    use wgrl_envs::arm::shaped_stage_rewards;
    let spec = wgrl_envs::spec("insert-top").unwrap();
    let (od, pd) = (spec.obs_dim(), spec.priv_dim());
    let at = |k: &str| spec.priv_obs.iter().position(|n| *n == k).unwrap();
    // The episode of dense_stage_rewards_follow_the_papers_equations: stages 0, 0, 1 (1 after).
    let poses = [[0.0, 0.0, 0.0, 0.0], [0.1, 0.0, 0.0, 0.0], [0.2, 0.0, 0.0, 0.5], [0.2, 0.1, 0.0, 0.5]];
    let mut obs = vec![0.0; 4 * od];
    for (t, p) in poses.iter().enumerate() {
        obs[t * od..t * od + 4].copy_from_slice(p);
    }
    let mut priv_obs = vec![0.0; 4 * pd];
    for t in [2, 3] {
        priv_obs[t * pd + at("stage")] = 1.0;
    }
    for (k, v) in [("subgoal_x", 0.2), ("subgoal_y", 0.3), ("subgoal_yaw", 0.5)] {
        priv_obs[3 * pd + at(k)] = v;
    }
    let e = |x: f32| x.exp();
    // Φ_0, Φ_1 toward stage 0's end (0.2, 0, 0) at yaw 0.5; Φ_2 toward stage 1's end; Φ_3
    // toward the env's sub-goal (0.2, 0.3, 0), 0.2 away.
    let phi = [e(-0.8) * (1.0 + e(-2.0)), e(-0.4) * (1.0 + e(-2.0)), 2.0 + 2.0 * e(-0.4), 2.0 + 2.0 * e(-0.8)];
    let gamma = 0.9;
    for terminated in [true, false] {
        let f = shaped_stage_rewards(spec, &obs, &priv_obs, 0.25, "", true, terminated, gamma).unwrap();
        let last = if terminated { 0.0 } else { gamma * phi[3] };
        let want = [gamma * phi[1] - phi[0], gamma * phi[2] - phi[1], last - phi[2]];
        for t in 0..3 {
            assert!((f[t] - want[t]).abs() < 2e-4, "terminated {terminated}, step {t}: {f:?} vs {want:?}");
        }
        let discounted: f32 = f.iter().enumerate().map(|(t, x)| gamma.powi(t as i32) * x).sum();
        let telescoped = if terminated { -phi[0] } else { gamma.powi(3) * phi[3] - phi[0] };
        assert!((discounted - telescoped).abs() < 2e-4, "{discounted} vs {telescoped}");
    }
}

/// The stage dense reward of every arm: a single arm's own; handover's the mean of its two
/// arms', each toward its own sub-goals (the arms here move apart, so the two differ).
#[test]
fn the_stage_reward_of_every_arm_averages_handovers_two() {
    use wgrl_envs::arm::{dense_stage_rewards, mean_over_arms};
    let spec = wgrl_envs::spec("handover").unwrap();
    let (od, pd) = (spec.obs_dim(), spec.priv_dim());
    let at = |names: &[&str], k: &str| names.iter().position(|n| *n == k).unwrap();
    let (mut obs, mut priv_obs) = (vec![0.0; 4 * od], vec![0.0; 4 * pd]);
    for t in 0..4 {
        obs[t * od + at(spec.obs, "a_tcp_x")] = 0.1 * t as f32;
        obs[t * od + at(spec.obs, "b_tcp_y")] = -0.05 * (t * t) as f32;
        priv_obs[t * pd + at(spec.priv_obs, "stage")] = (t / 2) as f32;
    }
    let one = |prefix: &str| dense_stage_rewards(spec, &obs, &priv_obs, 0.25, prefix, true).unwrap();
    let (a, b) = (one("a_"), one("b_"));
    assert_ne!(a, b);
    let both = mean_over_arms(spec, |arm| dense_stage_rewards(spec, &obs, &priv_obs, 0.25, arm, true)).unwrap();
    for t in 0..3 {
        assert!((both[t] - (a[t] + b[t]) / 2.0).abs() < 1e-6, "step {t}: {both:?} vs {a:?}, {b:?}");
    }
    let insert = wgrl_envs::spec("insert-top").unwrap();
    let (obs, priv_obs) = (vec![0.05; 3 * insert.obs_dim()], vec![0.0; 3 * insert.priv_dim()]);
    let single = |arm: &str| dense_stage_rewards(insert, &obs, &priv_obs, 0.25, arm, true);
    assert_eq!(mean_over_arms(insert, single).unwrap(), single("").unwrap());
    let nav = wgrl_envs::spec("nav").unwrap();
    let err = mean_over_arms(nav, |_| Ok(vec![])).unwrap_err();
    assert!(err.contains("no end effector"), "{err}");
}

/// Nav episodes of the expert with noise, collected on the CPU.
fn nav_episodes(n: usize) -> Vec<wgrl_data::Episode> {
    let path = record("nav", &format!("nav-{n}.mcap"), 4, n, Policy::Expert { noise: 0.5 });
    read(&path).unwrap().episodes
}

#[test]
fn relabeling_toward_the_recorded_goal_gives_back_the_recording() {
    use wgrl_data::nav::{poses, relabel_step};
    let (od, pd) = (wgrl_envs::nav::SPEC.obs_dim(), wgrl_envs::nav::SPEC.priv_dim());
    let mut worst = [0.0f32; 3];
    for ep in nav_episodes(6) {
        let p = poses(&ep);
        // The recorded goal is the origin of the pose frame; its heading, from the first step.
        let rel = |t: usize| ep.obs[t * od + 19].atan2(ep.obs[t * od + 18]);
        let gh = p[0].1 + rel(0);
        for t in 0..ep.len() {
            let r = relabel_step(&ep, &p, t, [0.0, 0.0], gh, &Default::default());
            let diff = |a: &[f32], b: &[f32]| a.iter().zip(b).map(|(x, y)| (x - y).abs()).fold(0.0, f32::max);
            worst[0] = worst[0].max(diff(&r.obs, &ep.obs[t * od..(t + 2) * od]));
            worst[1] = worst[1].max(diff(&r.priv_obs, &ep.priv_obs[t * pd..(t + 2) * pd]));
            worst[2] = worst[2].max((r.rewards[0] - ep.rewards[t]).abs());
            assert_eq!(r.success[0], ep.success[t], "step {t}");
        }
    }
    println!("relabel round trip: obs {:.2e}, priv {:.2e}, reward {:.2e}", worst[0], worst[1], worst[2]);
    assert!(worst.iter().all(|&w| w < 1e-3), "{worst:?}");
}

#[test]
fn relabeled_goals_are_reached_where_they_were_taken() {
    use wgrl_data::nav::{relabel, RelabelConfig};
    let episodes = nav_episodes(4);
    let steps: usize = episodes.iter().map(|e| e.len()).sum();
    // Goals one step ahead: every relabeled transition reaches its goal.
    let next = RelabelConfig { per_step: 1, mean_offset: 1.0, negatives: 0.0, seed: 3, ..Default::default() };
    let r = relabel(&episodes, &next).unwrap();
    assert_eq!(r.len(), steps);
    assert!(r.iter().all(|e| e.len() == 1 && e.terminated && e.success[0]));
    // Far goals and negatives: fewer reached, and the same draws under the same seed.
    let mixed = RelabelConfig { per_step: 2, mean_offset: 30.0, negatives: 0.5, seed: 3, ..Default::default() };
    let a = relabel(&episodes, &mixed).unwrap();
    assert_eq!(a.len(), 2 * steps);
    let reached = a.iter().filter(|e| e.terminated).count();
    assert!(reached > 0 && reached < a.len() / 2, "{reached} of {}", a.len());
    assert_eq!(a, relabel(&episodes, &mixed).unwrap());
    assert!(relabel(&episodes, &RelabelConfig { negatives: 2.0, ..mixed }).is_err());
}

#[test]
fn streaming_hands_over_the_same_episodes_and_stops_on_request() {
    let path = record("nav", "stream.mcap", 8, 20, Policy::Random);
    let whole = read(&path).unwrap();
    let mut seen = Vec::new();
    let (info, damage) = wgrl_data::stream(&path, |_, ep| {
        seen.push(ep);
        Ok(())
    })
    .unwrap();
    assert_eq!((info, damage, seen), (whole.info.clone(), None, whole.episodes.clone()));
    // A consumer's error ends the stream with that error.
    let mut n = 0;
    let err = wgrl_data::stream(&path, |_, _| {
        n += 1;
        if n == 3 {
            return Err(wgrl_data::DatasetError::Camera("stop here".into()));
        }
        Ok(())
    })
    .unwrap_err();
    assert!(err.to_string().contains("stop here") && n == 3);
}

#[test]
fn staged_envs_log_the_stage_of_every_step() {
    let path = record("drawer", "stages.mcap", 4, 4, Policy::Expert { noise: 0.0 });
    let bytes = std::fs::read(&path).unwrap();
    let schema: Value = serde_json::from_str(STEP_SCHEMA).unwrap();
    let k = wgrl_envs::drawer::SPEC.priv_obs.iter().position(|n| *n == "stage").unwrap();
    let mut stages = std::collections::BTreeSet::new();
    for m in mcap::MessageStream::new(&bytes).unwrap() {
        let m = m.unwrap();
        if m.channel.topic != "/rl/step" {
            continue;
        }
        let v: Value = serde_json::from_slice(&m.data).unwrap();
        validate(&schema, &v);
        let stage = v["stage"].as_u64().expect("a stage field");
        assert_eq!(stage as f64, v["priv_obs"][k].as_f64().unwrap());
        stages.insert(stage);
    }
    // Reach, grasped, half open, open (and still moving: success needs it at rest).
    assert_eq!(stages.into_iter().collect::<Vec<_>>(), vec![0, 1, 2, 3]);
    assert_eq!(read(&path).unwrap().episodes.len(), 4, "and it reads back");
}

#[test]
fn cdr_steps_read_back_the_same_episodes_as_json() {
    // drawer: staged (a stage field), terminations and truncations.
    let policy = Policy::Expert { noise: 0.3 };
    let json = read(&record_as("drawer", "steps-json.mcap", 4, 10, policy, StepEncoding::Json)).unwrap();
    let path = record_as("drawer", "steps-cdr.mcap", 4, 10, policy, StepEncoding::Cdr);
    let cdr = read(&path).unwrap();
    assert!(cdr.damage.is_none(), "{:?}", cdr.damage);
    assert_eq!(cdr.info.encoding, StepEncoding::Cdr);
    assert_eq!(cdr.episodes, json.episodes, "bit-exact: CDR carries the f32 bits");
    let bytes = std::fs::read(&path).unwrap();
    let mut steps = 0;
    for m in mcap::MessageStream::new(&bytes).unwrap() {
        let m = m.unwrap();
        if m.channel.topic != "/rl/step" {
            continue;
        }
        let schema = m.channel.schema.as_ref().unwrap();
        assert_eq!((m.channel.message_encoding.as_str(), schema.encoding.as_str()), ("cdr", "ros2msg"));
        assert_eq!((schema.name.as_str(), &schema.data[..]), ("wgrl/msg/Step", STEP_MSG.as_bytes()));
        // Little-endian CDR header, then env, episode, t as uint32.
        assert_eq!(&m.data[..4], &[0, 1, 0, 0]);
        steps += 1;
    }
    assert_eq!(steps, json.steps());
    // The official reader's ROS 2 decoder (pip install mcap-ros2-support), where installed.
    let check = format!(
        "from mcap.reader import make_reader\nfrom mcap_ros2.decoder import DecoderFactory\n\
         r = make_reader(open({:?}, 'rb'), decoder_factories=[DecoderFactory()], validate_crcs=True)\n\
         m = [d for _, _, _, d in r.iter_decoded_messages(topics=['/rl/step'])]\n\
         assert len(m) == {} and len(m[0].obs) == 15 and len(m[0].priv_obs) == 12, len(m)\n\
         s = r.get_summary()\n\
         assert s.statistics.channel_message_counts[1] == len(m) and len(s.chunk_indexes) >= 1\n\
         assert [a.name for a in r.iter_attachments()] == ['config.json']\n\
         assert len(list(r.iter_metadata())) == 10\n\
         assert all((len(x.final_obs) == 15) == (x.terminated or x.truncated) for x in m)\n\
         assert all((len(x.final_priv_obs) == 12) == (x.terminated or x.truncated) for x in m)\n\
         assert {{x.stage for x in m}} <= {{0, 1, 2, 3}}\n",
        path.to_str().unwrap(),
        json.steps()
    );
    if wgrl_engine::testing::python_has(
        "mcap_ros2.decoder",
        "the official ROS 2 decoder check (pip install mcap-ros2-support)",
    ) {
        let s = std::process::Command::new("python3").args(["-c", &check]).status().unwrap();
        assert!(s.success(), "the official MCAP ROS 2 decoder failed on the CDR steps");
    }
    // Merged and filtered files keep their encoding; a torn CDR file is reported and keeps only
    // whole episodes (of its whole chunks: this small file has one, so none).
    let out = tmp("steps-cdr-kept.mcap");
    wgrl_data::write(&out, &cdr.info, cdr.episodes.clone(), &serde_json::json!({})).unwrap();
    assert_eq!(read(&out).unwrap().info.encoding, StepEncoding::Cdr);
    let torn = tmp("steps-cdr-torn.mcap");
    std::fs::write(&torn, &bytes[..bytes.len() / 2]).unwrap();
    let d = read(&torn).unwrap();
    assert!(d.damage.is_some() && d.episodes.len() < 10);
    assert_eq!(d.episodes[..], cdr.episodes[..d.episodes.len()]);
}

#[test]
fn files_without_terminal_privileged_observations_still_read() {
    // A nav file as written before `final_priv_obs` existed: the same messages without it.
    let path = record("nav", "old-nav.mcap", 4, 6, Policy::Expert { noise: 0.3 });
    let new = read(&path).unwrap();
    let bytes = std::fs::read(&path).unwrap();
    let old_path = tmp("old-nav-stripped.mcap");
    let mut w = mcap::Writer::new(std::io::BufWriter::new(std::fs::File::create(&old_path).unwrap())).unwrap();
    let mut channels = std::collections::HashMap::new();
    for m in mcap::MessageStream::new(&bytes).unwrap() {
        let m = m.unwrap();
        let c = &m.channel;
        let id = *channels.entry(c.id).or_insert_with(|| {
            let s = c.schema.as_ref().unwrap();
            let schema = w.add_schema(&s.name, &s.encoding, &s.data).unwrap();
            w.add_channel(schema, &c.topic, &c.message_encoding, &c.metadata).unwrap()
        });
        let mut data = m.data.to_vec();
        if c.topic == "/rl/step" {
            let mut v: Value = serde_json::from_slice(&data).unwrap();
            let had = v.as_object_mut().unwrap().remove("final_priv_obs").is_some();
            assert_eq!(had, v["terminated"] == true || v["truncated"] == true);
            data = serde_json::to_vec(&v).unwrap();
        }
        let header = mcap::records::MessageHeader {
            channel_id: id,
            sequence: m.sequence,
            log_time: m.log_time,
            publish_time: m.publish_time,
        };
        w.write_to_known_channel(&header, &data).unwrap();
    }
    w.finish().unwrap();
    drop(w);
    let old = read(&old_path).unwrap();
    assert!(old.damage.is_none(), "{:?}", old.damage);
    assert_eq!(old.episodes.len(), new.episodes.len());
    let pd = new.info.priv_dim;
    for (o, e) in old.episodes.iter().zip(&new.episodes) {
        let n = e.len();
        assert_eq!(o.obs, e.obs);
        // Everything but the terminal row agrees; that row repeats the last pre-step one.
        assert_eq!(o.priv_obs[..n * pd], e.priv_obs[..n * pd]);
        assert_eq!(o.priv_obs[n * pd..], e.priv_obs[(n - 1) * pd..n * pd]);
        // The nav robot moved in its last step: the recorded terminal row differs.
        assert_ne!(e.priv_obs[n * pd..], e.priv_obs[(n - 1) * pd..n * pd]);
    }
}

#[test]
fn minari_export_holds_the_episodes_bit_for_bit() {
    let path = record("nav", "minari.mcap", 8, 12, Policy::Expert { noise: 0.5 });
    let d = read(&path).unwrap();
    let dir = tmp("minari-nav");
    wgrl_data::export_minari(&d, &dir).unwrap();
    let data = dir.join("data");
    assert!(data.join("main_data.hdf5").exists() && !data.join("main_data.hdf5.partial").exists());
    let meta: Value = serde_json::from_slice(&std::fs::read(data.join("metadata.json")).unwrap()).unwrap();
    assert_eq!((meta["total_episodes"].as_u64(), meta["total_steps"].as_u64()), (Some(12), Some(d.steps() as u64)));
    assert_eq!(meta["dataset_id"], "wgrl/nav/test-v0");
    // Minari itself (`pip install minari h5py`) opens the directory and hands back every
    // episode; with h5py alone, libhdf5 reads the groups. CI installs both.
    let script = concat!(env!("CARGO_MANIFEST_DIR"), "/tests/read_minari.py");
    if !wgrl_engine::testing::python_has("h5py", "reading the Minari export back") {
        return;
    }
    // Under WGRL_REQUIRE_PYTHON=1 Minari's own reader must be there too, not h5py alone.
    if std::env::var("WGRL_REQUIRE_PYTHON").as_deref() == Ok("1") {
        wgrl_engine::testing::python_has("minari", "Minari's own reader");
    }
    let out = std::process::Command::new("python3").arg(script).arg(&data).output().unwrap();
    assert!(out.status.success(), "the Minari export did not read back: {}", String::from_utf8_lossy(&out.stderr));
    let v: Value = serde_json::from_slice(&out.stdout).unwrap();
    eprintln!("Minari export read back with {}", v["reader"]);
    let flat = |v: &Value| -> Vec<f32> {
        let mut out = Vec::new();
        let mut stack = vec![v];
        while let Some(x) = stack.pop() {
            match x {
                Value::Array(a) => stack.extend(a.iter().rev()),
                x => out.push(x.as_f64().unwrap() as f32),
            }
        }
        out
    };
    let flags = |v: &Value| v.as_array().unwrap().iter().map(|b| b.as_bool().unwrap()).collect::<Vec<_>>();
    let eps = v["episodes"].as_array().unwrap();
    assert_eq!(eps.len(), d.episodes.len());
    for (i, ((g, m), e)) in eps.iter().zip(v["meta"].as_array().unwrap()).zip(&d.episodes).enumerate() {
        let n = e.len();
        assert_eq!(g["observations"].as_array().unwrap().len(), n + 1, "episode {i}: N + 1 observations");
        assert_eq!(flat(&g["observations"]), e.obs, "episode {i}");
        assert_eq!(flat(&g["actions"]), e.actions);
        assert_eq!(flat(&g["rewards"]), e.rewards);
        assert_eq!(flat(&g["priv_obs"]), e.priv_obs);
        let ends = |term: bool| (0..n).map(|t| t + 1 == n && e.terminated == term).collect::<Vec<_>>();
        assert_eq!(flags(&g["terminations"]), ends(true));
        assert_eq!(flags(&g["truncations"]), ends(false));
        assert_eq!(flags(&g["success"]), [vec![false], e.success.clone()].concat());
        let want = serde_json::json!({"id": i, "total_steps": n, "env_index": e.env_index, "episode_index": e.index});
        assert_eq!(m, &want);
    }
    std::fs::remove_dir_all(&dir).unwrap();
}

/// Filtering from file to file streams (two passes) and keeps exactly what the in-memory rules
/// keep, in order.
#[test]
fn filtering_a_file_keeps_what_the_in_memory_rules_keep() {
    let path = record("nav", "to-filter.mcap", 16, 96, Policy::Random);
    let whole = read(&path).unwrap();
    for (keep, want) in [
        (wgrl_data::Keep::Success, wgrl_data::successful(&whole.episodes)),
        (
            wgrl_data::Keep::TopFraction { fraction: 0.25, gamma: 0.99 },
            wgrl_data::top_fraction(&whole.episodes, 0.25, 0.99).unwrap(),
        ),
    ] {
        let out = tmp("filtered.mcap");
        let done = wgrl_data::filter_file(&path, &out, keep, |k, of| serde_json::json!({"kept": k, "of": of})).unwrap();
        assert_eq!((done.kept, done.of), (want.len(), whole.episodes.len()));
        assert_eq!(read(&out).unwrap().episodes, want, "{keep:?}");
    }
    let e = wgrl_data::filter_file(
        &path,
        &tmp("never.mcap"),
        wgrl_data::Keep::TopFraction { fraction: 1.5, gamma: 0.9 },
        |_, _| serde_json::json!({}),
    );
    assert!(e.unwrap_err().to_string().contains("top fraction 1.5"));
    assert!(!tmp("never.mcap").exists());
}
