//! DeepIV (Hartford, Lewis, Leyton-Brown and Taddy, ICML 2017): the estimator DoubIL
//! extends, with the simulator replaced by a model of the states learned from the data.
//!
//! Stage 1 is a mixture density network for `P(s_t | z)`, `z = s_{t-H}`, both normalised:
//!
//! ```text
//! (l, mu, log_sd) = g(z)               l: n x M,  mu, log_sd: n x M x d (diagonal)
//! NLL = -mean_rows log sum_m softmax(l)_m N(s_t; mu_m, diag(exp(2 log_sd_m)))
//! ```
//!
//! fitted by the shared fit loop and stopped early on the held-out NLL (a proper scoring
//! rule: unlike an IV objective, precise enough to rank single checkpoints). Stage 2 is
//! DoubIL's, with its settings and ladder ([`super::doubil::stage2`]): K states per row
//! drawn from the model instead of resimulated. Beside DoubIL it measures what
//! resimulation is worth (exact draws from the true `P(s_t | z)` against learned ones),
//! and it needs no simulator state: it trains on any recording, one made outside causil
//! included. On a linear-Gaussian system (the LQG one) one component is exact.
//!
//! A model fitted on the rows it then draws for holds a share of each row's own noise in
//! its draws, the dependence the instrument is there to cut. With `--deepiv-folds F > 1`
//! the model is cross-fitted: each fold's training rows (and a block of the held-out rows)
//! draw from a model fitted on the other folds, as DML-IV's do ([`cross_fitted_states`]).
//!
//! Stage 2 starts from a fresh network: there is no BC fit to start from.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::StandardNormal;
use serde::{Deserialize, Serialize};
use tch::{Kind, Tensor};

use super::bc::Trained;
use super::doubil::{self, DoubilConfig, Stage2Init};
use super::{
    fit, mse, seeded_net, tensor_by_chunks, Fit, FitContext, FitReport, Learner, Rows, Select,
};
use crate::error::{Error, Result};
use crate::nn::nets::Mlp;
use crate::nn::optim::Adam;
use crate::seeds;

/// Bounds of a component's log standard deviation (normalised states: the data's own
/// spread is about 1).
const LOG_SD: (f64, f64) = (-7.0, 2.0);

/// DeepIV's own settings; stage 2 takes DoubIL's ([`DoubilConfig`]), the networks and
/// optimiser the shared [`FitConfig`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, clap::Args)]
pub struct DeepivConfig {
    /// Mixture components of DeepIV's model of the states `P(s_t | s_{t-H})`.
    #[arg(long = "deepiv-components", default_value_t = 5)]
    pub components: usize,
    /// Folds of the model of the states: with F > 1 each training row's states are drawn
    /// from a model fitted on the other folds, so that none holds a share of the row's own
    /// noise (1: one model fitted on every row, as Hartford et al.).
    #[arg(id = "deepiv_folds", long = "deepiv-folds", default_value_t = 1)]
    #[serde(default = "one_fold", skip_serializing_if = "is_one_fold")]
    pub folds: usize,
}

/// One model of the states fitted on every row (files written before the setting).
fn one_fold() -> usize {
    1
}

/// Whether the model of the states is not cross-fitted (the field is then left out, so
/// that settings and their hashes from before it stay as they were).
fn is_one_fold(folds: &usize) -> bool {
    *folds == 1
}

crate::defaults::default_from_args!(DeepivConfig);

impl DeepivConfig {
    /// Checks the settings.
    pub fn validate(&self) -> Result<()> {
        crate::defaults::check_range("deepiv-components", self.components, 1..=64)?;
        crate::defaults::check_range("deepiv-folds", self.folds, 1..=20)
    }
}

/// The mixture's parameters for a batch of instruments.
struct Mixture {
    /// Log weights, `n x M`.
    log_w: Tensor,
    /// Means, `n x M x d`.
    mu: Tensor,
    /// Log standard deviations, `n x M x d`.
    log_sd: Tensor,
}

/// The model of the states and the rows it is fitted on.
struct StateModel<'a> {
    g: Mlp,
    opt: Adam,
    components: i64,
    /// Length of a state `s_t` (the instrument may be longer: a history).
    state_dim: i64,
    train: &'a Rows,
    val: &'a Rows,
}

impl StateModel<'_> {
    /// The mixture at instruments `z` (n x z_dim).
    fn mixture(&self, z: &Tensor) -> Mixture {
        let (n, d, m) = (z.size()[0], self.state_dim, self.components);
        let out = self.g.forward(z);
        Mixture {
            log_w: out.narrow(1, 0, m).log_softmax(1, Kind::Float),
            mu: out.narrow(1, m, m * d).view([n, m, d]),
            log_sd: out
                .narrow(1, m + m * d, m * d)
                .view([n, m, d])
                .clamp(LOG_SD.0, LOG_SD.1),
        }
    }

    /// The negative log-likelihood of states `s` (n x d) at instruments `z`, per row (n).
    fn nll_rows(&self, z: &Tensor, s: &Tensor) -> Tensor {
        let mix = self.mixture(z);
        let standard = (s.unsqueeze(1) - &mix.mu) / mix.log_sd.exp();
        let log_density =
            (standard.square() * -0.5 - &mix.log_sd - 0.5 * (2.0 * std::f64::consts::PI).ln())
                .sum_dim_intlist(Some(&[2i64][..]), false, Kind::Float);
        -(mix.log_w + log_density).logsumexp(&[1i64][..], false)
    }

    /// `k` draws from the model at each instrument of `z` (n x d): `n x k x d`, from a
    /// stream seeded `seed` (row by row, so the draws do not depend on torch's generator).
    fn sample(&self, z: &Tensor, k: usize, seed: u64) -> Result<Tensor> {
        let (n, d, m) = (
            z.size()[0] as usize,
            self.state_dim as usize,
            self.components as usize,
        );
        let host = |t: &Tensor| Vec::<f32>::from(&t.contiguous().view([-1]));
        let (w, mu, sd) = {
            let mix = tch::no_grad(|| self.mixture(z));
            (
                host(&mix.log_w.exp()),
                host(&mix.mu),
                host(&mix.log_sd.exp()),
            )
        };
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let draws = tensor_by_chunks(n, k * d, |rows, out| {
            let mut out = out.iter_mut();
            for i in rows {
                let weights = &w[i * m..(i + 1) * m];
                for _ in 0..k {
                    let u: f32 = rng.gen();
                    let mut c = 0;
                    let mut cum = weights[0];
                    while u > cum && c + 1 < m {
                        c += 1;
                        cum += weights[c];
                    }
                    let at = (i * m + c) * d;
                    for (j, to) in out.by_ref().take(d).enumerate() {
                        let eps: f32 = rng.sample(StandardNormal);
                        *to = mu[at + j] + sd[at + j] * eps;
                    }
                }
            }
            Ok(())
        });
        Ok(draws?.view([n as i64, k as i64, d as i64]))
    }
}

impl Learner for StateModel<'_> {
    fn step(&mut self, idx: &Tensor) -> Result<f64> {
        let z = self.train.z.index_select(0, idx);
        let s = self.train.obs.index_select(0, idx);
        let loss = self.nll_rows(&z, &s).mean(Kind::Float);
        self.opt.backward_step(&loss);
        Ok(loss.double_value(&[]))
    }

    /// The held-out NLL per row.
    fn objective_rows(&self) -> Tensor {
        self.nll_rows(&self.val.z, &self.val.obs)
    }

    fn parts(&mut self) -> (&mut Mlp, &Rows) {
        (&mut self.g, self.val)
    }

    /// The mixture mean's squared error against the held-out states (no expert here).
    fn held_out_error(&mut self) -> (f64, Option<f64>) {
        let mix = self.mixture(&self.val.z);
        let mean = (mix.log_w.exp().unsqueeze(2) * &mix.mu).sum_dim_intlist(
            Some(&[1i64][..]),
            false,
            Kind::Float,
        );
        (mse(&mean, &self.val.obs).double_value(&[]), None)
    }
}

/// Refuses `--stage2-init bc` for `learner`, whose stage 2 has no BC fit to start from.
pub(crate) fn fresh_stage2_only(doubil: &DoubilConfig, learner: &str) -> Result<()> {
    if doubil.stage2_init == Stage2Init::Bc {
        return Err(Error::Invalid(format!(
            "{learner}'s stage 2 starts from a fresh network: it fits no BC to start from \
             (--stage2-init bc is DoubIL's)"
        )));
    }
    Ok(())
}

/// Fits the model of the states `P(s_t | z)` on `data.train` (initialised from
/// `init_seed`, stopped early on `data.val`'s NLL, logged as `stage`), then draws `k` states at each of the
/// two instrument sets `at` (`n_i x z_dim`, each with its stream's seed): `n_i x k x d`.
pub(crate) fn fit_and_draw(
    data: Fit<'_>,
    config: &DeepivConfig,
    stage: &str,
    init_seed: u64,
    at: [(&Tensor, u64); 2],
    k: usize,
    ctx: &mut FitContext<'_>,
) -> Result<(FitReport, [Tensor; 2])> {
    let (train, val, fit_config) = (data.train, data.val, data.config);
    let (d, z_dim) = (train.obs.size()[1], train.z.size()[1]);
    let m = config.components as i64;
    let (vs, g) = seeded_net(
        z_dim as usize,
        (m * (1 + 2 * d)) as usize,
        &fit_config.net(),
        init_seed,
    )?;
    let opt = fit_config.optimizer(&vs)?;
    let mut model = StateModel {
        g,
        opt,
        components: m,
        state_dim: d,
        train,
        val,
    };
    let report = fit(
        &mut model,
        train.len(),
        fit_config,
        Select::Best,
        stage,
        ctx,
    )?;
    let [a, b] = at;
    Ok((
        report,
        [model.sample(a.0, k, a.1)?, model.sample(b.0, k, b.1)?],
    ))
}

/// The outcome of DeepIV: the stage-2 policy and what each stage did.
pub struct Deepiv {
    /// Stage 2's policy network.
    pub trained: Trained,
    /// Stage 1: the models of the states, fold by fold.
    pub stage1: Vec<FitReport>,
    /// States drawn from the model (train and validation).
    pub fresh_states: usize,
}

/// Runs both stages on the training and held-out rows; `doubil` holds stage 2's settings.
pub fn train(
    data: Fit<'_>,
    doubil: &DoubilConfig,
    config: &DeepivConfig,
    ctx: &mut FitContext<'_>,
) -> Result<Deepiv> {
    fresh_stage2_only(doubil, "DeepIV")?;
    let k = doubil.pool_size();
    let (train, val, fit_config) = (data.train, data.val, data.config);
    let (stage1, [train_draws, val_draws]) = cross_fitted_states(
        data,
        config,
        config.folds,
        ["deepiv-stage1", "deepiv-draws"],
        k,
        ctx,
    )?;
    let fresh = [(train, train_draws), (val, val_draws)];
    let trained = doubil::stage2("deepiv", fresh, None, fit_config, doubil, ctx)?;
    Ok(Deepiv {
        trained,
        stage1,
        fresh_states: (train.len() + val.len()) * k,
    })
}

/// `parts + 1` boundaries cutting `0..n` into contiguous blocks of nearly equal length.
pub(crate) fn bounds(n: i64, parts: i64) -> Vec<i64> {
    (0..=parts).map(|k| k * n / parts).collect()
}

/// The rows of `rows` outside the block `lo..hi`.
pub(crate) fn outside(rows: &Rows, lo: i64, hi: i64) -> Rows {
    let cpu = (Kind::Int64, tch::Device::Cpu);
    let rest = Tensor::cat(
        &[
            Tensor::arange(lo, cpu),
            Tensor::arange_start(hi, rows.len() as i64, cpu),
        ],
        0,
    );
    rows.select(&rest)
}

/// `k` states for every training and held-out row (`n x k x d` each), from models of
/// the states cross-fitted over `folds` contiguous folds of the training rows: fold f's
/// rows, and the f-th block of the held-out rows, draw from the model fitted on the
/// training rows outside fold f (stage `<names[0]>-<f>`, draws seeded `names[1]`, streams
/// 2f and 2f + 1); each model stops early on all the held-out rows. With one fold, one
/// model fitted on every training row draws for all (stage `names[0]`, streams 0 and 1).
pub(crate) fn cross_fitted_states(
    data: Fit<'_>,
    config: &DeepivConfig,
    folds: usize,
    names: [&str; 2],
    k: usize,
    ctx: &mut FitContext<'_>,
) -> Result<(Vec<FitReport>, [Tensor; 2])> {
    let (train, val, fit_config) = (data.train, data.val, data.config);
    let seed = |name: &str, stream: u64| seeds::derive(fit_config.seed, name, stream);
    let [stage, draws] = names;
    if folds == 1 {
        let (report, drawn) = fit_and_draw(
            data,
            config,
            stage,
            seed(stage, 0),
            [(&train.z, seed(draws, 0)), (&val.z, seed(draws, 1))],
            k,
            ctx,
        )?;
        return Ok((vec![report], drawn));
    }
    let (n, n_val) = (train.len() as i64, val.len() as i64);
    let parts = folds as i64;
    if n < parts || n_val < parts {
        return Err(Error::Invalid(format!(
            "{folds} folds need at least {folds} training and held-out rows, got {n} and \
             {n_val}"
        )));
    }
    let (cuts, val_cuts) = (bounds(n, parts), bounds(n_val, parts));
    let mut reports = Vec::new();
    // Each fold's draws go to their rows of one tensor, not to a list joined at the end.
    let pool = |rows: &Rows| {
        Tensor::zeros(
            &[rows.len() as i64, k as i64, rows.obs.size()[1]],
            (Kind::Float, tch::Device::Cpu),
        )
    };
    let (train_draws, val_draws) = (pool(train), pool(val));
    for fold in 0..folds {
        let (lo, hi) = (cuts[fold], cuts[fold + 1]);
        let (val_lo, val_hi) = (val_cuts[fold], val_cuts[fold + 1]);
        let stage = format!("{stage}-{fold}");
        let stream = 2 * fold as u64;
        let (report, [fold_draws, val_fold_draws]) = fit_and_draw(
            Fit {
                train: &outside(train, lo, hi),
                ..data
            },
            config,
            &stage,
            seed(&stage, 0),
            [
                (&train.z.narrow(0, lo, hi - lo), seed(draws, stream)),
                (
                    &val.z.narrow(0, val_lo, val_hi - val_lo),
                    seed(draws, stream + 1),
                ),
            ],
            k,
            ctx,
        )?;
        reports.push(report);
        train_draws.narrow(0, lo, hi - lo).copy_(&fold_draws);
        val_draws
            .narrow(0, val_lo, val_hi - val_lo)
            .copy_(&val_fold_draws);
    }
    Ok((reports, [train_draws, val_draws]))
}

#[cfg(test)]
mod tests;
