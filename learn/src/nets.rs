//! Networks: one MLP type whose every layer carries a leading *member* axis, so an ensemble of
//! critics is one batched matmul per layer (`[E, B, in] x [E, in, out]`), and a single network
//! (an actor, a value function) is the same code with one member.

use burn::module::{LoraAdapter, Module, Param, Reparameterizer};
use burn::tensor::activation::{relu, softplus};
use burn::tensor::{Device, Distribution, Int, Tensor};

/// `E` independent affine maps applied to `E` batches at once.
#[derive(Module, Debug)]
pub struct EnsembleLinear {
    /// `[E, in, out]`
    pub weight: Param<Tensor<3>>,
    /// `[E, 1, out]`
    pub bias: Param<Tensor<3>>,
}

impl EnsembleLinear {
    /// PyTorch's default initialisation (SB3, CleanRL): weight and bias ~ U(±1/√in).
    pub fn new(members: usize, d_in: usize, d_out: usize, device: &Device) -> Self {
        let bound = 1.0 / (d_in as f64).sqrt();
        let u = Distribution::Uniform(-bound, bound);
        Self {
            weight: Param::from_tensor(Tensor::random([members, d_in, d_out], u, device)),
            bias: Param::from_tensor(Tensor::random([members, 1, d_out], u, device)),
        }
    }

    pub fn forward(&self, x: Tensor<3>) -> Tensor<3> {
        x.matmul(self.weight.val()) + self.bias.val()
    }

    fn polyak(&mut self, online: &Self, tau: f64) {
        polyak_param(&mut self.weight, &online.weight, tau);
        polyak_param(&mut self.bias, &online.bias, tau);
    }

    fn select(&self, members: Tensor<1, Int>) -> Self {
        Self { weight: select_param(&self.weight, &members), bias: select_param(&self.bias, &members) }
    }
}

/// A trainable copy of a parameter's value.
fn fresh(p: &Param<Tensor<3>>) -> Param<Tensor<3>> {
    Param::from_tensor(p.val().inner().autodiff())
}

/// The chosen members of an ensemble parameter, as a new parameter.
fn select_param(p: &Param<Tensor<3>>, members: &Tensor<1, Int>) -> Param<Tensor<3>> {
    Param::from_tensor(p.val().select(0, members.clone()))
}

/// Per-member LayerNorm over the feature axis (RLPD's critic: Dense → LayerNorm → ReLU).
#[derive(Module, Debug)]
pub struct EnsembleLayerNorm {
    pub gamma: Param<Tensor<3>>,
    pub beta: Param<Tensor<3>>,
}

impl EnsembleLayerNorm {
    pub fn new(members: usize, width: usize, device: &Device) -> Self {
        Self {
            gamma: Param::from_tensor(Tensor::ones([members, 1, width], device)),
            beta: Param::from_tensor(Tensor::zeros([members, 1, width], device)),
        }
    }

    /// `[E, B, W]`, normalized over `W` per member and row.
    pub fn forward(&self, x: Tensor<3>) -> Tensor<3> {
        // The reciprocal standard deviation is `[E, B, 1]`: multiplying by it costs the
        // full-size tensors (forward and backward) less than dividing by the standard deviation.
        let centered = x.clone() - x.mean_dim(2);
        let inv_std = (centered.clone().square().mean_dim(2) + 1e-5).sqrt().recip();
        centered * inv_std * self.gamma.val() + self.beta.val()
    }

    fn select(&self, members: Tensor<1, Int>) -> Self {
        Self { gamma: select_param(&self.gamma, &members), beta: select_param(&self.beta, &members) }
    }

    fn polyak(&mut self, online: &Self, tau: f64) {
        polyak_param(&mut self.gamma, &online.gamma, tau);
        polyak_param(&mut self.beta, &online.beta, tau);
    }
}

fn polyak_param(target: &mut Param<Tensor<3>>, online: &Param<Tensor<3>>, tau: f64) {
    // Targets live on the plain (non-autodiff) device: `inner` drops any graph. The old target is
    // taken out of its parameter first, so that it is the tensor's only owner and scales in place.
    let old = std::mem::replace(target, Param::initialized(target.id, online.val().inner()));
    let mixed = old.into_value().inner().mul_scalar(1.0 - tau) + online.val().inner().mul_scalar(tau);
    *target = Param::initialized(target.id, mixed);
}

/// Shape of an [`Mlp`]: `members` networks `d_in → hidden… → d_out`, ReLU between layers.
#[derive(Clone, Debug, PartialEq)]
pub struct MlpShape {
    pub members: usize,
    pub d_in: usize,
    pub hidden: Vec<usize>,
    pub d_out: usize,
    pub layer_norm: bool,
}

/// An ensemble of `members` MLPs evaluated together.
#[derive(Module, Debug)]
pub struct Mlp {
    pub layers: Vec<EnsembleLinear>,
    pub norms: Vec<EnsembleLayerNorm>,
}

impl Mlp {
    pub fn new(shape: &MlpShape, device: &Device) -> Self {
        let mut widths = vec![shape.d_in];
        widths.extend(&shape.hidden);
        widths.push(shape.d_out);
        let layers = widths.windows(2).map(|w| EnsembleLinear::new(shape.members, w[0], w[1], device)).collect();
        let norms = match shape.layer_norm {
            true => shape.hidden.iter().map(|&h| EnsembleLayerNorm::new(shape.members, h, device)).collect(),
            false => Vec::new(),
        };
        Self { layers, norms }
    }

    pub fn members(&self) -> usize {
        self.layers[0].weight.dims()[0]
    }

    /// The hidden layers' widths.
    pub fn hidden(&self) -> Vec<usize> {
        self.layers[..self.layers.len() - 1].iter().map(|l| l.weight.dims()[2]).collect()
    }

    /// `[E, B, in] → [E, B, out]`.
    pub fn forward(&self, x: Tensor<3>) -> Tensor<3> {
        self.layers[self.layers.len() - 1].forward(self.features(x))
    }

    /// The last hidden layer's activations, what the output layer reads: `[E, B, in] → [E, B, h]`.
    pub fn features(&self, mut x: Tensor<3>) -> Tensor<3> {
        for (i, layer) in self.layers[..self.layers.len() - 1].iter().enumerate() {
            x = layer.forward(x);
            if let Some(norm) = self.norms.get(i) {
                x = norm.forward(x);
            }
            x = relu(x);
        }
        x
    }

    /// The same input `[B, in]` through every member: `[E, B, out]`.
    pub fn forward_shared(&self, x: Tensor<2>) -> Tensor<3> {
        let [b, d] = x.dims();
        self.forward(x.unsqueeze_dim::<3>(0).expand([self.members(), b, d]))
    }

    /// The ensemble of the chosen members only (indices into this one).
    pub fn select(&self, members: Tensor<1, Int>) -> Self {
        Self {
            layers: self.layers.iter().map(|l| l.select(members.clone())).collect(),
            norms: self.norms.iter().map(|n| n.select(members.clone())).collect(),
        }
    }

    /// θ̄ ← τθ + (1−τ)θ̄ for every parameter (τ = 1 copies).
    pub fn polyak(&mut self, online: &Mlp, tau: f64) {
        for (t, o) in self.layers.iter_mut().zip(&online.layers) {
            t.polyak(o, tau);
        }
        for (t, o) in self.norms.iter_mut().zip(&online.norms) {
            t.polyak(o, tau);
        }
    }
}

/// A critic ensemble `Q_j(s, a)` for `j < members`, evaluated as one batched computation.
#[derive(Module, Debug)]
pub struct Critic {
    pub net: Mlp,
}

impl Critic {
    pub fn new(members: usize, d_in: usize, hidden: &[usize], layer_norm: bool, device: &Device) -> Self {
        let shape = MlpShape { members, d_in, hidden: hidden.to_vec(), d_out: 1, layer_norm };
        Self { net: Mlp::new(&shape, device) }
    }

    pub fn members(&self) -> usize {
        self.net.members()
    }

    /// `input` `[B, in]` (observation and action concatenated) → `[E, B]`.
    pub fn q(&self, input: Tensor<2>) -> Tensor<2> {
        self.net.forward_shared(input).squeeze_dim(2)
    }

    /// For `seeds` independent agents whose `E = members / seeds` critics each are stored
    /// agent-major (agent `k`'s are members `k·E .. (k+1)·E`): `input` `[seeds·B, in]`, agent `k`'s
    /// rows `k·B .. (k+1)·B`, each through its own agent's critics only → `[E, seeds·B]`, laid out
    /// as [`Critic::q`]'s output is, so the losses read it the same way.
    pub fn q_seeds(&self, input: Tensor<2>, seeds: usize) -> Tensor<2> {
        if seeds == 1 {
            return self.q(input);
        }
        let ([rows, d], e) = (input.dims(), self.members() / seeds);
        let b = rows / seeds;
        let x = input.reshape([seeds, 1, b, d]).expand([seeds, e, b, d]).reshape([seeds * e, b, d]);
        let q: Tensor<3> = self.net.forward(x).reshape([seeds, e, b]);
        q.swap_dims(0, 1).reshape([e, rows])
    }

    /// Every critic's last hidden features of `input` `[B, in]`: `[E, B, h]` (DR3's φ).
    pub fn features(&self, input: Tensor<2>) -> Tensor<3> {
        let [b, d] = input.dims();
        self.net.features(input.unsqueeze_dim::<3>(0).expand([self.members(), b, d]))
    }

    /// Inputs that differ per member, `[E, B, in]` → `[E, B]`.
    pub fn q_per_member(&self, input: Tensor<3>) -> Tensor<2> {
        self.net.forward(input).squeeze_dim(2)
    }

    /// The critics `members` only.
    pub fn select(&self, members: Tensor<1, Int>) -> Self {
        Self { net: self.net.select(members) }
    }

    pub fn polyak(&mut self, online: &Critic, tau: f64) {
        self.net.polyak(&online.net, tau);
    }
}

/// Bounds of the pre-squash log standard deviation (SB3, RLPD).
pub const LOG_STD_MIN: f64 = -20.0;
pub const LOG_STD_MAX: f64 = 2.0;

/// A tanh-squashed Gaussian policy over actions in `[-1, 1]^d`, with exact log-probabilities.
#[derive(Module, Debug)]
pub struct GaussianActor {
    pub net: Mlp,
}

/// A sample of a [`GaussianActor`]: actions in `[-1, 1]` and their log-density `[B]`.
#[derive(Clone)]
pub struct ActionSample {
    pub action: Tensor<2>,
    pub log_prob: Tensor<1>,
}

impl GaussianActor {
    pub fn new(obs_dim: usize, action_dim: usize, hidden: &[usize], device: &Device) -> Self {
        Self::seeds(1, obs_dim, action_dim, hidden, device)
    }

    /// `seeds` independent policies evaluated together: the rows of every batch they see are
    /// agent-major (with `B` rows per agent, agent `k`'s are `k·B .. (k+1)·B`).
    pub fn seeds(seeds: usize, obs_dim: usize, action_dim: usize, hidden: &[usize], device: &Device) -> Self {
        let shape = MlpShape {
            members: seeds,
            d_in: obs_dim,
            hidden: hidden.to_vec(),
            d_out: 2 * action_dim,
            layer_norm: false,
        };
        Self { net: Mlp::new(&shape, device) }
    }

    /// Pre-squash mean and log-std, `[B, d]` each (each agent's rows through its own policy).
    pub fn dist(&self, obs: Tensor<2>) -> (Tensor<2>, Tensor<2>) {
        let ([rows, d_in], k) = (obs.dims(), self.net.members());
        let out: Tensor<3> = self.net.forward(obs.reshape([k, rows / k, d_in]));
        let out: Tensor<2> = out.reshape([rows, self.action_dim() * 2]);
        let d = out.dims()[1] / 2;
        let mean = out.clone().narrow(1, 0, d);
        let log_std = out.narrow(1, d, d).clamp(LOG_STD_MIN, LOG_STD_MAX);
        (mean, log_std)
    }

    /// An untrained deterministic policy of this actor's hidden layers, for its mean
    /// ([`GaussianActor::with_mean_of`]).
    pub fn mean_shaped(&self) -> DeterministicActor {
        let first = &self.net.layers[0].weight;
        DeterministicActor::new(first.dims()[1], self.action_dim(), &self.net.hidden(), &first.device())
    }

    /// This actor with `policy`'s layers as its mean (same hidden widths; its log-std head keeps
    /// its own weights): its mode is then `policy`'s action exactly (a BC policy becoming a
    /// Gaussian actor's mean, `train.init_from`).
    pub fn with_mean_of(&self, policy: &DeterministicActor) -> Self {
        let (mine, theirs) = (&self.net.layers, &policy.net.layers);
        let last = mine.len() - 1;
        let layers = mine
            .iter()
            .zip(theirs)
            .enumerate()
            .map(|(i, (m, t))| {
                if i < last {
                    return EnsembleLinear { weight: fresh(&t.weight), bias: fresh(&t.bias) };
                }
                let a = t.weight.dims()[2];
                let put = |m: &Param<Tensor<3>>, t: &Param<Tensor<3>>| {
                    let [k, rows, _] = t.dims();
                    let v = m.val().inner().slice_assign([0..k, 0..rows, 0..a], t.val().inner());
                    Param::from_tensor(v.autodiff())
                };
                EnsembleLinear { weight: put(&m.weight, &t.weight), bias: put(&m.bias, &t.bias) }
            })
            .collect();
        Self { net: Mlp { layers, norms: Vec::new() } }
    }

    /// Deterministic action: tanh of the mean (the distribution's mode before squashing).
    pub fn mode(&self, obs: Tensor<2>) -> Tensor<2> {
        self.dist(obs).0.tanh()
    }

    /// Actions for the env, without gradients: the mode for evaluation, else a sample.
    pub fn act(&self, obs: Tensor<2>, deterministic: bool) -> Tensor<2> {
        let actor = self.valid();
        match deterministic {
            true => actor.mode(obs.inner()),
            false => actor.sample(obs.inner()).action,
        }
    }

    /// A reparameterised sample (gradients flow through `action` and `log_prob`).
    pub fn sample(&self, obs: Tensor<2>) -> ActionSample {
        let noise = self.noise(obs.dims()[0]);
        self.sample_with(obs, noise)
    }

    /// Standard normal noise for [`GaussianActor::sample_with`], `[rows, action_dim]`, on the
    /// plain device (`.autodiff()` it for a tracked sample).
    pub fn noise(&self, rows: usize) -> Tensor<2> {
        let device = self.net.layers[0].weight.val().inner().device();
        Tensor::random([rows, self.action_dim()], Distribution::Normal(0.0, 1.0), &device)
    }

    pub fn action_dim(&self) -> usize {
        self.net.layers.last().expect("an MLP has layers").weight.dims()[2] / 2
    }

    /// `k` samples per observation, `[B·k, A]`, state-major (row `i·k + j`: sample `j` of state
    /// `i`), from `noise` `[B·k, A]`. The network runs once per state, not once per sample:
    /// CQL's proposals draw 10 actions from each state's one distribution.
    pub fn sample_repeated_with(&self, obs: Tensor<2>, k: usize, noise: Tensor<2>) -> ActionSample {
        let (mean, log_std) = self.dist(obs);
        let [b, d] = mean.dims();
        let repeat = |x: Tensor<2>| x.unsqueeze_dim::<3>(1).expand([b, k, d]).reshape([b * k, d]);
        squashed_sample(repeat(mean), repeat(log_std), noise)
    }

    /// The sample `tanh(mean + std·noise)` for given standard normal `noise` `[B, A]`.
    pub fn sample_with(&self, obs: Tensor<2>, noise: Tensor<2>) -> ActionSample {
        let (mean, log_std) = self.dist(obs);
        squashed_sample(mean, log_std, noise)
    }

    /// log π(a|s) of given actions in `(-1, 1)` (dataset actions: clip to ±(1−1e-5) first).
    pub fn log_prob(&self, obs: Tensor<2>, action: Tensor<2>) -> Tensor<1> {
        let (mean, log_std) = self.dist(obs);
        let a = action.clamp(-1.0 + 1e-5, 1.0 - 1e-5);
        // atanh(a) = ½ ln((1+a)/(1−a))
        let pre = ((a.clone() + 1.0) / (a.neg() + 1.0)).log() * 0.5;
        tanh_gaussian_log_prob(pre, mean, log_std)
    }
}

/// `tanh(mean + std·noise)` and its log-density.
fn squashed_sample(mean: Tensor<2>, log_std: Tensor<2>, noise: Tensor<2>) -> ActionSample {
    let pre = mean.clone() + log_std.clone().exp() * noise;
    let log_prob = tanh_gaussian_log_prob(pre.clone(), mean, log_std);
    ActionSample { action: pre.tanh(), log_prob }
}

/// log-density of `tanh(u)`, `u ~ N(mean, exp(log_std)²)`, at pre-squash `u`, summed over the
/// action axis: `Σ log N(u) − Σ log(1 − tanh²u)`, with the exact, stable
/// `log(1 − tanh²u) = 2(log 2 − u − softplus(−2u))`.
pub fn tanh_gaussian_log_prob(pre: Tensor<2>, mean: Tensor<2>, log_std: Tensor<2>) -> Tensor<1> {
    let z = (pre.clone() - mean) / log_std.clone().exp();
    let gauss = z.square() * (-0.5) - log_std - 0.5 * (2.0 * std::f64::consts::PI).ln();
    let log_det = (softplus(pre.clone().mul_scalar(-2.0), 1.0) + pre).neg().add_scalar(std::f64::consts::LN_2) * 2.0;
    (gauss - log_det).sum_dim(1).squeeze_dim(1)
}

/// A deterministic tanh policy (TD3+BC, BC).
#[derive(Module, Debug)]
pub struct DeterministicActor {
    pub net: Mlp,
}

impl DeterministicActor {
    pub fn new(obs_dim: usize, action_dim: usize, hidden: &[usize], device: &Device) -> Self {
        let shape =
            MlpShape { members: 1, d_in: obs_dim, hidden: hidden.to_vec(), d_out: action_dim, layer_norm: false };
        Self { net: Mlp::new(&shape, device) }
    }

    pub fn forward(&self, obs: Tensor<2>) -> Tensor<2> {
        let out: Tensor<2> = self.net.forward(obs.unsqueeze_dim(0)).squeeze_dim(0);
        out.tanh()
    }

    pub fn polyak(&mut self, online: &DeterministicActor, tau: f64) {
        self.net.polyak(&online.net, tau);
    }

    /// The same policy with LoRA adapters (Hu et al. 2021; [FBC]'s §3.6) on
    /// every layer's weight: `W + (alpha / rank)·A·B`, `A` `[in, rank]` ~ U(±1/√in) (PEFT's
    /// default), `B` `[rank, out]` = 0, so it starts out computing exactly what it computed
    /// before. Every base weight and bias is frozen: an optimizer moves only `A` and `B`.
    pub fn with_lora(self, rank: usize, alpha: f64) -> Self {
        self.apply_reparameterization(MemberLora { rank, alpha })
    }

    /// A freshly initialised actor of the same shape on the same device, without adapters.
    pub fn untrained_copy(&self) -> Self {
        let layers = &self.net.layers;
        let (obs_dim, action_dim) = (layers[0].weight.dims()[1], layers[layers.len() - 1].weight.dims()[2]);
        DeterministicActor::new(obs_dim, action_dim, &self.net.hidden(), &layers[0].weight.device())
    }

    /// A dense copy with any adapters merged into their weights (`W + (alpha / rank)·A·B`),
    /// every parameter trainable, as [`DeterministicActor::new`] makes it.
    pub fn merged(&self) -> Self {
        self.untrained_copy().load_record(self.clone().materialize().into_record())
    }
}

/// Attaches LoRA adapters to the `[1, in, out]` weights of single-member [`Mlp`]s (burn's own
/// `Lora` adapts 2-D weights only) and freezes every other parameter.
struct MemberLora {
    rank: usize,
    alpha: f64,
}

impl Reparameterizer for MemberLora {
    type Reparam = LoraAdapter;

    fn reparameterize<const D: usize>(
        &mut self,
        path: &str,
        param: Param<Tensor<D>>,
    ) -> (Param<Tensor<D>>, Option<LoraAdapter>) {
        let dims = param.dims();
        let base = param.set_require_grad(false);
        if D != 3 || dims[0] != 1 || !path.ends_with("weight") {
            return (base, None);
        }
        let (d_in, d_out, device) = (dims[1], dims[2], base.device());
        let bound = 1.0 / (d_in as f64).sqrt();
        let a = Tensor::<2>::random([d_in, self.rank], Distribution::Uniform(-bound, bound), &device);
        let b = Tensor::<2>::zeros([self.rank, d_out], &device);
        let adapter =
            LoraAdapter { a: Param::from_tensor(a), b: Param::from_tensor(b), scale: self.alpha / self.rank as f64 };
        (base, Some(adapter))
    }
}
