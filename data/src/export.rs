//! Exports for other tools: NumPy's `.npz` and Minari's HDF5 layout.

use crate::format::*;
use crate::read::*;
use std::io::BufWriter;
use std::path::Path;

/// One array of an `.npz` file: little-endian data and its NumPy dtype and shape.
struct NpyArray {
    name: &'static str,
    descr: &'static str,
    shape: Vec<usize>,
    data: Vec<u8>,
}

impl NpyArray {
    fn f32(name: &'static str, rows: usize, cols: usize, v: impl Iterator<Item = f32>) -> Self {
        let shape = if cols == 1 { vec![rows] } else { vec![rows, cols] };
        Self { name, descr: "<f4", shape, data: v.flat_map(f32::to_le_bytes).collect() }
    }
    fn bools(name: &'static str, v: impl Iterator<Item = bool>) -> Self {
        let data: Vec<u8> = v.map(u8::from).collect();
        Self { name, descr: "|b1", shape: vec![data.len()], data }
    }
    fn i64s(name: &'static str, v: impl Iterator<Item = i64>) -> Self {
        let data: Vec<u8> = v.flat_map(i64::to_le_bytes).collect();
        Self { name, descr: "<i8", shape: vec![data.len() / 8], data }
    }

    /// The `.npy` (format 1.0) bytes: magic, header dict padded to 64 bytes, data.
    fn npy(&self) -> Vec<u8> {
        let shape = match self.shape.as_slice() {
            [n] => format!("({n},)"),
            dims => format!("({})", dims.iter().map(usize::to_string).collect::<Vec<_>>().join(", ")),
        };
        let mut header = format!("{{'descr': '{}', 'fortran_order': False, 'shape': {shape}, }}", self.descr);
        let unpadded = 10 + header.len() + 1;
        header.push_str(&" ".repeat(unpadded.next_multiple_of(64) - unpadded));
        header.push('\n');
        let mut out = b"\x93NUMPY\x01\x00".to_vec();
        out.extend_from_slice(&(header.len() as u16).to_le_bytes());
        out.extend_from_slice(header.as_bytes());
        out.extend_from_slice(&self.data);
        out
    }
}

/// Exports a dataset as NumPy `.npz` arrays, Minari-style: `observations` and
/// `priv_observations` hold each episode's `len + 1` rows (its terminal one included), the
/// per-step arrays hold `len` rows per episode, and `episode_lengths` splits them. Written
/// atomically (built in memory, then a temporary file renamed).
pub fn export_npz(d: &Dataset, path: &Path) -> Result<(), DatasetError> {
    let _lock = wgrl_engine::WriteLock::beside(path)?;
    let eps = &d.episodes;
    let steps = d.steps();
    let (od, pd, ad) = (d.info.obs_dim, d.info.priv_dim, d.info.action_dim);
    // Per step of every episode: whether it is the episode's last step, and how it ended.
    let ends = || eps.iter().flat_map(|e| (0..e.len()).map(move |t| (t + 1 == e.len(), e.terminated)));
    let arrays = [
        NpyArray::f32("observations", steps + eps.len(), od, eps.iter().flat_map(|e| e.obs.iter().copied())),
        NpyArray::f32("priv_observations", steps + eps.len(), pd, eps.iter().flat_map(|e| e.priv_obs.iter().copied())),
        NpyArray::f32("actions", steps, ad, eps.iter().flat_map(|e| e.actions.iter().copied())),
        NpyArray::f32("rewards", steps, 1, eps.iter().flat_map(|e| e.rewards.iter().copied())),
        NpyArray::bools("terminations", ends().map(|(last, term)| last && term)),
        NpyArray::bools("truncations", ends().map(|(last, term)| last && !term)),
        NpyArray::bools("success", eps.iter().flat_map(|e| e.success.iter().copied())),
        NpyArray::i64s("episode_lengths", eps.iter().map(|e| e.len() as i64)),
        NpyArray::i64s("episode_env_index", eps.iter().map(|e| e.env_index as i64)),
        NpyArray::i64s("episode_index", eps.iter().map(|e| e.index as i64)),
    ];
    let zip_err = |e: zip::result::ZipError| DatasetError::Format { path: path.into(), message: e.to_string() };
    // Built in memory (the dataset already is), then written atomically: a failed write (a full
    // disk) leaves nothing behind.
    let mut z = zip::ZipWriter::new(std::io::Cursor::new(Vec::new()));
    let options =
        zip::write::SimpleFileOptions::default().compression_method(zip::CompressionMethod::Deflated).large_file(true);
    for a in &arrays {
        z.start_file(format!("{}.npy", a.name), options).map_err(zip_err)?;
        std::io::Write::write_all(&mut z, &a.npy()).map_err(|e| zip_err(e.into()))?;
    }
    let bytes = z.finish().map_err(zip_err)?.into_inner();
    wgrl_engine::write_atomic(path, &bytes).map_err(|source| DatasetError::Io { path: path.into(), source })
}

/// Exports a dataset as a Minari dataset directory (Minari 0.5's HDF5 format): `<dir>/data/`
/// holds `metadata.json` (`dataset_id` `wgrl/<env>/<policy>-v0`, `minari_version`,
/// `total_episodes`, `total_steps`, `data_format`, the observation and action spaces as
/// serialized Gymnasium `Box`es, `algorithm_name` (the policy), `author`) and `main_data.hdf5`
/// with one group `episode_<i>` per episode (file order) holding `observations` (`len + 1`
/// rows, the terminal one included), `actions`, `rewards`, `terminations`, `truncations` (`len`
/// rows), and `infos` with `priv_obs` and `success` (`len + 1` rows: the reset, then every step;
/// success is false at the reset); episode attributes `id`, `total_steps`, `env_index`,
/// `episode_index`. `minari.MinariDataset(<dir>/data)` opens it. There is no `env_spec`: wgrl's
/// envs are not Gymnasium envs, so Minari's `recover_environment` has nothing to build and says
/// so. Observations are unbounded `Box`es, as Gymnasium's MuJoCo tasks declare theirs. Each file
/// is written atomically (temporary file, then rename).
pub fn export_minari(d: &Dataset, dir: &Path) -> Result<(), DatasetError> {
    use crate::hdf5::{Dtype, H5Writer};
    let _lock = wgrl_engine::WriteLock::beside(dir)?;
    let spec = wgrl_envs::spec(&d.info.env)?;
    let data_dir = dir.join("data");
    let io = DatasetError::io;
    std::fs::create_dir_all(&data_dir).map_err(io(&data_dir))?;
    let path = data_dir.join("main_data.hdf5");
    let tmp = data_dir.join("main_data.hdf5.partial");
    let file = std::fs::File::create(&tmp).map_err(io(&tmp))?;
    let mut h = H5Writer::new(BufWriter::new(file)).map_err(io(&tmp))?;
    let (od, pd, ad) = (d.info.obs_dim as u64, d.info.priv_dim as u64, d.info.action_dim as u64);
    let f32s = |v: &[f32]| v.iter().flat_map(|x| x.to_le_bytes()).collect::<Vec<u8>>();
    let bools = |v: &mut dyn Iterator<Item = bool>| v.map(u8::from).collect::<Vec<u8>>();
    let mut episodes = Vec::with_capacity(d.episodes.len());
    for (i, e) in d.episodes.iter().enumerate() {
        let n = e.len() as u64;
        let end = |t: usize, terminated: bool| t + 1 == e.len() && e.terminated == terminated;
        let mut put = |name: &str, dtype, shape: &[u64], data: &[u8]| {
            h.dataset(dtype, shape, data, &[]).map(|address| (name.to_string(), address)).map_err(io(&tmp))
        };
        let mut links = vec![
            put("observations", Dtype::F32, &[n + 1, od], &f32s(&e.obs))?,
            put("actions", Dtype::F32, &[n, ad], &f32s(&e.actions))?,
            put("rewards", Dtype::F32, &[n], &f32s(&e.rewards))?,
            put("terminations", Dtype::Bool, &[n], &bools(&mut (0..e.len()).map(|t| end(t, true))))?,
            put("truncations", Dtype::Bool, &[n], &bools(&mut (0..e.len()).map(|t| end(t, false))))?,
        ];
        let at_reset_then_steps = &mut std::iter::once(false).chain(e.success.iter().copied());
        let infos = [
            put("priv_obs", Dtype::F32, &[n + 1, pd], &f32s(&e.priv_obs))?,
            put("success", Dtype::Bool, &[n + 1], &bools(at_reset_then_steps))?,
        ];
        links.push(("infos".to_string(), h.group(&infos, &[]).map_err(io(&tmp))?));
        let attrs = [
            ("id", i as i64),
            ("total_steps", n as i64),
            ("env_index", e.env_index as i64),
            ("episode_index", e.index as i64),
        ];
        episodes.push((format!("episode_{i}"), h.group(&links, &attrs).map_err(io(&tmp))?));
    }
    let root = h.group(&episodes, &[]).map_err(io(&tmp))?;
    drop(h.finish(root).map_err(io(&tmp))?);
    std::fs::rename(&tmp, &path).map_err(io(&path))?;

    // Gymnasium's Box serialization; observations are unbounded (Python's JSON reads Infinity).
    let join = |v: &mut dyn Iterator<Item = String>| v.collect::<Vec<_>>().join(", ");
    let obs_space = format!(
        r#"{{"type": "Box", "dtype": "float32", "shape": [{od}], "low": [{}], "high": [{}]}}"#,
        join(&mut (0..od).map(|_| "-Infinity".into())),
        join(&mut (0..od).map(|_| "Infinity".into()))
    );
    let action_space = format!(
        r#"{{"type": "Box", "dtype": "float32", "shape": [{ad}], "low": [{}], "high": [{}]}}"#,
        join(&mut spec.actions.iter().map(|a| format!("{:?}", a.low as f64))),
        join(&mut spec.actions.iter().map(|a| format!("{:?}", a.high as f64)))
    );
    let metadata = serde_json::json!({
        "dataset_id": format!("wgrl/{}/{}-v0", d.info.env, d.info.policy),
        // The dataset layout matches (tested against) Minari 0.5.4's.
        "minari_version": "0.5.4",
        "total_episodes": d.episodes.len(),
        "total_steps": d.steps(),
        "data_format": "hdf5",
        "observation_space": obs_space,
        "action_space": action_space,
        "algorithm_name": d.info.policy,
        "author": ["wgrl"],
        "code_permalink": "",
        "wgrl": {"env": d.info.env, "seed": d.info.seed, "noise": d.info.noise, "control_hz": d.info.control_hz},
    });
    let meta = data_dir.join("metadata.json");
    wgrl_engine::write_atomic(&meta, metadata.to_string().as_bytes()).map_err(io(&meta))
}
