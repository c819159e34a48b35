//! Progress through a task's stages (the privileged observation `stage` of the manipulation
//! envs), per env on the device: what the interventions' stall trigger and the evaluation
//! records' stall counts both read.

use burn::tensor::{Device, Tensor};
use wgrl_engine::EnvSpec;

/// Each env's best stage of its episode so far, and the steps since that best last rose.
pub(crate) struct StageWatch {
    /// The `stage` column of the privileged observation.
    col: usize,
    best: Tensor<1>,
    since: Tensor<1>,
}

impl StageWatch {
    /// For `rows` envs of `spec`; `None` where the env has no `stage`.
    pub(crate) fn new(spec: &EnvSpec, rows: usize, device: &Device) -> Option<Self> {
        let col = spec.priv_obs.iter().position(|n| *n == "stage")?;
        // A best of −1 makes an episode's first stage an advance.
        Some(Self { col, best: Tensor::full([rows], -1.0, device), since: Tensor::zeros([rows], device) })
    }

    /// Takes in a step's privileged observations `[rows, P]`; the steps since each env's stage
    /// last rose.
    pub(crate) fn observe(&mut self, priv_obs: &Tensor<2>) -> Tensor<1> {
        let stage: Tensor<1> = priv_obs.clone().narrow(1, self.col, 1).squeeze_dim(1);
        let advanced = stage.clone().greater(self.best.clone()).float();
        self.best = self.best.clone().max_pair(stage);
        self.since = (self.since.clone() + 1.0) * (advanced.neg() + 1.0);
        self.since.clone()
    }

    /// Starts the count again where `mask` `[rows]` is 1 (the best stays).
    pub(crate) fn restart(&mut self, mask: Tensor<1>) {
        self.since = self.since.clone() * (mask.neg() + 1.0);
    }

    /// Forgets the episodes that ended (`done` `[rows]`, 1 where one did).
    pub(crate) fn episodes_ended(&mut self, done: Tensor<1>) {
        let running = done.neg() + 1.0;
        self.best = (self.best.clone() + 1.0) * running.clone() - 1.0;
        self.since = self.since.clone() * running;
    }
}
