//! Two-stage least squares (2SLS): the classical instrumental-variable estimator, in closed
//! form, for a policy linear in the normalised observation.
//!
//! ```text
//! x = [1, s_t]        z~ = [1, z]        z = s_{t-H}                 (n x (d+1) each)
//! stage 1:  X^ = Z~ (Z~'Z~ + lambda n I)^-1 Z~' X                 E[x | z], linear in z
//! stage 2:  beta = (X^'X^ + lambda n I)^-1 X^' A                   pi(s) = beta' [1, s]
//! ```
//!
//! `X^' X^ = X' P X` with `P` the (ridged) projection on the instruments, so `beta` is the
//! minimiser of the projected error `|P (A - X beta)|^2` plus the ridge: the linear policy
//! whose residuals no linear function of the instrument predicts. The ridge `lambda`
//! (relative to the number of rows) keeps both solves well posed when some observation
//! dimension is constant or the instrument is weak; it is the classical Tikhonov IV
//! regulariser, pulling `beta` towards zero, not towards BC. No optimiser, no minibatches:
//! the same data give the same policy.

use nalgebra::DMatrix;
use serde::{Deserialize, Serialize};
use tch::{nn, Device, Tensor};

use super::bc::Trained;
use super::projection::Projection;
use super::{mse, Fit, FitReport, Stop, Validation};
use crate::error::{Error, Result};
use crate::nn::nets::{Layer, Mlp, NetConfig};

/// 2SLS's settings.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, clap::Args)]
pub struct TslsConfig {
    /// Ridge penalty of both 2SLS stages, relative to the number of rows.
    #[arg(long, default_value_t = 1e-3)]
    pub tsls_ridge: f64,
}

crate::defaults::default_from_args!(TslsConfig);

impl TslsConfig {
    /// Checks the settings.
    pub fn validate(&self) -> Result<()> {
        if !(self.tsls_ridge.is_finite() && self.tsls_ridge > 0.0) {
            return Err(Error::Invalid(format!(
                "tsls-ridge must be > 0, got {}",
                self.tsls_ridge
            )));
        }
        Ok(())
    }
}

/// A tensor (n x d, f32) as an f64 matrix with a leading column of ones (n x (d+1)).
fn with_intercept(t: &Tensor) -> DMatrix<f64> {
    let (n, d) = (t.size()[0] as usize, t.size()[1] as usize);
    let values = Vec::<f32>::from(&t.contiguous().view([-1]));
    DMatrix::from_fn(n, d + 1, |i, j| {
        if j == 0 {
            1.0
        } else {
            values[i * d + j - 1] as f64
        }
    })
}

/// Solves `(M'M + ridge I) B = M' Y` for B (Cholesky; the ridge makes it positive definite).
fn ridge_solve(m: &DMatrix<f64>, y: &DMatrix<f64>, ridge: f64) -> Result<DMatrix<f64>> {
    let p = m.ncols();
    let gram = m.transpose() * m + DMatrix::<f64>::identity(p, p) * ridge;
    let rhs = m.transpose() * y;
    gram.cholesky().map(|c| c.solve(&rhs)).ok_or_else(|| {
        Error::Invalid(
            "2SLS: the normal equations are not positive definite (non-finite data?)".into(),
        )
    })
}

/// Fits 2SLS on `data.train` (instrument `z`, observation `obs`, action `act`), reporting
/// the held-out projected error and BC error on `data.val`. The policy is a linear network (no
/// hidden layers, no output squashing) on the normalised observation.
pub fn train(data: Fit<'_>, config: &TslsConfig) -> Result<Trained> {
    let (train, val, fit_config) = (data.train, data.val, data.config);
    let start = std::time::Instant::now();
    let n = train.len();
    if n == 0 {
        return Err(Error::Invalid("2sls: no training rows".into()));
    }
    let x = with_intercept(&train.obs);
    let z = with_intercept(&train.z);
    let act_values = Vec::<f32>::from(&train.act.contiguous().view([-1]));
    let act_dim = train.act.size()[1] as usize;
    let a = DMatrix::from_row_iterator(n, act_dim, act_values.iter().map(|&v| v as f64));
    let ridge = config.tsls_ridge * n as f64;
    // Stage 1: E[x | z] by ridge regression on the instrument.
    let x_hat = &z * ridge_solve(&z, &x, ridge)?;
    // Stage 2: the actions on the projected observations.
    let beta = ridge_solve(&x_hat, &a, ridge)?; // (d+1) x act_dim
    let obs_dim = x.ncols() - 1;
    let layer = Layer {
        in_dim: obs_dim,
        out_dim: act_dim,
        // W = beta[1..]^T, out x in, row-major.
        weight: (0..act_dim)
            .flat_map(|o| (0..obs_dim).map(move |i| (o, i)))
            .map(|(o, i)| beta[(i + 1, o)] as f32)
            .collect(),
        bias: beta.row(0).iter().map(|&b| b as f32).collect(),
    };
    let vs = nn::VarStore::new(Device::Cpu);
    let net = NetConfig {
        hidden: Vec::new(),
        ..fit_config.net()
    };
    let mut pi = Mlp::new(&vs.root(), obs_dim, act_dim, &net)?;
    pi.import(&[layer])?;
    let best = tch::no_grad(|| {
        let residual = &val.act - pi.forward(&val.obs);
        Validation {
            objective: Projection::new(&val.z).error(&residual),
            bc_mse: mse(&pi.forward(&val.obs), &val.act).double_value(&[]),
            expert_mse: val
                .expert
                .as_ref()
                .map(|e| mse(&pi.forward(&val.obs), e).double_value(&[])),
        }
    });
    let wall_s = start.elapsed().as_secs_f64();
    Ok(Trained {
        vs,
        pi,
        report: FitReport {
            stage: "2sls".into(),
            steps: 0,
            best_step: 0,
            best,
            stop: Stop::Finished,
            wall_s,
            ms_per_step: 0.0,
            path: None,
        },
    })
}
