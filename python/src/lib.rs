//! `wgrl._core`, the Rust half of the `wgrl` Python package: a batch of envs over the engine, the
//! offscreen renderer, and the dataset reader. The Gymnasium face is Python (`wgrl/__init__.py`);
//! this side owns the output buffers that face's NumPy arrays view (so they are never copied) and
//! keeps everything that runs per step here, with the GIL released.

use pyo3::exceptions::{PyOSError, PyRuntimeError, PyValueError};
use pyo3::prelude::*;
use pyo3::types::{PyBytes, PyDict};
use wgrl_engine::render::Renderer;
use wgrl_engine::{
    Autoreset, Backend, BackendKind, BatchEnv, EpisodeCounters, Error, FieldKind, GpuContext, View, FLAG_SUCCESS,
    FLAG_TERMINATED, FLAG_TRUNCATED,
};

/// The extension's allocator: the system's, with every allocation aligned to 64 bytes. The
/// output buffers NumPy views then meet XLA's alignment, so `jax.dlpack.from_dlpack` takes them
/// without a copy (it copies a buffer aligned to less). The extension allocates little else.
struct Aligned64;

fn widen(l: std::alloc::Layout) -> std::alloc::Layout {
    l.align_to(64).expect("64 is a power of two")
}

// SAFETY: every block is allocated and freed by System under the same widened layout.
unsafe impl std::alloc::GlobalAlloc for Aligned64 {
    unsafe fn alloc(&self, l: std::alloc::Layout) -> *mut u8 {
        unsafe { std::alloc::System.alloc(widen(l)) }
    }
    unsafe fn alloc_zeroed(&self, l: std::alloc::Layout) -> *mut u8 {
        unsafe { std::alloc::System.alloc_zeroed(widen(l)) }
    }
    unsafe fn dealloc(&self, p: *mut u8, l: std::alloc::Layout) {
        unsafe { std::alloc::System.dealloc(p, widen(l)) }
    }
    unsafe fn realloc(&self, p: *mut u8, l: std::alloc::Layout, size: usize) -> *mut u8 {
        unsafe { std::alloc::System.realloc(p, widen(l), size) }
    }
}

#[global_allocator]
static ALLOCATOR: Aligned64 = Aligned64;

/// The Python exception of an engine error: bad input is a `ValueError`, a busy file an
/// `OSError`, the rest (the GPU, a shader) a `RuntimeError`; the message is the engine's.
fn py_err(e: Error) -> PyErr {
    let text = e.to_string();
    match e {
        Error::ActionLength { .. }
        | Error::NonFiniteAction { .. }
        | Error::StateLength { .. }
        | Error::Invalid { .. }
        | Error::UnknownBackend(_) => PyValueError::new_err(text),
        Error::Busy { .. } => PyOSError::new_err(text),
        Error::NoAdapter(_) | Error::Gpu(_) | Error::DeviceLost(_) | Error::Shader { .. } => {
            PyRuntimeError::new_err(text)
        }
    }
}

/// Gymnasium's three autoreset modes. `Disabled` runs the engine in next-step mode (an ended
/// env shows its terminal observation) and refuses to step an ended env until it is reset.
#[derive(Clone, Copy, PartialEq, Eq, Debug)]
enum Mode {
    SameStep,
    NextStep,
    Disabled,
}

impl Mode {
    fn parse(s: &str) -> PyResult<Self> {
        // Gymnasium's AutoresetMode values.
        match s {
            "SameStep" => Ok(Mode::SameStep),
            "NextStep" => Ok(Mode::NextStep),
            "Disabled" => Ok(Mode::Disabled),
            _ => Err(PyValueError::new_err(format!("autoreset_mode '{s}' is not one of NextStep, SameStep, Disabled"))),
        }
    }
}

/// N envs of one kind, stepped from host actions.
#[pyclass(module = "wgrl._core")]
struct Batch {
    env: Box<dyn BatchEnv>,
    mode: Mode,
    /// Per env, from the flags of the last step or reset: what the NumPy bool arrays view.
    /// Under `Disabled`, `done` marks the envs that ended and have not been reset since (a reset
    /// clears their flags).
    terminated: Vec<bool>,
    truncated: Vec<bool>,
    done: Vec<bool>,
    success: Vec<bool>,
    /// Made at the first render, remade when the frame size changes.
    renderer: Option<((u32, u32), Renderer)>,
}

/// `seed` as the engine's u32 seed, or a ValueError.
fn seed_u32(seed: u64) -> PyResult<u32> {
    u32::try_from(seed).map_err(|_| PyValueError::new_err(format!("seed {seed} is out of range: 0 to {}", u32::MAX)))
}

impl Batch {
    /// Refreshes the bool arrays from the outputs' flags (reading them back on the GPU).
    fn read_flags(&mut self) -> Result<usize, Error> {
        let out = self.env.outputs()?;
        let mut ended = 0;
        for (i, &f) in out.flags.iter().enumerate() {
            self.terminated[i] = f & FLAG_TERMINATED != 0;
            self.truncated[i] = f & FLAG_TRUNCATED != 0;
            self.success[i] = f & FLAG_SUCCESS != 0;
            self.done[i] = self.terminated[i] || self.truncated[i];
            ended += self.done[i] as usize;
        }
        Ok(ended)
    }
}

/// An address and a length the Python side vouches for, as a slice.
///
/// SAFETY: `addr` must point to `len` initialized values of `T` that stay alive and unwritten
/// for the slice's use (the caller holds the NumPy array it took them from).
unsafe fn caller_slice<'a, T>(addr: usize, len: usize) -> PyResult<&'a [T]> {
    if len > 0 && (addr == 0 || !addr.is_multiple_of(std::mem::align_of::<T>())) {
        return Err(PyValueError::new_err(format!("array address {addr:#x} is not aligned for its type")));
    }
    Ok(if len == 0 { &[] } else { unsafe { std::slice::from_raw_parts(addr as *const T, len) } })
}

#[pymethods]
impl Batch {
    #[new]
    fn new(
        py: Python<'_>,
        env: &str,
        num_envs: usize,
        seed: u64,
        backend: &str,
        autoreset_mode: &str,
    ) -> PyResult<Self> {
        let mode = Mode::parse(autoreset_mode)?;
        let seed = seed_u32(seed)?;
        let kind: BackendKind = backend.parse().map_err(py_err)?;
        // Compiling the kernel of a GPU batch takes a while: other Python threads go on.
        let mut env = py
            .detach(|| Backend::select(kind).and_then(|b| wgrl_envs::make(env, num_envs, seed, b)))
            .map_err(py_err)?;
        if mode != Mode::SameStep {
            env.set_autoreset(Autoreset::NextStep);
        }
        let n = env.num_envs();
        Ok(Self {
            env,
            mode,
            terminated: vec![false; n],
            truncated: vec![false; n],
            done: vec![false; n],
            success: vec![false; n],
            renderer: None,
        })
    }

    /// The env's spec, the batch's size, backend and adapter, as a dict.
    fn spec<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let s = self.env.spec();
        let d = PyDict::new(py);
        d.set_item("name", s.name)?;
        d.set_item("obs", s.obs.to_vec())?;
        d.set_item("priv_obs", s.priv_obs.to_vec())?;
        d.set_item("actions", s.actions.iter().map(|a| a.name).collect::<Vec<_>>())?;
        d.set_item("action_low", s.actions.iter().map(|a| a.low).collect::<Vec<_>>())?;
        d.set_item("action_high", s.actions.iter().map(|a| a.high).collect::<Vec<_>>())?;
        d.set_item("max_episode_steps", s.max_episode_steps)?;
        d.set_item("control_hz", s.control_hz)?;
        let fields: Vec<(&str, &str, usize)> =
            s.state.iter().map(|f| (f.name, if f.kind == FieldKind::F32 { "f32" } else { "u32" }, f.len)).collect();
        d.set_item("state", fields)?;
        d.set_item("num_envs", self.env.num_envs())?;
        d.set_item("seed", self.env.seed())?;
        d.set_item("backend", self.env.backend().name())?;
        d.set_item("adapter", self.env.backend().adapter_name())?;
        Ok(d)
    }

    /// Where the batch's host outputs live, for NumPy views: name -> (address, rows, columns,
    /// NumPy type string). Addresses stay valid as long as the batch: its buffers are allocated
    /// once and refilled in place.
    fn buffers<'py>(&mut self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let s = self.env.spec();
        let n = self.env.num_envs();
        let (od, pd, ad) = (s.obs_dim(), s.priv_dim(), s.action_dim());
        let d = PyDict::new(py);
        let out = self.env.outputs().map_err(py_err)?;
        let f32s: [(&str, &Vec<f32>, usize); 6] = [
            ("obs", &out.obs, od),
            ("priv_obs", &out.priv_obs, pd),
            ("final_obs", &out.final_obs, od),
            ("final_priv_obs", &out.final_priv_obs, pd),
            ("reward", &out.reward, 1),
            ("actions", &out.actions, ad),
        ];
        for (name, v, cols) in f32s {
            d.set_item(name, (v.as_ptr() as usize, n, cols, "<f4"))?;
        }
        // EpisodeCounters: six 4-byte words, described field by field on the Python side.
        let words = std::mem::size_of::<EpisodeCounters>() / 4;
        d.set_item("episodes", (out.episodes.as_ptr() as usize, n, words, "<u4"))?;
        for (name, v) in [
            ("terminated", &self.terminated),
            ("truncated", &self.truncated),
            ("done", &self.done),
            ("success", &self.success),
        ] {
            d.set_item(name, (v.as_ptr() as usize, n, 1, "|b1"))?;
        }
        Ok(d)
    }

    /// One step of every env with `[N, action_dim]` float32 actions at `addr` (C order, `len`
    /// values). Returns how many episodes ended. Refused, with nothing stepped: a wrong length,
    /// a NaN/Inf, and under `disabled` an env that ended and was not reset.
    fn step(&mut self, py: Python<'_>, addr: usize, len: usize) -> PyResult<usize> {
        if self.mode == Mode::Disabled {
            let ended: Vec<usize> = (0..self.done.len()).filter(|&i| self.done[i]).collect();
            if !ended.is_empty() {
                let shown: Vec<String> = ended.iter().take(8).map(|i| i.to_string()).collect();
                return Err(PyValueError::new_err(format!(
                    "autoreset_mode=disabled: envs {}{} ended and were not reset; call reset(options={{'reset_mask': mask}}) first",
                    shown.join(", "),
                    if ended.len() > 8 { format!(" (and {} more)", ended.len() - 8) } else { String::new() }
                )));
            }
        }
        // SAFETY: the Python caller passes a contiguous float32 array it holds for the call.
        let actions = unsafe { caller_slice::<f32>(addr, len)? };
        let ended = py
            .detach(|| {
                self.env.step(actions)?;
                self.read_flags()
            })
            .map_err(py_err)?;
        Ok(ended)
    }

    /// Restarts every env at episode 0 under `seed`.
    fn reset_seed(&mut self, py: Python<'_>, seed: u64) -> PyResult<()> {
        let seed = seed_u32(seed)?;
        py.detach(|| {
            self.env.reset_seed(seed);
            self.read_flags()
        })
        .map_err(py_err)
        .map(|_| ())
    }

    /// Starts a fresh episode in the envs of the bool mask at `addr` (`len` entries), or in every
    /// env with `addr` 0: see the engine's `reset_envs`.
    fn reset_envs(&mut self, py: Python<'_>, addr: usize, len: usize) -> PyResult<()> {
        let all;
        let mask: &[bool] = if addr == 0 {
            all = vec![true; self.env.num_envs()];
            &all
        } else {
            // SAFETY: the Python caller passes a contiguous NumPy bool array (bytes 0 or 1) it holds.
            unsafe { caller_slice::<bool>(addr, len)? }
        };
        py.detach(|| {
            self.env.reset_envs(mask)?;
            self.read_flags()
        })
        .map_err(py_err)
        .map(|_| ())
    }

    /// Every env's state as little-endian 4-byte words, `N x state_words`.
    fn state_words<'py>(&mut self, py: Python<'py>) -> PyResult<Bound<'py, PyBytes>> {
        let words = self.env.state_words().map_err(py_err)?;
        Ok(PyBytes::new(py, bytemuck::cast_slice(&words)))
    }

    /// Replaces every env's state (`N x state_words` words) and recomputes the observations.
    fn set_state_words(&mut self, words: &[u8]) -> PyResult<()> {
        if !words.len().is_multiple_of(4) {
            return Err(PyValueError::new_err(format!("{} bytes are not whole 4-byte words", words.len())));
        }
        let words: Vec<u32> = bytemuck::pod_collect_to_vec(words);
        self.env.set_state_words(&words).map_err(py_err)
    }

    /// Every env's current frame through its `view` camera, RGB, `N x height x width x 3`
    /// bytes, rendered offscreen on the GPU adapter (a software one where there is no GPU),
    /// whichever backend steps the batch.
    fn render<'py>(&mut self, py: Python<'py>, view: &str, width: u32, height: u32) -> PyResult<Bound<'py, PyBytes>> {
        let view: View = view.parse().map_err(py_err)?;
        if width == 0 || height == 0 || width > 4096 || height > 4096 {
            return Err(PyValueError::new_err(format!("frame size {width}x{height}: each side must be 1 to 4096")));
        }
        let rgb = py
            .detach(|| -> Result<Vec<u8>, Error> {
                let name = self.env.spec().name;
                let (scenes, cameras) = self.env.views(view)?;
                let cameras = cameras
                    .into_iter()
                    .map(|c| {
                        c.ok_or_else(|| Error::Invalid {
                            field: "view".into(),
                            reason: format!("{name} has no {view:?} camera (try third)"),
                        })
                    })
                    .collect::<Result<Vec<_>, _>>()?;
                if self.renderer.as_ref().is_none_or(|(size, _)| *size != (width, height)) {
                    let tiles = scenes.len().min(64);
                    self.renderer = Some(((width, height), Renderer::new(GpuContext::get()?, width, height, tiles)?));
                }
                let (_, r) = self.renderer.as_mut().expect("just made");
                let mut rgb = Vec::with_capacity(scenes.len() * (width * height * 3) as usize);
                let per = r.capacity();
                for (s, c) in scenes.chunks(per).zip(cameras.chunks(per)) {
                    for img in r.render(s, c)? {
                        rgb.extend(img.rgba.chunks_exact(4).flat_map(|p| &p[..3]));
                    }
                }
                Ok(rgb)
            })
            .map_err(py_err)?;
        Ok(PyBytes::new(py, &rgb))
    }
}

/// A dataset file read into memory: its run info and complete episodes.
#[pyclass(module = "wgrl._core")]
struct DatasetFile {
    data: wgrl_data::Dataset,
}

#[pymethods]
impl DatasetFile {
    #[new]
    fn new(py: Python<'_>, path: std::path::PathBuf) -> PyResult<Self> {
        let data = py.detach(|| wgrl_data::read(&path)).map_err(|e| match e {
            wgrl_data::DatasetError::Io { .. } => PyOSError::new_err(e.to_string()),
            _ => PyValueError::new_err(e.to_string()),
        })?;
        Ok(Self { data })
    }

    fn info<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let i = &self.data.info;
        let d = PyDict::new(py);
        d.set_item("env", &i.env)?;
        d.set_item("obs_dim", i.obs_dim)?;
        d.set_item("priv_dim", i.priv_dim)?;
        d.set_item("action_dim", i.action_dim)?;
        d.set_item("control_hz", i.control_hz)?;
        d.set_item("seed", i.seed)?;
        d.set_item("policy", &i.policy)?;
        d.set_item("noise", i.noise)?;
        d.set_item("damage", self.data.damage.as_deref())?;
        Ok(d)
    }

    fn __len__(&self) -> usize {
        self.data.episodes.len()
    }

    /// Episode `k`'s arrays as bytes, in the npz export's layout: `observations` and
    /// `priv_observations` with `len + 1` rows (the terminal one last), `actions`, `rewards`,
    /// `terminations`, `truncations` and `success` with `len` rows; and its ids.
    fn episode<'py>(&self, py: Python<'py>, k: usize) -> PyResult<Bound<'py, PyDict>> {
        let e =
            self.data.episodes.get(k).ok_or_else(|| {
                PyValueError::new_err(format!("episode {k}: the file has {}", self.data.episodes.len()))
            })?;
        let d = PyDict::new(py);
        let f32s = |v: &[f32]| PyBytes::new(py, bytemuck::cast_slice(v));
        d.set_item("observations", f32s(&e.obs))?;
        d.set_item("priv_observations", f32s(&e.priv_obs))?;
        d.set_item("actions", f32s(&e.actions))?;
        d.set_item("rewards", f32s(&e.rewards))?;
        let last = e.len().checked_sub(1);
        let at_end = |flag: bool| -> Vec<u8> { (0..e.len()).map(|t| (Some(t) == last && flag) as u8).collect() };
        d.set_item("terminations", PyBytes::new(py, &at_end(e.terminated)))?;
        d.set_item("truncations", PyBytes::new(py, &at_end(!e.terminated)))?;
        let success: Vec<u8> = e.success.iter().map(|&s| s as u8).collect();
        d.set_item("success", PyBytes::new(py, &success))?;
        d.set_item("length", e.len())?;
        d.set_item("env_index", e.env_index)?;
        d.set_item("index", e.index)?;
        Ok(d)
    }
}

/// The names of every env.
#[pyfunction]
fn env_names() -> Vec<&'static str> {
    wgrl_envs::NAMES.to_vec()
}

#[pymodule]
fn _core(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_class::<Batch>()?;
    m.add_class::<DatasetFile>()?;
    m.add_function(wrap_pyfunction!(env_names, m)?)?;
    Ok(())
}
