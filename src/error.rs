//! The library's error type.

use std::path::PathBuf;

use crate::sim::SimError;

/// Everything that can go wrong in causil's library code.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    #[error(transparent)]
    Sim(#[from] SimError),
    /// Input that breaks a documented contract: a wrong action length, a bad flag value.
    #[error("{0}")]
    Invalid(String),
    /// A model file whose joints or actuators do not match the robot it is loaded for.
    #[error("model {model} does not fit the {robot} layout: {problem}")]
    Layout {
        model: String,
        robot: String,
        problem: String,
    },
    /// A file that cannot be read back: truncated, corrupt, foreign or inconsistent.
    #[error("{}: {problem}", path.display())]
    File { path: PathBuf, problem: String },
    #[error("{}: {source}", path.display())]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("torch: {0}")]
    Torch(#[from] tch::TchError),
    /// A training run that went astray (non-finite loss, divergence).
    #[error("training diverged: {0}")]
    Diverged(String),
    /// The user interrupted the work (Ctrl-C).
    #[error("interrupted")]
    Interrupted,
}

pub type Result<T> = std::result::Result<T, Error>;

impl Error {
    /// A problem with a named file.
    pub fn file(path: impl Into<PathBuf>, problem: impl Into<String>) -> Error {
        Error::File {
            path: path.into(),
            problem: problem.into(),
        }
    }

    /// An I/O error on a named file.
    pub fn io(path: impl Into<PathBuf>, source: std::io::Error) -> Error {
        Error::Io {
            path: path.into(),
            source,
        }
    }
}
