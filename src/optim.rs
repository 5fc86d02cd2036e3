//! Adam and optimistic Adam (OAdam; Daskalakis, Ilyas, Syrgkanis and Zeng, "Training GANs
//! with Optimism", ICLR 2018), over one moment-tracking core whose state can be saved and
//! restored (tch's `nn::Optimizer` cannot save its state, so a resumed run would restart
//! its moments).
//!
//! With the gradient `g_t` (plus `weight_decay * theta`, torch-Adam style L2):
//!
//! ```text
//! m_t = b1 m_{t-1} + (1 - b1) g_t        m_hat = m_t / (1 - b1^t)
//! v_t = b2 v_{t-1} + (1 - b2) g_t^2      v_hat = v_t / (1 - b2^t)
//! s_t = m_hat / (sqrt(v_hat) + eps)      (the Adam step; s_0 = 0)
//! Adam:  theta_t = theta_{t-1} - lr s_t
//! OAdam: theta_t = theta_{t-1} - lr (2 s_t - s_{t-1})
//! ```
//!
//! OAdam is the optimiser of ResiduIL's game: the `- s_{t-1}` term extrapolates against the
//! previous step, which in a min-max game damps the rotation that makes simultaneous
//! gradient descent-ascent spiral away from the equilibrium. Plain Adam trains SAC.

use std::path::Path;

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
    /// Plain Adam with torch's defaults and learning rate `lr`: betas (0.9, 0.999), eps
    /// 1e-8, no weight decay (the settings of [`Adam`]).
    pub fn adam(lr: f64) -> OAdamConfig {
        OAdamConfig {
            lr,
            betas: (0.9, 0.999),
            eps: 1e-8,
            weight_decay: 0.0,
        }
    }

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
        Err(Error::Invalid(format!("Adam: {problem}")))
    }
}

/// The state of one parameter: views into the core's flat moment buffers.
struct Slot {
    /// The parameter (shares storage with the VarStore's variable).
    theta: Tensor,
    /// First moment estimate `m` (a view of the flat buffer).
    m: Tensor,
    /// Second moment estimate `v` (a view of the flat buffer).
    v: Tensor,
    /// The previous Adam step `s_{t-1}` (OAdam only; a view of the flat buffer).
    prev_step: Option<Tensor>,
    /// Where this parameter starts in the flat buffers.
    offset: i64,
}

/// The moment-tracking core shared by [`Adam`] and [`OAdam`]. The moments of all
/// parameters live in flat buffers (total numel), so that an update is a handful of tensor
/// operations over all parameters at once instead of a handful per parameter.
struct Moments {
    config: OAdamConfig,
    slots: Vec<Slot>,
    /// `m`, `v` and (OAdam) `s_{t-1}` of all parameters, concatenated (total numel).
    flat_m: Tensor,
    flat_v: Tensor,
    flat_prev: Option<Tensor>,
    /// Steps taken (`t`).
    t: i32,
}

impl Moments {
    fn new(vars: &nn::VarStore, config: OAdamConfig, optimistic: bool) -> Result<Moments> {
        config.check()?;
        let thetas = vars.trainable_variables();
        let total: i64 = thetas.iter().map(|t| t.numel() as i64).sum();
        let zeros = || Tensor::zeros(&[total], (tch::Kind::Float, tch::Device::Cpu));
        let (flat_m, flat_v) = (zeros(), zeros());
        let flat_prev = optimistic.then(zeros);
        let mut offset = 0;
        let slots = thetas
            .into_iter()
            .map(|theta| {
                let n = theta.numel() as i64;
                let view = |flat: &Tensor| flat.narrow(0, offset, n).view(theta.size().as_slice());
                let slot = Slot {
                    m: view(&flat_m),
                    v: view(&flat_v),
                    prev_step: flat_prev.as_ref().map(view),
                    offset,
                    theta,
                };
                offset += n;
                slot
            })
            .collect();
        Ok(Moments {
            config,
            slots,
            flat_m,
            flat_v,
            flat_prev,
            t: 0,
        })
    }

    fn zero_grad(&mut self) {
        for slot in &mut self.slots {
            slot.theta.zero_grad();
        }
    }

    /// One update from the gradients left by `backward()`; a parameter without a gradient
    /// (not in the loss's graph) is left alone. When every parameter has a gradient (the
    /// usual case), the moments are updated in one pass over the flat buffers.
    fn step(&mut self) {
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
            let grads: Vec<Tensor> = self.slots.iter().map(|s| s.theta.grad()).collect();
            if grads.iter().all(|g| g.defined()) && !self.slots.is_empty() {
                let flat = |ts: Vec<Tensor>| Tensor::cat(&ts, 0);
                let mut g = flat(grads.iter().map(|g| g.view(-1)).collect());
                if weight_decay > 0.0 {
                    let theta = flat(self.slots.iter().map(|s| s.theta.view(-1)).collect());
                    g += theta * weight_decay;
                }
                let update = adam_update(
                    &mut self.flat_m,
                    &mut self.flat_v,
                    self.flat_prev.as_mut(),
                    &g,
                    (b1, b2, eps, bias1, bias2, lr),
                );
                for slot in &mut self.slots {
                    let n = slot.theta.numel() as i64;
                    let part = update.narrow(0, slot.offset, n);
                    let _ = slot.theta.g_sub_(&part.view(slot.theta.size().as_slice()));
                }
                return;
            }
            for (slot, grad) in self.slots.iter_mut().zip(grads) {
                if !grad.defined() {
                    continue;
                }
                let g = if weight_decay > 0.0 {
                    &grad + &slot.theta * weight_decay
                } else {
                    grad
                };
                let update = adam_update(
                    &mut slot.m,
                    &mut slot.v,
                    slot.prev_step.as_mut(),
                    &g,
                    (b1, b2, eps, bias1, bias2, lr),
                );
                let _ = slot.theta.g_sub_(&update);
            }
        });
    }

    /// Writes `t` and every moment to `path` (torch's multi-tensor format).
    fn save(&self, path: &Path) -> Result<()> {
        let mut named: Vec<(String, Tensor)> = vec![("t".into(), Tensor::of_slice(&[self.t]))];
        for (i, slot) in self.slots.iter().enumerate() {
            // Copies, so that each file entry holds its own numbers, not the flat buffer.
            named.push((format!("m.{i}"), slot.m.copy()));
            named.push((format!("v.{i}"), slot.v.copy()));
            if let Some(prev) = &slot.prev_step {
                named.push((format!("prev.{i}"), prev.copy()));
            }
        }
        Tensor::save_multi(&named, path).map_err(|e| Error::file(path, e.to_string()))
    }

    /// Reads what [`Moments::save`] wrote, for the same parameters (count and shapes).
    fn load(&mut self, path: &Path) -> Result<()> {
        let bad = |problem: String| Error::file(path, problem);
        let named: std::collections::HashMap<String, Tensor> = Tensor::load_multi(path)
            .map_err(|e| bad(e.to_string()))?
            .into_iter()
            .collect();
        let get = |name: &str, like: &Tensor| -> Result<Tensor> {
            let t = named
                .get(name)
                .ok_or_else(|| bad(format!("no tensor {name}: not this optimiser's state")))?;
            if t.size() != like.size() {
                return Err(bad(format!(
                    "{name} has shape {:?}, but the parameter's is {:?}",
                    t.size(),
                    like.size()
                )));
            }
            Ok(t.shallow_clone())
        };
        let expected = self.slots.len() * if self.is_optimistic() { 3 } else { 2 } + 1;
        if named.len() != expected {
            return Err(bad(format!(
                "{} tensors, but this optimiser's state has {expected}",
                named.len()
            )));
        }
        let t = named
            .get("t")
            .filter(|t| t.numel() == 1)
            .ok_or_else(|| bad("no step count t".into()))?
            .int64_value(&[0]);
        let t = i32::try_from(t).map_err(|_| bad(format!("step count {t} out of range")))?;
        let mut loaded = Vec::with_capacity(self.slots.len());
        for (i, slot) in self.slots.iter().enumerate() {
            let prev = match &slot.prev_step {
                Some(p) => Some(get(&format!("prev.{i}"), p)?),
                None => None,
            };
            loaded.push((
                get(&format!("m.{i}"), &slot.m)?,
                get(&format!("v.{i}"), &slot.v)?,
                prev,
            ));
        }
        tch::no_grad(|| {
            for (slot, (m, v, prev)) in self.slots.iter_mut().zip(loaded) {
                slot.m.copy_(&m);
                slot.v.copy_(&v);
                if let (Some(dst), Some(src)) = (slot.prev_step.as_mut(), prev) {
                    dst.copy_(&src);
                }
            }
        });
        self.t = t;
        Ok(())
    }

    fn is_optimistic(&self) -> bool {
        self.flat_prev.is_some()
    }
}

/// Updates the moments `m`, `v` (and OAdam's previous step `prev`) in place with the
/// gradient `g` (all of one shape) and returns the parameter decrement: `lr s_t` (Adam) or
/// `lr (2 s_t - s_{t-1})` (OAdam). `k` is `(b1, b2, eps, 1 - b1^t, 1 - b2^t, lr)`.
fn adam_update(
    m: &mut Tensor,
    v: &mut Tensor,
    prev: Option<&mut Tensor>,
    g: &Tensor,
    k: (f64, f64, f64, f64, f64, f64),
) -> Tensor {
    let (b1, b2, eps, bias1, bias2, lr) = k;
    // m = b1 m + (1 - b1) g; v = b2 v + (1 - b2) g^2.
    let _ = m.lerp_(g, 1.0 - b1);
    let _ = v.g_mul_scalar_(b2);
    let _ = v.addcmul_(g, &(g * (1.0 - b2)));
    // s = m_hat / (sqrt(v_hat) + eps).
    let mut denom = v.sqrt();
    let _ = denom.g_div_scalar_(bias2.sqrt());
    let _ = denom.g_add_scalar_(eps);
    let mut step = &*m / &denom;
    let _ = step.g_div_scalar_(bias1);
    match prev {
        None => {
            let _ = step.g_mul_scalar_(lr);
            step
        }
        Some(prev) => {
            let update = (&step * 2.0 - &*prev) * lr;
            prev.copy_(&step);
            update
        }
    }
}

/// Adam over the trainable variables of a [`nn::VarStore`], with a state that can be saved
/// ([`Adam::save`]) and restored ([`Adam::load`]) for resumable training.
pub struct Adam(Moments);

impl Adam {
    /// An optimiser for the trainable variables `vars` holds now (build the networks
    /// first: variables added later are not tracked). See [`OAdamConfig::adam`] for
    /// torch's defaults.
    pub fn new(vars: &nn::VarStore, config: OAdamConfig) -> Result<Adam> {
        Ok(Adam(Moments::new(vars, config, false)?))
    }

    /// Resets every tracked gradient to zero (call before `backward()`).
    pub fn zero_grad(&mut self) {
        self.0.zero_grad();
    }

    /// One update from the gradients left by `backward()`. A parameter without a gradient
    /// is left alone.
    pub fn step(&mut self) {
        self.0.step();
    }

    /// Steps taken.
    pub fn steps(&self) -> usize {
        self.0.t as usize
    }

    /// Writes the step count and the moments to `path` (torch's multi-tensor format).
    pub fn save(&self, path: &Path) -> Result<()> {
        self.0.save(path)
    }

    /// Restores a state written by [`Adam::save`] for the same variables.
    pub fn load(&mut self, path: &Path) -> Result<()> {
        self.0.load(path)
    }
}

/// Optimistic Adam over the trainable variables of a [`nn::VarStore`].
pub struct OAdam(Moments);

impl OAdam {
    /// An optimiser for the trainable variables `vars` holds now (build the networks
    /// first: variables added later are not tracked).
    pub fn new(vars: &nn::VarStore, config: OAdamConfig) -> Result<OAdam> {
        Ok(OAdam(Moments::new(vars, config, true)?))
    }

    /// Number of tracked parameter tensors.
    pub fn len(&self) -> usize {
        self.0.slots.len()
    }

    /// Whether no parameter is tracked.
    pub fn is_empty(&self) -> bool {
        self.0.slots.is_empty()
    }

    /// Resets every tracked gradient to zero (call before `backward()`).
    pub fn zero_grad(&mut self) {
        self.0.zero_grad();
    }

    /// One update from the gradients left by `backward()`. A parameter without a gradient
    /// (not in the loss's graph) is left alone.
    pub fn step(&mut self) {
        self.0.step();
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use tch::{Device, Kind};

    /// One parameter `x` (3 numbers) minimising `|x - c|^2`; returns the store and `x`.
    fn quadratic() -> (nn::VarStore, Tensor) {
        let vs = nn::VarStore::new(Device::Cpu);
        let x = vs.root().var("x", &[3], nn::Init::Const(0.0));
        (vs, x)
    }

    fn grad_step(opt: &mut Adam, x: &Tensor) {
        opt.zero_grad();
        let c = Tensor::of_slice(&[1.0f32, -2.0, 0.5]);
        (x - c).square().sum(Kind::Float).backward();
        opt.step();
    }

    #[test]
    fn adam_first_step_is_lr_times_sign() {
        // With bias correction, Adam's first step is lr * g / (|g| + eps) = lr * sign(g).
        let (vs, x) = quadratic();
        let mut opt = Adam::new(&vs, OAdamConfig::adam(0.1)).unwrap();
        grad_step(&mut opt, &x);
        let got = Vec::<f32>::from(&x);
        for (g, want) in got.iter().zip([0.1f32, -0.1, 0.1]) {
            assert!((g - want).abs() < 1e-6, "{got:?}");
        }
    }

    #[test]
    fn a_parameter_without_gradient_is_left_alone() {
        // Two parameters, the loss sees only `x`: `y` keeps its value, `x` takes Adam's
        // first step (the per-parameter path, as not every gradient is defined).
        let vs = nn::VarStore::new(Device::Cpu);
        let x = vs.root().var("x", &[2], nn::Init::Const(0.0));
        let y = vs.root().var("y", &[2], nn::Init::Const(3.0));
        let mut opt = Adam::new(&vs, OAdamConfig::adam(0.1)).unwrap();
        opt.zero_grad();
        (&x - Tensor::of_slice(&[1.0f32, -1.0]))
            .square()
            .sum(Kind::Float)
            .backward();
        opt.step();
        assert_eq!(Vec::<f32>::from(&y), vec![3.0, 3.0]);
        let got = Vec::<f32>::from(&x);
        assert!(
            (got[0] - 0.1).abs() < 1e-6 && (got[1] + 0.1).abs() < 1e-6,
            "{got:?}"
        );
    }

    #[test]
    fn adam_state_round_trips_through_a_file() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("adam.ot");
        let (vs, x) = quadratic();
        let mut opt = Adam::new(&vs, OAdamConfig::adam(0.05)).unwrap();
        for _ in 0..5 {
            grad_step(&mut opt, &x);
        }
        opt.save(&path).unwrap();
        // A second optimiser restored from the file continues exactly like the first.
        let (vs2, x2) = quadratic();
        tch::no_grad(|| x2.shallow_clone().copy_(&x));
        let mut opt2 = Adam::new(&vs2, OAdamConfig::adam(0.05)).unwrap();
        opt2.load(&path).unwrap();
        assert_eq!(opt2.steps(), 5);
        for _ in 0..5 {
            grad_step(&mut opt, &x);
            grad_step(&mut opt2, &x2);
        }
        assert_eq!(Vec::<f32>::from(&x), Vec::<f32>::from(&x2));
        // A state for other parameters is refused.
        let vs3 = nn::VarStore::new(Device::Cpu);
        let _ = vs3.root().var("y", &[4], nn::Init::Const(0.0));
        let mut opt3 = Adam::new(&vs3, OAdamConfig::adam(0.05)).unwrap();
        assert!(opt3.load(&path).is_err());
    }
}
