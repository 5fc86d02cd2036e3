//! ResiduIL: instrumental-variable regression as a game, offline.
//!
//! ```text
//! min_pi max_f  E[ 2 (a_t - pi(s_t)) . f(z) - |f(z)|^2 ]      z = s_{t-H}
//! ```
//!
//! For a fixed `pi` the best adversary is `f(z) = E[a_t - pi(s_t) | z]`, and the game's
//! value is then the projected error `E_z[|E[a_t - pi(s_t) | z]|^2]`. Both players are
//! MLPs; the game is solved with optimistic Adam (simultaneous gradient descent-ascent
//! cycles on such games). As in the paper, the adversary carries a penalty on the norm of
//! its outputs, and the policy's loss may carry a BC term (off by default).
//!
//! Regularisation, as for DoubIL's stage 2 (see there for why not towards BC): the policy
//! starts from a fresh network and the number of game steps is chosen by the ladder of
//! [`super::path`] on the held-out projected error (a cross-fitted ridge regression of the
//! residuals on the instrument, [`Projection`]). The learning rate is ten times the
//! paper's: with the paper's and OAdam's `beta2 = 0.01` (nearly sign descent) a linear
//! policy on the LQG system needs four times the passes to reach the truth (the figures
//! are in results/README.md, "Why the defaults are what they are"). The paper's BC term
//! pulls the policy towards BC's
//! biased `E[a | s]`; its selection, the best single validation (`--residuil-select
//! best`), is as noisy as DoubIL's.

use serde::{Deserialize, Serialize};
use tch::{Kind, Tensor};

use super::bc::Trained;
use super::projection::Projection;
use super::{fit, seeded_net, seeded_policy, Fit, FitContext, Learner, Rows, Select};
use crate::error::{Error, Result};
use crate::nn::nets::{Mlp, NetConfig};
use crate::nn::optim::{OAdam, OAdamConfig};
use crate::seeds;

/// ResiduIL's own settings; from the shared [`FitConfig`] it takes the batch, policy
/// shape, validation and seed, but not the steps, Adam learning rate or weight decay.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, clap::Args)]
pub struct ResiduilConfig {
    /// OAdam learning rate of both players (paper: 5e-5, which a linear policy needs
    /// thousands of passes to converge with; the number of steps, chosen by the ladder, is
    /// the regulariser).
    #[arg(long, default_value_t = 5e-4)]
    pub game_lr: f64,
    /// OAdam's first-moment decay (paper: 0).
    #[arg(long, default_value_t = 0.0)]
    pub game_beta1: f64,
    /// OAdam's second-moment decay (paper: 0.01).
    #[arg(long, default_value_t = 0.01)]
    pub game_beta2: f64,
    /// Penalty on the norm of the adversary's outputs over a minibatch (paper: 1e-3).
    #[arg(long, default_value_t = 1e-3)]
    pub f_norm_penalty: f64,
    /// Weight of a BC term in the policy's loss (paper: 5e-2, 0 on the legged robots; off:
    /// it pulls the policy towards BC's biased E[a | s]).
    #[arg(long, default_value_t = 0.0)]
    pub bc_reg: f64,
    /// Hidden layer widths of the adversary f (the flag with no widths: a linear adversary).
    #[arg(long, num_args = 0.., value_delimiter = ',', default_value = "256,256")]
    pub adversary_hidden: Vec<usize>,
    /// Passes of the game over the training rows (each step moves both players once): the
    /// largest budget of the ladder (with `--residuil-select path`), or the budget.
    #[arg(long, default_value_t = 512)]
    pub game_epochs: usize,
    /// Which policy weights the game returns: the ladder's choice of budget by the held-out
    /// projected error (one-standard-error rule), the average over the second half of the
    /// whole budget, or the best single validation (noisy; the paper has none).
    #[arg(
        id = "residuil_select",
        long = "residuil-select",
        value_enum,
        default_value = "path"
    )]
    pub select: Select,
}

crate::defaults::default_from_args!(ResiduilConfig);

impl ResiduilConfig {
    fn oadam(&self) -> OAdamConfig {
        OAdamConfig {
            lr: self.game_lr,
            betas: (self.game_beta1, self.game_beta2),
            ..OAdamConfig::default()
        }
    }

    /// Checks the settings.
    pub fn validate(&self) -> Result<()> {
        self.oadam().check()?;
        if self.game_epochs == 0 {
            return Err(Error::Invalid("game-epochs must be at least 1".into()));
        }
        for (name, v) in [
            ("f-norm-penalty", self.f_norm_penalty),
            ("bc-reg", self.bc_reg),
        ] {
            if !(v.is_finite() && v >= 0.0) {
                return Err(Error::Invalid(format!("{name} must be >= 0, got {v}")));
            }
        }
        NetConfig {
            hidden: self.adversary_hidden.clone(),
            ..NetConfig::default()
        }
        .check()
    }
}

struct Game<'a> {
    pi: Mlp,
    f: Mlp,
    opt_pi: OAdam,
    opt_f: OAdam,
    config: &'a ResiduilConfig,
    train: &'a Rows,
    val: &'a Rows,
    /// The held-out rows' projection on their instruments.
    projection: Projection,
}

/// Sums over action dimensions, averages over rows: `mean_rows sum_dims x` (b x act_dim).
fn row_mean(x: Tensor) -> Tensor {
    x.sum_dim_intlist(Some(&[1i64][..]), false, Kind::Float)
        .mean(Kind::Float)
}

impl Learner for Game<'_> {
    fn step(&mut self, idx: &Tensor) -> Result<f64> {
        let obs = self.train.obs.index_select(0, idx);
        let z = self.train.z.index_select(0, idx);
        let act = self.train.act.index_select(0, idx);

        // The policy's move against the current adversary.
        self.opt_pi.zero_grad();
        let residual = &act - self.pi.forward(&obs);
        let f_z = tch::no_grad(|| self.f.forward(&z));
        let game = row_mean(2.0 * &residual * &f_z);
        let loss_pi = if self.config.bc_reg > 0.0 {
            game + self.config.bc_reg * row_mean(residual.square())
        } else {
            game
        };
        loss_pi.backward();
        self.opt_pi.step();

        // The adversary's move against the updated policy.
        self.opt_f.zero_grad();
        let residual = tch::no_grad(|| &act - self.pi.forward(&obs));
        let f_z = self.f.forward(&z);
        let value = row_mean(2.0 * &residual * &f_z - f_z.square());
        let loss_f = -&value + self.config.f_norm_penalty * f_z.norm();
        loss_f.backward();
        self.opt_f.step();
        Ok(value.double_value(&[]))
    }

    /// The objective is the held-out projected error with `E[a - pi(s) | z]` estimated by
    /// a cross-fitted ridge regression on the instrument ([`Projection`]). The game's
    /// value against the current adversary is not used: it is only a lower bound, smallest
    /// where the adversary is weakest (at the start).
    fn objective_rows(&self) -> Tensor {
        self.projection.policy_rows(&self.pi, self.val)
    }

    fn parts(&mut self) -> (&mut Mlp, &Rows) {
        (&mut self.pi, self.val)
    }
}

/// Solves the game on `data.train`, validating on `data.val`.
pub fn train(data: Fit<'_>, config: &ResiduilConfig, ctx: &mut FitContext<'_>) -> Result<Trained> {
    let (train, val, fit_config) = (data.train, data.val, data.config);
    let (vs, pi) = seeded_policy(train, fit_config, "residuil-pi")?;
    let adversary = NetConfig {
        hidden: config.adversary_hidden.clone(),
        ..NetConfig::default()
    };
    let (vs_f, f) = seeded_net(
        train.z.size()[1] as usize,
        train.act.size()[1] as usize,
        &adversary,
        seeds::derive(fit_config.seed, "residuil-f", 0),
    )?;
    let mut game = Game {
        opt_pi: OAdam::new(&vs, config.oadam())?,
        opt_f: OAdam::new(&vs_f, config.oadam())?,
        pi,
        f,
        config,
        train,
        val,
        projection: Projection::new(&val.z),
    };
    let report = fit(
        &mut game,
        train.len(),
        &fit_config.for_epochs(config.game_epochs, train.len()),
        config.select,
        "residuil",
        ctx,
    )?;
    Ok(Trained {
        vs,
        pi: game.pi,
        report,
    })
}
