//! Training rows as tensors, and the minibatches and seeded initialisation over them.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use tch::{nn, Tensor};

use super::FitConfig;
use crate::error::Result;
use crate::nn::nets::{Mlp, NetConfig};
use crate::nn::scaling::Normalizer;

/// What a fit reads: the rows it learns from, the held-out rows it validates and selects
/// on, and the settings every learner shares.
#[derive(Clone, Copy)]
pub struct Fit<'a> {
    /// Training rows.
    pub train: &'a Rows,
    /// Held-out rows.
    pub val: &'a Rows,
    /// Optimiser, network, budget and seed.
    pub config: &'a FitConfig,
}

/// Training rows as f32 tensors: observations already normalised.
pub struct Rows {
    /// Instruments `z`, normalised (n x z_dim): `s_{t-H}`, then any older (state, action)
    /// pairs.
    pub z: Tensor,
    /// Observations `s_t`, normalised (n x obs_dim).
    pub obs: Tensor,
    /// Recorded (noisy) actions `a_t` (n x act_dim).
    pub act: Tensor,
    /// The expert's clean actions `a*_t` (n x act_dim), where the recording holds them: for
    /// the log's diagnostic error only; no objective and no selection sees them.
    pub expert: Option<Tensor>,
}

impl Rows {
    /// Builds rows from row-major f64 arrays (`z`: n x z_dim, `obs`: n x obs_dim, `act`:
    /// n x act_dim), the observations scaled by `normalizer` and the instruments by
    /// `z_normalizer` (the same one for an instrument that is one observation).
    pub fn new(
        z: &[f64],
        obs: &[f64],
        act: &[f64],
        n: usize,
        normalizer: &Normalizer,
        z_normalizer: &Normalizer,
    ) -> Rows {
        let obs_dim = normalizer.dim() as i64;
        let act_dim = (act.len() / n.max(1)) as i64;
        Rows {
            z: z_normalizer.forward(&matrix(z, n as i64, z_normalizer.dim() as i64)),
            obs: normalizer.forward(&matrix(obs, n as i64, obs_dim)),
            act: matrix(act, n as i64, act_dim),
            expert: None,
        }
    }

    /// These rows with the expert's clean actions (`expert`: n x act_dim, row-major).
    pub fn with_expert(self, expert: &[f64]) -> Rows {
        let (n, d) = (self.act.size()[0], self.act.size()[1]);
        Rows {
            expert: Some(matrix(expert, n, d)),
            ..self
        }
    }

    /// Number of rows.
    pub fn len(&self) -> usize {
        self.act.size()[0] as usize
    }

    /// The rows at `idx` (int64, m), in its order.
    pub fn select(&self, idx: &Tensor) -> Rows {
        let pick = |t: &Tensor| t.index_select(0, idx);
        Rows {
            z: pick(&self.z),
            obs: pick(&self.obs),
            act: pick(&self.act),
            expert: self.expert.as_ref().map(pick),
        }
    }

    /// Whether there are no rows.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }
}

/// An `n x d` f32 tensor of row-major f64 numbers.
fn matrix(values: &[f64], n: i64, d: i64) -> Tensor {
    let values: Vec<f32> = values.iter().map(|&v| v as f32).collect();
    Tensor::of_slice(&values).view([n, d])
}

/// Bytes of the buffer [`tensor_by_chunks`] fills at a time.
const CHUNK_BYTES: usize = 32 << 20;

/// An `n x width` f32 tensor whose rows `fill(range, buffer)` writes, a chunk of rows at a
/// time, to `buffer` (`range.len() x width`, row-major): beside the result a fit holds one
/// chunk (32 MiB), not a second copy of it (for the pools of fresh states, the largest
/// tensors a fit holds).
pub(crate) fn tensor_by_chunks(
    n: usize,
    width: usize,
    fill: impl FnMut(std::ops::Range<usize>, &mut [f32]) -> Result<()>,
) -> Result<Tensor> {
    tensor_in_chunks(n, width, (CHUNK_BYTES / 4 / width.max(1)).max(1), fill)
}

/// [`tensor_by_chunks`] with chunks of `chunk` rows.
fn tensor_in_chunks(
    n: usize,
    width: usize,
    chunk: usize,
    mut fill: impl FnMut(std::ops::Range<usize>, &mut [f32]) -> Result<()>,
) -> Result<Tensor> {
    let out = Tensor::zeros(
        &[n as i64, width as i64],
        (tch::Kind::Float, tch::Device::Cpu),
    );
    let mut buffer = vec![0.0f32; chunk.min(n) * width];
    for lo in (0..n).step_by(chunk) {
        let hi = (lo + chunk).min(n);
        let buffer = &mut buffer[..(hi - lo) * width];
        fill(lo..hi, buffer)?;
        out.narrow(0, lo as i64, (hi - lo) as i64)
            .copy_(&Tensor::of_slice(buffer).view([(hi - lo) as i64, width as i64]));
    }
    Ok(out)
}

/// Mean squared error of `pred` against `target`, summed over action dimensions and
/// averaged over rows (the action error the paper reports).
pub(crate) fn mse(pred: &Tensor, target: &Tensor) -> Tensor {
    // torch's fused mean over all elements, times the width: one op each way instead of
    // four.
    pred.mse_loss(target, tch::Reduction::Mean) * pred.size()[1] as f64
}

/// Draws minibatch indices from a seeded stream (so runs repeat whatever else uses
/// torch's global generator).
pub(crate) struct Minibatches {
    rng: ChaCha8Rng,
    n: usize,
    batch: usize,
}

impl Minibatches {
    /// Batches of `batch` indices in `0..n`, drawn with replacement.
    pub fn new(n: usize, batch: usize, seed: u64) -> Minibatches {
        Minibatches {
            rng: ChaCha8Rng::seed_from_u64(seed),
            n,
            batch,
        }
    }

    /// The next batch, as an int64 tensor (batch).
    pub fn next(&mut self) -> Tensor {
        let idx: Vec<i64> = (0..self.batch)
            .map(|_| self.rng.gen_range(0..self.n) as i64)
            .collect();
        Tensor::of_slice(&idx)
    }
}

/// A network `in_dim -> out_dim` of shape `net` in a variable store of its own, initialised
/// by [`seeded_init`] from `seed`.
pub(crate) fn seeded_net(
    in_dim: usize,
    out_dim: usize,
    net: &NetConfig,
    seed: u64,
) -> Result<(nn::VarStore, Mlp)> {
    let vs = nn::VarStore::new(tch::Device::Cpu);
    let mut mlp = Mlp::new(&vs.root(), in_dim, out_dim, net)?;
    seeded_init(&mut mlp, seed)?;
    Ok((vs, mlp))
}

/// A fresh policy network for `rows` (obs_dim -> act_dim) of `config`'s shape, seeded
/// from its seed and the stage's name: [`seeded_net`].
pub(crate) fn seeded_policy(
    rows: &Rows,
    config: &FitConfig,
    stage: &str,
) -> Result<(nn::VarStore, Mlp)> {
    seeded_net(
        rows.obs.size()[1] as usize,
        rows.act.size()[1] as usize,
        &config.net(),
        crate::seeds::derive(config.seed, stage, 0),
    )
}

/// Initialises an MLP with [`crate::nn::nets::random_layers`], so the same seed gives the same network
/// whatever else uses torch's global generator.
pub(crate) fn seeded_init(mlp: &mut Mlp, seed: u64) -> Result<()> {
    let config = mlp.config();
    mlp.import(&crate::nn::nets::random_layers(
        &config.widths(mlp.in_dim(), mlp.out_dim()),
        seed,
    ))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_tensor_filled_by_chunks_holds_every_row_once_in_order() {
        // 10 rows in chunks of 3: ranges 0..3, 3..6, 6..9 and 9..10.
        let mut ranges = Vec::new();
        let t = tensor_in_chunks(10, 4, 3, |rows, buffer| {
            assert_eq!(buffer.len(), rows.len() * 4);
            for (i, row) in rows.clone().zip(buffer.chunks_exact_mut(4)) {
                for (j, v) in row.iter_mut().enumerate() {
                    *v = (i * 4 + j) as f32;
                }
            }
            ranges.push(rows);
            Ok(())
        })
        .unwrap();
        assert_eq!(ranges, [0..3, 3..6, 6..9, 9..10]);
        let want = Tensor::arange(40, (tch::Kind::Float, tch::Device::Cpu)).view([10, 4]);
        assert!(t.equal(&want));
    }
}
