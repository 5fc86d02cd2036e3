//! The learners: behavioural cloning and the two instrumental-variable learners of the
//! paper, DoubIL (resimulation, double-sample loss) and ResiduIL (a game solved with
//! optimistic Adam). Each file holds one algorithm, readable top to bottom; this module
//! holds what they share: the training rows, the optimisation settings and the fit loop
//! with validation, early stopping, divergence guard, log and Ctrl-C.

pub mod bc;
pub mod doubil;
pub mod path;
pub mod projection;
pub mod residuil;
pub mod sac;
pub mod train;
pub mod tsls;

use std::io::Write;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Instant;

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use tch::{nn, Kind, Tensor};

use crate::error::{Error, Result};
use crate::nn::nets::{Mlp, NetConfig, Normalizer};
use crate::nn::optim::{Adam, OAdamConfig};

/// The learning algorithms.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "kebab-case")]
pub enum Algo {
    /// Behavioural cloning: regress recorded actions on observations.
    Bc,
    /// DoubIL: resimulate fresh states from the recorded ones, double-sample IV loss.
    Doubil,
    /// ResiduIL: the policy/adversary IV game, offline.
    Residuil,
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
            Algo::Residuil => "residuil",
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

pub use crate::nn::optim::DecayMode;

/// Optimisation settings shared by the learners. The defaults are the paper's except for
/// weight decay (0: the paper's 5e-3 keeps every learned policy from running on MuJoCo)
/// and early stopping on a validation loss over held-out episodes.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, clap::Args)]
pub struct FitConfig {
    /// Gradient steps.
    #[arg(long, default_value_t = 50_000)]
    pub steps: usize,
    /// Minibatch size.
    #[arg(long, default_value_t = 128)]
    pub batch: usize,
    /// Adam learning rate.
    #[arg(long, default_value_t = 3e-4)]
    pub lr: f64,
    /// Weight decay (the paper: 1e-3, 5e-3 on the legged robots, as L2).
    #[arg(long, default_value_t = 0.0)]
    pub weight_decay: f64,
    /// How weight decay is applied.
    #[arg(long, value_enum, default_value = "decoupled")]
    pub decay_mode: DecayMode,
    /// Clip the gradient's global norm to this value (0: no clipping).
    #[arg(long, default_value_t = 0.0)]
    pub clip_grad: f64,
    /// Hidden layer widths of the policy (empty with --linear).
    #[arg(long, value_delimiter = ',', default_value = "256,256")]
    pub hidden: Vec<usize>,
    /// A linear policy (no hidden layers), for exact comparisons on the LQG system.
    #[arg(long)]
    pub linear: bool,
    /// Fraction of the episodes held out for validation.
    #[arg(long, default_value_t = 0.1)]
    pub val_fraction: f64,
    /// Validate every this many steps (or every 20 passes over the training rows, if that
    /// comes first: small datasets).
    #[arg(long, default_value_t = 1000)]
    pub val_every: usize,
    /// Stop after this many validations without improvement (0: never stop early).
    #[arg(long, default_value_t = 10)]
    pub patience: usize,
    /// Seed of the initialisation, the minibatches and the validation split.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
}

impl Default for FitConfig {
    /// The defaults of the `#[arg]` attributes above.
    fn default() -> Self {
        crate::defaults::parsed()
    }
}

impl FitConfig {
    /// Checks the settings.
    pub fn validate(&self) -> Result<()> {
        let bad = |what: String| Err(Error::Invalid(what));
        if self.steps == 0 || self.batch == 0 || self.val_every == 0 {
            return bad("steps, batch and val-every must be at least 1".into());
        }
        if !(self.lr.is_finite() && self.lr > 0.0) {
            return bad(format!("learning rate must be positive, got {}", self.lr));
        }
        if !(self.weight_decay.is_finite() && self.weight_decay >= 0.0) {
            return bad(format!(
                "weight decay must be >= 0, got {}",
                self.weight_decay
            ));
        }
        if !(self.clip_grad.is_finite() && self.clip_grad >= 0.0) {
            return bad(format!("clip-grad must be >= 0, got {}", self.clip_grad));
        }
        if !(0.0..1.0).contains(&self.val_fraction) {
            return bad(format!(
                "val-fraction must be in [0, 1), got {}",
                self.val_fraction
            ));
        }
        self.net().check()
    }

    /// The policy network's shape.
    pub fn net(&self) -> NetConfig {
        NetConfig {
            hidden: if self.linear {
                Vec::new()
            } else {
                self.hidden.clone()
            },
            ..NetConfig::default()
        }
    }

    /// These settings with a budget of `epochs` passes over `rows` rows instead of `steps`
    /// (how the IV learners' budgets are given).
    pub(crate) fn for_epochs(&self, epochs: usize, rows: usize) -> FitConfig {
        FitConfig {
            steps: (epochs * rows).div_ceil(self.batch.max(1)).max(1),
            ..self.clone()
        }
    }

    /// An Adam optimiser over `vs` with these settings.
    pub(crate) fn optimizer(&self, vs: &nn::VarStore) -> Result<Adam> {
        Adam::new(
            vs,
            OAdamConfig {
                weight_decay: self.weight_decay,
                decay_mode: self.decay_mode,
                clip_norm: self.clip_grad,
                ..OAdamConfig::adam(self.lr)
            },
        )
    }
}

/// Training rows as f32 tensors: observations already normalised.
pub struct Rows {
    /// Instruments `z = s_{t-H}`, normalised (n x obs_dim).
    pub z: Tensor,
    /// Observations `s_t`, normalised (n x obs_dim).
    pub obs: Tensor,
    /// Recorded (noisy) actions `a_t` (n x act_dim).
    pub act: Tensor,
    /// The expert's clean actions `a*_t` (n x act_dim), where the recording holds them: for
    /// the log's diagnostic error only; no objective and no selection sees them.
    pub expert: Option<Tensor>,
}

impl Rows {
    /// Builds rows from row-major f64 arrays (`z`, `obs`: n x obs_dim; `act`: n x act_dim).
    pub fn new(z: &[f64], obs: &[f64], act: &[f64], n: usize, normalizer: &Normalizer) -> Rows {
        let obs_dim = normalizer.dim() as i64;
        let act_dim = (act.len() / n.max(1)) as i64;
        Rows {
            z: normalizer.forward(&matrix(z, n as i64, obs_dim)),
            obs: normalizer.forward(&matrix(obs, n as i64, obs_dim)),
            act: matrix(act, n as i64, act_dim),
            expert: None,
        }
    }

    /// These rows with the expert's clean actions (`expert`: n x act_dim, row-major).
    pub fn with_expert(self, expert: &[f64]) -> Rows {
        let (n, d) = (self.act.size()[0], self.act.size()[1]);
        Rows {
            expert: Some(matrix(expert, n, d)),
            ..self
        }
    }

    /// Number of rows.
    pub fn len(&self) -> usize {
        self.act.size()[0] as usize
    }

    /// Whether there are no rows.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }
}

/// An `n x d` f32 tensor of row-major f64 numbers.
pub(crate) fn matrix(values: &[f64], n: i64, d: i64) -> Tensor {
    let values: Vec<f32> = values.iter().map(|&v| v as f32).collect();
    Tensor::of_slice(&values).view([n, d])
}

/// Mean squared error of `pred` against `target`, summed over action dimensions and
/// averaged over rows (the action error the paper reports).
pub(crate) fn mse(pred: &Tensor, target: &Tensor) -> Tensor {
    // torch's fused mean over all elements, times the width: one op each way instead of
    // four.
    pred.mse_loss(target, tch::Reduction::Mean) * pred.size()[1] as f64
}

/// Draws minibatch indices from a seeded stream (so runs repeat whatever else uses
/// torch's global generator).
pub(crate) struct Minibatches {
    rng: ChaCha8Rng,
    n: usize,
    batch: usize,
}

impl Minibatches {
    /// Batches of `batch` indices in `0..n`, drawn with replacement.
    pub fn new(n: usize, batch: usize, seed: u64) -> Minibatches {
        Minibatches {
            rng: ChaCha8Rng::seed_from_u64(seed),
            n,
            batch,
        }
    }

    /// The next batch, as an int64 tensor (batch).
    pub fn next(&mut self) -> Tensor {
        let idx: Vec<i64> = (0..self.batch)
            .map(|_| self.rng.gen_range(0..self.n) as i64)
            .collect();
        Tensor::of_slice(&idx)
    }
}

/// Initialises an MLP with [`crate::nn::nets::random_layers`], so the same seed gives the same network
/// whatever else uses torch's global generator.
pub(crate) fn seeded_init(mlp: &mut Mlp, seed: u64) -> Result<()> {
    let config = mlp.config();
    mlp.import(&crate::nn::nets::random_layers(
        &config.widths(mlp.in_dim(), mlp.out_dim()),
        seed,
    ))
}

/// One validation: the value early stopping minimises, and the BC error on held-out rows
/// (which guards against a run going astray).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Validation {
    /// The learner's own held-out objective (lower is better).
    pub objective: f64,
    /// Mean squared error of the policy against the recorded actions, held out.
    pub bc_mse: f64,
    /// Mean squared error against the expert's clean actions on the held-out rows, where
    /// the recording holds them: a diagnostic that no stopping or selection sees.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub expert_mse: Option<f64>,
}

/// What one learner implements for the fit loop.
pub(crate) trait Learner {
    /// One optimisation step on the minibatch `idx` (int64, batch); the training loss.
    fn step(&mut self, idx: &Tensor) -> Result<f64>;
    /// The learner's held-out objective, row by row (n_val): its mean is the objective,
    /// and paired differences between two weights give the standard error that
    /// [`Select::Path`] needs.
    fn objective_rows(&self) -> Tensor;
    /// The held-out rows.
    fn val(&self) -> &Rows;
    /// The policy network.
    fn policy(&mut self) -> &mut Mlp;
}

/// Validates `learner` on its held-out rows: the validation and the objective's rows (n_val).
fn validate(learner: &mut dyn Learner) -> (Validation, Tensor) {
    tch::no_grad(|| {
        let rows = learner.objective_rows().to_kind(Kind::Double);
        let objective = rows.mean(Kind::Double).double_value(&[]);
        let (bc_mse, expert_mse) = {
            let val = learner.val();
            let (obs, act) = (val.obs.shallow_clone(), val.act.shallow_clone());
            let expert = val.expert.as_ref().map(Tensor::shallow_clone);
            let pred = learner.policy().forward(&obs);
            (
                mse(&pred, &act).double_value(&[]),
                expert.map(|e| mse(&pred, &e).double_value(&[])),
            )
        };
        let val = Validation {
            objective,
            bc_mse,
            expert_mse,
        };
        (val, rows)
    })
}

/// Why a fit stopped.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Stop {
    /// It ran all its steps.
    Finished,
    /// The validation objective stopped improving.
    EarlyStopped,
    /// A loss became non-finite or the held-out BC error exploded; the best weights
    /// before that were kept.
    Diverged,
    /// Ctrl-C; the best weights so far were kept.
    Interrupted,
}

impl std::fmt::Display for Stop {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            Stop::Finished => "finished",
            Stop::EarlyStopped => "early-stopped",
            Stop::Diverged => "diverged",
            Stop::Interrupted => "interrupted",
        })
    }
}

/// What a fit did.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FitReport {
    /// Which stage ("bc", "doubil-stage1", ...).
    pub stage: String,
    /// Gradient steps taken.
    pub steps: usize,
    /// Step whose weights were kept (the last step for an average).
    pub best_step: usize,
    /// Validation at the kept weights.
    pub best: Validation,
    /// Why it stopped.
    pub stop: Stop,
    /// Wall time in seconds.
    pub wall_s: f64,
    /// Milliseconds per gradient step, over the whole run.
    pub ms_per_step: f64,
    /// With [`Select::Path`]: the budgets tried, their held-out scores and the one kept.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub path: Option<path::PathChoice>,
}

/// Where a fit reports: a JSON-lines log, a progress callback, and the Ctrl-C flag.
pub struct FitContext<'a> {
    /// JSON-lines training log (one object per validation).
    pub log: Option<&'a mut dyn Write>,
    /// Called after every validation with (stage, step, total steps, validation).
    pub progress: &'a dyn Fn(&str, usize, usize, &Validation),
    /// Set by a Ctrl-C handler; the fit stops at the next step and keeps its best weights.
    pub interrupted: &'a AtomicBool,
}

impl FitContext<'_> {
    /// A context that logs nothing and cannot be interrupted.
    pub fn quiet() -> FitContext<'static> {
        static NEVER: AtomicBool = AtomicBool::new(false);
        FitContext {
            log: None,
            progress: &|_, _, _, _| {},
            interrupted: &NEVER,
        }
    }
}

/// Which weights a fit returns.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "kebab-case")]
pub enum Select {
    /// The weights with the best held-out objective (early stopping after `patience`
    /// validations without improvement). Right where the objective is precise (BC's
    /// held-out error); wrong where its noise is as large as the differences it has to
    /// rank (an IV learner's projected error), since it then returns a random early step.
    Best,
    /// The whole step budget, then the average of the weights over its second half
    /// (tail or Polyak averaging): no noisy selection, and the averaging cancels the
    /// gradient noise that drives an ill-posed objective along its flat directions.
    Average,
    /// A ladder of budgets, 1, 2, 4, ... passes over the rows up to the step budget, each
    /// ending in the average over its second half; keeps the smallest budget whose held-out
    /// objective is within one standard error of the best (see [`path`]). The amount of
    /// regularisation is chosen from the data and fades as they grow.
    Path,
}

/// Steps between two weight snapshots of [`Select::Average`].
const AVERAGE_EVERY: usize = 10;

/// A running mean of weights, layer by layer (f64 sums of f32 weights).
struct WeightAverage {
    sums: Vec<(Vec<f64>, Vec<f64>)>,
    count: usize,
}

impl WeightAverage {
    fn new() -> WeightAverage {
        WeightAverage {
            sums: Vec::new(),
            count: 0,
        }
    }

    fn add(&mut self, layers: &[crate::nn::nets::Layer]) {
        if self.sums.is_empty() {
            self.sums = layers
                .iter()
                .map(|l| (vec![0.0; l.weight.len()], vec![0.0; l.bias.len()]))
                .collect();
        }
        for ((w, b), layer) in self.sums.iter_mut().zip(layers) {
            w.iter_mut()
                .zip(&layer.weight)
                .for_each(|(s, &v)| *s += v as f64);
            b.iter_mut()
                .zip(&layer.bias)
                .for_each(|(s, &v)| *s += v as f64);
        }
        self.count += 1;
    }

    /// The mean, shaped like `like`; `None` before the first snapshot.
    fn mean(&self, like: &[crate::nn::nets::Layer]) -> Option<Vec<crate::nn::nets::Layer>> {
        (self.count > 0).then(|| {
            let n = self.count as f64;
            like.iter()
                .zip(&self.sums)
                .map(|(l, (w, b))| crate::nn::nets::Layer {
                    weight: w.iter().map(|s| (s / n) as f32).collect(),
                    bias: b.iter().map(|s| (s / n) as f32).collect(),
                    ..l.clone()
                })
                .collect()
        })
    }
}

/// Factor by which the held-out BC error may grow over its best value before a run is
/// declared astray.
const ASTRAY: f64 = 10.0;

/// Passes over the training rows after which a fit validates even if its `val_every`
/// steps have not come: a small dataset is otherwise overfit before its first validation
/// (the lander's 5 demonstrations, about 800 training rows, pass 160 times in the default
/// 1000 steps at batch 128, and held-out BC error is then above the untrained network's).
/// From 6400 training rows on (every half-cheetah grid) the 1000 steps come first.
const VAL_PASSES: usize = 20;

#[derive(Serialize)]
struct LogRow<'a> {
    stage: &'a str,
    step: usize,
    /// Mean training loss since the last validation (none on a ladder's candidate rows).
    #[serde(skip_serializing_if = "Option::is_none")]
    train_loss: Option<f64>,
    val_objective: f64,
    val_bc_mse: f64,
    #[serde(skip_serializing_if = "Option::is_none")]
    val_expert_mse: Option<f64>,
    /// For a candidate of [`Select::Path`]: its budget in passes (the row scores its
    /// tail average, not the current weights).
    #[serde(skip_serializing_if = "Option::is_none")]
    candidate_epochs: Option<f64>,
    elapsed_s: f64,
}

impl FitContext<'_> {
    fn write(&mut self, row: &LogRow<'_>) -> Result<()> {
        if let Some(log) = self.log.as_mut() {
            let line = serde_json::to_string(row).map_err(|e| Error::Invalid(e.to_string()))?;
            writeln!(log, "{line}").map_err(|e| Error::io("training log", e))?;
        }
        Ok(())
    }
}

/// The fit loop: minibatch steps, validation every `val_every` steps, and at the end the
/// weights `select` picks: the best by validation objective, the average over the second
/// half of the budget, or the choice of a ladder of budgets ([`Select::Path`]). A run that
/// diverges (non-finite loss, held-out BC error grown [`ASTRAY`]-fold) returns the best
/// weights before that (the ladder's choice among the budgets it completed).
pub(crate) fn fit(
    learner: &mut dyn Learner,
    n_rows: usize,
    config: &FitConfig,
    select: Select,
    stage: &str,
    ctx: &mut FitContext<'_>,
) -> Result<FitReport> {
    if n_rows == 0 {
        return Err(Error::Invalid(format!("{stage}: no training rows")));
    }
    if config.batch > n_rows {
        return Err(Error::Invalid(format!(
            "{stage}: a minibatch of {} rows is more than the {n_rows} training rows (--batch)",
            config.batch
        )));
    }
    let val_every = config
        .val_every
        .min((VAL_PASSES * n_rows).div_ceil(config.batch))
        .max(1);
    let start = Instant::now();
    let mut batches = Minibatches::new(
        n_rows,
        config.batch,
        crate::seeds::derive(config.seed, stage, 1),
    );
    // The untrained network is no candidate: the first validation replaces it (on a few
    // noisy episodes it can score better than any trained one, and would be returned).
    let mut best = (validate(learner).0, 0usize, learner.policy().export());
    let mut best_bc = f64::INFINITY;
    let mut since_best = 0;
    let mut loss_sum = 0.0;
    let mut stop = Stop::Finished;
    let mut steps = 0;
    let mut average = WeightAverage::new();
    let average_from = config.steps / 2;
    let mut ladder =
        (select == Select::Path).then(|| path::Ladder::new(n_rows, config.batch, config.steps));
    while steps < config.steps {
        if ctx.interrupted.load(Ordering::Relaxed) {
            stop = Stop::Interrupted;
            break;
        }
        let loss = learner.step(&batches.next())?;
        steps += 1;
        if !loss.is_finite() {
            stop = Stop::Diverged;
            break;
        }
        loss_sum += loss;
        if select == Select::Average && steps > average_from && steps % AVERAGE_EVERY == 0 {
            average.add(&learner.policy().export());
        }
        if let Some(ladder) = ladder.as_mut() {
            let (snapshot, budget_ends) = ladder.after_step(steps);
            if snapshot {
                ladder.add(&learner.policy().export());
            }
            if budget_ends {
                let current = learner.policy().export();
                let tail = ladder.average(&current).unwrap_or_else(|| current.clone());
                learner.policy().import(&tail)?;
                let (val, rows) = validate(learner);
                learner.policy().import(&current)?;
                ctx.write(&LogRow {
                    stage,
                    step: steps,
                    train_loss: None,
                    val_objective: val.objective,
                    val_bc_mse: val.bc_mse,
                    val_expert_mse: val.expert_mse,
                    candidate_epochs: Some(ladder.epochs(steps)),
                    elapsed_s: start.elapsed().as_secs_f64(),
                })?;
                let finite = val.objective.is_finite() && val.bc_mse.is_finite();
                if finite {
                    ladder.record(steps, val, rows, tail);
                }
                if !finite {
                    stop = Stop::Diverged;
                    break;
                }
                if ladder.settled() && steps < config.steps {
                    stop = Stop::EarlyStopped;
                    break;
                }
            }
        }
        if steps % val_every == 0 || steps == config.steps {
            let (val, _) = validate(learner);
            ctx.write(&LogRow {
                stage,
                step: steps,
                train_loss: Some(loss_sum / val_every as f64),
                val_objective: val.objective,
                val_bc_mse: val.bc_mse,
                val_expert_mse: val.expert_mse,
                candidate_epochs: None,
                elapsed_s: start.elapsed().as_secs_f64(),
            })?;
            loss_sum = 0.0;
            (ctx.progress)(stage, steps, config.steps, &val);
            if !val.objective.is_finite() || val.bc_mse.is_nan() || val.bc_mse > ASTRAY * best_bc {
                stop = Stop::Diverged;
                break;
            }
            best_bc = best_bc.min(val.bc_mse);
            if best.1 == 0 || val.objective < best.0.objective {
                best = (val, steps, learner.policy().export());
                since_best = 0;
            } else {
                since_best += 1;
                if select == Select::Best && config.patience > 0 && since_best >= config.patience {
                    stop = Stop::EarlyStopped;
                    break;
                }
            }
        }
    }
    let mut path = None;
    let (kept_step, kept) = match (select, stop) {
        // The average of a finished (or interrupted) run.
        (Select::Average, Stop::Finished | Stop::Interrupted) if average.count > 0 => {
            learner
                .policy()
                .import(&average.mean(&best.2).expect("one snapshot"))?;
            (steps, validate(learner).0)
        }
        // The ladder's choice among the budgets it completed, however it stopped.
        (Select::Path, _) if ladder.as_ref().is_some_and(|l| l.choice().is_some()) => {
            let (step, val, layers, choice) = ladder
                .take()
                .and_then(path::Ladder::into_chosen)
                .expect("a candidate");
            learner.policy().import(&layers)?;
            path = Some(choice);
            (step, val)
        }
        _ => {
            learner.policy().import(&best.2)?;
            (best.1, best.0)
        }
    };
    if stop == Stop::Diverged && kept_step == 0 {
        return Err(Error::Diverged(format!(
            "{stage}: the loss became non-finite or exploded at step {steps}, before any \
             validated progress, so there are no weights to keep (are the data's numbers sane?)"
        )));
    }
    let wall_s = start.elapsed().as_secs_f64();
    Ok(FitReport {
        stage: stage.to_string(),
        steps,
        best_step: kept_step,
        best: kept,
        stop,
        wall_s,
        ms_per_step: 1e3 * wall_s / steps.max(1) as f64,
        path,
    })
}
