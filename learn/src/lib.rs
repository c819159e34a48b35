//! wgrl-learn: the learning side of wgrl. Today it holds [`dataset`]: episode datasets in MCAP
//! (recording from a batch of envs, reading back). The burn learners (issue #3) come here too.

pub mod dataset;
