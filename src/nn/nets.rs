//! The training side of the networks (tch): multilayer perceptrons, observation
//! normalisation, action scaling, and the export of trained weights to plain `f32` layers,
//! which [`crate::policy::network::NetPolicy`] runs without torch and [`crate::policy::file`] saves.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use tch::{nn, Kind, Tensor};

use crate::error::{Error, Result};

/// The activation applied to the last layer's output.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Output {
    /// No activation: an unbounded output.
    #[default]
    Identity,
    /// `tanh`: every output in (-1, 1) (scale it to an action box with [`ActionScale`]).
    Tanh,
}

/// The shape of a network: hidden layer sizes and output activation. Inputs and outputs
/// follow from the data.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct NetConfig {
    /// Widths of the hidden layers, each followed by a ReLU; empty is a linear map
    /// (`--net linear`). The paper uses two layers of 256.
    pub hidden: Vec<usize>,
    /// Activation of the output layer.
    pub output: Output,
}

impl Default for NetConfig {
    fn default() -> Self {
        NetConfig {
            hidden: vec![256, 256],
            output: Output::Identity,
        }
    }
}

impl NetConfig {
    /// A linear map (no hidden layer) with the given output activation.
    pub fn linear(output: Output) -> NetConfig {
        NetConfig {
            hidden: Vec::new(),
            output,
        }
    }

    /// Layer widths from input to output: `[in_dim, hidden.., out_dim]`.
    pub fn widths(&self, in_dim: usize, out_dim: usize) -> Vec<usize> {
        std::iter::once(in_dim)
            .chain(self.hidden.iter().copied())
            .chain(std::iter::once(out_dim))
            .collect()
    }

    /// Checks that every width is from 1 to [`MAX_WIDTH`], that there are at most
    /// [`MAX_HIDDEN_LAYERS`] layers and, between them, at most [`MAX_WEIGHTS`] weights:
    /// before anything is allocated (a var store of 10^18 weights panics in torch).
    pub fn check(&self) -> Result<()> {
        if let Some(i) = self.hidden.iter().position(|&w| w == 0) {
            return Err(Error::Invalid(format!("hidden layer {i} has width 0")));
        }
        if let Some(i) = self.hidden.iter().position(|&w| w > MAX_WIDTH) {
            return Err(Error::Invalid(format!(
                "hidden layer {i} has width {}: at most {MAX_WIDTH}",
                self.hidden[i]
            )));
        }
        if self.hidden.len() > MAX_HIDDEN_LAYERS {
            return Err(Error::Invalid(format!(
                "{} hidden layers: at most {MAX_HIDDEN_LAYERS}",
                self.hidden.len()
            )));
        }
        // Widths are at most 2^16 and layers few: the sum cannot overflow.
        let weights: usize = self.hidden.windows(2).map(|w| w[0] * w[1]).sum();
        if weights > MAX_WEIGHTS {
            return Err(Error::Invalid(format!(
                "hidden layers {:?} hold {weights} weights: at most {MAX_WEIGHTS}",
                self.hidden
            )));
        }
        Ok(())
    }
}

/// The widest hidden layer a network may have.
pub const MAX_WIDTH: usize = 1 << 16;

/// The most hidden layers a network may have.
pub const MAX_HIDDEN_LAYERS: usize = 64;

/// The most weights between a network's hidden layers (2^28: 1 GiB of f32, before the
/// optimiser's moments).
pub const MAX_WEIGHTS: usize = 1 << 28;

/// One affine layer as plain numbers: `y = W x + b`.
#[derive(Debug, Clone, PartialEq)]
pub struct Layer {
    /// Input width.
    pub in_dim: usize,
    /// Output width.
    pub out_dim: usize,
    /// `W`, `out_dim x in_dim` row-major.
    pub weight: Vec<f32>,
    /// `b`, `out_dim`.
    pub bias: Vec<f32>,
}

impl Layer {
    /// Checks that the buffers fit the widths and every number is finite; `name` says which
    /// layer in the error.
    pub fn check(&self, name: &str) -> Result<()> {
        if self.in_dim == 0 || self.out_dim == 0 {
            return Err(Error::Invalid(format!(
                "{name} is {} x {}: widths must be at least 1",
                self.out_dim, self.in_dim
            )));
        }
        if self.weight.len() != self.out_dim * self.in_dim {
            return Err(Error::Invalid(format!(
                "{name}.weight holds {} numbers, but the layer is {} x {}",
                self.weight.len(),
                self.out_dim,
                self.in_dim
            )));
        }
        if self.bias.len() != self.out_dim {
            return Err(Error::Invalid(format!(
                "{name}.bias holds {} numbers, but the layer has {} outputs",
                self.bias.len(),
                self.out_dim
            )));
        }
        for (part, values) in [("weight", &self.weight), ("bias", &self.bias)] {
            if let Some(i) = values.iter().position(|v| !v.is_finite()) {
                return Err(Error::Invalid(format!(
                    "{name}.{part}[{i}] is not finite ({})",
                    values[i]
                )));
            }
        }
        Ok(())
    }
}

/// Layers of the given widths (`[in, hidden.., out]`) with weights and biases uniform in
/// `±1/sqrt(fan_in)` (torch's default initialisation), from a seeded stream.
pub fn random_layers(widths: &[usize], seed: u64) -> Vec<Layer> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    widths
        .windows(2)
        .map(|w| {
            let (in_dim, out_dim) = (w[0], w[1]);
            let bound = 1.0 / (in_dim as f32).sqrt();
            let mut draw = |n: usize| (0..n).map(|_| rng.gen_range(-bound..bound)).collect();
            Layer {
                in_dim,
                out_dim,
                weight: draw(in_dim * out_dim),
                bias: draw(out_dim),
            }
        })
        .collect()
}

/// A multilayer perceptron: affine layers with ReLU between them and an optional tanh on
/// the output. Its variables live in a [`nn::VarStore`] as `layers.<i>.weight`
/// (`out x in`) and `layers.<i>.bias` (`out`) under the path it was built on.
#[derive(Debug)]
pub struct Mlp {
    layers: Vec<nn::Linear>,
    output: Output,
    widths: Vec<usize>,
}

impl Mlp {
    /// Builds an `in_dim -> hidden.. -> out_dim` network under `path`, initialised like
    /// PyTorch's `nn.Linear` (as the paper's reference code): weights and biases uniform in
    /// `±1/sqrt(fan_in)`, drawn from torch's global generator (`tch::manual_seed`).
    pub fn new(path: &nn::Path, in_dim: usize, out_dim: usize, config: &NetConfig) -> Result<Mlp> {
        config.check()?;
        if in_dim == 0 || out_dim == 0 {
            return Err(Error::Invalid(format!(
                "a network needs inputs and outputs, got {in_dim} -> {out_dim}"
            )));
        }
        let widths = config.widths(in_dim, out_dim);
        let layers_path = path / "layers";
        let layers = widths
            .windows(2)
            .enumerate()
            .map(|(i, w)| {
                // PyTorch's nn.Linear initialisation (tch's default is He-uniform, which
                // is sqrt(6) times wider).
                let bound = 1.0 / (w[0] as f64).sqrt();
                let init = nn::Init::Uniform {
                    lo: -bound,
                    up: bound,
                };
                let config = nn::LinearConfig {
                    ws_init: init,
                    bs_init: Some(init),
                    bias: true,
                };
                nn::linear(&layers_path / i, w[0] as i64, w[1] as i64, config)
            })
            .collect();
        Ok(Mlp {
            layers,
            output: config.output,
            widths,
        })
    }

    /// The forward pass: `x` is `batch x in_dim` f32, the result `batch x out_dim` f32.
    pub fn forward(&self, x: &Tensor) -> Tensor {
        let last = self.layers.len() - 1;
        let mut h = x.shallow_clone();
        for (i, layer) in self.layers.iter().enumerate() {
            // One fused `x W^T + b` (tch's Linear module runs a matmul and then an add),
            // and the ReLU in place: neither's gradient needs the pre-activation.
            h = h.linear(&layer.ws, layer.bs.as_ref());
            if i < last {
                h = h.relu_();
            }
        }
        match self.output {
            Output::Identity => h,
            Output::Tanh => h.tanh(),
        }
    }

    /// Input width.
    pub fn in_dim(&self) -> usize {
        self.widths[0]
    }

    /// Output width.
    pub fn out_dim(&self) -> usize {
        self.widths[self.widths.len() - 1]
    }

    /// The output activation.
    pub fn output(&self) -> Output {
        self.output
    }

    /// The shape as a config (hidden widths and output activation).
    pub fn config(&self) -> NetConfig {
        NetConfig {
            hidden: self.widths[1..self.widths.len() - 1].to_vec(),
            output: self.output,
        }
    }

    /// Copies the current weights out, first layer first.
    pub fn export(&self) -> Vec<Layer> {
        self.layers
            .iter()
            .zip(self.widths.windows(2))
            .map(|(layer, w)| Layer {
                in_dim: w[0],
                out_dim: w[1],
                weight: to_f32_vec(&layer.ws),
                bias: match &layer.bs {
                    Some(bs) => to_f32_vec(bs),
                    None => vec![0.0; w[1]],
                },
            })
            .collect()
    }

    /// Overwrites the weights with `layers` (as written by [`Mlp::export`]); the widths must
    /// match this network's.
    pub fn import(&mut self, layers: &[Layer]) -> Result<()> {
        if layers.len() != self.layers.len() {
            return Err(Error::Invalid(format!(
                "{} layers given, but the network has {}",
                layers.len(),
                self.layers.len()
            )));
        }
        for (i, (given, w)) in layers.iter().zip(self.widths.windows(2)).enumerate() {
            given.check(&format!("layers.{i}"))?;
            if (given.in_dim, given.out_dim) != (w[0], w[1]) {
                return Err(Error::Invalid(format!(
                    "layers.{i} is {} x {}, but the network's is {} x {}",
                    given.out_dim, given.in_dim, w[1], w[0]
                )));
            }
        }
        tch::no_grad(|| {
            for (layer, given) in self.layers.iter_mut().zip(layers) {
                let shape = [given.out_dim as i64, given.in_dim as i64];
                layer.ws.copy_(&Tensor::of_slice(&given.weight).view(shape));
                if let Some(bs) = layer.bs.as_mut() {
                    bs.copy_(&Tensor::of_slice(&given.bias));
                }
            }
        });
        Ok(())
    }
}

/// The numbers of a tensor, in row-major order, as f32.
fn to_f32_vec(t: &Tensor) -> Vec<f32> {
    Vec::<f32>::from(&t.detach().contiguous())
}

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
        if self.mean.len() != self.std.len() || self.mean.is_empty() {
            return Err(Error::Invalid(format!(
                "normaliser has {} means and {} stds (need equal, at least 1)",
                self.mean.len(),
                self.std.len()
            )));
        }
        if let Some(i) = self.mean.iter().position(|m| !m.is_finite()) {
            return Err(Error::Invalid(format!(
                "normaliser mean[{i}] is not finite ({})",
                self.mean[i]
            )));
        }
        if let Some(i) = self.std.iter().position(|s| !(s.is_finite() && *s > 0.0)) {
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
        let mean = f32_tensor(&self.mean).to_device(x.device());
        let std = f32_tensor(&self.std).to_device(x.device());
        (x.to_kind(Kind::Float) - mean) / std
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
        if self.offset.len() != self.scale.len() || self.offset.is_empty() {
            return Err(Error::Invalid(format!(
                "action scale has {} offsets and {} scales (need equal, at least 1)",
                self.offset.len(),
                self.scale.len()
            )));
        }
        if let Some(i) = self
            .offset
            .iter()
            .chain(&self.scale)
            .position(|v| !v.is_finite())
        {
            return Err(Error::Invalid(format!(
                "action scale entry {i} is not finite"
            )));
        }
        Ok(())
    }

    /// Scales a tensor: `y` is `batch x act_dim`, the result `batch x act_dim` (f32).
    pub fn forward(&self, y: &Tensor) -> Tensor {
        let offset = f32_tensor(&self.offset).to_device(y.device());
        let scale = f32_tensor(&self.scale).to_device(y.device());
        y * scale + offset
    }
}

/// A 1-D f32 tensor of f64 numbers.
fn f32_tensor(values: &[f64]) -> Tensor {
    let values: Vec<f32> = values.iter().map(|&v| v as f32).collect();
    Tensor::of_slice(&values)
}

/// Prepares the calling thread for training: flushes subnormal floats to zero on x86-64
/// (see [`crate::sim::cpu::flush_denormals`]; without it weight decay drives weights into
/// subnormals and steps get 2-3x slower; tch 0.10 has no binding for libtorch's own
/// `set_flush_denormal`) and sets libtorch's intra-op thread count (process-wide).
/// Call it on every thread that trains, before its first torch operation, so that the
/// intra-op threads libtorch starts from it inherit the setting. More threads than the
/// machine has cores are refused: they only slow every step down, by orders of magnitude.
pub fn init_torch(threads: usize) -> Result<()> {
    let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
    if threads == 0 || threads > cores {
        return Err(Error::Invalid(format!(
            "--threads must be from 1 to {cores} (this machine's cores), got {threads}"
        )));
    }
    crate::sim::cpu::flush_denormals();
    tch::set_num_threads(threads as i32);
    Ok(())
}
