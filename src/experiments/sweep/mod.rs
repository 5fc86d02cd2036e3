//! Sweeps: the paper's experiment grid (its Figs. 5 and 6). For every noise scale sigma,
//! dataset seed, data size and learner, a *cell*: train on the first n episodes of a
//! recorded training set, evaluate (returns under TCN and without noise, action error
//! against the expert on held-out noisy and noiseless expert rollouts), and append one row
//! to a JSON-lines results file; per sigma also one row of the expert's own scores.
//!
//! A sweep is resumable (a rerun skips the cells the results file holds), shardable
//! (`index % N == i` over a fixed cell order, for a cluster job array), and its shards
//! merge. Recordings are cached in a work directory and reused when they read back valid.
//! [`plot`] draws the figures from a results file.
//!
//! The demo ([`crate::experiments::demo`]) is one cell of this pipeline and shares its pieces:
//! [`record_expert`], [`Returns`], [`Scores`] and [`score`].
//!
//! One file per seam: `pieces` (shared with the demo), `grid` (what a sweep runs), `cells`
//! (a cell's key, setup and row), `results` (the results file: read, append, merge), `run`
//! (running the missing cells) and `figures` (points, figures and the summary table).

use std::collections::HashMap;
use std::fmt;
use std::fs::{self, File, OpenOptions};
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Instant;

use clap::ValueEnum;
use serde::{Deserialize, Serialize};

use crate::analysis::plot::{LinePlot, Series};
use crate::data::eval::{action_error, bias_removed, evaluate, mean_se, EvalConfig};
use crate::data::record::{record, RecordConfig};
use crate::data::rollout::EpisodeSummary;
use crate::data::{Recorder, Recording, RecordingInfo};
use crate::env::noise::{is_unit, unit_weights, NoiseConfig, NoiseDims, UNIT_WEIGHTS};
use crate::env::{Env, EnvName, Reward};
use crate::error::{Error, Result};
use crate::files::short_hash;
use crate::learn::deepiv::DeepivConfig;
use crate::learn::dfiv::DfivConfig;
use crate::learn::dmliv::DmlivConfig;
use crate::learn::doubil::DoubilConfig;
use crate::learn::residuil::ResiduilConfig;
use crate::learn::train::{train, TrainConfig};
use crate::learn::tsls::TslsConfig;
use crate::learn::{Algo, FitConfig, FitContext, FitReport, Stop, Validation};
use crate::policy::experts::Expert;
use crate::policy::Policy;

mod cells;
mod figures;
mod grid;
mod pieces;
mod results;
mod run;
mod summary;

pub use cells::*;
pub use figures::*;
pub use grid::*;
pub use pieces::*;
pub use results::*;
pub use run::*;
pub use summary::*;
