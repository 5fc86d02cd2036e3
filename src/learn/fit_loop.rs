//! The fit loop every learner runs: minibatch steps, validation on held-out rows, early
//! stopping, the divergence guard, the JSON-lines log, Ctrl-C, and the selection of the
//! weights returned.

use std::io::Write;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Instant;

use serde::{Deserialize, Serialize};
use tch::{Kind, Tensor};

use super::{mse, path, FitConfig, Minibatches, Rows, Select, WeightAverage, AVERAGE_EVERY};
use crate::error::{Error, Result};
use crate::nn::nets::Mlp;

/// One validation: the value early stopping minimises, and the BC error on held-out rows
/// (which guards against a run going astray).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Validation {
    /// The learner's own held-out objective (lower is better).
    pub objective: f64,
    /// Mean squared error of the policy against the recorded actions, held out (for
    /// DeepIV's model of the states: its mixture mean's against the recorded states).
    pub bc_mse: f64,
    /// Mean squared error against the expert's clean actions on the held-out rows, where
    /// the recording holds them: a diagnostic that no stopping or selection sees.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub expert_mse: Option<f64>,
}

/// `val 4.0367 (bc mse 3.6197)`, or `bc mse 3.6197` where a check skipped the objective.
impl std::fmt::Display for Validation {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        if self.objective.is_nan() {
            write!(f, "bc mse {:.4}", self.bc_mse)
        } else {
            write!(f, "val {:.4} (bc mse {:.4})", self.objective, self.bc_mse)
        }
    }
}

/// What one learner implements for the fit loop.
pub(crate) trait Learner {
    /// One optimisation step on the minibatch `idx` (int64, batch); the training loss.
    fn step(&mut self, idx: &Tensor) -> Result<f64>;
    /// The learner's held-out objective, row by row (n_val): its mean is the objective,
    /// and paired differences between two weights give the standard error that
    /// [`Select::Path`] needs.
    fn objective_rows(&self) -> Tensor;
    /// The network the fit trains (a policy, or DeepIV's model of the states) and the
    /// held-out rows.
    fn parts(&mut self) -> (&mut Mlp, &Rows);
    /// The network the fit trains.
    fn policy(&mut self) -> &mut Mlp {
        self.parts().0
    }
    /// The held-out rows.
    fn val(&mut self) -> &Rows {
        self.parts().1
    }
    /// Finishes averaged weights, just imported into [`Learner::policy`], before they are
    /// scored (a ladder's budget, [`Select::Average`]'s mean): by default nothing (DFIV
    /// refits its output layer on every training row for the averaged features).
    fn finish_average(&mut self) {}
    /// The network's held-out regression error and, where the rows hold the expert's
    /// clean actions, its error against them: by default the policy's mean squared error
    /// against the recorded actions of [`Learner::val`] (the log's `val_bc_mse`).
    fn held_out_error(&mut self) -> (f64, Option<f64>) {
        let val = self.val();
        let (obs, act) = (val.obs.shallow_clone(), val.act.shallow_clone());
        let expert = val.expert.as_ref().map(Tensor::shallow_clone);
        let pred = self.policy().forward(&obs);
        (
            mse(&pred, &act).double_value(&[]),
            expert.map(|e| mse(&pred, &e).double_value(&[])),
        )
    }
}

/// Validates `learner` on its held-out rows: the validation and the objective's rows (n_val).
fn validate(learner: &mut dyn Learner) -> (Validation, Tensor) {
    let rows = tch::no_grad(|| learner.objective_rows().to_kind(Kind::Double));
    let objective = rows.mean(Kind::Double).double_value(&[]);
    let val = Validation {
        objective,
        ..held_out(learner)
    };
    (val, rows)
}

/// The held-out errors alone, without the objective (NaN).
fn held_out(learner: &mut dyn Learner) -> Validation {
    let (bc_mse, expert_mse) = tch::no_grad(|| learner.held_out_error());
    Validation {
        objective: f64::NAN,
        bc_mse,
        expert_mse,
    }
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
    /// Milliseconds per gradient step, the step alone (drawing the minibatch, the loss, its
    /// gradient and the update): the rest of `wall_s` is validation and the selection's
    /// snapshots and scoring.
    pub ms_per_step: f64,
    /// With [`Select::Path`]: the budgets tried, their held-out scores and the one kept.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub path: Option<path::PathChoice>,
}

/// Where a fit reports: a JSON-lines log, a progress callback, and the Ctrl-C flag.
pub struct FitContext<'a> {
    /// JSON-lines training log (one object per validation).
    pub log: Option<&'a mut dyn Write>,
    /// Called with (stage, step, the stage's total steps, validation) at the stage's start
    /// (step 0, the untrained network), after every validation and after every budget of a
    /// ladder (the objective NaN at a periodic check once the ladder has scored a budget).
    pub progress: &'a (dyn Fn(&str, usize, usize, &Validation) + Sync),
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
    /// The held-out objective (none on a periodic check once a ladder scores the budgets).
    #[serde(skip_serializing_if = "Option::is_none")]
    val_objective: Option<f64>,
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
    // Each stage's progress starts at its own step 0 and budget.
    (ctx.progress)(stage, 0, config.steps, &best.0);
    let mut best_bc = f64::INFINITY;
    let mut since_best = 0;
    // The training loss summed since the last validation, and over how many steps.
    let (mut loss_sum, mut loss_steps) = (0.0, 0usize);
    let mut stop = Stop::Finished;
    let mut steps = 0;
    // Seconds in the gradient steps alone.
    let mut step_s = 0.0;
    let mut average = WeightAverage::new();
    let average_from = config.steps / 2;
    let mut ladder =
        (select == Select::Path).then(|| path::Ladder::new(n_rows, config.batch, config.steps));
    while steps < config.steps {
        if ctx.interrupted.load(Ordering::Relaxed) {
            stop = Stop::Interrupted;
            break;
        }
        let step_start = Instant::now();
        let loss = learner.step(&batches.next())?;
        step_s += step_start.elapsed().as_secs_f64();
        steps += 1;
        if !loss.is_finite() {
            stop = Stop::Diverged;
            break;
        }
        loss_sum += loss;
        loss_steps += 1;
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
                learner.finish_average();
                let tail = learner.policy().export();
                let (val, rows) = validate(learner);
                let obs = learner.val().obs.shallow_clone();
                let actions = tch::no_grad(|| learner.policy().forward(&obs));
                learner.policy().import(&current)?;
                ctx.write(&LogRow {
                    stage,
                    step: steps,
                    train_loss: None,
                    val_objective: Some(val.objective),
                    val_bc_mse: val.bc_mse,
                    val_expert_mse: val.expert_mse,
                    candidate_epochs: Some(ladder.epochs(steps)),
                    elapsed_s: start.elapsed().as_secs_f64(),
                })?;
                (ctx.progress)(stage, steps, config.steps, &val);
                let finite = val.objective.is_finite() && val.bc_mse.is_finite();
                if finite {
                    ladder.record(steps, val, rows, actions, tail);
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
            // Once the ladder has scored a budget, the objective is its business, at each
            // budget's end: a periodic check then takes the held-out errors alone (the
            // guard's and the log's), a forward pass over the held-out rows, where the
            // objective can cost many (DoubIL's: every pooled state of every row).
            let full = !ladder.as_ref().is_some_and(path::Ladder::scored);
            let val = if full {
                validate(learner).0
            } else {
                held_out(learner)
            };
            ctx.write(&LogRow {
                stage,
                step: steps,
                train_loss: Some(loss_sum / loss_steps as f64),
                val_objective: full.then_some(val.objective),
                val_bc_mse: val.bc_mse,
                val_expert_mse: val.expert_mse,
                candidate_epochs: None,
                elapsed_s: start.elapsed().as_secs_f64(),
            })?;
            (loss_sum, loss_steps) = (0.0, 0);
            (ctx.progress)(stage, steps, config.steps, &val);
            let astray = val.bc_mse.is_nan() || val.bc_mse > ASTRAY * best_bc;
            if astray || (full && !val.objective.is_finite()) {
                stop = Stop::Diverged;
                break;
            }
            best_bc = best_bc.min(val.bc_mse);
            if !full {
                continue;
            }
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
            learner.finish_average();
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
        ms_per_step: 1e3 * step_s / steps.max(1) as f64,
        path,
    })
}

#[cfg(test)]
mod tests;
