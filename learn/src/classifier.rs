//! A success classifier on observations, the reward [HIL-SERL] learns in place of a hand-written
//! one (and [CopRL] follows): p(success | s) from an MLP over the normalized observation,
//! trained with binary cross-entropy on recorded episodes. An episode's observation after step t
//! is a positive where step t succeeded (the success flag), every other observation a negative;
//! positives are few (one per successful episode), so each batch draws half of its rows from
//! each class, as HIL-SERL balances its classifier's batches.
//!
//! Online, a run with `[train.reward_classifier]` rewards 1 where the classifier fires on the
//! observation a step reached and 0 elsewhere, and ends the transition there (mask 0), as
//! HIL-SERL ends an episode at a detected success; its dataset's rewards are relabeled the same
//! way. The env's own reward and success still drive the logged episode statistics and the
//! evaluations, so a run reports what it really achieved.

use std::path::{Path, PathBuf};

use burn::module::Module;
use burn::tensor::{Device, Distribution, Tensor, TensorData};
use serde::{Deserialize, Serialize};
use wgrl_data::Episode;

use crate::agent::{LearnError, Trained};
use crate::nets::{Mlp, MlpShape};
use crate::normalize::{Normalizer, NormalizerState};

/// How a classifier is trained.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ClassifierConfig {
    pub hidden: Vec<usize>,
    pub lr: f64,
    pub updates: u64,
    /// Rows per update, half positives and half negatives.
    pub batch_size: usize,
    /// It fires where p(success | s) exceeds this.
    pub threshold: f64,
}

impl Default for ClassifierConfig {
    fn default() -> Self {
        Self { hidden: vec![256, 256], lr: 3e-4, updates: 3000, batch_size: 256, threshold: 0.5 }
    }
}

impl ClassifierConfig {
    pub fn validate(&self) -> Result<(), String> {
        if self.hidden.is_empty() || self.hidden.contains(&0) {
            return Err("hidden: must be non-empty and positive".into());
        }
        if !(self.lr > 0.0 && self.lr.is_finite()) {
            return Err(format!("lr: must be a positive number (got {})", self.lr));
        }
        if self.batch_size < 2 {
            return Err("batch_size: must be at least 2 (half positives, half negatives)".into());
        }
        if !(self.threshold > 0.0 && self.threshold < 1.0) {
            return Err(format!("threshold: must be in (0, 1) (got {})", self.threshold));
        }
        Ok(())
    }
}

/// `[train.reward_classifier]`: the online reward from a trained classifier.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RewardClassifier {
    /// A directory `wgrl classifier train` wrote.
    pub run: PathBuf,
    /// Overrides the classifier's own threshold.
    #[serde(default)]
    pub threshold: Option<f64>,
}

/// What `classifier.json` holds beside the weights (`classifier.bpk`).
#[derive(Clone, Debug, Serialize, Deserialize)]
struct Saved {
    format: String,
    env: String,
    obs_dim: usize,
    config: ClassifierConfig,
    normalizer: NormalizerState,
    /// The held-out scores it was written with, if any.
    #[serde(default)]
    scores: Option<Scores>,
}

const FORMAT: &str = "wgrl.classifier.v1";

/// Precision and recall on recorded episodes: per observation, and per episode (an episode is
/// called a success when the classifier fires on any of its observations).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Scores {
    pub episodes: usize,
    pub positives: usize,
    pub frame_precision: f64,
    pub frame_recall: f64,
    pub episode_precision: f64,
    pub episode_recall: f64,
}

/// A trained success classifier.
pub struct SuccessClassifier {
    pub env: String,
    pub config: ClassifierConfig,
    obs_dim: usize,
    net: Mlp,
    norm: Normalizer,
}

/// Each episode's observations after its steps, labeled by the step's success, with the
/// first observation as a negative: `(observations, labels)`.
fn frames(episodes: &[Episode], od: usize) -> (Vec<f32>, Vec<bool>) {
    let (mut obs, mut labels) = (Vec::new(), Vec::new());
    for e in episodes {
        obs.extend_from_slice(&e.obs[..(e.len() + 1) * od]);
        labels.push(false);
        labels.extend_from_slice(&e.success);
    }
    (obs, labels)
}

fn rows(v: Vec<f32>, od: usize, device: &Device) -> Tensor<2> {
    let n = v.len() / od;
    Tensor::from_data(TensorData::new(v, [n, od]), device)
}

impl SuccessClassifier {
    /// Trains on `episodes` of `env` (observations `od` wide) on the learner's `device`
    /// (`Devices::train`), whose generator the caller seeds. An error where the episodes hold
    /// no success or no failure.
    pub fn train(
        env: &str,
        od: usize,
        episodes: &[Episode],
        config: &ClassifierConfig,
        device: &Device,
    ) -> Result<Self, LearnError> {
        config.validate().map_err(|e| LearnError::Config(format!("classifier: {e}")))?;
        let (obs, labels) = frames(episodes, od);
        let (train, device) = (&device.clone().autodiff(), &device.clone().inner());
        let split = |want: bool| -> Vec<f32> {
            labels
                .iter()
                .enumerate()
                .filter(|(_, &l)| l == want)
                .flat_map(|(i, _)| obs[i * od..(i + 1) * od].iter().copied())
                .collect()
        };
        let (pos, neg) = (split(true), split(false));
        if pos.is_empty() || neg.is_empty() {
            let which = if pos.is_empty() { "no successful step" } else { "no unsuccessful observation" };
            return Err(LearnError::Config(format!("classifier: the episodes hold {which} to learn from")));
        }
        let mut norm = Normalizer::new(od, true, device);
        norm.update(&rows(obs, od, device));
        norm.frozen = true;
        let (pos, neg) = (rows(pos, od, device), rows(neg, od, device));
        let shape = MlpShape { members: 1, d_in: od, hidden: config.hidden.clone(), d_out: 1, layer_norm: false };
        let mut net = Trained::new(Mlp::new(&shape, train), config.lr);
        let half = config.batch_size / 2;
        let draw = |t: &Tensor<2>| {
            let n = t.dims()[0];
            let idx = Tensor::<1>::random([half], Distribution::Uniform(0.0, n as f64), device);
            t.clone().select(0, idx.floor().int().clamp(0, n as i64 - 1))
        };
        let labels = Tensor::cat(vec![Tensor::<1>::ones([half], device), Tensor::zeros([half], device)], 0);
        for _ in 0..config.updates {
            let x = norm.apply(Tensor::cat(vec![draw(&pos), draw(&neg)], 0));
            let z: Tensor<1> = net.net().forward_shared(x.autodiff()).reshape([2 * half]);
            net.step(bce_with_logits(z, labels.clone().autodiff()));
        }
        let net = net.net().valid();
        Ok(Self { env: env.to_string(), config: config.clone(), obs_dim: od, net, norm })
    }

    /// p(success | s) for observations `[B, od]`.
    pub fn probability(&self, obs: Tensor<2>) -> Tensor<1> {
        let b = obs.dims()[0];
        let z: Tensor<1> = self.net.forward_shared(self.norm.apply(obs.inner())).reshape([b]);
        burn::tensor::activation::sigmoid(z)
    }

    /// 1 where it fires on `obs` `[B, od]` (p > `threshold`), else 0.
    pub fn fires(&self, obs: Tensor<2>, threshold: f64) -> Tensor<1> {
        self.probability(obs).greater_elem(threshold).float()
    }

    /// `episodes`' rewards replaced by whether it fires on the observation each step reached.
    pub fn relabel(&self, episodes: &mut [Episode], threshold: f64, device: &Device) {
        let od = self.obs_dim;
        for e in episodes.iter_mut().filter(|e| !e.is_empty()) {
            let reached = rows(e.obs[od..(e.len() + 1) * od].to_vec(), od, device);
            let fired = self.fires(reached, threshold).into_data().try_into_vec::<f32>().expect("f32");
            e.rewards = fired;
        }
    }

    /// Precision and recall on `episodes` at `threshold`.
    pub fn score(&self, episodes: &[Episode], threshold: f64, device: &Device) -> Scores {
        let od = self.obs_dim;
        let (mut tp, mut fp, mut fneg) = (0usize, 0usize, 0usize);
        let (mut etp, mut efp, mut efn) = (0usize, 0usize, 0usize);
        let mut positives = 0;
        for e in episodes {
            let (obs, labels) = frames(std::slice::from_ref(e), od);
            let fired = self.fires(rows(obs, od, device), threshold).into_data().try_into_vec::<f32>().expect("f32");
            for (&f, &l) in fired.iter().zip(&labels) {
                match (f > 0.5, l) {
                    (true, true) => tp += 1,
                    (true, false) => fp += 1,
                    (false, true) => fneg += 1,
                    (false, false) => {}
                }
            }
            positives += labels.iter().filter(|&&l| l).count();
            match (fired.iter().any(|&f| f > 0.5), labels.iter().any(|&l| l)) {
                (true, true) => etp += 1,
                (true, false) => efp += 1,
                (false, true) => efn += 1,
                (false, false) => {}
            }
        }
        // No call: a precision of 1 (nothing claimed wrongly); no positive: a recall of 1.
        let ratio = |a: usize, b: usize| if a + b == 0 { 1.0 } else { a as f64 / (a + b) as f64 };
        Scores {
            episodes: episodes.len(),
            positives,
            frame_precision: ratio(tp, fp),
            frame_recall: ratio(tp, fneg),
            episode_precision: ratio(etp, efp),
            episode_recall: ratio(etp, efn),
        }
    }

    /// Writes `classifier.json` and `classifier.bpk` into `dir`, with `scores` if given.
    pub fn save(&self, dir: &Path, scores: Option<&Scores>) -> Result<(), LearnError> {
        std::fs::create_dir_all(dir).map_err(|e| LearnError::file(dir, e))?;
        crate::agent::save_module(&self.net, &dir.join("classifier.bpk"))?;
        let saved = Saved {
            format: FORMAT.into(),
            env: self.env.clone(),
            obs_dim: self.obs_dim,
            config: self.config.clone(),
            normalizer: self.norm.state(),
            scores: scores.cloned(),
        };
        let path = dir.join("classifier.json");
        let text = serde_json::to_string_pretty(&saved).expect("JSON");
        wgrl_engine::write_atomic(&path, text.as_bytes()).map_err(|e| LearnError::file(&path, e))
    }

    /// A classifier `save` wrote, for `env`, on the learner's `device` (an error names a
    /// mismatch).
    pub fn load(dir: &Path, env: &str, obs_dim: usize, device: &Device) -> Result<Self, LearnError> {
        let path = dir.join("classifier.json");
        let text = std::fs::read_to_string(&path).map_err(|e| LearnError::file(&path, e))?;
        let saved: Saved = serde_json::from_str(&text).map_err(|e| LearnError::file(&path, e))?;
        if saved.format != FORMAT {
            return Err(LearnError::file(&path, format!("not a {FORMAT} file")));
        }
        let base = |n: &str| wgrl_envs::parse_name(n).map(|p| p.0.to_string()).unwrap_or_else(|_| n.to_string());
        if base(&saved.env) != base(env) || saved.obs_dim != obs_dim {
            return Err(LearnError::file(
                &path,
                format!("a classifier of {} ({} observations), not of {env} ({obs_dim})", saved.env, saved.obs_dim),
            ));
        }
        let shape =
            MlpShape { members: 1, d_in: obs_dim, hidden: saved.config.hidden.clone(), d_out: 1, layer_norm: false };
        let net = Mlp::new(&shape, &device.clone().autodiff());
        let net = crate::agent::load_module(net, &dir.join("classifier.bpk"))?.valid();
        let norm = Normalizer::from_state(&saved.normalizer, &device.clone().inner());
        Ok(Self { env: saved.env, config: saved.config, obs_dim, net, norm })
    }
}

/// Binary cross-entropy from logits, averaged: max(z, 0) − z·y + log(1 + e^−|z|).
pub fn bce_with_logits(z: Tensor<1>, y: Tensor<1>) -> Tensor<1> {
    let softplus = (z.clone().abs().neg().exp() + 1.0).log();
    (z.clone().clamp_min(0.0) - z * y + softplus).mean()
}
