//! What every learner offers the training loops, and the pieces they share: a network with its
//! optimizer, checkpoint files, and the learner's error type.

use std::path::{Path, PathBuf};

use burn::module::{Module, ModuleVisitor, Param};
use burn::optim::{AdamConfig, AdamWConfig, GradientsAccumulator, GradientsParams, ModuleOptimizer};
use burn::store::ModuleRecord;
use burn::tensor::{Bytes, Device, Tensor};

use crate::replay::Batch;

#[derive(Debug, thiserror::Error)]
pub enum LearnError {
    #[error("config: {0}")]
    Config(String),
    #[error("{path}: {reason}")]
    File { path: PathBuf, reason: String },
    #[error(transparent)]
    Engine(#[from] wgrl_engine::Error),
    #[error(transparent)]
    Dataset(#[from] wgrl_data::DatasetError),
}

impl LearnError {
    pub fn file(path: &Path, reason: impl std::fmt::Display) -> Self {
        LearnError::File { path: path.to_path_buf(), reason: reason.to_string() }
    }
}

/// Whether `device` computes on this machine's CPU (burn flex, with or without autodiff).
pub fn on_cpu(device: &Device) -> bool {
    *device == Device::flex()
}

/// Whether a learner on `device` runs halves of its update on two threads: on the CPU, when the
/// process has two or more (`wgrl_engine::threads`).
pub fn split_halves(device: &Device) -> bool {
    on_cpu(device) && wgrl_engine::threads() >= 2
}

/// Runs `a` and `b` at once when `split` (`a` on the learners' second CPU thread, `b` on this
/// one), else `b` then `a` (so `a` may wait for something `b` hands it). Each half must draw no
/// random numbers: the device's generator is shared, and the order of draws would depend on timing.
pub fn side_by_side(split: bool, a: impl FnOnce() + Send, b: impl FnOnce()) {
    if !split {
        b();
        a();
        return;
    }
    static HELPER: std::sync::OnceLock<rayon::ThreadPool> = std::sync::OnceLock::new();
    let helper = HELPER.get_or_init(|| {
        rayon::ThreadPoolBuilder::new()
            .num_threads(1)
            .thread_name(|_| "wgrl-learner".into())
            .start_handler(|_| flush_denormals())
            .build()
            .expect("starting the learners' second thread")
    });
    helper.in_place_scope(|scope| {
        scope.spawn(|_| a());
        b();
    });
}

/// Sets the FTZ and DAZ bits of this thread's MXCSR (x86-64; elsewhere nothing): after about a
/// thousand updates tiny gradients and Adam moments turn denormal, and 1000 SAC updates then
/// took 14.7 s instead of 7.7 s on the CPU backend.
pub fn flush_denormals() {
    #[cfg(target_arch = "x86_64")]
    // SAFETY: only the flush-to-zero (bit 15) and denormals-are-zero (bit 6) modes change.
    #[allow(deprecated)]
    unsafe {
        use std::arch::x86_64::{_mm_getcsr, _mm_setcsr};
        _mm_setcsr(_mm_getcsr() | 0x8040);
    }
}

/// Named scalar statistics of an update, left on the device until a log line reads them.
pub type UpdateStats = Vec<(&'static str, Tensor<1>)>;

/// A learner. Observations reaching it are already normalized; actions are in `[-1, 1]^d`.
pub trait Agent {
    /// Actions for a batch of observations: sampled, or the deterministic mode for evaluation.
    fn act(&self, obs: Tensor<2>, deterministic: bool) -> Tensor<2>;
    /// One update from `batch`, which holds [`Agent::minibatches`] minibatches of
    /// [`Agent::batch_size`] rows each (more than one for UTD > 1).
    fn update(&mut self, batch: &Batch) -> UpdateStats;
    fn batch_size(&self) -> usize;
    fn minibatches(&self) -> usize {
        1
    }
    /// Writes every network and optimizer state into `dir` (atomically, file by file).
    fn save(&self, dir: &Path) -> Result<(), LearnError>;
    /// Restores what [`Agent::save`] wrote.
    fn load(&mut self, dir: &Path) -> Result<(), LearnError>;
    /// Starts from the networks in `checkpoint`, trained by a run whose learner config was
    /// `from` (`train.init_from`), with fresh optimizer states; an error names what does not fit.
    fn start_from(&mut self, _from: &crate::algo::LearnerConfig, _checkpoint: &Path) -> Result<(), LearnError> {
        Err(LearnError::Config("train.init_from: this learner does not start from a trained run".into()))
    }
    /// The learner as a diffusion policy, for what only one can do (the copilot); `None` for
    /// every other learner.
    fn as_diffusion(&self) -> Option<&crate::diffusion::Diffusion> {
        None
    }
}

/// Adam with PyTorch's ε (1e-8), as the reference implementations use; with a weight decay
/// above 0, AdamW (decoupled decay, PyTorch's `AdamW` with the same ε).
pub fn adam(weight_decay: f64) -> ModuleOptimizer {
    if weight_decay > 0.0 {
        AdamWConfig::new().with_epsilon(1e-8).with_weight_decay(weight_decay as f32).init()
    } else {
        AdamConfig::new().with_epsilon(1e-8).init()
    }
}

/// A network and its optimizer. The network is held in an `Option` only so that a step can move
/// it into the optimizer and back without a clone (a clone would defeat in-place updates).
pub struct Trained<M: Module> {
    net: Option<M>,
    optim: ModuleOptimizer,
    pub lr: f64,
    weight_decay: f64,
    /// Each step's gradients are scaled to at most this norm, taken over all of them together
    /// (PyTorch's `clip_grad_norm_`, optax's `clip_by_global_norm`); `None`: not clipped.
    pub max_grad_norm: Option<f64>,
}

impl<M: Module> Trained<M> {
    /// Trained with Adam.
    pub fn new(net: M, lr: f64) -> Self {
        Self::with_decay(net, lr, 0.0)
    }

    /// Trained with AdamW's decoupled `weight_decay` (Adam at 0).
    pub fn with_decay(net: M, lr: f64, weight_decay: f64) -> Self {
        Self { net: Some(net), optim: adam(weight_decay), lr, weight_decay, max_grad_norm: None }
    }

    pub fn net(&self) -> &M {
        self.net.as_ref().expect("network present between steps")
    }

    /// One optimizer step on `loss` (gradients of this network's parameters only).
    pub fn step(&mut self, loss: Tensor<1>) {
        let net = self.net.take().expect("network present between steps");
        let grads = GradientsParams::from_grads(loss.backward(), &net);
        self.apply(net, grads);
    }

    /// The optimizer's step with `grads` (clipped first where `max_grad_norm` says).
    fn apply(&mut self, net: M, grads: GradientsParams) {
        let grads = match self.max_grad_norm {
            Some(max) => clip_global_norm(&net, grads, max),
            None => grads,
        };
        self.net = Some(self.optim.step(self.lr, net, grads));
    }

    /// One optimizer step on a loss that is a mean over the `rows` of a batch: `part(net, range)`
    /// gives the mean loss over those rows and `N` statistics (means over them too). When
    /// `split`, the two halves of the rows run forward and backward side by side on the two
    /// learner threads, each on its own copy of the network (its own autodiff graph), and their
    /// gradients are summed, each half weighted by its share of the rows: the update of the whole
    /// batch, with both cores on it. Else one part covers every row. Returns the statistics of
    /// the whole batch. `part` must draw no random numbers, and a split step must not run inside
    /// [`side_by_side`]'s halves (both threads are busy).
    pub fn step_rows<const N: usize>(
        &mut self,
        split: bool,
        rows: usize,
        part: impl Fn(&M, std::ops::Range<usize>) -> (Tensor<1>, [Tensor<1>; N]) + Sync,
    ) -> [Tensor<1>; N]
    where
        M: Sync,
    {
        let net = self.net.take().expect("network present between steps");
        if !split || rows < 2 {
            let (loss, stats) = part(&net, 0..rows);
            let grads = GradientsParams::from_grads(loss.backward(), &net);
            self.apply(net, grads);
            return stats;
        }
        let device = net.devices()[0].clone();
        let half = |range: std::ops::Range<usize>| {
            let share = range.len() as f64 / rows as f64;
            let copy = net.clone().fork(&device);
            let (loss, stats) = part(&copy, range);
            (GradientsParams::from_grads(loss.mul_scalar(share).backward(), &copy), stats.map(|t| t.mul_scalar(share)))
        };
        let (mut first, mut second) = (None, None);
        let mid = rows / 2;
        side_by_side(true, || second = Some(half(mid..rows)), || first = Some(half(0..mid)));
        let ((grads_a, stats_a), (grads_b, stats_b)) = (first.expect("ran"), second.expect("ran"));
        let mut sum = GradientsAccumulator::<M>::new();
        sum.accumulate(&net, grads_a);
        sum.accumulate(&net, grads_b);
        self.apply(net, sum.grads());
        let mut stats_b = stats_b.into_iter();
        stats_a.map(|a| a + stats_b.next().expect("N statistics"))
    }

    /// The network `dir/<name>.bpk` holds, with the optimizer's state started afresh (a new run
    /// from an earlier one's networks).
    pub fn load_net(&mut self, dir: &Path, name: &str) -> Result<(), LearnError> {
        let net = self.net.take().expect("network present between steps");
        let loaded = load_module(net.clone(), &dir.join(format!("{name}.bpk")));
        self.net = Some(loaded.as_ref().map_or(net, |n| n.clone()));
        self.optim = adam(self.weight_decay);
        loaded.map(|_| ())
    }

    pub fn save(&self, dir: &Path, name: &str) -> Result<(), LearnError> {
        save_module(self.net(), &dir.join(format!("{name}.bpk")))?;
        let path = dir.join(format!("{name}.optim"));
        let bytes = self.optim.into_bytes().map_err(|e| LearnError::file(&path, format!("{e:?}")))?;
        wgrl_engine::write_atomic(&path, &bytes).map_err(|e| LearnError::file(&path, e))
    }

    pub fn load(&mut self, dir: &Path, name: &str) -> Result<(), LearnError> {
        let net = self.net.take().expect("network present between steps");
        self.net = Some(load_module(net, &dir.join(format!("{name}.bpk")))?);
        let path = dir.join(format!("{name}.optim"));
        let bytes = std::fs::read(&path).map_err(|e| LearnError::file(&path, e))?;
        let optim = std::mem::replace(&mut self.optim, adam(self.weight_decay));
        self.optim =
            optim.from_bytes(Bytes::from_bytes_vec(bytes)).map_err(|e| LearnError::file(&path, format!("{e:?}")))?;
        Ok(())
    }
}

/// `grads` scaled by min(1, `max` / ‖g‖), ‖g‖ the L2 norm of all of `net`'s gradients together.
pub fn clip_global_norm<M: Module>(net: &M, mut grads: GradientsParams, max: f64) -> GradientsParams {
    struct SquaredNorm<'a> {
        grads: &'a GradientsParams,
        sum: Option<Tensor<1>>,
    }
    impl ModuleVisitor for SquaredNorm<'_> {
        fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
            if let Some(g) = self.grads.get::<D>(param.id) {
                let s = g.square().sum();
                self.sum = Some(match self.sum.take() {
                    Some(sum) => sum + s,
                    None => s,
                });
            }
        }
    }
    struct Scale<'a> {
        grads: &'a mut GradientsParams,
        by: Tensor<1>,
    }
    impl ModuleVisitor for Scale<'_> {
        fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
            if let Some(g) = self.grads.remove::<D>(param.id) {
                self.grads.register(param.id, g * self.by.clone().unsqueeze::<D>());
            }
        }
    }
    let mut norm = SquaredNorm { grads: &grads, sum: None };
    net.visit(&mut norm);
    let Some(sum) = norm.sum else { return grads };
    // As PyTorch: max / (‖g‖ + 1e-6), at most 1.
    let by = (sum.sqrt().add_scalar(1e-6)).recip().mul_scalar(max).clamp_max(1.0);
    net.visit(&mut Scale { grads: &mut grads, by });
    grads
}

/// Writes a learner's update count (`{"updates": N}`) into checkpoint file `name`: the position
/// of a schedule (a learning-rate schedule, a critic warm-up) that `--resume` continues.
pub fn save_count(dir: &Path, name: &str, updates: u64) -> Result<(), LearnError> {
    let path = dir.join(name);
    let text = serde_json::json!({ "updates": updates }).to_string();
    wgrl_engine::write_atomic(&path, text.as_bytes()).map_err(|e| LearnError::file(&path, e))
}

/// Reads [`save_count`]'s file. A checkpoint from before the file existed reads as 0 where
/// `needed` is false (nothing depends on the count), else it is an error naming the file.
pub fn load_count(dir: &Path, name: &str, needed: bool) -> Result<u64, LearnError> {
    let path = dir.join(name);
    match std::fs::read_to_string(&path) {
        Ok(text) => serde_json::from_str::<serde_json::Value>(&text)
            .ok()
            .and_then(|v| v["updates"].as_u64())
            .ok_or_else(|| LearnError::file(&path, "expected {\"updates\": N}")),
        Err(_) if !needed => Ok(0),
        Err(e) => Err(LearnError::file(&path, e)),
    }
}

pub fn save_module<M: Module>(net: &M, path: &Path) -> Result<(), LearnError> {
    let bytes = net.clone().into_record().into_bytes().map_err(|e| LearnError::file(path, e))?;
    wgrl_engine::write_atomic(path, &bytes).map_err(|e| LearnError::file(path, e))
}

pub fn load_module<M: Module>(net: M, path: &Path) -> Result<M, LearnError> {
    let bytes = std::fs::read(path).map_err(|e| LearnError::file(path, e))?;
    let record = ModuleRecord::from_bytes(Bytes::from_bytes_vec(bytes)).map_err(|e| LearnError::file(path, e))?;
    net.try_load_record(record).map_err(|e| LearnError::file(path, e))
}
