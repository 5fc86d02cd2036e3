//! The inference side of a trained network: [`NetPolicy`] runs an exported [`Mlp`] with
//! nalgebra `f32` matrices, without torch, so it is `Sync`, cheap to share between rollout
//! threads and fast on single observations.

use nalgebra::{DMatrix, DVector};

use crate::error::{Error, Result};
use crate::nn::nets::{Layer, Mlp, NetConfig, Output};
use crate::nn::scaling::{ActionScale, Normalizer};
use crate::policy::Policy;

/// One affine layer, `y = W x + b`.
#[derive(Debug, Clone, PartialEq)]
struct Dense {
    /// `W`, `out x in`.
    weight: DMatrix<f32>,
    /// `b`, `out`.
    bias: DVector<f32>,
}

/// A trained network as a policy: `a = scale(act(W_L relu(.. relu(W_1 norm(s) + b_1)) + b_L))`
/// with `norm` the observation [`Normalizer`], `act` the output activation and `scale` the
/// optional [`ActionScale`]. Computes in `f32` like training; the normaliser and the action
/// scale are rounded to `f32` on construction, so that a saved policy loads back identical.
#[derive(Debug, Clone, PartialEq)]
pub struct NetPolicy {
    normalizer: Normalizer,
    layers: Vec<Dense>,
    output: Output,
    action_scale: Option<ActionScale>,
}

impl NetPolicy {
    /// Builds a policy from plain layers (first layer first). Checks that every layer is
    /// well formed and finite, that the widths chain (layer `i`'s output is layer `i+1`'s
    /// input), that the normaliser fits the first layer's input and the action scale the
    /// last layer's output.
    pub fn new(
        normalizer: Normalizer,
        layers: &[Layer],
        output: Output,
        action_scale: Option<ActionScale>,
    ) -> Result<NetPolicy> {
        // Rounded first, so the checks see the numbers that are used (1e-40 is a positive
        // std in f64 but zero in f32).
        let normalizer = Normalizer {
            mean: round_f32(&normalizer.mean),
            std: round_f32(&normalizer.std),
        };
        let action_scale = action_scale.map(|s| ActionScale {
            offset: round_f32(&s.offset),
            scale: round_f32(&s.scale),
        });
        normalizer.check()?;
        if layers.is_empty() {
            return Err(Error::Invalid("a network needs at least one layer".into()));
        }
        for (i, layer) in layers.iter().enumerate() {
            layer.check(&format!("layers.{i}"))?;
        }
        for (i, pair) in layers.windows(2).enumerate() {
            if pair[0].out_dim != pair[1].in_dim {
                return Err(Error::Invalid(format!(
                    "layers.{i} has {} outputs, but layers.{} takes {} inputs",
                    pair[0].out_dim,
                    i + 1,
                    pair[1].in_dim
                )));
            }
        }
        if normalizer.dim() != layers[0].in_dim {
            return Err(Error::Invalid(format!(
                "the normaliser has {} dimensions, but the network takes {} inputs",
                normalizer.dim(),
                layers[0].in_dim
            )));
        }
        let act_dim = layers[layers.len() - 1].out_dim;
        if let Some(scale) = &action_scale {
            scale.check()?;
            if scale.dim() != act_dim {
                return Err(Error::Invalid(format!(
                    "the action scale has {} dimensions, but the network has {act_dim} outputs",
                    scale.dim()
                )));
            }
        }
        let layers = layers
            .iter()
            .map(|l| Dense {
                // `weight` is row-major; nalgebra stores column-major.
                weight: DMatrix::from_row_slice(l.out_dim, l.in_dim, &l.weight),
                bias: DVector::from_column_slice(&l.bias),
            })
            .collect();
        Ok(NetPolicy {
            normalizer,
            layers,
            output,
            action_scale,
        })
    }

    /// An untrained policy of the given shape with seeded random weights (torch's default
    /// initialisation) and no normalisation: a stand-in expert for tests and benchmarks.
    pub fn random(obs_dim: usize, act_dim: usize, net: &NetConfig, seed: u64) -> Result<NetPolicy> {
        let layers = crate::nn::nets::random_layers(&net.widths(obs_dim, act_dim), seed);
        NetPolicy::new(Normalizer::identity(obs_dim), &layers, net.output, None)
    }

    /// The policy of a trained network, with its observation normaliser and optional
    /// action scale.
    pub fn from_mlp(
        mlp: &Mlp,
        normalizer: Normalizer,
        action_scale: Option<ActionScale>,
    ) -> Result<NetPolicy> {
        NetPolicy::new(normalizer, &mlp.export(), mlp.output(), action_scale)
    }

    /// The observation normaliser (f32 values).
    pub fn normalizer(&self) -> &Normalizer {
        &self.normalizer
    }

    /// The layers, first layer first, as plain numbers.
    pub fn layers(&self) -> Vec<Layer> {
        self.layers
            .iter()
            .map(|d| Layer {
                in_dim: d.weight.ncols(),
                out_dim: d.weight.nrows(),
                // The transpose's column-major storage is the row-major order of `W`.
                weight: d.weight.transpose().as_slice().to_vec(),
                bias: d.bias.as_slice().to_vec(),
            })
            .collect()
    }

    /// The output activation.
    pub fn output(&self) -> Output {
        self.output
    }

    /// The action scale, if any (f32 values).
    pub fn action_scale(&self) -> Option<&ActionScale> {
        self.action_scale.as_ref()
    }

    /// The network's shape (hidden widths and output activation).
    pub fn config(&self) -> NetConfig {
        NetConfig {
            hidden: self.layers[..self.layers.len() - 1]
                .iter()
                .map(|d| d.weight.nrows())
                .collect(),
            output: self.output,
        }
    }
}

impl Policy for NetPolicy {
    fn obs_dim(&self) -> usize {
        self.layers[0].weight.ncols()
    }

    fn act_dim(&self) -> usize {
        self.layers[self.layers.len() - 1].weight.nrows()
    }

    /// `obs` is `n x obs_dim` row-major, which is `obs_dim x n` column-major: one
    /// observation per column, so every layer is one product (`out x in` times `in x n`,
    /// by [`affine`]: each observation's action the same bits as alone), and the
    /// `act_dim x n` result is the `n x act_dim` row-major answer.
    ///
    /// # Panics
    /// If `obs.len() != n * obs_dim` (a broken contract, not bad data).
    fn act_batch(&self, obs: &[f64], n: usize) -> Vec<f64> {
        let obs_dim = self.obs_dim();
        assert_eq!(
            obs.len(),
            n * obs_dim,
            "NetPolicy::act_batch: {} numbers are not {n} observations of length {obs_dim}",
            obs.len()
        );
        let norm = &self.normalizer;
        let mut x = DMatrix::from_iterator(
            obs_dim,
            n,
            obs.chunks_exact(obs_dim).flat_map(|row| {
                row.iter()
                    .zip(&norm.mean)
                    .zip(&norm.std)
                    .map(|((x, m), s)| ((x - m) / s) as f32)
            }),
        );
        let last = self.layers.len() - 1;
        for (i, layer) in self.layers.iter().enumerate() {
            let mut h = DMatrix::zeros(layer.bias.len(), n);
            affine(&layer.weight, &layer.bias, x.as_slice(), h.as_mut_slice());
            if i < last {
                // Not `max(v, 0)`, which turns NaN into 0: a non-finite activation must
                // reach the output, where callers treat it as an error.
                h.apply(|v| {
                    if *v < 0.0 {
                        *v = 0.0
                    }
                });
            }
            x = h;
        }
        if self.output == Output::Tanh {
            // tanh(inf) = 1 would hide an overflow: a non-finite pre-activation gives NaN.
            x.apply(|v| *v = if v.is_finite() { v.tanh() } else { f32::NAN });
        }
        let act_dim = self.act_dim();
        match &self.action_scale {
            None => x.iter().map(|&y| f64::from(y)).collect(),
            Some(s) => x
                .iter()
                .enumerate()
                .map(|(k, &y)| {
                    let j = k % act_dim;
                    s.offset[j] + s.scale[j] * f64::from(y)
                })
                .collect(),
        }
    }
}

/// `Y = W X + b` (b added to every column): `w` is `W` column-major (`out x in`, one column
/// per input), `x` holds `n` columns of `in` numbers and `y` `n` columns of `out`, both
/// column-major. Each output column is computed by the same operations in the same order
/// whatever `n` is (four columns of `W` per pass over it, in the order of the inputs), so
/// an observation's action has the same bits alone or in a batch, and evaluating episodes
/// in lockstep equals evaluating them one by one. The loop over the four columns' block
/// runs over every observation before the next block, so a block of `W` is read from
/// memory once per batch, and the loop over `out` vectorises.
fn affine(w: &DMatrix<f32>, b: &DVector<f32>, x: &[f32], y: &mut [f32]) {
    let (out, inputs) = (w.nrows(), w.ncols());
    for column in y.chunks_exact_mut(out) {
        column.copy_from_slice(b.as_slice());
    }
    let w = w.as_slice();
    let split = 4 * out * (inputs / 4);
    for (k, block) in w[..split].chunks_exact(4 * out).enumerate() {
        let (c01, c23) = block.split_at(2 * out);
        let ((c0, c1), (c2, c3)) = (c01.split_at(out), c23.split_at(out));
        for (y, x) in y.chunks_exact_mut(out).zip(x.chunks_exact(inputs)) {
            let (x0, x1, x2, x3) = (x[4 * k], x[4 * k + 1], x[4 * k + 2], x[4 * k + 3]);
            for ((((y, a), b), c), d) in y.iter_mut().zip(c0).zip(c1).zip(c2).zip(c3) {
                *y += x0 * a + x1 * b + x2 * c + x3 * d;
            }
        }
    }
    for (j, col) in (inputs / 4 * 4..).zip(w[split..].chunks_exact(out)) {
        for (y, x) in y.chunks_exact_mut(out).zip(x.chunks_exact(inputs)) {
            let xj = x[j];
            for (y, a) in y.iter_mut().zip(col) {
                *y += xj * a;
            }
        }
    }
}

/// The numbers rounded to the nearest `f32`.
fn round_f32(values: &[f64]) -> Vec<f64> {
    values.iter().map(|&v| f64::from(v as f32)).collect()
}
