//! causil: causal imitation learning under temporally correlated noise (TCN), with MuJoCo
//! in the loop.
//!
//! The crate is built in layers; each module imports only from the layers below it (a test,
//! `layout::no_module_imports_from_a_layer_above`, checks it):
//!
//! 1. [`sim`]: MuJoCo through bindgen, exact state save and restore, and the CPU's
//!    floating-point flags. All `unsafe` lives here.
//! 2. [`env`]: the `Env` trait, the MuJoCo robots, the LQG system and the TCN process.
//! 3. [`nn`]: MLPs, input normalisers and optimisers on libtorch.
//! 4. [`policy`]: the `Policy` trait, baselines, the network policy, its file format and
//!    the shipped experts.
//! 5. [`data`]: rollouts, evaluation, recording demonstrations, and the MCAP recordings
//!    with their validated reader and the learners' datasets.
//! 6. [`learn`]: the learners (BC, DoubIL, ResiduIL, 2SLS) with their shared fit loop,
//!    training from a recording, and SAC for the experts.
//! 7. [`analysis`]: confounding detection, the kappa study, experts under the noise,
//!    figures and benchmarks.
//! 8. [`experiments`]: the sweep over the paper's grid and the demo.
//! 9. [`cli`]: the command line.
//!
//! [`error`], [`files`] (atomic writes, bounded inputs), [`logs`] (training logs' rows and
//! their TensorBoard event files), [`tensors`] (safetensors files),
//! [`seeds`] and [`defaults`] (settings' defaults from their clap attributes) serve every
//! layer.

pub mod defaults;
pub mod error;
pub mod files;
pub mod logs;
pub mod seeds;
pub mod tensors;

pub mod sim;

pub mod env;

pub mod nn;

pub mod policy;

pub mod data;

pub mod learn;

pub mod analysis;

pub mod experiments;

pub mod cli;

pub use error::{Error, Result};
