//! Observation normalization with statistics that can be frozen: [FBC] found that
//! recomputing them on self-generated data hurts, so fine-tuning keeps the original ones.

use burn::tensor::{Device, Tensor, TensorData};
use serde::{Deserialize, Serialize};

/// Running mean and variance of observations (Chan et al.'s parallel merge), on the device.
#[derive(Clone, Debug)]
pub struct Normalizer {
    mean: Tensor<1>,
    var: Tensor<1>,
    count: f64,
    pub frozen: bool,
    /// Off: observations pass unchanged.
    pub enabled: bool,
}

/// What a checkpoint stores of a [`Normalizer`].
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct NormalizerState {
    pub mean: Vec<f32>,
    pub var: Vec<f32>,
    pub count: f64,
    pub frozen: bool,
    pub enabled: bool,
}

impl Normalizer {
    pub fn new(dim: usize, enabled: bool, device: &Device) -> Self {
        Self {
            mean: Tensor::zeros([dim], device),
            var: Tensor::ones([dim], device),
            count: 0.0,
            frozen: false,
            enabled,
        }
    }

    /// Folds rows `[B, dim]` into the statistics (nothing when frozen or disabled).
    pub fn update(&mut self, x: &Tensor<2>) {
        if self.frozen || !self.enabled {
            return;
        }
        let n = x.dims()[0] as f64;
        if n == 0.0 {
            return;
        }
        let (var_b, mean_b) = x.clone().inner().var_mean_bias(0);
        let (mean_b, var_b): (Tensor<1>, Tensor<1>) = (mean_b.squeeze_dim(0), var_b.squeeze_dim(0));
        let total = self.count + n;
        let delta = mean_b.clone() - self.mean.clone();
        let mean = self.mean.clone() + delta.clone() * (n / total);
        let m2 = self.var.clone() * self.count + var_b * n + delta.square() * (self.count * n / total);
        self.mean = mean;
        self.var = m2 / total;
        self.count = total;
    }

    /// `(x − mean) / sqrt(var + 1e-3)` (TD3+BC's and CORL's ε), clipped to ±10.
    pub fn apply(&self, x: Tensor<2>) -> Tensor<2> {
        if !self.enabled || self.count == 0.0 {
            return x;
        }
        let mean = self.mean.clone().unsqueeze_dim::<2>(0);
        let std = (self.var.clone() + 1e-3).sqrt().unsqueeze_dim::<2>(0);
        ((x - mean) / std).clamp(-10.0, 10.0)
    }

    pub fn state(&self) -> NormalizerState {
        let v = |t: &Tensor<1>| t.to_data().as_slice::<f32>().expect("f32").to_vec();
        NormalizerState {
            mean: v(&self.mean),
            var: v(&self.var),
            count: self.count,
            frozen: self.frozen,
            enabled: self.enabled,
        }
    }

    pub fn from_state(s: &NormalizerState, device: &Device) -> Self {
        let t = |v: &[f32]| Tensor::<1>::from_data(TensorData::new(v.to_vec(), [v.len()]), device);
        Self { mean: t(&s.mean), var: t(&s.var), count: s.count, frozen: s.frozen, enabled: s.enabled }
    }
}
