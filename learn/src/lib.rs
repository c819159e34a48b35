//! wgrl-learn: the learning side of wgrl. burn networks ([`nets`]), losses ([`losses`]),
//! device-resident replay ([`replay`]), observation normalization ([`normalize`]), the learners
//! (one file each, config struct at the top), the training loops ([`train`]) and episode
//! datasets come from `wgrl-data`, which does not link burn.

pub mod agent;
pub mod algo;
pub mod bc;
pub mod classifier;
pub mod cql;
pub mod diffusion;
pub mod iql;
pub mod link;
pub mod losses;
pub mod nets;
pub mod normalize;
pub mod qc;
pub mod relabel;
pub mod replay;
pub mod rlpd;
pub mod sac;
pub mod td3bc;
pub mod train;
