//! Optimistic Adam (OAdam; Daskalakis, Ilyas, Syrgkanis and Zeng, "Training GANs with
//! Optimism", ICLR 2018), the optimiser of ResiduIL's game.
//!
//! With the gradient `g_t` (plus `weight_decay * theta`, torch-Adam style L2):
//!
//! ```text
//! m_t = b1 m_{t-1} + (1 - b1) g_t        m_hat = m_t / (1 - b1^t)
//! v_t = b2 v_{t-1} + (1 - b2) g_t^2      v_hat = v_t / (1 - b2^t)
//! s_t = m_hat / (sqrt(v_hat) + eps)      (the Adam step; s_0 = 0)
//! theta_t = theta_{t-1} - lr (2 s_t - s_{t-1})
//! ```
//!
//! The `- s_{t-1}` term extrapolates against the previous step; in a min-max game it damps
//! the rotation that makes simultaneous gradient descent-ascent spiral away from the
//! equilibrium.

use serde::{Deserialize, Serialize};
use tch::{nn, Tensor};

use crate::error::{Error, Result};

/// Settings of [`OAdam`]; the defaults are the paper's ResiduIL values.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct OAdamConfig {
    /// Learning rate (paper: 5e-5).
    pub lr: f64,
    /// Decay rates of the first and second moment estimates, each in [0, 1) (paper: 0 and
    /// 0.01, so the step is nearly `sign(g)`).
    pub betas: (f64, f64),
    /// Added to `sqrt(v_hat)` in the denominator (1e-8, torch's default).
    pub eps: f64,
    /// L2 penalty added to the gradient, `g += weight_decay * theta` (0: none).
    pub weight_decay: f64,
}

impl Default for OAdamConfig {
    fn default() -> Self {
        OAdamConfig {
            lr: 5e-5,
            betas: (0.0, 0.01),
            eps: 1e-8,
            weight_decay: 0.0,
        }
    }
}

impl OAdamConfig {
    /// Checks the ranges: `lr >= 0`, betas in [0, 1), `eps > 0`, `weight_decay >= 0`, all
    /// finite.
    pub fn check(&self) -> Result<()> {
        let (b1, b2) = self.betas;
        let problem = if !(self.lr.is_finite() && self.lr >= 0.0) {
            format!("the learning rate must be finite and >= 0, got {}", self.lr)
        } else if !((0.0..1.0).contains(&b1) && (0.0..1.0).contains(&b2)) {
            format!("betas must lie in [0, 1), got ({b1}, {b2})")
        } else if !(self.eps.is_finite() && self.eps > 0.0) {
            format!("eps must be finite and > 0, got {}", self.eps)
        } else if !(self.weight_decay.is_finite() && self.weight_decay >= 0.0) {
            format!(
                "weight decay must be finite and >= 0, got {}",
                self.weight_decay
            )
        } else {
            return Ok(());
        };
        Err(Error::Invalid(format!("OAdam: {problem}")))
    }
}

/// The state of one parameter.
struct Slot {
    /// The parameter (shares storage with the VarStore's variable).
    theta: Tensor,
    /// First moment estimate `m`.
    m: Tensor,
    /// Second moment estimate `v`.
    v: Tensor,
    /// The previous Adam step `s_{t-1}`.
    prev_step: Tensor,
}

/// Optimistic Adam over the trainable variables of a [`nn::VarStore`].
pub struct OAdam {
    config: OAdamConfig,
    slots: Vec<Slot>,
    /// Steps taken (`t`).
    t: i32,
}

impl OAdam {
    /// An optimiser for the trainable variables `vars` holds now (build the networks
    /// first: variables added later are not tracked).
    pub fn new(vars: &nn::VarStore, config: OAdamConfig) -> Result<OAdam> {
        config.check()?;
        let slots = vars
            .trainable_variables()
            .into_iter()
            .map(|theta| Slot {
                m: theta.zeros_like(),
                v: theta.zeros_like(),
                prev_step: theta.zeros_like(),
                theta,
            })
            .collect();
        Ok(OAdam {
            config,
            slots,
            t: 0,
        })
    }

    /// Number of tracked parameter tensors.
    pub fn len(&self) -> usize {
        self.slots.len()
    }

    /// Whether no parameter is tracked.
    pub fn is_empty(&self) -> bool {
        self.slots.is_empty()
    }

    /// Resets every tracked gradient to zero (call before `backward()`).
    pub fn zero_grad(&mut self) {
        for slot in &mut self.slots {
            slot.theta.zero_grad();
        }
    }

    /// One update from the gradients left by `backward()`. A parameter without a gradient
    /// (not in the loss's graph) is left alone.
    pub fn step(&mut self) {
        self.t += 1;
        let OAdamConfig {
            lr,
            betas: (b1, b2),
            eps,
            weight_decay,
        } = self.config;
        let bias1 = 1.0 - b1.powi(self.t);
        let bias2 = 1.0 - b2.powi(self.t);
        tch::no_grad(|| {
            for slot in &mut self.slots {
                let grad = slot.theta.grad();
                if !grad.defined() {
                    continue;
                }
                let g = if weight_decay > 0.0 {
                    &grad + &slot.theta * weight_decay
                } else {
                    grad
                };
                slot.m *= b1;
                slot.m += &g * (1.0 - b1);
                slot.v *= b2;
                slot.v += &g * &g * (1.0 - b2);
                let step = (&slot.m / bias1) / ((&slot.v / bias2).sqrt() + eps);
                slot.theta -= (&step * 2.0 - &slot.prev_step) * lr;
                slot.prev_step = step;
            }
        });
    }
}
