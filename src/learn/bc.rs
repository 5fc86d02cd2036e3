//! Behavioural cloning: `min_pi E[(a_t - pi(s_t))^2]` over the recorded (noisy) actions.
//! Under temporally correlated noise its solution is `E[a | s] = pi_E(s) + E[u | s]`, biased
//! by the noise that also pushed the state; it is also DoubIL's first stage.

use tch::{nn, Tensor};

use super::{fit, mse, seeded_policy, Fit, FitContext, FitReport, Learner, Rows, Select};
use crate::error::Result;
use crate::nn::nets::Mlp;
use crate::nn::optim::Adam;

/// A trained policy network with the store that owns its variables.
pub struct Trained {
    /// The variables.
    pub vs: nn::VarStore,
    /// The policy network (normalised obs -> action).
    pub pi: Mlp,
    /// What the fit did.
    pub report: FitReport,
}

struct Bc<'a> {
    pi: Mlp,
    opt: Adam,
    train: &'a Rows,
    val: &'a Rows,
}

impl Learner for Bc<'_> {
    fn step(&mut self, idx: &Tensor) -> Result<f64> {
        let obs = self.train.obs.index_select(0, idx);
        let act = self.train.act.index_select(0, idx);
        let loss = mse(&self.pi.forward(&obs), &act);
        self.opt.backward_step(&loss);
        Ok(loss.double_value(&[]))
    }

    /// Held-out squared error per row, summed over action dimensions.
    fn objective_rows(&self) -> Tensor {
        (self.pi.forward(&self.val.obs) - &self.val.act)
            .square()
            .sum_dim_intlist(Some(&[1i64][..]), false, tch::Kind::Float)
    }

    fn parts(&mut self) -> (&mut Mlp, &Rows) {
        (&mut self.pi, self.val)
    }
}

/// Fits BC on `data.train`, validating on `data.val`; `stage` names it in the log. Like every
/// learner's, its settings come checked ([`crate::learn::train::TrainConfig::validate`]).
pub fn train(data: Fit<'_>, stage: &str, ctx: &mut FitContext<'_>) -> Result<Trained> {
    let Fit { train, val, config } = data;
    let (vs, pi) = seeded_policy(train, config, stage)?;
    let opt = config.optimizer(&vs)?;
    let mut learner = Bc {
        pi,
        opt,
        train,
        val,
    };
    let report = fit(&mut learner, train.len(), config, Select::Best, stage, ctx)?;
    Ok(Trained {
        vs,
        pi: learner.pi,
        report,
    })
}
