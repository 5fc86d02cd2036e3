//! The scalings around a network: observations standardised before it ([`Normalizer`]),
//! outputs mapped onto the action box after it ([`ActionScale`]), in training (tensors)
//! and in [`crate::policy::network::NetPolicy`] (plain numbers) alike.

use serde::{Deserialize, Serialize};
use tch::{Kind, Tensor};

use crate::error::{Error, Result};

/// Standardisation of observations, `(x - mean) / std` per dimension, applied before the
/// network (in training and in [`crate::policy::network::NetPolicy`] alike).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Normalizer {
    /// Per-dimension mean of the training observations.
    pub mean: Vec<f64>,
    /// Per-dimension standard deviation, at least [`Normalizer::MIN_STD`].
    pub std: Vec<f64>,
}

impl Normalizer {
    /// The floor on a standard deviation. Observations are physical quantities of order
    /// 0.1 to 10 (positions, velocities, contact forces clipped to ±1); a dimension that
    /// barely varies in the data (contacts that never fire, a joint at its limit) is scaled
    /// up at most 100x, so a variation first seen at test time stays a moderate input
    /// instead of exploding.
    pub const MIN_STD: f64 = 1e-2;

    /// Mean and (population) standard deviation of `n` rows of `dim` numbers
    /// (`data` is `n x dim` row-major), with the std floored at [`Normalizer::MIN_STD`].
    pub fn fit(data: &[f64], n: usize, dim: usize) -> Result<Normalizer> {
        if n == 0 || dim == 0 || data.len() != n * dim {
            return Err(Error::Invalid(format!(
                "normaliser: {} numbers do not make {n} rows of {dim} (both at least 1)",
                data.len()
            )));
        }
        if let Some(i) = data.iter().position(|v| !v.is_finite()) {
            return Err(Error::Invalid(format!(
                "normaliser: row {} column {} is not finite ({})",
                i / dim,
                i % dim,
                data[i]
            )));
        }
        let mut mean = vec![0.0; dim];
        for row in data.chunks_exact(dim) {
            mean.iter_mut().zip(row).for_each(|(m, x)| *m += x);
        }
        mean.iter_mut().for_each(|m| *m /= n as f64);
        let mut var = vec![0.0; dim];
        for row in data.chunks_exact(dim) {
            for ((v, x), m) in var.iter_mut().zip(row).zip(&mean) {
                *v += (x - m) * (x - m);
            }
        }
        let std = var
            .iter()
            .map(|v| (v / n as f64).sqrt().max(Self::MIN_STD))
            .collect();
        Ok(Normalizer { mean, std })
    }

    /// The identity transform (mean 0, std 1) for `dim` dimensions.
    pub fn identity(dim: usize) -> Normalizer {
        Normalizer {
            mean: vec![0.0; dim],
            std: vec![1.0; dim],
        }
    }

    /// Dimension.
    pub fn dim(&self) -> usize {
        self.mean.len()
    }

    /// Checks equal lengths (at least 1), finite means and finite positive stds (not the
    /// floor: a file may hold a normaliser made by hand).
    pub fn check(&self) -> Result<()> {
        check_columns("normaliser", ("means", &self.mean), ("stds", &self.std))?;
        if let Some(i) = self.std.iter().position(|s| *s <= 0.0) {
            return Err(Error::Invalid(format!(
                "normaliser std[{i}] must be finite and positive, got {}",
                self.std[i]
            )));
        }
        Ok(())
    }

    /// Normalises `rows` (`n x dim` row-major) in place.
    pub fn apply(&self, rows: &mut [f64]) {
        for row in rows.chunks_exact_mut(self.dim()) {
            for ((x, m), s) in row.iter_mut().zip(&self.mean).zip(&self.std) {
                *x = (*x - m) / s;
            }
        }
    }

    /// Normalises a tensor: `x` is `batch x dim`, the result `batch x dim` (f32).
    pub fn forward(&self, x: &Tensor) -> Tensor {
        let (mean, std) = self.moments(x.device());
        (x.to_kind(Kind::Float) - mean) / std
    }

    /// Normalises an f32 tensor (`batch x dim`) in place: the same numbers as
    /// [`Normalizer::forward`], without its two copies of `x` (for the largest tensors a
    /// fit holds, DoubIL's pools of fresh states).
    pub fn forward_in_place(&self, x: &mut Tensor) {
        let (mean, std) = self.moments(x.device());
        let _ = x.g_sub_(&mean);
        let _ = x.g_div_(&std);
    }

    /// The mean and standard deviation (dim each, f32) on `device`.
    fn moments(&self, device: tch::Device) -> (Tensor, Tensor) {
        (
            f32_tensor(&self.mean).to_device(device),
            f32_tensor(&self.std).to_device(device),
        )
    }
}

/// An affine map from the network's output to actions, `a = offset + scale * y` per
/// dimension (for a tanh output and an action box: offset the box's centre, scale its
/// half-width).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ActionScale {
    /// Per-dimension offset (act_dim).
    pub offset: Vec<f64>,
    /// Per-dimension scale (act_dim).
    pub scale: Vec<f64>,
}

impl ActionScale {
    /// Maps (-1, 1) onto the box `[low, high]`.
    pub fn from_box(low: &[f64], high: &[f64]) -> Result<ActionScale> {
        if low.len() != high.len() || low.is_empty() {
            return Err(Error::Invalid(format!(
                "action box has {} lower and {} upper bounds",
                low.len(),
                high.len()
            )));
        }
        let scale = ActionScale {
            offset: low.iter().zip(high).map(|(l, h)| 0.5 * (l + h)).collect(),
            scale: low.iter().zip(high).map(|(l, h)| 0.5 * (h - l)).collect(),
        };
        scale.check()?;
        Ok(scale)
    }

    /// Dimension.
    pub fn dim(&self) -> usize {
        self.offset.len()
    }

    /// Checks equal lengths and finite numbers.
    pub fn check(&self) -> Result<()> {
        check_columns(
            "action scale",
            ("offsets", &self.offset),
            ("scales", &self.scale),
        )
    }

    /// Scales a tensor: `y` is `batch x act_dim`, the result `batch x act_dim` (f32).
    pub fn forward(&self, y: &Tensor) -> Tensor {
        let offset = f32_tensor(&self.offset).to_device(y.device());
        let scale = f32_tensor(&self.scale).to_device(y.device());
        y * scale + offset
    }
}

/// Checks that the two per-dimension vectors of `what` have the same length, at least 1,
/// and finite numbers; each is named for the errors.
fn check_columns(what: &str, a: (&str, &[f64]), b: (&str, &[f64])) -> Result<()> {
    if a.1.len() != b.1.len() || a.1.is_empty() {
        return Err(Error::Invalid(format!(
            "{what} has {} {} and {} {} (need equal, at least 1)",
            a.1.len(),
            a.0,
            b.1.len(),
            b.0
        )));
    }
    for (name, values) in [a, b] {
        if let Some(i) = values.iter().position(|v| !v.is_finite()) {
            return Err(Error::Invalid(format!(
                "{what}: {name}[{i}] is not finite ({})",
                values[i]
            )));
        }
    }
    Ok(())
}

/// A 1-D f32 tensor of f64 numbers.
fn f32_tensor(values: &[f64]) -> Tensor {
    let values: Vec<f32> = values.iter().map(|&v| v as f32).collect();
    Tensor::of_slice(&values)
}
