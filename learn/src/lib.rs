//! wgrl-learn: the learning side of wgrl. burn networks ([`nets`]), losses ([`losses`]),
//! device-resident replay ([`replay`]), observation normalization ([`normalize`]), the learners
//! (one file each, config struct at the top), the training loops ([`train`]) and episode
//! datasets in MCAP ([`dataset`], written by [`mcap_writer`]), exported to Minari's HDF5 layout by
//! a small writer ([`hdf5`]).

pub mod agent;
pub mod algo;
pub mod bc;
pub mod cql;
pub mod dataset;
pub mod hdf5;
pub mod iql;
pub mod link;
pub mod losses;
pub mod mcap_writer;
pub mod nets;
pub mod normalize;
pub mod relabel;
pub mod replay;
pub mod rlpd;
pub mod sac;
pub mod td3bc;
pub mod train;
