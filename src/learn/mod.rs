//! The learners: behavioural cloning and the two instrumental-variable learners of the
//! paper, DoubIL (resimulation, double-sample loss) and ResiduIL (a game solved with
//! optimistic Adam). Each file holds one algorithm, readable top to bottom; this module
//! holds what they share: the training rows, the optimisation settings and the fit loop
//! with validation, early stopping, divergence guard, log and Ctrl-C.

pub mod bc;
mod config;
pub mod deepiv;
pub mod dfiv;
pub mod dmliv;
pub mod doubil;
mod fit_loop;
pub mod path;
pub mod projection;
pub mod residuil;
pub mod resim;
mod rows;
pub mod sac;
mod select;
pub mod train;
pub mod tsls;

use serde::{Deserialize, Serialize};

pub use config::{DecayMode, FitConfig};
pub(crate) use fit_loop::{fit, Learner};
pub use fit_loop::{FitContext, FitReport, Stop, Validation};
pub(crate) use rows::{mse, seeded_init, seeded_net, seeded_policy, tensor_by_chunks, Minibatches};
pub use rows::{Fit, Rows};
pub use select::Select;
pub(crate) use select::{WeightAverage, AVERAGE_EVERY};

/// The learning algorithms.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "kebab-case")]
pub enum Algo {
    /// Behavioural cloning: regress recorded actions on observations.
    Bc,
    /// DoubIL: resimulate fresh states from the recorded ones, double-sample IV loss.
    Doubil,
    /// DeepIV: DoubIL's stage 2 on states drawn from a mixture-density model of
    /// `P(s_t | s_{t-H})` learned from the data, not resimulated (offline).
    Deepiv,
    /// DML-IV: DeepIV with both first stages cross-fitted over folds and the actions
    /// replaced by their cross-fitted conditional mean given the instrument (offline).
    Dmliv,
    /// ResiduIL: the policy/adversary IV game, offline.
    Residuil,
    /// DFIV: 2SLS on learned features of the state and of the instrument, both stages
    /// closed-form ridge regressions (offline).
    Dfiv,
    /// Two-stage least squares: the classical IV estimator, closed form, linear policy.
    #[value(name = "2sls")]
    #[serde(rename = "2sls")]
    Tsls,
    /// A reference, not a learner: the policy network fitted to the recorded clean expert
    /// actions (what this policy class reaches on these states without confounding).
    Oracle,
    /// A reference, not a learner: BC on the clean expert actions plus the recording's own
    /// noise moved to other rows (a seeded permutation): the same label noise, none of its
    /// dependence on the state. BC's error above it is the confounding's bias, its own
    /// above the oracle's the label noise's variance.
    Unconfounded,
}

impl Algo {
    /// The name as written on the command line and in files.
    pub fn as_str(self) -> &'static str {
        match self {
            Algo::Bc => "bc",
            Algo::Doubil => "doubil",
            Algo::Deepiv => "deepiv",
            Algo::Dmliv => "dmliv",
            Algo::Residuil => "residuil",
            Algo::Dfiv => "dfiv",
            Algo::Tsls => "2sls",
            Algo::Oracle => "oracle",
            Algo::Unconfounded => "unconfounded",
        }
    }

    /// What a sweep and the demo train unless told: every algorithm but the unconfounded
    /// reference (opt-in: one more BC fit per cell, and no grid before it had one).
    pub const STANDARD: [Algo; 5] = [
        Algo::Bc,
        Algo::Doubil,
        Algo::Residuil,
        Algo::Tsls,
        Algo::Oracle,
    ];
}
