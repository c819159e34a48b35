//! Loss pieces shared by the algorithms, each written once (docs/references.md).

use burn::tensor::Tensor;

/// IQL's asymmetric L2: `|τ − 1(u < 0)|·u²`, averaged. At τ = 0.5 it is 0.5·MSE.
pub fn expectile_loss(diff: Tensor<1>, tau: f64) -> Tensor<1> {
    let weight = diff.clone().lower_elem(0.0).float().mul_scalar(1.0 - 2.0 * tau).add_scalar(tau);
    (weight * diff.square()).mean()
}

/// `log Σ_k exp(x_k)` along `dim`, stable (max subtracted), keeping the dimension.
pub fn logsumexp<const D: usize>(x: Tensor<D>, dim: usize) -> Tensor<D> {
    let max = x.clone().max_dim(dim).detach();
    (x - max.clone()).exp().sum_dim(dim).log() + max
}

/// The action terms CQL pushes down, for one batch: Q values `[E, B, K]` of K actions each, with
/// the log-density of the proposal that drew each (`[B, K]`, detached). Returns the
/// importance-sampled `logsumexp_k(Q − log p)` per member and state, `[E, B]` (CQL(H),
/// `min_q_version = 3`, temperature 1).
pub fn cql_logsumexp(q: Tensor<3>, log_density: Tensor<2>) -> Tensor<2> {
    let shifted = q - log_density.unsqueeze_dim::<3>(0);
    logsumexp(shifted, 2).squeeze_dim(2)
}

/// The Monte-Carlo return stored for a transition whose return is not known (its online episode
/// has not ended): Cal-QL's bound leaves its Q values alone.
pub const NO_MC_RETURN: f32 = f32::NEG_INFINITY;

/// Cal-QL's calibration: policy-action Q values `[E, B, K]` are bounded below by the Monte-Carlo
/// return-to-go `[B]` of the dataset trajectory (a no-op where `mc ≤ Q`, and where the return is
/// [`NO_MC_RETURN`]).
pub fn calql_bound(q_policy: Tensor<3>, mc_return: Tensor<1>) -> Tensor<3> {
    let [e, b, k] = q_policy.dims();
    let mc = mc_return.reshape([1, b, 1]).expand([e, b, k]);
    q_policy.max_pair(mc)
}

/// Σ over ensemble members of each member's MSE against a shared target: `q` `[E, B]`, `y` `[B]`.
/// Every member gets the gradient of its own MSE, whatever the ensemble size.
pub fn ensemble_mse(q: Tensor<2>, y: Tensor<1>) -> Tensor<1> {
    let e = q.dims()[0];
    (q - y.unsqueeze_dim::<2>(0)).square().mean().mul_scalar(e as f64)
}

/// [DR3]'s explicit regularizer: the dot product of each critic's
/// features of (s, a) and of (s′, a′), averaged over the batch and summed over the critics
/// (`[E, B, h]` each), which left alone grows as TD learning co-adapts them.
pub fn dr3(phi: Tensor<3>, phi_next: Tensor<3>) -> Tensor<1> {
    (phi * phi_next).sum_dim(2).mean_dim(1).sum()
}

/// `mean Q · λ` with λ = 1 / mean|Q| (detached): the normalized actor objective of TD3+BC and
/// [CopRL], whose gradient keeps its direction at a scale free of the reward's. λ is 1/mean|Q|,
/// not 1/|mean Q|: the two differ where Q changes sign, and the latter explodes near mean Q = 0.
pub fn q_normalized_mean(q: Tensor<1>) -> Tensor<1> {
    let scale = q.clone().detach().abs().mean().add_scalar(1e-6);
    q.mean() / scale
}
