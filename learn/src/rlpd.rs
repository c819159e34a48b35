//! RLPD (Ball et al. 2023): SAC with 10 LayerNorm critics, the target a min over a random pair of
//! them, the actor on the ensemble mean, UTD 20, H̄ = −d/2, and symmetric sampling: every update
//! slice is half offline data, half online (the training loop interleaves the two buffers with
//! [`crate::replay::Batch::interleave`]). [RLPD] (`ikostrikov/rlpd`).

use crate::sac::SacConfig;

/// RLPD's defaults (`configs/rlpd_config.py`, README's `--utd_ratio=20`); `action_dim` sets
/// H̄ = −d/2. Fields a config file names override these.
pub fn config(action_dim: usize) -> SacConfig {
    SacConfig {
        num_qs: 10,
        num_min_qs: 2,
        critic_layer_norm: true,
        actor_q: crate::sac::ActorQ::Mean,
        utd: 20,
        target_entropy: Some(-(action_dim as f64) / 2.0),
        ..SacConfig::default()
    }
}
