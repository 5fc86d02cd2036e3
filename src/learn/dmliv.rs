//! DML-IV (Shao, Soleymani, Quinzan and Kwiatkowska, ICML 2024): the two-stage IV
//! regression of DeepIV with both first-stage models cross-fitted, and the recorded
//! actions replaced by their conditional mean given the instrument.
//!
//! Two nuisances, `z = s_{t-H}` (or a history), states normalised:
//!
//! ```text
//! m(z)       = E[a_t | z]         a regression network on the instrument (BC's fit, z in)
//! P(s_t | z)                       DeepIV's mixture density network
//! ```
//!
//! The training rows are cut into F contiguous folds (episodes in recorded order). For
//! fold k both nuisances are fitted on the other F - 1 folds (each stopped early on the
//! held-out episodes) and evaluated on fold k only: `m^_{-k}(z_i)` and K states
//! `s~ ~ P^_{-k}(. | z_i)` per row. Stage 2 is DoubIL's double-sample loss
//! ([`super::doubil::stage2`]) with `m^` as the target:
//!
//! ```text
//! L(pi) = mean_i (m^(z_i) - E^_A[pi(s~) | z_i]) . (m^(z_i) - E^_B[pi(s~) | z_i])
//! ```
//!
//! unbiased for `|m^(z) - E^[pi(s~) | z]|^2`, the loss the paper's code trains. Since
//! `E[a | z] = E[pi*(s) | z]` for a valid instrument (`E[u | z] = 0`), the target holds
//! none of the action noise, so the gradient's variance is smaller than with `a`; the
//! cross-fit keeps each row's own noise out of its `m^` (fitted on the row, the regression
//! would hold a share of it, as the projection's in-sample score did). At the causal
//! policy the loss's value is first-order insensitive to errors in either nuisance (its
//! derivatives in `m` and in `P` both carry the factor `m - E[pi* | z] = 0`), but its
//! minimiser is not: an error `dm` in `m^` moves it to the policy with
//! `E^[pi(s~) | z] = m + dm`, so the regression's own bias (early stopping keeps it
//! smooth) passes into the policy. DeepIV's target, the recorded action, has no such
//! nuisance (`E|a - g|^2 = E|a - m|^2 + E|m - g|^2`: the same minimiser): DML-IV trades
//! the noise in the target for the bias of `m^`.
//!
//! The held-out rows keep their recorded actions: the ladder scores each budget on the
//! held-out projected error `|a - E^[pi(s~) | z]|^2` (DeepIV's criterion), its draws from
//! the fold models (a contiguous block of held-out rows for each). Stage 2 starts from a
//! fresh network. No simulator is needed: any recording trains.

use serde::{Deserialize, Serialize};
use tch::Tensor;

use super::bc::{self, Trained};
use super::deepiv::{self, DeepivConfig};
use super::doubil::{self, DoubilConfig};
use super::{Fit, FitContext, FitReport, Rows};
use crate::error::{Error, Result};

/// DML-IV's own settings; its model of the states takes DeepIV's ([`DeepivConfig`]),
/// stage 2 DoubIL's ([`DoubilConfig`]).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, clap::Args)]
pub struct DmlivConfig {
    /// Folds of DML-IV's cross-fit: each fold's nuisances (`E[a | z]` and `P(s_t | z)`)
    /// are fitted on the other folds, so a fit costs this many first stages.
    #[arg(long = "dmliv-folds", default_value_t = 2)]
    pub folds: usize,
}

crate::defaults::default_from_args!(DmlivConfig);

impl DmlivConfig {
    /// Checks the settings.
    pub fn validate(&self) -> Result<()> {
        crate::defaults::check_range("dmliv-folds", self.folds, 2..=20)
    }
}

/// The outcome of DML-IV: the stage-2 policy and what each first stage did.
pub struct Dmliv {
    /// Stage 2's policy network.
    pub trained: Trained,
    /// The first stages, fold by fold: the regression of the actions, then the model of
    /// the states.
    pub nuisances: Vec<FitReport>,
    /// States drawn from the fold models (train and validation).
    pub fresh_states: usize,
}

/// Rows whose inputs are their instruments: a regression of the actions on `z`.
fn on_instrument(rows: &Rows) -> Rows {
    Rows {
        z: rows.z.shallow_clone(),
        obs: rows.z.shallow_clone(),
        act: rows.act.shallow_clone(),
        expert: None,
    }
}

/// Runs the cross-fitted first stages and stage 2 on the training and held-out rows.
pub fn train(
    data: Fit<'_>,
    doubil: &DoubilConfig,
    states: &DeepivConfig,
    config: &DmlivConfig,
    ctx: &mut FitContext<'_>,
) -> Result<Dmliv> {
    deepiv::fresh_stage2_only(doubil, "DML-IV")?;
    if doubil.anchor > 0.0 {
        return Err(Error::Invalid(
            "DML-IV's stage 2 targets E[a | z], not the recorded actions: --anchor is DoubIL's"
                .into(),
        ));
    }
    let k = doubil.pool_size();
    let (train, val, fit_config) = (data.train, data.val, data.config);
    let (state_reports, [train_draws, val_draws]) = deepiv::cross_fitted_states(
        data,
        states,
        config.folds,
        ["dmliv-states", "dmliv-draws"],
        k,
        ctx,
    )?;
    let cuts = deepiv::bounds(train.len() as i64, config.folds as i64);
    let mut nuisances = Vec::new();
    let mut targets = Vec::new();
    for (fold, states_report) in state_reports.into_iter().enumerate() {
        let (lo, hi) = (cuts[fold], cuts[fold + 1]);
        let m = bc::train(
            Fit {
                train: &on_instrument(&deepiv::outside(train, lo, hi)),
                val: &on_instrument(val),
                config: fit_config,
            },
            &format!("dmliv-actions-{fold}"),
            ctx,
        )?;
        targets.push(tch::no_grad(|| {
            m.pi.forward(&train.z.narrow(0, lo, hi - lo))
        }));
        nuisances.push(m.report);
        nuisances.push(states_report);
    }
    let target_rows = Rows {
        z: train.z.shallow_clone(),
        obs: train.obs.shallow_clone(),
        act: Tensor::cat(&targets, 0),
        expert: train.expert.as_ref().map(Tensor::shallow_clone),
    };
    let fresh = [(&target_rows, train_draws), (val, val_draws)];
    let trained = doubil::stage2("dmliv", fresh, None, fit_config, doubil, ctx)?;
    Ok(Dmliv {
        trained,
        nuisances,
        fresh_states: (train.len() + val.len()) * k,
    })
}
