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
//! The demo ([`crate::demo`]) is one cell of this pipeline and shares its pieces:
//! [`record_expert`], [`Returns`], [`Scores`] and [`score`].

use std::collections::HashMap;
use std::fmt;
use std::fs::{self, File, OpenOptions};
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Instant;

use clap::ValueEnum;
use serde::{Deserialize, Serialize};

use crate::algos::doubil::DoubilConfig;
use crate::algos::residuil::ResiduilConfig;
use crate::algos::tsls::TslsConfig;
use crate::algos::{Algo, FitConfig, FitContext, FitReport, Stop, Validation};
use crate::data::{Recorder, Recording, RecordingInfo};
use crate::env::{short_hash, Env, EnvName, Reward};
use crate::error::{Error, Result};
use crate::eval::{action_error, bias_removed, evaluate, mean_se, EvalConfig};
use crate::expert::Expert;
use crate::noise::{NoiseConfig, NoiseDims};
use crate::plot::{LinePlot, Series};
use crate::policy::Policy;
use crate::record::{record, RecordConfig};
use crate::rollout::EpisodeSummary;
use crate::train::{train, TrainConfig};

// ---------------------------------------------------------------------------------------
// The pipeline's pieces, shared with the demo.
// ---------------------------------------------------------------------------------------

/// A policy's returns over evaluation episodes.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Returns {
    /// Episodes evaluated.
    pub episodes: usize,
    /// Mean return per episode.
    pub mean: f64,
    /// Standard error of the mean return.
    pub se: f64,
    /// Mean of each reward term per episode.
    pub terms: Reward,
    /// Standard error of each term's mean.
    pub terms_se: Reward,
    /// Mean episode length in steps.
    pub steps: f64,
}

impl Returns {
    /// The statistics of evaluated episodes (at least one).
    pub fn of(episodes: &[EpisodeSummary]) -> Result<Returns> {
        if episodes.is_empty() {
            return Err(Error::Invalid("no evaluation episodes".into()));
        }
        let stat = |f: &dyn Fn(&EpisodeSummary) -> f64| {
            mean_se(&episodes.iter().map(f).collect::<Vec<_>>())
        };
        let forward = stat(&|e| e.reward.forward);
        let control = stat(&|e| e.reward.control);
        let contact = stat(&|e| e.reward.contact);
        let healthy = stat(&|e| e.reward.healthy);
        let (mean, se) = stat(&EpisodeSummary::ret);
        Ok(Returns {
            episodes: episodes.len(),
            mean,
            se,
            terms: Reward {
                forward: forward.0,
                control: control.0,
                contact: contact.0,
                healthy: healthy.0,
            },
            terms_se: Reward {
                forward: forward.1,
                control: control.1,
                contact: contact.1,
                healthy: healthy.1,
            },
            steps: stat(&|e| e.steps as f64).0,
        })
    }

    /// Evaluates `policy` on forks of `env` as `config` says, and summarises.
    pub fn measure(env: &dyn Env, policy: &dyn Policy, config: &EvalConfig) -> Result<Returns> {
        Returns::of(&evaluate(env, policy, config)?)
    }

    /// Every number, for the finiteness check before a row is written.
    fn numbers(&self) -> [f64; 11] {
        let (t, s) = (&self.terms, &self.terms_se);
        [
            self.mean, self.se, t.forward, t.control, t.contact, t.healthy, s.forward, s.control,
            s.contact, s.healthy, self.steps,
        ]
    }
}

/// Held-out expert rollouts on whose states the action error is measured.
pub struct TestSets {
    /// Rollouts under the confounding noise.
    pub noisy: Recording,
    /// Rollouts without noise.
    pub noiseless: Recording,
}

/// How a policy scores: returns under the TCN and without noise, and its action error
/// against the expert on the two test sets.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Scores {
    /// Returns under the confounding noise.
    pub tcn: Returns,
    /// Returns without noise.
    pub noiseless: Returns,
    /// Mean of `|pi(s) - pi_E(s)|^2` over the noisy test set's states.
    pub action_error_noisy: f64,
    /// The same over the noiseless test set's states.
    pub action_error_noiseless: f64,
    /// [`Scores::action_error_noisy`] of the outputs clamped to the action box.
    pub action_error_noisy_clamped: f64,
    /// [`Scores::action_error_noiseless`] of the outputs clamped to the action box.
    pub action_error_noiseless_clamped: f64,
}

/// Scores `policy`: `episodes` evaluation episodes seeded by `seed` under `noise` and
/// again without noise (the same resets), then the action errors on `tests`.
pub fn score(
    env: &dyn Env,
    policy: &dyn Policy,
    noise: NoiseConfig,
    episodes: usize,
    seed: u64,
    tests: &TestSets,
) -> Result<Scores> {
    let returns = |noise| {
        Returns::measure(
            env,
            policy,
            &EvalConfig {
                episodes,
                noise,
                seed,
            },
        )
    };
    let noisy = action_error(policy, &tests.noisy, env.spec())?;
    let noiseless = action_error(policy, &tests.noiseless, env.spec())?;
    Ok(Scores {
        tcn: returns(noise)?,
        noiseless: returns(NoiseConfig::none())?,
        action_error_noisy: noisy.raw,
        action_error_noiseless: noiseless.raw,
        action_error_noisy_clamped: noisy.clamped,
        action_error_noiseless_clamped: noiseless.clamped,
    })
}

/// Records `config.episodes` episodes of `expert` acting on the shipped `env` into `path`
/// and reads the file back. Ctrl-C (`interrupted`) gives [`Error::Interrupted`]; the
/// episodes completed until then stay in the file.
pub fn record_expert(
    env: EnvName,
    expert: &Expert,
    config: &RecordConfig,
    path: &Path,
    interrupted: &AtomicBool,
) -> Result<Recording> {
    let mut e = env.make(None)?;
    let info = RecordingInfo {
        expert_training: Some(expert.training.clone()),
        ..RecordingInfo::new(
            e.spec(),
            config.noise,
            &expert.description,
            &expert.hash,
            config.seed,
        )
    };
    let mut recorder = Recorder::create(path, info, true)?;
    let written = record(
        e.as_mut(),
        expert.policy.as_ref(),
        config,
        &mut recorder,
        interrupted,
        &|_, _| {},
    )?;
    recorder.finish()?;
    if written < config.episodes {
        return Err(Error::Interrupted);
    }
    Recording::open(path)
}

// ---------------------------------------------------------------------------------------
// What a sweep runs.
// ---------------------------------------------------------------------------------------

/// The learners' settings: every learner cell of a sweep trains with these. Their hash is
/// part of each cell's key, so a sweep with other settings writes other cells.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct LearnerSettings {
    /// The instrument lag H; `None` takes the noise horizon (at least 1).
    pub horizon: Option<usize>,
    /// Optimisation settings; its seed is the base of each cell's fit seed.
    pub fit: FitConfig,
    /// DoubIL's settings.
    pub doubil: DoubilConfig,
    /// ResiduIL's settings.
    pub residuil: ResiduilConfig,
    /// 2SLS's settings.
    pub tsls: TslsConfig,
}

impl LearnerSettings {
    /// Checks the settings.
    pub fn validate(&self) -> Result<()> {
        self.fit.validate()?;
        self.doubil.validate()?;
        self.residuil.validate()?;
        self.tsls.validate()
    }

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
            fit: FitConfig {
                seed: crate::seeds::derive(self.fit.seed, "sweep-fit", seed),
                ..self.fit.clone()
            },
            doubil: self.doubil.clone(),
            residuil: self.residuil.clone(),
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
    /// The slice of the cells to run.
    pub shard: Shard,
    /// Run at most this many cells, then stop (`None`: all).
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
            algos: Algo::value_variants().to_vec(),
            noise_horizon: 1,
            noise_dims: NoiseDims::Shared,
            learners: LearnerSettings {
                horizon: None,
                fit: FitConfig::default(),
                doubil: DoubilConfig::default(),
                residuil: ResiduilConfig::default(),
                tsls: TslsConfig::default(),
            },
            eval_episodes: 100,
            test_episodes: 10,
            expert: None,
            work_dir: SweepConfig::default_work_dir(&results),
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
        if self.eval_episodes == 0 || self.test_episodes == 0 {
            return bad("eval-episodes and test-episodes must be at least 1".into());
        }
        if self.shard.count == 0 || self.shard.index >= self.shard.count {
            return bad(format!(
                "shard {}/{} is not one of 0..{}",
                self.shard.index, self.shard.count, self.shard.count
            ));
        }
        if self.max_cells == Some(0) {
            return bad("max-cells must be at least 1".into());
        }
        self.learners.validate()
    }

    /// The confounding noise at scale `sigma`.
    pub fn noise(&self, sigma: f64) -> NoiseConfig {
        NoiseConfig {
            sigma,
            horizon: self.noise_horizon,
            dims: self.noise_dims,
        }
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
fn train_seed(seed: u64) -> u64 {
    crate::seeds::derive(seed, "sweep-train", 0)
}

/// Seed of the test recordings.
fn test_seed() -> u64 {
    crate::seeds::derive(0, "sweep-test", 0)
}

/// Seed of the evaluation episodes (the same for every cell: common random numbers).
fn eval_seed() -> u64 {
    crate::seeds::derive(0, "sweep-eval", 0)
}

/// A sigma as written in keys and file names: the shortest text that reads back.
fn sigma_text(sigma: f64) -> String {
    format!("{}", sigma + 0.0)
}

// ---------------------------------------------------------------------------------------
// Cells and rows.
// ---------------------------------------------------------------------------------------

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
            Learner::Algo(Algo::Residuil) => "ResiduIL",
            Learner::Algo(Algo::Tsls) => "2SLS",
            Learner::Algo(Algo::Oracle) => "oracle",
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

    /// A file name stem for the cell's policy and training log.
    fn file_stem(&self) -> String {
        format!(
            "{}-sigma{}-n{}-seed{}-{}-{}",
            self.env,
            sigma_text(self.sigma),
            self.size.unwrap_or(0),
            self.seed.unwrap_or(0),
            self.learner.name(),
            self.train_hash.as_deref().unwrap_or("expert")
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
        NoiseConfig {
            sigma: self.key.sigma,
            horizon: self.setup.noise_horizon,
            dims: self.setup.noise_dims,
        }
    }

    /// Refuses a row with a non-finite score (JSON has no NaN).
    fn check(&self) -> Result<()> {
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

// ---------------------------------------------------------------------------------------
// Results files: read, append, merge.
// ---------------------------------------------------------------------------------------

/// A row with the file and line it was read from.
struct Located {
    row: Row,
    path: PathBuf,
    line: usize,
}

/// An incomplete last line (a write killed midway): its number and byte offset.
struct Torn {
    line: usize,
    offset: u64,
}

/// Reads every row of a results file. An incomplete last line is returned apart; any other
/// line that is not a row is an error naming it. A missing file holds no rows.
fn read_located(path: &Path) -> Result<(Vec<Located>, Option<Torn>)> {
    let bytes = match fs::read(path) {
        Ok(bytes) => bytes,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok((Vec::new(), None)),
        Err(e) => return Err(Error::io(path, e)),
    };
    let mut rows = Vec::new();
    let mut torn = None;
    let mut offset = 0;
    for (i, line) in bytes.split_inclusive(|&b| b == b'\n').enumerate() {
        let complete = line.ends_with(b"\n");
        let body = line.strip_suffix(b"\n").unwrap_or(line);
        if !body.iter().all(u8::is_ascii_whitespace) {
            match serde_json::from_slice::<Row>(body) {
                Ok(row) => rows.push(Located {
                    row,
                    path: path.to_path_buf(),
                    line: i + 1,
                }),
                Err(_) if !complete => {
                    torn = Some(Torn {
                        line: i + 1,
                        offset,
                    })
                }
                Err(e) => {
                    return Err(Error::file(
                        path,
                        format!("line {}: not a sweep results row: {e}", i + 1),
                    ))
                }
            }
        }
        offset += line.len() as u64;
    }
    Ok((rows, torn))
}

/// Reads a results file that must exist and be complete: its rows in file order
/// (duplicates included). An incomplete last line (a sweep killed while writing it) is an
/// error: resuming the sweep on the file drops it.
fn read_complete(path: &Path) -> Result<Vec<Located>> {
    if !path.is_file() {
        return Err(Error::file(path, "no such results file"));
    }
    let (rows, torn) = read_located(path)?;
    if let Some(torn) = torn {
        return Err(Error::file(
            path,
            format!(
                "line {} is incomplete (a sweep was killed while writing it): resume the sweep \
                 on this file to drop it",
                torn.line
            ),
        ));
    }
    Ok(rows)
}

/// Reads a results file: its rows in file order (duplicates included); see
/// [`read_complete`] for what is refused.
pub fn read_results(path: &Path) -> Result<Vec<Row>> {
    Ok(read_complete(path)?.into_iter().map(|l| l.row).collect())
}

/// How two setups differ, field by field.
fn setup_differences(a: &Setup, b: &Setup) -> String {
    let (a, b) = (serde_json::to_value(a), serde_json::to_value(b));
    let (Ok(serde_json::Value::Object(a)), Ok(serde_json::Value::Object(b))) = (a, b) else {
        return "they differ".into();
    };
    a.iter()
        .filter(|(k, v)| b.get(*k) != Some(v))
        .map(|(k, v)| {
            format!(
                "{k} {v} vs {}",
                b.get(k).unwrap_or(&serde_json::Value::Null)
            )
        })
        .collect::<Vec<_>>()
        .join(", ")
}

/// The error for two rows of one key with different setups.
fn conflict(key: &CellKey, a: (&Path, usize, &Setup), b: (&Path, usize, &Setup)) -> Error {
    Error::Invalid(format!(
        "conflicting results for cell {key}: {} line {} and {} line {} were made with \
         different setups ({}); keep such results in separate files",
        a.0.display(),
        a.1,
        b.0.display(),
        b.1,
        setup_differences(a.2, b.2)
    ))
}

/// Rows by key, in order of first appearance; a repeated key with the same setup is
/// dropped (counted), with another setup an error naming both lines.
struct Index {
    rows: Vec<Located>,
    by_id: HashMap<String, usize>,
    duplicates: usize,
}

impl Index {
    fn new(rows: Vec<Located>) -> Result<Index> {
        let mut index = Index {
            rows: Vec::new(),
            by_id: HashMap::new(),
            duplicates: 0,
        };
        for row in rows {
            index.insert(row)?;
        }
        Ok(index)
    }

    fn insert(&mut self, new: Located) -> Result<()> {
        let id = new.row.key.id();
        if let Some(&i) = self.by_id.get(&id) {
            let old = &self.rows[i];
            if old.row.setup != new.row.setup {
                return Err(conflict(
                    &new.row.key,
                    (&old.path, old.line, &old.row.setup),
                    (&new.path, new.line, &new.row.setup),
                ));
            }
            self.duplicates += 1;
            return Ok(());
        }
        self.by_id.insert(id, self.rows.len());
        self.rows.push(new);
        Ok(())
    }

    fn get(&self, key: &CellKey) -> Option<&Located> {
        self.by_id.get(&key.id()).map(|&i| &self.rows[i])
    }
}

/// What a merge did.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct MergeReport {
    /// Rows read from all inputs.
    pub read: usize,
    /// Rows written (one per key).
    pub written: usize,
    /// Repeated keys dropped.
    pub duplicates: usize,
}

/// Joins results files (e.g. a sweep's shards) into `output`: one row per key, the first
/// met; two rows of one key with different setups are an error naming both. `output`
/// (which may be one of the inputs) is replaced atomically; an existing one only with
/// `force`.
pub fn merge(inputs: &[PathBuf], output: &Path, force: bool) -> Result<MergeReport> {
    if inputs.is_empty() {
        return Err(Error::Invalid(
            "merge needs at least one results file".into(),
        ));
    }
    crate::files::check_output(output, force)?;
    let mut all = Vec::new();
    for input in inputs {
        all.extend(read_complete(input)?);
    }
    let read = all.len();
    let index = Index::new(all)?;
    let mut text = Vec::new();
    for located in &index.rows {
        text.extend(serde_json::to_vec(&located.row).map_err(|e| Error::Invalid(e.to_string()))?);
        text.push(b'\n');
    }
    crate::files::write_atomic(output, &text)?;
    Ok(MergeReport {
        read,
        written: index.rows.len(),
        duplicates: index.duplicates,
    })
}

/// Locks the results file `path` (creating it and its folder) for one sweep.
fn lock_results(path: &Path) -> Result<crate::files::Lock> {
    if let Some(parent) = path.parent().filter(|p| !p.as_os_str().is_empty()) {
        fs::create_dir_all(parent).map_err(|e| Error::io(parent, e))?;
    }
    crate::files::Lock::acquire(
        path,
        "this results file (give each concurrent sweep or shard its own --results, and join \
         them with `causil sweep merge`)",
    )
}

/// The results file, open for appending one row at a time.
struct ResultsLog {
    path: PathBuf,
    file: File,
}

impl ResultsLog {
    /// Opens (or creates) `path` for appending. A torn last line is cut off; a last line
    /// without its newline gets one.
    fn open(path: &Path, torn: Option<&Torn>) -> Result<ResultsLog> {
        if let Some(parent) = path.parent().filter(|p| !p.as_os_str().is_empty()) {
            fs::create_dir_all(parent).map_err(|e| Error::io(parent, e))?;
        }
        let io = |e| Error::io(path, e);
        let mut file = OpenOptions::new()
            .create(true)
            .read(true)
            .append(true)
            .open(path)
            .map_err(io)?;
        if let Some(torn) = torn {
            file.set_len(torn.offset).map_err(io)?;
        }
        let len = file.metadata().map_err(io)?.len();
        if len > 0 {
            use std::io::{Read, Seek, SeekFrom};
            let mut last = [0u8];
            file.seek(SeekFrom::Start(len - 1)).map_err(io)?;
            file.read_exact(&mut last).map_err(io)?;
            if last[0] != b'\n' {
                file.write_all(b"\n").map_err(io)?;
            }
        }
        Ok(ResultsLog {
            path: path.to_path_buf(),
            file,
        })
    }

    /// Appends one row as one line, and syncs it to disk.
    fn append(&mut self, row: &Row) -> Result<()> {
        row.check()?;
        let mut line = serde_json::to_vec(row).map_err(|e| Error::Invalid(e.to_string()))?;
        line.push(b'\n');
        self.file
            .write_all(&line)
            .and_then(|()| self.file.sync_data())
            .map_err(|e| Error::io(&self.path, e))
    }
}

// ---------------------------------------------------------------------------------------
// Running a sweep.
// ---------------------------------------------------------------------------------------

/// What a sweep is about to do.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct Plan {
    /// Cells in the whole grid.
    pub grid: usize,
    /// Cells in this shard.
    pub in_shard: usize,
    /// Of those, already in the results file.
    pub finished: usize,
    /// Cells this run will do (at most `max_cells`).
    pub to_run: usize,
}

/// What a running sweep reports.
pub enum Event<'a> {
    /// The plan, before any work.
    Plan(&'a Plan),
    /// A note: a data set being recorded, a torn line dropped.
    Note(&'a str),
    /// A cell starts.
    Start(&'a CellKey),
    /// A cell finished and its row was written.
    Done(&'a Row),
}

/// Where a sweep reports, and how it is stopped.
pub struct Hooks<'a> {
    /// Once set, no further cell starts: the one in progress finishes and is written
    /// (the command line's first Ctrl-C).
    pub stop: &'a AtomicBool,
    /// Once set, the cell in progress stops at its next fit step or recorded episode and
    /// is not written, and no further cell starts.
    pub abort: &'a AtomicBool,
    /// Hears of the sweep's progress.
    pub event: &'a dyn Fn(Event<'_>),
    /// Hears of every validation inside a fit: (stage, step, total steps, validation).
    pub fit: &'a dyn Fn(&str, usize, usize, &Validation),
}

impl Hooks<'_> {
    /// Whether a flag says to start no further cell.
    fn stopped(&self) -> bool {
        self.stop.load(Ordering::SeqCst) || self.abort.load(Ordering::SeqCst)
    }
}

/// What a sweep did.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct SweepReport {
    /// What it planned.
    pub plan: Plan,
    /// Cells run and written.
    pub ran: usize,
    /// Cells of the shard still missing from the results file.
    pub remaining: usize,
    /// Whether [`Hooks::stop`] or [`Hooks::abort`] ended it before its planned cells.
    pub interrupted: bool,
    /// Wall time in seconds.
    pub wall_s: f64,
}

/// Runs the cells of `config.shard` that the results file lacks, appending a row after
/// each. Stops early after `max_cells` cells or when a flag of `hooks` says so (the report
/// says which). Refuses a results file whose rows for these cells were made with another
/// setup.
pub fn run(config: &SweepConfig, hooks: &Hooks<'_>) -> Result<SweepReport> {
    let start = Instant::now();
    config.validate()?;
    // Held to the end: a second sweep on this results file would run the same cells.
    let _lock = lock_results(&config.results)?;
    let env = config.env.make(None)?;
    let expert = crate::expert::load(env.spec(), config.expert.as_deref())?;
    let setup = Setup {
        noise_horizon: config.noise_horizon,
        noise_dims: config.noise_dims,
        eval_episodes: config.eval_episodes,
        test_episodes: config.test_episodes,
        expert_hash: expert.hash.clone(),
        model_hash: env.spec().model_hash.clone(),
    };
    let (rows, torn) = read_located(&config.results)?;
    let done = Index::new(rows)?;
    let cells = config.cells()?;
    let grid = cells.len();
    let mut todo = Vec::new();
    let mut in_shard = 0;
    for (i, key) in cells.into_iter().enumerate() {
        if !config.shard.holds(i) {
            continue;
        }
        in_shard += 1;
        match done.get(&key) {
            Some(old) if old.row.setup != setup => {
                return Err(Error::Invalid(format!(
                    "{} line {} holds cell {key} made with another setup than this sweep's \
                     (the file's vs this sweep's: {}); write to another results file",
                    old.path.display(),
                    old.line,
                    setup_differences(&old.row.setup, &setup)
                )));
            }
            Some(_) => {}
            None => todo.push(key),
        }
    }
    let plan = Plan {
        grid,
        in_shard,
        finished: in_shard - todo.len(),
        to_run: config.max_cells.map_or(todo.len(), |m| m.min(todo.len())),
    };
    (hooks.event)(Event::Plan(&plan));
    if let Some(torn) = &torn {
        (hooks.event)(Event::Note(&format!(
            "dropping the incomplete line {} of {} (a sweep killed while writing it)",
            torn.line,
            config.results.display()
        )));
    }
    let mut log = ResultsLog::open(&config.results, torn.as_ref())?;
    let cells_dir = config.work_dir.join("cells");
    fs::create_dir_all(&cells_dir).map_err(|e| Error::io(&cells_dir, e))?;
    let mut pipeline = Pipeline {
        config,
        expert,
        env,
        setup,
        tests: None,
        train: None,
    };
    let mut ran = 0;
    let mut interrupted = false;
    for key in todo.iter().take(plan.to_run) {
        if hooks.stopped() {
            interrupted = true;
            break;
        }
        (hooks.event)(Event::Start(key));
        match pipeline.cell(key, hooks) {
            Ok(row) => {
                log.append(&row)?;
                ran += 1;
                (hooks.event)(Event::Done(&row));
            }
            Err(Error::Interrupted) => {
                interrupted = true;
                break;
            }
            Err(e) => return Err(e),
        }
    }
    Ok(SweepReport {
        plan,
        ran,
        remaining: todo.len() - ran,
        interrupted,
        wall_s: start.elapsed().as_secs_f64(),
    })
}

/// What the cells share, loaded as they first need it: the expert, the env, the test
/// sets of the current sigma, the training recording of the current (sigma, seed).
struct Pipeline<'a> {
    config: &'a SweepConfig,
    expert: Expert,
    env: Box<dyn Env>,
    setup: Setup,
    /// (sigma, its test sets).
    tests: Option<(String, TestSets)>,
    /// ((sigma, seed), the largest training set, the hash of its file).
    train: Option<((String, u64), Recording, String)>,
}

impl Pipeline<'_> {
    /// The cached recording at `path` if it reads back valid and fits `record` (env,
    /// model, expert, noise, seed, enough episodes); otherwise recorded anew (into a
    /// temporary file, renamed into place, so that concurrent shards do not collide).
    fn recording(
        &self,
        path: &Path,
        record: &RecordConfig,
        hooks: &Hooks<'_>,
    ) -> Result<Recording> {
        let problem = match Recording::open(path) {
            Ok(r) => {
                let info = &r.info;
                let fits = r.check_env(self.env.spec()).is_ok()
                    && info.noise == record.noise
                    && info.seed == record.seed
                    && info.expert_hash == self.expert.hash
                    && r.episodes.len() >= record.episodes;
                if fits {
                    return Ok(r.subset(0..record.episodes));
                }
                format!(
                    "{} does not fit (another expert, model or noise, or fewer than {} episodes)",
                    path.display(),
                    record.episodes
                )
            }
            Err(_) if !path.exists() => String::new(),
            Err(e) => format!("cannot reuse {e}"),
        };
        let note = format!(
            "recording {} episodes at sigma {} to {}",
            record.episodes,
            sigma_text(record.noise.sigma),
            path.display()
        );
        if problem.is_empty() {
            (hooks.event)(Event::Note(&note));
        } else {
            (hooks.event)(Event::Note(&format!("{problem}: {note}")));
        }
        let tmp = crate::files::tmp_path(path)?;
        let recorded = record_expert(self.config.env, &self.expert, record, &tmp, hooks.abort)
            .and_then(|mut r| {
                fs::rename(&tmp, path).map_err(|e| Error::io(path, e))?;
                r.path = path.to_path_buf();
                Ok(r)
            });
        if recorded.is_err() {
            let _ = fs::remove_file(&tmp);
        }
        recorded
    }

    /// Where the recording of `kind` under `noise` seeded `seed` is cached: named by
    /// everything it depends on.
    fn cache_path(&self, kind: &str, noise: &NoiseConfig, seed: u64) -> PathBuf {
        let what = format!(
            "{} {} {} {kind} {noise:?} {seed}",
            self.config.env, self.expert.hash, self.setup.model_hash
        );
        let tag = &short_hash(what.as_bytes())[..8];
        self.config.work_dir.join(format!(
            "{}-{kind}-sigma{}-{tag}.mcap",
            self.config.env,
            sigma_text(noise.sigma)
        ))
    }

    /// Makes sure the test sets of `sigma` are loaded.
    fn load_tests(&mut self, sigma: f64, hooks: &Hooks<'_>) -> Result<()> {
        let id = sigma_text(sigma);
        if self.tests.as_ref().is_some_and(|(s, _)| *s == id) {
            return Ok(());
        }
        let test = |noise: NoiseConfig| RecordConfig {
            episodes: self.config.test_episodes,
            noise,
            seed: test_seed(),
        };
        let noisy = test(self.config.noise(sigma));
        let noiseless = test(NoiseConfig::none());
        let tests = TestSets {
            noisy: self.recording(
                &self.cache_path("test", &noisy.noise, noisy.seed),
                &noisy,
                hooks,
            )?,
            noiseless: self.recording(
                &self.cache_path("test", &noiseless.noise, noiseless.seed),
                &noiseless,
                hooks,
            )?,
        };
        self.tests = Some((id, tests));
        Ok(())
    }

    /// Makes sure the largest training set of (`sigma`, `seed`) is loaded.
    fn load_train(&mut self, sigma: f64, seed: u64, hooks: &Hooks<'_>) -> Result<()> {
        let id = (sigma_text(sigma), seed);
        if self.train.as_ref().is_some_and(|(s, _, _)| *s == id) {
            return Ok(());
        }
        self.train = None; // free the last one first
        let record = RecordConfig {
            episodes: *self.config.sizes.iter().max().expect("validated: sizes"),
            noise: self.config.noise(sigma),
            seed: train_seed(seed),
        };
        let path = self.cache_path(&format!("train-seed{seed}"), &record.noise, record.seed);
        let recording = self.recording(&path, &record, hooks)?;
        let bytes = fs::read(&path).map_err(|e| Error::io(&path, e))?;
        self.train = Some((id, recording, short_hash(&bytes)));
        Ok(())
    }

    /// Runs one cell: its row, or [`Error::Interrupted`] when [`Hooks::abort`] cut it short.
    fn cell(&mut self, key: &CellKey, hooks: &Hooks<'_>) -> Result<Row> {
        let start = Instant::now();
        self.load_tests(key.sigma, hooks)?;
        let trained = match (key.learner, key.size, key.seed) {
            (Learner::Algo(algo), Some(size), Some(seed)) => {
                self.load_train(key.sigma, seed, hooks)?;
                Some(self.fit(key, algo, size, seed, hooks)?)
            }
            _ => None,
        };
        let data_s = start.elapsed().as_secs_f64()
            - trained.as_ref().map_or(0.0, |(_, _, train_s)| *train_s);
        let policy: &dyn Policy = match &trained {
            Some((_, policy, _)) => policy,
            None => self.expert.policy.as_ref(),
        };
        let eval_start = Instant::now();
        let (_, tests) = self.tests.as_ref().expect("loaded above");
        let scores = score(
            self.env.as_ref(),
            policy,
            self.config.noise(key.sigma),
            self.config.eval_episodes,
            eval_seed(),
            tests,
        )?;
        let eval_s = eval_start.elapsed().as_secs_f64();
        let (fit, train_s) = match trained {
            Some((fit, _, train_s)) => (Some(fit), train_s),
            None => (None, 0.0),
        };
        Ok(Row {
            key: key.clone(),
            setup: self.setup.clone(),
            grid: Grid {
                sigmas: self.config.sigmas.clone(),
                sizes: self.config.sizes.clone(),
                seeds: self.config.seeds,
            },
            expert: self.expert.description.clone(),
            fit,
            scores,
            timing: Timing {
                data_s,
                train_s,
                eval_s,
                total_s: start.elapsed().as_secs_f64(),
            },
            tool_version: env!("CARGO_PKG_VERSION").to_string(),
        })
    }

    /// Trains `algo` on the first `size` episodes of the loaded training set of dataset
    /// seed `seed`; keeps the policy and the training log in the work directory. Returns
    /// what training did, the policy, and the training wall time.
    fn fit(
        &self,
        key: &CellKey,
        algo: Algo,
        size: usize,
        seed: u64,
        hooks: &Hooks<'_>,
    ) -> Result<(FitSummary, crate::net_policy::NetPolicy, f64)> {
        let (_, recording, file_hash) = self.train.as_ref().expect("loaded by the caller");
        let data = recording.subset(0..size.min(recording.episodes.len()));
        let data_hash = short_hash(format!("{file_hash} first {size}").as_bytes());
        let config = self.config.learners.train_config(algo, seed);
        let stem = key.file_stem();
        let log_path = self.config.work_dir.join(format!("cells/{stem}.log.jsonl"));
        let mut log = BufWriter::new(File::create(&log_path).map_err(|e| Error::io(&log_path, e))?);
        let mut ctx = FitContext {
            log: Some(&mut log),
            progress: hooks.fit,
            interrupted: hooks.abort,
        };
        let outcome = train(&data, &data_hash, &config, &mut ctx)?;
        log.flush().map_err(|e| Error::io(&log_path, e))?;
        if outcome.stages.iter().any(|s| s.stop == Stop::Interrupted) {
            return Err(Error::Interrupted);
        }
        let policy_name = format!("cells/{stem}.policy");
        let policy_path = self.config.work_dir.join(&policy_name);
        crate::policy_file::save(&policy_path, &outcome.policy, &outcome.meta)?;
        let bytes = fs::read(&policy_path).map_err(|e| Error::io(&policy_path, e))?;
        let summary = FitSummary {
            config,
            stages: outcome.stages,
            resim_s: outcome.resim_s,
            fresh_states: outcome.fresh_states,
            data_hash,
            policy: policy_name,
            policy_hash: short_hash(&bytes),
        };
        Ok((summary, outcome.policy, outcome.wall_s))
    }
}

// ---------------------------------------------------------------------------------------
// Figures and the summary table.
// ---------------------------------------------------------------------------------------

/// A mean with its standard error.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Estimate {
    /// The mean.
    pub mean: f64,
    /// Its standard error (0 when it rests on one value).
    pub se: f64,
    /// How many values it averages: dataset seeds for a learner, evaluation episodes for
    /// the expert's returns.
    pub n: usize,
}

/// A learner at one (env, sigma, size), over its dataset seeds; or the expert at one
/// (env, sigma), over its evaluation episodes.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Point {
    /// The environment.
    pub env: EnvName,
    /// The noise scale.
    pub sigma: f64,
    /// Training episodes (`None` for the expert).
    pub size: Option<usize>,
    /// Whose scores.
    pub learner: Learner,
    /// Action error on the noisy test states.
    pub action_error_noisy: Estimate,
    /// Action error on the noiseless test states.
    pub action_error_noiseless: Estimate,
    /// Action error of the clamped outputs on the noisy test states.
    pub action_error_noisy_clamped: Estimate,
    /// Share of BC's bias removed on the noisy test states, `(err_BC - err) / (err_BC -
    /// err_oracle)`, paired by dataset seed (where BC and the oracle ran on the same data).
    pub bias_removed: Option<Estimate>,
    /// Return under TCN.
    pub return_tcn: Estimate,
    /// Forward reward under TCN.
    pub forward_tcn: Estimate,
    /// Return without noise.
    pub return_noiseless: Estimate,
}

/// The quantities the figures show, one panel each.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Panel {
    ActionErrorNoisy,
    ActionErrorNoiseless,
    ActionErrorNoisyClamped,
    ReturnTcn,
    ForwardTcn,
    ReturnNoiseless,
}

impl Panel {
    const ALL: [Panel; 6] = [
        Panel::ActionErrorNoisy,
        Panel::ActionErrorNoiseless,
        Panel::ActionErrorNoisyClamped,
        Panel::ReturnTcn,
        Panel::ForwardTcn,
        Panel::ReturnNoiseless,
    ];

    /// File name part.
    fn stem(self) -> &'static str {
        match self {
            Panel::ActionErrorNoisy => "action-error-noisy",
            Panel::ActionErrorNoiseless => "action-error-noiseless",
            Panel::ActionErrorNoisyClamped => "action-error-noisy-clamped",
            Panel::ReturnTcn => "return-tcn",
            Panel::ForwardTcn => "forward-tcn",
            Panel::ReturnNoiseless => "return-noiseless",
        }
    }

    /// What the panel shows, for its title.
    fn title(self) -> &'static str {
        match self {
            Panel::ActionErrorNoisy => "action error on noisy test states",
            Panel::ActionErrorNoiseless => "action error on noiseless test states",
            Panel::ActionErrorNoisyClamped => "action error of clamped outputs, noisy test states",
            Panel::ReturnTcn => "return under TCN",
            Panel::ForwardTcn => "forward reward under TCN",
            Panel::ReturnNoiseless => "return without noise",
        }
    }

    fn y_label(self) -> &'static str {
        match self {
            Panel::ActionErrorNoisy | Panel::ActionErrorNoiseless => {
                "action error |π(s) − π_E(s)|² (mean ± s.e.)"
            }
            Panel::ActionErrorNoisyClamped => "action error |clamp(π(s)) − π_E(s)|² (mean ± s.e.)",
            Panel::ReturnTcn | Panel::ReturnNoiseless => "return per episode (mean ± s.e.)",
            Panel::ForwardTcn => "forward reward per episode (mean ± s.e.)",
        }
    }

    /// The panel's value in one row's scores, and its standard error within the row
    /// (over evaluation episodes; 0 for the action errors).
    fn of_scores(self, s: &Scores) -> (f64, f64) {
        match self {
            Panel::ActionErrorNoisy => (s.action_error_noisy, 0.0),
            Panel::ActionErrorNoiseless => (s.action_error_noiseless, 0.0),
            Panel::ActionErrorNoisyClamped => (s.action_error_noisy_clamped, 0.0),
            Panel::ReturnTcn => (s.tcn.mean, s.tcn.se),
            Panel::ForwardTcn => (s.tcn.terms.forward, s.tcn.terms_se.forward),
            Panel::ReturnNoiseless => (s.noiseless.mean, s.noiseless.se),
        }
    }

    fn of_point(self, p: &Point) -> Estimate {
        match self {
            Panel::ActionErrorNoisy => p.action_error_noisy,
            Panel::ActionErrorNoiseless => p.action_error_noiseless,
            Panel::ActionErrorNoisyClamped => p.action_error_noisy_clamped,
            Panel::ReturnTcn => p.return_tcn,
            Panel::ForwardTcn => p.forward_tcn,
            Panel::ReturnNoiseless => p.return_noiseless,
        }
    }

    /// Whether the expert belongs on the panel (its action error is zero by definition).
    fn shows_expert(self) -> bool {
        !matches!(
            self,
            Panel::ActionErrorNoisy | Panel::ActionErrorNoiseless | Panel::ActionErrorNoisyClamped
        )
    }
}

/// Averages a results file's rows into points: each learner over its dataset seeds, the
/// expert as evaluated. The learner rows must share one training-settings hash, or
/// `train_hash` must pick one (the error lists those present).
pub fn summarize(rows: &[Row], train_hash: Option<&str>) -> Result<Vec<Point>> {
    let mut hashes: Vec<(&str, usize)> = Vec::new();
    for hash in rows.iter().filter_map(|r| r.key.train_hash.as_deref()) {
        match hashes.iter_mut().find(|(h, _)| *h == hash) {
            Some((_, n)) => *n += 1,
            None => hashes.push((hash, 1)),
        }
    }
    let chosen = match train_hash {
        Some(h) if hashes.iter().any(|(x, _)| *x == h) => Some(h),
        Some(h) => {
            return Err(Error::Invalid(format!(
                "no learner rows with training settings {h}; the results hold {}",
                describe_hashes(&hashes)
            )))
        }
        None if hashes.len() > 1 => {
            return Err(Error::Invalid(format!(
                "the results mix learner rows of several training settings ({}): pick one \
                 with --config HASH",
                describe_hashes(&hashes)
            )))
        }
        None => hashes.first().map(|(h, _)| *h),
    };
    let index = Index::new(
        rows.iter()
            .filter(|r| r.key.train_hash.is_none() || r.key.train_hash.as_deref() == chosen)
            .map(|r| Located {
                row: r.clone(),
                path: PathBuf::new(),
                line: 0,
            })
            .collect(),
    )?;
    // Group by (env, sigma, size, learner), in order of first appearance.
    let mut groups: Vec<(CellKey, Vec<&Row>)> = Vec::new();
    for row in index.rows.iter().map(|l| &l.row) {
        let same = |k: &CellKey| {
            k.env == row.key.env
                && sigma_text(k.sigma) == sigma_text(row.key.sigma)
                && k.size == row.key.size
                && k.learner == row.key.learner
        };
        match groups.iter_mut().find(|(k, _)| same(k)) {
            Some((_, rows)) => rows.push(row),
            None => groups.push((row.key.clone(), vec![row])),
        }
    }
    // The noisy-state action error of `learner` on the same data as `row`.
    let error_of = |row: &Row, learner: Learner| {
        index.rows.iter().map(|l| &l.row).find_map(|r| {
            let k = &r.key;
            (k.learner == learner
                && k.env == row.key.env
                && sigma_text(k.sigma) == sigma_text(row.key.sigma)
                && k.size == row.key.size
                && k.seed == row.key.seed)
                .then_some(r.scores.action_error_noisy)
        })
    };
    Ok(groups
        .into_iter()
        .map(|(key, rows)| {
            let shares: Option<Vec<f64>> = (key.learner != Learner::Expert)
                .then(|| {
                    rows.iter()
                        .map(|r| {
                            let bc = error_of(r, Learner::Algo(Algo::Bc))?;
                            let oracle = error_of(r, Learner::Algo(Algo::Oracle))?;
                            Some(bias_removed(bc, r.scores.action_error_noisy, oracle))
                        })
                        .collect()
                })
                .flatten();
            let bias_removed = shares.map(|s| {
                let (mean, se) = mean_se(&s);
                Estimate {
                    mean,
                    se,
                    n: s.len(),
                }
            });
            let estimate = |panel: Panel| {
                if let [row] = rows[..] {
                    if key.learner == Learner::Expert {
                        let (mean, se) = panel.of_scores(&row.scores);
                        let n = match panel {
                            Panel::ReturnNoiseless => row.scores.noiseless.episodes,
                            Panel::ReturnTcn | Panel::ForwardTcn => row.scores.tcn.episodes,
                            _ => 1,
                        };
                        return Estimate { mean, se, n };
                    }
                }
                let values: Vec<f64> = rows.iter().map(|r| panel.of_scores(&r.scores).0).collect();
                let (mean, se) = mean_se(&values);
                Estimate {
                    mean,
                    se,
                    n: values.len(),
                }
            };
            Point {
                env: key.env,
                sigma: key.sigma,
                size: key.size,
                learner: key.learner,
                action_error_noisy: estimate(Panel::ActionErrorNoisy),
                action_error_noiseless: estimate(Panel::ActionErrorNoiseless),
                action_error_noisy_clamped: estimate(Panel::ActionErrorNoisyClamped),
                bias_removed,
                return_tcn: estimate(Panel::ReturnTcn),
                forward_tcn: estimate(Panel::ForwardTcn),
                return_noiseless: estimate(Panel::ReturnNoiseless),
            }
        })
        .collect())
}

fn describe_hashes(hashes: &[(&str, usize)]) -> String {
    hashes
        .iter()
        .map(|(h, n)| format!("{h}: {n} rows"))
        .collect::<Vec<_>>()
        .join(", ")
}

/// A figure to draw: its file name stem (without extension) and the plot.
#[derive(Debug, Clone, PartialEq)]
pub struct Figure {
    /// File name without extension, e.g. `half-cheetah-sigma3-return-tcn`.
    pub stem: String,
    /// The plot.
    pub plot: LinePlot,
}

/// The learners in figure order.
fn learners() -> impl Iterator<Item = Learner> {
    Algo::value_variants().iter().map(|&a| Learner::Algo(a))
}

/// Distinct values, sorted.
fn distinct<T: PartialOrd + Copy>(values: impl Iterator<Item = T>) -> Vec<T> {
    let mut out: Vec<T> = Vec::new();
    for v in values {
        if !out.contains(&v) {
            out.push(v);
        }
    }
    out.sort_by(|a, b| a.partial_cmp(b).expect("finite values"));
    out
}

/// The paper's panels from summarised points: per env and sigma, each quantity against
/// data size (one line per learner, the expert's return as a reference line); and per
/// env and size holding several sigmas, each quantity against sigma (the expert as a line
/// under TCN, as a reference without noise).
pub fn figures(points: &[Point]) -> Vec<Figure> {
    let mut figures = Vec::new();
    let envs: Vec<EnvName> = points.iter().fold(Vec::new(), |mut envs, p| {
        if !envs.contains(&p.env) {
            envs.push(p.env);
        }
        envs
    });
    for env in envs {
        let of_env: Vec<&Point> = points.iter().filter(|p| p.env == env).collect();
        let expert = |sigma: f64| {
            of_env
                .iter()
                .find(|p| p.learner == Learner::Expert && p.sigma == sigma)
        };
        let learned = || of_env.iter().filter(|p| p.size.is_some());
        for sigma in distinct(learned().map(|p| p.sigma)) {
            for panel in Panel::ALL {
                let series = learners()
                    .map(|learner| Series {
                        name: learner.label().into(),
                        points: distinct(
                            learned()
                                .filter(|p| p.learner == learner && p.sigma == sigma)
                                .filter_map(|p| p.size),
                        )
                        .into_iter()
                        .filter_map(|size| {
                            learned().find(|p| {
                                p.learner == learner && p.sigma == sigma && p.size == Some(size)
                            })
                        })
                        .map(|p| {
                            let e = panel.of_point(p);
                            (p.size.unwrap_or(0) as f64, e.mean, e.se)
                        })
                        .collect(),
                    })
                    .filter(|s| !s.points.is_empty())
                    .collect();
                let reference_lines = expert(sigma)
                    .filter(|_| panel.shows_expert())
                    .map(|e| {
                        let v = panel.of_point(e);
                        (format!("expert ({} episodes)", v.n), v.mean)
                    })
                    .into_iter()
                    .collect();
                figures.push(Figure {
                    stem: format!("{env}-sigma{}-{}", sigma_text(sigma), panel.stem()),
                    plot: LinePlot {
                        title: format!("{env}, σ = {}: {}", sigma_text(sigma), panel.title()),
                        x_label: "training trajectories".into(),
                        y_label: panel.y_label().into(),
                        series,
                        reference_lines,
                    },
                });
            }
        }
        for size in distinct(learned().filter_map(|p| p.size)) {
            let sigmas = distinct(learned().filter(|p| p.size == Some(size)).map(|p| p.sigma));
            if sigmas.len() < 2 {
                continue;
            }
            for panel in Panel::ALL {
                let line = |learner: Learner, size: Option<usize>| Series {
                    name: learner.label().into(),
                    points: sigmas
                        .iter()
                        .filter_map(|&sigma| {
                            of_env.iter().find(|p| {
                                p.learner == learner && p.sigma == sigma && p.size == size
                            })
                        })
                        .map(|p| {
                            let e = panel.of_point(p);
                            (p.sigma, e.mean, e.se)
                        })
                        .collect(),
                };
                let mut series: Vec<Series> = learners().map(|l| line(l, Some(size))).collect();
                let mut reference_lines = Vec::new();
                match panel {
                    Panel::ReturnTcn | Panel::ForwardTcn => {
                        series.push(line(Learner::Expert, None))
                    }
                    Panel::ReturnNoiseless => {
                        let values: Vec<f64> = sigmas
                            .iter()
                            .filter_map(|&s| expert(s))
                            .map(|e| panel.of_point(e).mean)
                            .collect();
                        if !values.is_empty() {
                            reference_lines.push(("expert".to_string(), mean_se(&values).0));
                        }
                    }
                    Panel::ActionErrorNoisy
                    | Panel::ActionErrorNoiseless
                    | Panel::ActionErrorNoisyClamped => {}
                }
                series.retain(|s| !s.points.is_empty());
                figures.push(Figure {
                    stem: format!("{env}-n{size}-vs-sigma-{}", panel.stem()),
                    plot: LinePlot {
                        title: format!("{env}, {size} trajectories: {} against σ", panel.title()),
                        x_label: "confounding noise scale σ".into(),
                        y_label: panel.y_label().into(),
                        series,
                        reference_lines,
                    },
                });
            }
        }
    }
    figures
}

/// Draws the [`figures`] of summarised points into `out_dir`, each as PNG and SVG;
/// returns the files written.
pub fn plot(points: &[Point], out_dir: &Path) -> Result<Vec<PathBuf>> {
    let figures = figures(points);
    if figures.is_empty() {
        return Err(Error::Invalid("no learner results to plot".into()));
    }
    fs::create_dir_all(out_dir).map_err(|e| Error::io(out_dir, e))?;
    let mut written = Vec::new();
    for figure in &figures {
        for extension in ["png", "svg"] {
            let path = out_dir.join(format!("{}.{extension}", figure.stem));
            figure.plot.render(&path)?;
            written.push(path);
        }
    }
    Ok(written)
}

/// The summary table: per env and sigma, the expert and each learner at the largest size,
/// mean ± s.e. of the returns, forward reward under TCN and action errors.
pub fn table(points: &[Point]) -> String {
    let mut out = String::new();
    let pm = |e: Estimate| format!("{:.1} ± {:.1}", e.mean, e.se);
    let pm3 = |e: Estimate| format!("{:.3} ± {:.3}", e.mean, e.se);
    let mut seen: Vec<(EnvName, String)> = Vec::new();
    for p in points {
        let id = (p.env, sigma_text(p.sigma));
        if seen.contains(&id) {
            continue;
        }
        seen.push(id);
        let here = || {
            points
                .iter()
                .filter(move |q| q.env == p.env && q.sigma == p.sigma)
        };
        let Some(size) = here().filter_map(|q| q.size).max() else {
            continue;
        };
        out.push_str(&format!(
            "{}, sigma {}, {size} trajectories (learners: mean ± s.e. over seeds; expert: over episodes)\n",
            p.env,
            sigma_text(p.sigma)
        ));
        out.push_str(&format!(
            "{:<9} {:>5} {:>18} {:>18} {:>18} {:>18} {:>18} {:>18} {:>14}\n",
            "",
            "seeds",
            "return tcn",
            "forward tcn",
            "return noiseless",
            "error noisy",
            "clamped noisy",
            "error noiseless",
            "bias removed"
        ));
        let rows = here().filter(|q| q.learner == Learner::Expert).chain(
            learners().filter_map(|l| here().find(|q| q.learner == l && q.size == Some(size))),
        );
        for q in rows {
            out.push_str(&format!(
                "{:<9} {:>5} {:>18} {:>18} {:>18} {:>18} {:>18} {:>18} {:>14}\n",
                q.learner.label(),
                if q.size.is_some() {
                    q.action_error_noisy.n.to_string()
                } else {
                    "-".into()
                },
                pm(q.return_tcn),
                pm(q.forward_tcn),
                pm(q.return_noiseless),
                pm3(q.action_error_noisy),
                pm3(q.action_error_noisy_clamped),
                pm3(q.action_error_noiseless),
                q.bias_removed
                    .map_or("-".into(), |e| format!("{:.2} ± {:.2}", e.mean, e.se))
            ));
        }
    }
    out
}
