//! Adam and optimistic Adam (OAdam; Daskalakis, Ilyas, Syrgkanis and Zeng, "Training GANs
//! with Optimism", ICLR 2018), over one moment-tracking core whose state can be saved and
//! restored, as tensors of a safetensors file (tch's `nn::Optimizer` cannot save its
//! state, so a resumed run would restart its moments). Every learner and SAC use it.
//!
//! With the gradient `g_t` (clipped to a global norm if asked, plus `weight_decay * theta`
//! in L2 mode):
//!
//! ```text
//! m_t = b1 m_{t-1} + (1 - b1) g_t        m_hat = m_t / (1 - b1^t)
//! v_t = b2 v_{t-1} + (1 - b2) g_t^2      v_hat = v_t / (1 - b2^t)
//! s_t = m_hat / (sqrt(v_hat) + eps)      (the Adam step; s_0 = 0)
//! Adam:  theta_t = d theta_{t-1} - lr s_t
//! OAdam: theta_t = d theta_{t-1} - lr (2 s_t - s_{t-1})
//! ```
//!
//! with `d = 1 - lr weight_decay` in decoupled mode (AdamW) and 1 otherwise. OAdam is the
//! optimiser of ResiduIL's game: the `- s_{t-1}` term extrapolates against the previous
//! step, which in a min-max game damps the rotation that makes simultaneous gradient
//! descent-ascent spiral away from the equilibrium.

use serde::{Deserialize, Serialize};
use tch::{nn, Tensor};

use crate::error::{Error, Result};
use crate::tensors::{TensorFile, TensorsOut};

/// How weight decay enters the update.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "kebab-case")]
pub enum DecayMode {
    /// Decoupled from the gradient (AdamW): `theta <- (1 - lr weight_decay) theta` before
    /// the Adam step.
    Decoupled,
    /// As an L2 term in the gradient, `g += weight_decay * theta` (torch's Adam, and the
    /// paper's reference code).
    L2,
}

/// Settings of [`Adam`] and [`OAdam`]; the defaults are the paper's ResiduIL values.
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
    /// Weight decay (0: none).
    pub weight_decay: f64,
    /// How the weight decay is applied.
    pub decay_mode: DecayMode,
    /// When positive, the gradient (all parameters together) is rescaled to at most this
    /// L2 norm before the update (0: no clipping).
    pub clip_norm: f64,
}

impl Default for OAdamConfig {
    fn default() -> Self {
        OAdamConfig {
            lr: 5e-5,
            betas: (0.0, 0.01),
            eps: 1e-8,
            weight_decay: 0.0,
            decay_mode: DecayMode::L2,
            clip_norm: 0.0,
        }
    }
}

impl OAdamConfig {
    /// Plain Adam with torch's defaults and learning rate `lr`: betas (0.9, 0.999), eps
    /// 1e-8, no weight decay, no clipping.
    pub fn adam(lr: f64) -> OAdamConfig {
        OAdamConfig {
            lr,
            betas: (0.9, 0.999),
            ..OAdamConfig::default()
        }
    }

    /// Checks the ranges: `lr >= 0`, betas in [0, 1), `eps > 0`, `weight_decay >= 0`,
    /// `clip_norm >= 0`, all finite.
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
        } else if !(self.clip_norm.is_finite() && self.clip_norm >= 0.0) {
            format!(
                "the clipping norm must be finite and >= 0, got {}",
                self.clip_norm
            )
        } else {
            return Ok(());
        };
        Err(Error::Invalid(format!("Adam: {problem}")))
    }
}

/// The moment-tracking core shared by [`Adam`] and [`OAdam`]. The moments of all
/// parameters live in flat `f32` buffers on the Rust side, and an update is one pass over
/// them: the gradients and parameters are copied out, updated in a loop the compiler
/// vectorises, and copied back. Per parameter tensor that is three copies instead of the
/// dozen elementwise tensor operations (each with its own allocation and dispatch) an
/// update built from torch operations costs (0.08 against 0.35 ms per step for a 2x256
/// policy of half-cheetah, and 0.13 for torch's own Adam).
struct Moments {
    config: OAdamConfig,
    /// The parameters (sharing storage with the VarStore's variables).
    params: Vec<Tensor>,
    /// Where each parameter starts in the flat buffers; one more entry, the total.
    offsets: Vec<usize>,
    /// First moment estimates `m` (total numel).
    m: Vec<f32>,
    /// Second moment estimates `v` (total numel).
    v: Vec<f32>,
    /// The previous Adam step `s_{t-1}` (OAdam only; total numel).
    prev: Option<Vec<f32>>,
    /// Scratch: the gradients, then the parameters, of one update (total numel each).
    grad: Vec<f32>,
    theta: Vec<f32>,
    /// Steps taken (`t`).
    t: i32,
}

impl Moments {
    fn new(vars: &nn::VarStore, config: OAdamConfig, optimistic: bool) -> Result<Moments> {
        config.check()?;
        let params = vars.trainable_variables();
        let mut offsets = vec![0];
        for p in &params {
            if p.kind() != tch::Kind::Float || p.device() != tch::Device::Cpu {
                return Err(Error::Invalid(format!(
                    "Adam updates f32 parameters on the CPU, got {:?} on {:?}",
                    p.kind(),
                    p.device()
                )));
            }
            offsets.push(offsets[offsets.len() - 1] + p.numel());
        }
        let total = offsets[offsets.len() - 1];
        Ok(Moments {
            config,
            params,
            offsets,
            m: vec![0.0; total],
            v: vec![0.0; total],
            prev: optimistic.then(|| vec![0.0; total]),
            grad: vec![0.0; total],
            theta: vec![0.0; total],
            t: 0,
        })
    }

    fn zero_grad(&mut self) {
        for p in &mut self.params {
            p.zero_grad();
        }
    }

    /// One update from the gradients left by `backward()`; a parameter without a gradient
    /// (not in the loss's graph) is left alone, moments included.
    fn step(&mut self) {
        self.t += 1;
        let OAdamConfig {
            lr,
            betas: (b1, b2),
            eps,
            weight_decay,
            decay_mode,
            clip_norm,
        } = self.config;
        let mut updated = Vec::with_capacity(self.params.len());
        for (i, p) in self.params.iter().enumerate() {
            let g = p.grad();
            if !g.defined() {
                continue;
            }
            let range = self.offsets[i]..self.offsets[i + 1];
            g.copy_data(&mut self.grad[range.clone()], range.len());
            p.copy_data(&mut self.theta[range.clone()], range.len());
            updated.push(i);
        }
        let ranges = || {
            updated
                .iter()
                .map(|&i| self.offsets[i]..self.offsets[i + 1])
        };
        // torch's clip_grad_norm_: scale by clip / (norm + 1e-6) when the norm exceeds it.
        let mut g_scale = 1.0f32;
        if clip_norm > 0.0 {
            let norm = ranges()
                .flat_map(|r| self.grad[r].iter())
                .map(|&g| (g as f64) * (g as f64))
                .sum::<f64>()
                .sqrt();
            if norm > clip_norm {
                g_scale = (clip_norm / (norm + 1e-6)) as f32;
            }
        }
        let (l2, shrink) = match decay_mode {
            DecayMode::L2 => (weight_decay as f32, 1.0f32),
            DecayMode::Decoupled => (0.0, (1.0 - lr * weight_decay) as f32),
        };
        let k = StepConstants {
            b1: b1 as f32,
            b2: b2 as f32,
            // In f64 first: 1 - (0.999 as f32) is 1.3e-5 away from 0.001 (torch also
            // passes these as double scalars).
            one_minus_b1: (1.0 - b1) as f32,
            one_minus_b2: (1.0 - b2) as f32,
            m_scale: (1.0 / (1.0 - b1.powi(self.t))) as f32,
            v_scale: (1.0 / (1.0 - b2.powi(self.t)).sqrt()) as f32,
            eps: eps as f32,
            lr: lr as f32,
            g_scale,
            l2,
            shrink,
        };
        for r in ranges() {
            let prev = self.prev.as_mut().map(|p| &mut p[r.clone()]);
            k.update(
                &self.grad[r.clone()],
                &mut self.m[r.clone()],
                &mut self.v[r.clone()],
                prev,
                &mut self.theta[r],
            );
        }
        tch::no_grad(|| {
            for &i in &updated {
                let p = &mut self.params[i];
                let new = Tensor::of_slice(&self.theta[self.offsets[i]..self.offsets[i + 1]]);
                p.copy_(&new.view(p.size().as_slice()));
            }
        });
    }

    /// Adds `t` and every moment to `out`, named `<prefix>.t` (I64 `[1]`), and
    /// `<prefix>.m.<i>`, `<prefix>.v.<i>` and, for OAdam, `<prefix>.prev.<i>` (F32, the
    /// shape of parameter `i`).
    fn save<'a>(&'a self, out: &mut TensorsOut<'a>, prefix: &str) {
        out.add(format!("{prefix}.t"), &[1], vec![i64::from(self.t)]);
        for (i, p) in self.params.iter().enumerate() {
            let range = self.offsets[i]..self.offsets[i + 1];
            let shape: Vec<usize> = p.size().iter().map(|&d| d as usize).collect();
            let prev = self.prev.as_ref().map(|p| ("prev", p));
            for (name, buf) in [("m", &self.m), ("v", &self.v)].into_iter().chain(prev) {
                out.add(format!("{prefix}.{name}.{i}"), &shape, &buf[range.clone()]);
            }
        }
    }

    /// Reads what [`Moments::save`] wrote under `prefix`, for the same parameters (count
    /// and shapes); changes nothing on an error.
    fn load(&mut self, file: &TensorFile, prefix: &str) -> std::result::Result<(), String> {
        let t = file.values::<i64>(&format!("{prefix}.t"), &[1])?[0];
        let t = i32::try_from(t).map_err(|_| format!("{prefix}: step count {t} out of range"))?;
        let expected = self.params.len() * if self.prev.is_some() { 3 } else { 2 } + 1;
        let dotted = format!("{prefix}.");
        let held = file
            .names()
            .iter()
            .filter(|n| n.starts_with(&dotted))
            .count();
        if held != expected {
            return Err(format!(
                "{held} tensors {dotted}*, but this optimiser's state has {expected}"
            ));
        }
        let (mut m, mut v, mut prev) = (Vec::new(), Vec::new(), Vec::new());
        for (i, p) in self.params.iter().enumerate() {
            let shape: Vec<usize> = p.size().iter().map(|&d| d as usize).collect();
            let read = |name: &str| file.values::<f32>(&format!("{prefix}.{name}.{i}"), &shape);
            m.extend(read("m")?);
            v.extend(read("v")?);
            if self.prev.is_some() {
                prev.extend(read("prev")?);
            }
        }
        (self.m, self.v, self.t) = (m, v, t);
        if let Some(p) = self.prev.as_mut() {
            *p = prev;
        }
        Ok(())
    }
}

/// The numbers of one update step, in `f32`.
struct StepConstants {
    b1: f32,
    b2: f32,
    one_minus_b1: f32,
    one_minus_b2: f32,
    /// Bias corrections `1 / (1 - b1^t)` and `1 / sqrt(1 - b2^t)`.
    m_scale: f32,
    v_scale: f32,
    eps: f32,
    lr: f32,
    /// Gradient clipping factor (1: none).
    g_scale: f32,
    /// L2 weight decay added to the gradient (0 when decoupled).
    l2: f32,
    /// Decoupled weight decay factor `1 - lr weight_decay` (1 when L2).
    shrink: f32,
}

impl StepConstants {
    /// Updates one parameter's moments, previous step (OAdam) and values in place from its
    /// gradient `grad` (all slices of one length):
    /// `s = m_hat / (sqrt(v_hat) + eps)`, `theta <- shrink theta - lr s` (Adam) or
    /// `- lr (2 s - s_prev)` (OAdam).
    fn update(
        &self,
        grad: &[f32],
        m: &mut [f32],
        v: &mut [f32],
        prev: Option<&mut [f32]>,
        theta: &mut [f32],
    ) {
        let adam_step = |g: f32, m: &mut f32, v: &mut f32, theta: f32| {
            let g = g * self.g_scale + self.l2 * theta;
            *m = self.b1 * *m + self.one_minus_b1 * g;
            *v = self.b2 * *v + self.one_minus_b2 * g * g;
            (*m * self.m_scale) / (v.sqrt() * self.v_scale + self.eps)
        };
        let moments = grad.iter().zip(m.iter_mut().zip(v.iter_mut()));
        match prev {
            None => {
                for ((g, (m, v)), theta) in moments.zip(theta) {
                    let s = adam_step(*g, m, v, *theta);
                    *theta = self.shrink * *theta - self.lr * s;
                }
            }
            Some(prev) => {
                for ((g, (m, v)), (prev, theta)) in moments.zip(prev.iter_mut().zip(theta)) {
                    let s = adam_step(*g, m, v, *theta);
                    *theta = self.shrink * *theta - self.lr * (2.0 * s - *prev);
                    *prev = s;
                }
            }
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

    /// Zeroes the gradients, back-propagates `loss` and takes one update.
    pub fn backward_step(&mut self, loss: &Tensor) {
        self.0.zero_grad();
        loss.backward();
        self.0.step();
    }

    /// Steps taken.
    pub fn steps(&self) -> usize {
        self.0.t as usize
    }

    /// Adds the step count and the moments to `out` as tensors named `<prefix>.t`,
    /// `<prefix>.m.<i>` and `<prefix>.v.<i>` (parameter `i`'s moments, of its shape).
    pub fn save<'a>(&'a self, out: &mut TensorsOut<'a>, prefix: &str) {
        self.0.save(out, prefix)
    }

    /// Restores a state saved by [`Adam::save`] under `prefix` for the same variables;
    /// changes nothing on an error, which is a problem in words.
    pub fn load(&mut self, file: &TensorFile, prefix: &str) -> std::result::Result<(), String> {
        self.0.load(file, prefix)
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
        self.0.params.len()
    }

    /// Whether no parameter is tracked.
    pub fn is_empty(&self) -> bool {
        self.0.params.is_empty()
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
mod tests;
