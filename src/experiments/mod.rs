//! The experiments: the paper's grid as a resumable, shardable sweep (`sweep`) and the
//! one-cell demo built from its pieces (`demo`).

pub mod demo;
pub mod sweep;
