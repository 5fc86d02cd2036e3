//! How long an ill-posed fit runs, chosen from the data ([`super::Select::Path`]).
//!
//! The IV learners' objective, the projected error, does not see the directions of the
//! policy whose conditional mean given the instrument vanishes, so an unregularised fit
//! wanders along them and fits the recorded noise. Their regulariser is the number of
//! gradient steps from a fresh (small-output) network, Landweber-style, followed by the
//! average of the weights over the second half of the run. A fixed budget is a fixed
//! amount of regularisation: too much where the instrument is strong and the data many
//! (on the LQG system a linear policy does not get near the truth in 30 passes), too
//! little where they are weak. So the fit walks a ladder of budgets, 1, 2, 4, ... passes
//! over the training rows, each ending in its own tail average (the window between the
//! previous budget and this one is exactly its second half), scores each on the held-out
//! objective, and keeps the smallest budget whose objective is within one standard error
//! of the best one's (the one-standard-error rule of Breiman et al. 1984, as in
//! cross-validated ridge and lasso; DeepIV and DFIV likewise select on a held-out
//! projected loss). The standard error is that of the paired difference to the best
//! budget over blocks of consecutive held-out rows, so what two candidates share (the
//! noise in the recorded actions, most of the objective's variance) cancels, and the
//! short-range correlation of rows within an episode is kept.
//!
//! With more data the standard errors shrink, later budgets become distinguishable and the
//! regularisation fades: the choice follows the data instead of a constant.
//!
//! BC's fit is not a candidate. Kept unless the ladder's choice beat it by a standard
//! error (a pretest after Hausman's), it helped where BC's bias is small (the lander at
//! sigma 0.5), but the held-out objective need not see a large bias: on half-cheetah at
//! sigma 3 ResiduIL's scored BC (action error 21) level with its budgets (2.3), and kept it.

use serde::{Deserialize, Serialize};
use tch::{Kind, Tensor};

use super::{Validation, WeightAverage};
use crate::nn::nets::Layer;

/// Consecutive held-out rows per block of the standard error.
const BLOCK: i64 = 20;

/// Budgets in a row that leave the choice unchanged after which the ladder stops (a run of
/// four times the chosen budget). One is not enough: early in a fit the objective can sit
/// on a plateau (the LQG system's MLP ResiduIL: 0.057 and 0.051 at 1 and 2 passes, within
/// a standard error, then 0.002 at 4), and one budget stopped it there.
const PATIENCE: usize = 2;

/// Budgets the ladder tries at least (up to 16 passes), whatever it chose. Early in a fit
/// the objective can jump (the LQG system's MLP ResiduIL on one dataset: 0.027, 0.17 and
/// 0.019 at 1, 2 and 4 passes, then 0.002 at 8), and two budgets of patience after the
/// first kept one pass, 5x the error of the 16 it keeps now.
const MIN_BUDGETS: usize = 5;

/// One rung of the ladder: the tail average of one budget.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Candidate {
    /// The budget in gradient steps.
    pub steps: usize,
    /// The budget in passes over the training rows.
    pub epochs: f64,
    /// The held-out objective of its tail average.
    pub objective: f64,
    /// Standard error of its objective's difference to the best candidate's.
    pub se: f64,
    /// Held-out error against the expert's clean actions, where known (a diagnostic).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub expert_mse: Option<f64>,
    /// Mean squared change of the held-out actions from the previous budget's, summed over
    /// action dimensions (none for the first budget): how far the extra passes moved it.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub change: Option<f64>,
}

/// What a ladder chose, and from what.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PathChoice {
    /// The budgets tried, in order.
    pub candidates: Vec<Candidate>,
    /// Index of the one with the lowest held-out objective.
    pub best: usize,
    /// Index of the one kept: the smallest budget within one standard error of the best.
    pub chosen: usize,
}

/// The ladder's budgets in steps: `ceil(2^j n_rows / batch)` for j = 0, 1, ... below
/// `max_steps`, then `max_steps` itself. (Budgets of less than a pass were tried, from an
/// eighth: on the ant, where one pass is chosen, they score worse against the expert, 1.17
/// and 1.13 for an eighth and a quarter against 1.07, and their flat held-out objective
/// stops the ladder before it reaches one pass.)
pub(crate) fn budgets(n_rows: usize, batch: usize, max_steps: usize) -> Vec<usize> {
    let pass = n_rows.div_ceil(batch.max(1)).max(1);
    let mut out: Vec<usize> = (0..)
        .map(|j| pass << j)
        .take_while(|&s| s < max_steps)
        .collect();
    out.push(max_steps);
    out.dedup();
    out
}

/// One budget the ladder has scored.
struct Tried {
    /// The budget in steps.
    step: usize,
    val: Validation,
    /// The objective's rows (n_val, f64).
    rows: Tensor,
    /// The tail average's weights.
    layers: Vec<Layer>,
    /// [`Candidate::change`].
    change: Option<f64>,
}

/// The ladder as a fit walks it.
pub(crate) struct Ladder {
    budgets: Vec<usize>,
    rows_per_pass: f64,
    /// Where the current budget's averaging window starts (exclusive).
    window_start: usize,
    average: WeightAverage,
    tried: Vec<Tried>,
    /// The last candidate's held-out actions (n_val x act_dim), for the next one's change.
    last_actions: Option<Tensor>,
}

impl Ladder {
    /// A ladder for `n_rows` training rows in minibatches of `batch`, up to `max_steps`.
    pub fn new(n_rows: usize, batch: usize, max_steps: usize) -> Ladder {
        let budgets = budgets(n_rows, batch, max_steps);
        Ladder {
            window_start: budgets[0] / 2,
            budgets,
            rows_per_pass: n_rows as f64 / batch as f64,
            average: WeightAverage::new(),
            tried: Vec::new(),
            last_actions: None,
        }
    }

    /// A budget of `steps` in passes over the training rows.
    pub fn epochs(&self, steps: usize) -> f64 {
        steps as f64 / self.rows_per_pass
    }

    /// The next budget, if any is left.
    fn next_budget(&self) -> Option<usize> {
        self.budgets.get(self.tried.len()).copied()
    }

    /// Steps between two snapshots of the current window's average.
    fn every(&self) -> usize {
        let end = self.next_budget().unwrap_or(self.window_start);
        (end.saturating_sub(self.window_start) / 8).clamp(1, super::AVERAGE_EVERY)
    }

    /// After gradient step `step`: whether to add the current weights to the window's
    /// average, and whether a budget ends here.
    pub fn after_step(&self, step: usize) -> (bool, bool) {
        let snapshot =
            step > self.window_start && (step - self.window_start).is_multiple_of(self.every());
        (snapshot, self.next_budget() == Some(step))
    }

    /// Adds weights to the current window's average.
    pub fn add(&mut self, layers: &[Layer]) {
        self.average.add(layers);
    }

    /// The current window's average, shaped like `like`, to score as a candidate.
    pub fn average(&self, like: &[Layer]) -> Option<Vec<Layer>> {
        self.average.mean(like)
    }

    /// Records the scored average of the budget ending at `step`, with its held-out
    /// actions `actions` (n_val x act_dim), and opens the next window.
    pub fn record(
        &mut self,
        step: usize,
        val: Validation,
        rows: Tensor,
        actions: Tensor,
        layers: Vec<Layer>,
    ) {
        let change = self.last_actions.as_ref().map(|last| {
            (&actions - last)
                .square()
                .sum_dim_intlist(Some(&[1i64][..]), false, Kind::Double)
                .mean(Kind::Double)
                .double_value(&[])
        });
        self.tried.push(Tried {
            step,
            val,
            rows,
            layers,
            change,
        });
        self.last_actions = Some(actions);
        self.window_start = step;
        self.average = WeightAverage::new();
    }

    /// Whether a budget has been scored.
    pub fn scored(&self) -> bool {
        !self.tried.is_empty()
    }

    /// Whether the ladder is past its choice: it tried [`MIN_BUDGETS`] budgets, and the
    /// last [`PATIENCE`] left the one-standard-error choice where it was. A later budget changes it only by beating
    /// the chosen one by more than a standard error, which a fit past its best does not.
    pub fn settled(&self) -> bool {
        self.choice().is_some_and(|c| {
            c.chosen + PATIENCE < c.candidates.len() && c.candidates.len() >= MIN_BUDGETS
        })
    }

    /// The one-standard-error choice among the candidates so far; `None` before the first.
    pub fn choice(&self) -> Option<PathChoice> {
        let best = (0..self.tried.len()).min_by(|&i, &j| {
            self.tried[i]
                .val
                .objective
                .total_cmp(&self.tried[j].val.objective)
        })?;
        let best_rows = &self.tried[best].rows;
        let candidates: Vec<Candidate> = self
            .tried
            .iter()
            .map(|t| Candidate {
                steps: t.step,
                epochs: self.epochs(t.step),
                objective: t.val.objective,
                se: paired_se(&t.rows, best_rows),
                expert_mse: t.val.expert_mse,
                change: t.change,
            })
            .collect();
        let chosen = candidates
            .iter()
            .position(|c| c.objective - candidates[best].objective <= c.se)
            .unwrap_or(best);
        Some(PathChoice {
            candidates,
            best,
            chosen,
        })
    }

    /// The chosen candidate: its step, validation and weights, with the choice.
    pub fn into_chosen(mut self) -> Option<(usize, Validation, Vec<Layer>, PathChoice)> {
        let choice = self.choice()?;
        let t = self.tried.swap_remove(choice.chosen);
        Some((t.step, t.val, t.layers, choice))
    }
}

/// Standard error of `mean(a - b)` over rows `a`, `b` (n, f64), from the means of blocks of
/// [`BLOCK`] consecutive rows (a trailing partial block dropped; 0 with fewer than 2 blocks).
fn paired_se(a: &Tensor, b: &Tensor) -> f64 {
    let n = a.size()[0];
    let blocks = n / BLOCK;
    if blocks < 2 {
        return 0.0;
    }
    let means = (a - b)
        .narrow(0, 0, blocks * BLOCK)
        .view([blocks, BLOCK])
        .mean_dim(Some(&[1i64][..]), false, Kind::Double);
    means.std(true).double_value(&[]) / (blocks as f64).sqrt()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn budgets_double_from_one_pass_and_end_at_the_maximum() {
        assert_eq!(budgets(1000, 100, 100), vec![10, 20, 40, 80, 100]);
        assert_eq!(budgets(1000, 100, 80), vec![10, 20, 40, 80]);
        assert_eq!(budgets(1000, 100, 5), vec![5]);
    }

    fn ladder_with(objectives: &[f64], noise: f64) -> Ladder {
        let mut ladder = Ladder::new(1000, 100, 10 << objectives.len());
        // Rows share a large common noise (cancels in paired differences) plus a small
        // candidate-specific one of scale `noise`, both of mean zero, so each candidate's
        // objective is exactly its `o` (libtorch's generator is shared by the tests that
        // run at once: the draws, not the means, depend on which ran first).
        let centred = |t: Tensor| &t - t.mean(Kind::Double);
        let common = centred(Tensor::randn(&[2000], (Kind::Double, tch::Device::Cpu)) * 10.0);
        for (j, &o) in objectives.iter().enumerate() {
            let own = centred(Tensor::randn(&[2000], (Kind::Double, tch::Device::Cpu)) * noise);
            let rows = &common + o + own;
            let val = Validation {
                objective: rows.mean(Kind::Double).double_value(&[]),
                bc_mse: 0.0,
                expert_mse: None,
            };
            let actions = Tensor::zeros(&[2000, 1], (Kind::Float, tch::Device::Cpu));
            ladder.record(10 << j, val, rows, actions, Vec::new());
        }
        ladder
    }

    #[test]
    fn the_smallest_budget_within_one_standard_error_is_chosen() {
        // The paired standard error here is about 1 / sqrt(100 blocks * 20) * sqrt(2) ~ 0.03.
        let ladder = ladder_with(&[3.0, 2.0, 1.01, 1.0, 1.5], 1.0);
        let choice = ladder.choice().unwrap();
        assert_eq!(choice.best, 3, "{choice:?}");
        assert_eq!(choice.chosen, 2, "{choice:?}");
        assert!(choice.candidates[0].se > 0.01 && choice.candidates[0].se < 0.1);
        // Clearly separated candidates: the best is kept.
        let choice = ladder_with(&[3.0, 2.0, 1.5, 1.0], 1.0).choice().unwrap();
        assert_eq!((choice.best, choice.chosen), (3, 3), "{choice:?}");
    }

    #[test]
    fn each_budget_reports_how_far_its_held_out_actions_moved() {
        let mut ladder = Ladder::new(1000, 100, 40);
        let val = Validation {
            objective: 1.0,
            bc_mse: 0.0,
            expert_mse: None,
        };
        let rows = || Tensor::ones(&[40], (Kind::Double, tch::Device::Cpu));
        // Two rows of two action dimensions: (0, 0), (1, 2), then (1, 2), (1, 0).
        let actions = |v: [f32; 4]| Tensor::of_slice(&v).view([2, 2]);
        ladder.record(10, val, rows(), actions([0.0, 0.0, 1.0, 2.0]), Vec::new());
        ladder.record(20, val, rows(), actions([1.0, 2.0, 1.0, 0.0]), Vec::new());
        let c = ladder.choice().unwrap().candidates;
        assert_eq!(c[0].change, None);
        // Row 1 moved by 1 + 4, row 2 by 0 + 4: a mean of 4.5.
        assert!((c[1].change.unwrap() - 4.5).abs() < 1e-9, "{c:?}");
    }

    #[test]
    fn the_ladder_stops_two_budgets_after_its_choice_and_not_before_the_fifth() {
        assert!(!ladder_with(&[3.0, 2.0, 1.0], 1.0).settled());
        assert!(!ladder_with(&[3.0, 2.0, 1.0, 1.5], 1.0).settled());
        assert!(ladder_with(&[3.0, 2.0, 1.0, 1.5, 1.6], 1.0).settled());
        // New bests within the noise of the chosen budget do not keep it going...
        assert!(ladder_with(&[3.0, 2.0, 1.0, 0.999, 0.998], 1.0).settled());
        // ...a clearly better one does.
        assert!(!ladder_with(&[3.0, 2.0, 1.0, 1.5, 0.9], 1.0).settled());
        // A choice of the first budget still looks as far as the fifth.
        assert!(!ladder_with(&[1.0, 3.0, 2.0, 2.5], 1.0).settled());
        assert!(ladder_with(&[1.0, 3.0, 2.0, 2.5, 2.6], 1.0).settled());
    }
}
