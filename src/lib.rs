//! causil: causal imitation learning under temporally correlated noise (TCN), with MuJoCo
//! in the loop.
//!
//! Dependencies point one way: `cli -> {record, eval, algos} -> {rollout, data, policy,
//! noise} -> env -> sim`. All `unsafe` lives in [`sim`].

pub mod env;
pub mod error;
pub mod policy;
pub mod sim;

pub use error::{Error, Result};
pub mod algos;
pub mod bench;
pub mod cli;
pub mod data;
pub mod demo;
pub mod detect;
pub mod eval;
pub mod expert;
pub mod files;
pub mod kappa;
pub mod net_policy;
pub mod nets;
pub mod noise;
pub mod optim;
pub mod plot;
pub mod policy_file;
pub mod record;
pub mod rollout;
pub mod seeds;
pub mod sweep;
pub mod train;
