//! What a sweep runs: its configuration, the grid of cells, shards.

use super::*;

/// The learners' settings: every learner cell of a sweep trains with these. Their hash is
/// part of each cell's key, so a sweep with other settings writes other cells. The default:
/// the recording's lag, no older pairs, every learner at its defaults.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct LearnerSettings {
    /// The instrument lag H; `None` takes the noise horizon (at least 1).
    pub horizon: Option<usize>,
    /// Older (state, action) pairs in the instrument (left out of the hash at 0, so that
    /// the grids made before it keep their hash).
    #[serde(default, skip_serializing_if = "no_history")]
    pub history: usize,
    /// Optimisation settings; its seed is the base of each cell's fit seed.
    pub fit: FitConfig,
    /// DoubIL's settings (also DeepIV's stage 2).
    pub doubil: DoubilConfig,
    /// DeepIV's model of the states (left out of the hash at its defaults, so that the
    /// settings of grids made before DeepIV keep their hash).
    #[serde(default, skip_serializing_if = "crate::defaults::is_default")]
    pub deepiv: DeepivConfig,
    /// ResiduIL's settings.
    pub residuil: ResiduilConfig,
    /// DFIV's settings (left out of the hash at their defaults, as DeepIV's).
    #[serde(default, skip_serializing_if = "crate::defaults::is_default")]
    pub dfiv: DfivConfig,
    /// DML-IV's settings (left out of the hash at their defaults, as DeepIV's).
    #[serde(default, skip_serializing_if = "crate::defaults::is_default")]
    pub dmliv: DmlivConfig,
    /// 2SLS's settings.
    pub tsls: TslsConfig,
}

/// Whether an instrument has no history (the hash leaves the field out then).
fn no_history(history: &usize) -> bool {
    *history == 0
}

impl LearnerSettings {
    /// The hash of these settings (16 hex digits), as a cell key carries it.
    pub fn hash(&self) -> Result<String> {
        let json = serde_json::to_vec(self).map_err(|e| Error::Invalid(e.to_string()))?;
        Ok(short_hash(&json))
    }

    /// The training config of `algo` on dataset seed `seed`: these settings, with a fit
    /// seed drawn from `fit.seed` and the dataset seed.
    pub fn train_config(&self, algo: Algo, seed: u64) -> TrainConfig {
        TrainConfig {
            algo,
            horizon: self.horizon,
            history: self.history,
            fit: FitConfig {
                seed: crate::seeds::derive(self.fit.seed, "sweep-fit", seed),
                ..self.fit.clone()
            },
            doubil: self.doubil.clone(),
            deepiv: self.deepiv.clone(),
            residuil: self.residuil.clone(),
            dfiv: self.dfiv.clone(),
            dmliv: self.dmliv.clone(),
            tsls: self.tsls.clone(),
            model: None,
        }
    }
}

/// One slice of a sweep's cells: those whose index in the cell order is `index` modulo
/// `count`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct Shard {
    /// Which slice, `0..count`.
    pub index: usize,
    /// Number of slices.
    pub count: usize,
}

impl Shard {
    /// The whole sweep.
    pub const ALL: Shard = Shard { index: 0, count: 1 };

    /// Whether the cell at position `cell` of the cell order belongs to this slice.
    pub fn holds(&self, cell: usize) -> bool {
        cell % self.count == self.index
    }
}

impl std::str::FromStr for Shard {
    type Err = Error;

    /// Parses `i/N` with `0 <= i < N`.
    fn from_str(text: &str) -> Result<Shard> {
        let bad = || {
            Error::Invalid(format!(
                "a shard is i/N with 0 <= i < N (e.g. 0/4), got {text:?}"
            ))
        };
        let (i, n) = text.split_once('/').ok_or_else(bad)?;
        let (index, count) = (
            i.trim().parse().map_err(|_| bad())?,
            n.trim().parse().map_err(|_| bad())?,
        );
        if count == 0 || index >= count {
            return Err(bad());
        }
        Ok(Shard { index, count })
    }
}

/// The most cells a sweep's grid may have (each takes seconds to hours).
pub const MAX_CELLS: usize = 1_000_000;

/// Everything a sweep runs.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SweepConfig {
    /// The environment.
    pub env: EnvName,
    /// Noise scales sigma of the demonstrations and of the TCN evaluation.
    pub sigmas: Vec<f64>,
    /// Training set sizes in episodes.
    pub sizes: Vec<usize>,
    /// Dataset seeds `0..seeds`.
    pub seeds: usize,
    /// The learners trained in each (sigma, seed, size), in this order.
    pub algos: Vec<Algo>,
    /// The noise horizon H: each action carries the last H + 1 draws.
    pub noise_horizon: usize,
    /// Shared or independent noise draws across action dimensions.
    pub noise_dims: NoiseDims,
    /// Weights of the newest noise draw and of each older one.
    pub noise_weights: [f64; 2],
    /// The learners' settings.
    pub learners: LearnerSettings,
    /// Evaluation episodes per cell and noise setting.
    pub eval_episodes: usize,
    /// Episodes of each held-out test set.
    pub test_episodes: usize,
    /// The expert's policy file; `None` takes the shipped one.
    pub expert: Option<PathBuf>,
    /// The JSON-lines results file, appended to.
    pub results: PathBuf,
    /// Where recordings, trained policies and training logs are kept.
    pub work_dir: PathBuf,
    /// Where each cell's training log also goes as TensorBoard scalars, in a folder named
    /// as the cell's policy (`None`: nowhere).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub tensorboard: Option<PathBuf>,
    /// The slice of the cells to run.
    pub shard: Shard,
    /// Run at most this many cells, then stop (`None`: all; 0: only report the plan,
    /// touching no file).
    pub max_cells: Option<usize>,
}

impl SweepConfig {
    /// The paper's protocol on `env`: sizes 10 to 50, 4 seeds, the env's default sigma,
    /// H = 1 with shared draws, 100 evaluation episodes, 10 test episodes, the learners'
    /// defaults; the work directory [`SweepConfig::default_work_dir`].
    pub fn new(env: EnvName, results: PathBuf) -> SweepConfig {
        SweepConfig {
            env,
            sigmas: vec![env.default_sigma()],
            sizes: vec![10, 20, 30, 40, 50],
            seeds: 4,
            algos: Algo::STANDARD.to_vec(),
            noise_horizon: 1,
            noise_dims: NoiseDims::Shared,
            noise_weights: UNIT_WEIGHTS,
            learners: LearnerSettings::default(),
            eval_episodes: 100,
            test_episodes: 10,
            expert: None,
            work_dir: SweepConfig::default_work_dir(&results),
            tensorboard: None,
            results,
            shard: Shard::ALL,
            max_cells: None,
        }
    }

    /// The default work directory: `sweep-work` next to the results file, shared by every
    /// results file there (the cached recordings are named by what they hold).
    pub fn default_work_dir(results: &Path) -> PathBuf {
        results
            .parent()
            .unwrap_or_else(|| Path::new(""))
            .join("sweep-work")
    }

    /// Checks the settings.
    pub fn validate(&self) -> Result<()> {
        let bad = |what: String| Err(Error::Invalid(what));
        if self.sigmas.is_empty() || self.sizes.is_empty() || self.seeds == 0 {
            return bad("a sweep needs at least one sigma, one size and one seed".into());
        }
        if self.algos.is_empty() {
            return bad("a sweep needs at least one learner".into());
        }
        if let Some(s) = self.sigmas.iter().find(|s| !(s.is_finite() && **s >= 0.0)) {
            return bad(format!("sigma must be finite and >= 0, got {s}"));
        }
        for &algo in &self.algos {
            self.learners.train_config(algo, 0).validate()?;
        }
        crate::env::noise::check_weights(&self.noise_weights).map_err(Error::Invalid)?;
        if let Some(n) = self.sizes.iter().find(|&&n| n < 2) {
            return bad(format!(
                "a training set needs at least 2 episodes (one is held out for validation), got size {n}"
            ));
        }
        let distinct = |v: &[String]| v.iter().collect::<std::collections::HashSet<_>>().len();
        let sigmas: Vec<String> = self.sigmas.iter().map(|s| sigma_text(*s)).collect();
        let sizes: Vec<String> = self.sizes.iter().map(|n| n.to_string()).collect();
        if distinct(&sigmas) < sigmas.len() || distinct(&sizes) < sizes.len() {
            return bad("sigmas and sizes must not repeat".into());
        }
        let max = crate::data::eval::MAX_EPISODES;
        if !(1..=max).contains(&self.eval_episodes) || !(1..=max).contains(&self.test_episodes) {
            return bad(format!(
                "eval-episodes and test-episodes must be from 1 to {max}, got {} and {}",
                self.eval_episodes, self.test_episodes
            ));
        }
        if self.shard.count == 0 || self.shard.index >= self.shard.count {
            return bad(format!(
                "shard {}/{} is not one of 0..{}",
                self.shard.index, self.shard.count, self.shard.count
            ));
        }
        // Per sigma, the expert's cell and one per seed, size and learner.
        let grid = self
            .seeds
            .checked_mul(self.sizes.len())
            .and_then(|n| n.checked_mul(self.algos.len()))
            .and_then(|n| n.checked_add(1))
            .and_then(|n| n.checked_mul(self.sigmas.len()))
            .filter(|&n| n <= MAX_CELLS);
        if grid.is_none() {
            return bad(format!(
                "{} seeds x {} sizes x {} learners x {} sigmas is more than a sweep's {MAX_CELLS} \
                 cells: pass fewer --seeds",
                self.seeds,
                self.sizes.len(),
                self.algos.len(),
                self.sigmas.len()
            ));
        }
        Ok(())
    }

    /// The confounding noise at scale `sigma`.
    pub fn noise(&self, sigma: f64) -> NoiseConfig {
        NoiseConfig::new(sigma, self.noise_horizon, self.noise_dims)
            .with_weights(self.noise_weights)
    }

    /// Every cell of the sweep, in the order that numbers them for sharding: per sigma,
    /// the expert, then per dataset seed, per size, each learner of `algos`.
    pub fn cells(&self) -> Result<Vec<CellKey>> {
        let train_hash = self.learners.hash()?;
        let mut cells = Vec::new();
        for &sigma in &self.sigmas {
            let sigma = sigma + 0.0; // -0 is 0
            cells.push(CellKey {
                env: self.env,
                sigma,
                learner: Learner::Expert,
                size: None,
                seed: None,
                train_hash: None,
            });
            for seed in 0..self.seeds as u64 {
                for &size in &self.sizes {
                    for &algo in &self.algos {
                        cells.push(CellKey {
                            env: self.env,
                            sigma,
                            learner: Learner::Algo(algo),
                            size: Some(size),
                            seed: Some(seed),
                            train_hash: Some(train_hash.clone()),
                        });
                    }
                }
            }
        }
        Ok(cells)
    }
}

/// Seed of the training recording of dataset seed `seed` (the same for every sigma, so
/// the sigmas see the same resets and scaled noise draws).
pub(super) fn train_seed(seed: u64) -> u64 {
    crate::seeds::derive(seed, "sweep-train", 0)
}

/// Seed of the test recordings.
pub(super) fn test_seed() -> u64 {
    crate::seeds::derive(0, "sweep-test", 0)
}

/// Seed of the evaluation episodes (the same for every cell: common random numbers).
pub(super) fn eval_seed() -> u64 {
    crate::seeds::derive(0, "sweep-eval", 0)
}

/// A sigma as written in keys and file names: the shortest text that reads back.
pub(super) fn sigma_text(sigma: f64) -> String {
    format!("{}", sigma + 0.0)
}
