//! Cells and rows: a cell's key and setup, the row it writes, its scores.

use super::*;

/// Whose scores a row holds.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(try_from = "String", into = "String")]
pub enum Learner {
    /// The expert that made the demonstrations.
    Expert,
    /// A learner trained on them.
    Algo(Algo),
}

impl Learner {
    /// The name in files: "expert", "bc", "doubil" or "residuil".
    pub fn name(self) -> &'static str {
        match self {
            Learner::Expert => "expert",
            Learner::Algo(a) => a.as_str(),
        }
    }

    /// The name in figures and tables: "expert", "BC", "DoubIL", "ResiduIL".
    pub fn label(self) -> &'static str {
        match self {
            Learner::Expert => "expert",
            Learner::Algo(Algo::Bc) => "BC",
            Learner::Algo(Algo::Doubil) => "DoubIL",
            Learner::Algo(Algo::Deepiv) => "DeepIV",
            Learner::Algo(Algo::Residuil) => "ResiduIL",
            Learner::Algo(Algo::Dfiv) => "DFIV",
            Learner::Algo(Algo::Dmliv) => "DML-IV",
            Learner::Algo(Algo::Tsls) => "2SLS",
            Learner::Algo(Algo::Oracle) => "oracle",
            Learner::Algo(Algo::Unconfounded) => "unconfounded",
        }
    }
}

impl From<Learner> for String {
    fn from(learner: Learner) -> String {
        learner.name().to_string()
    }
}

impl TryFrom<String> for Learner {
    type Error = String;

    fn try_from(name: String) -> std::result::Result<Learner, String> {
        if name == "expert" {
            return Ok(Learner::Expert);
        }
        Algo::value_variants()
            .iter()
            .find(|a| a.as_str() == name)
            .map(|&a| Learner::Algo(a))
            .ok_or_else(|| format!("unknown learner {name:?}"))
    }
}

/// What identifies a cell. A rerun skips the cells whose key the results file holds.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CellKey {
    /// The environment.
    pub env: EnvName,
    /// The noise scale.
    pub sigma: f64,
    /// Whose scores.
    pub learner: Learner,
    /// Training episodes (learners only).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub size: Option<usize>,
    /// Dataset seed (learners only).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub seed: Option<u64>,
    /// Hash of the [`LearnerSettings`] (learners only).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub train_hash: Option<String>,
}

impl fmt::Display for CellKey {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{} sigma {}", self.env, sigma_text(self.sigma))?;
        if let (Some(size), Some(seed)) = (self.size, self.seed) {
            write!(f, " size {size} seed {seed}")?;
        }
        write!(f, " {}", self.learner.name())?;
        if let Some(hash) = &self.train_hash {
            write!(f, " [{hash}]")?;
        }
        Ok(())
    }
}

impl CellKey {
    /// The key as one string (its `Display`), for indexing.
    pub fn id(&self) -> String {
        self.to_string()
    }

    /// A file name stem for the cell's policy and training log, trained on data of hash
    /// `data_hash`: grids of another expert or noise in one work directory (results files
    /// side by side share it) have other data, so they do not overwrite each other's files.
    pub(super) fn file_stem(&self, data_hash: &str) -> String {
        format!(
            "{}-sigma{}-n{}-seed{}-{}-{}-{}",
            self.env,
            sigma_text(self.sigma),
            self.size.unwrap_or(0),
            self.seed.unwrap_or(0),
            self.learner.name(),
            self.train_hash.as_deref().unwrap_or("expert"),
            &data_hash[..data_hash.len().min(8)]
        )
    }
}

/// What, besides its key, determines a cell's numbers. Two rows with one key and
/// different setups conflict: a resumed sweep and a merge refuse them.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Setup {
    /// The noise horizon H.
    pub noise_horizon: usize,
    /// Shared or independent noise draws.
    pub noise_dims: NoiseDims,
    /// Weights of the newest noise draw and of each older one (left out when 1, 1).
    #[serde(default = "unit_weights", skip_serializing_if = "is_unit")]
    pub noise_weights: [f64; 2],
    /// Evaluation episodes per noise setting.
    pub eval_episodes: usize,
    /// Episodes per test set.
    pub test_episodes: usize,
    /// Hash of the expert's policy file.
    pub expert_hash: String,
    /// Hash of the environment's model.
    pub model_hash: String,
}

/// The grid a row's sweep ran (for the record; it does not change the cell's numbers).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Grid {
    /// The sweep's sigmas.
    pub sigmas: Vec<f64>,
    /// The sweep's sizes.
    pub sizes: Vec<usize>,
    /// The sweep's number of dataset seeds.
    pub seeds: usize,
}

/// What training a learner cell did.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FitSummary {
    /// The cell's full training config.
    pub config: TrainConfig,
    /// Each fit stage's report.
    pub stages: Vec<FitReport>,
    /// DoubIL's resimulation wall time in seconds (0 for the others).
    pub resim_s: f64,
    /// Fresh states DoubIL generated (0 for the others).
    pub fresh_states: usize,
    /// Hash naming the training data (the recording and the number of episodes used).
    pub data_hash: String,
    /// The trained policy's file, relative to the work directory.
    pub policy: String,
    /// Hash of that file.
    pub policy_hash: String,
}

/// Wall times of a cell, in seconds.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Timing {
    /// Recording or reading back the data sets it needed.
    pub data_s: f64,
    /// Training.
    pub train_s: f64,
    /// Evaluation (returns and action errors).
    pub eval_s: f64,
    /// The whole cell.
    pub total_s: f64,
}

/// One line of a results file: a cell's key, configuration and scores.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Row {
    /// The cell.
    #[serde(flatten)]
    pub key: CellKey,
    /// What else determines its numbers.
    pub setup: Setup,
    /// The grid of the sweep that wrote it.
    pub grid: Grid,
    /// The expert's description (its file path, or "lqg-optimal").
    pub expert: String,
    /// Training (learners only).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub fit: Option<FitSummary>,
    /// The scores.
    pub scores: Scores,
    /// Wall times.
    pub timing: Timing,
    /// The causil version that wrote it.
    pub tool_version: String,
}

impl Row {
    /// The noise of the cell's demonstrations and TCN evaluation.
    pub fn noise(&self) -> NoiseConfig {
        NoiseConfig::new(
            self.key.sigma, self.setup.noise_horizon, self.setup.noise_dims,
        )
        .with_weights(self.setup.noise_weights)
    }

    /// Refuses a row with a non-finite score (JSON has no NaN).
    pub(super) fn check(&self) -> Result<()> {
        let s = &self.scores;
        let numbers = s
            .tcn
            .numbers()
            .into_iter()
            .chain(s.noiseless.numbers())
            .chain([s.action_error_noisy, s.action_error_noiseless]);
        if numbers.into_iter().all(f64::is_finite) {
            return Ok(());
        }
        Err(Error::Invalid(format!(
            "cell {}: a score is not a finite number, refusing to write it: {:?}",
            self.key, self.scores
        )))
    }
}
