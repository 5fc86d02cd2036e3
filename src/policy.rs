//! Policies: observation in, action out, batched. Shared by experts, learners and the
//! simple baselines of `env rollout`.

use std::sync::Mutex;

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// A deterministic map from observations to actions. `Sync`, so parallel rollouts share
/// one policy.
pub trait Policy: Send + Sync {
    /// Observation length.
    fn obs_dim(&self) -> usize;
    /// Action length.
    fn act_dim(&self) -> usize;
    /// Actions for `n` observations: `obs` is `n x obs_dim` row-major, the result
    /// `n x act_dim` row-major.
    fn act_batch(&self, obs: &[f64], n: usize) -> Vec<f64>;
    /// The action for one observation (obs_dim -> act_dim).
    fn act(&self, obs: &[f64]) -> Vec<f64> {
        self.act_batch(obs, 1)
    }
}

/// Always the zero action.
pub struct ZeroPolicy {
    /// Observation length.
    pub obs_dim: usize,
    /// Action length.
    pub act_dim: usize,
}

impl Policy for ZeroPolicy {
    fn obs_dim(&self) -> usize {
        self.obs_dim
    }
    fn act_dim(&self) -> usize {
        self.act_dim
    }
    fn act_batch(&self, _obs: &[f64], n: usize) -> Vec<f64> {
        vec![0.0; n * self.act_dim]
    }
}

/// Uniform random actions in a box, from a seeded stream (ignores the observation).
pub struct RandomPolicy {
    obs_dim: usize,
    low: Vec<f64>,
    high: Vec<f64>,
    rng: Mutex<ChaCha8Rng>,
}

impl RandomPolicy {
    /// Uniform actions in `[low, high]` per dimension.
    pub fn new(obs_dim: usize, low: Vec<f64>, high: Vec<f64>, seed: u64) -> Self {
        RandomPolicy {
            obs_dim,
            low,
            high,
            rng: Mutex::new(ChaCha8Rng::seed_from_u64(seed)),
        }
    }
}

impl Policy for RandomPolicy {
    fn obs_dim(&self) -> usize {
        self.obs_dim
    }
    fn act_dim(&self) -> usize {
        self.low.len()
    }
    fn act_batch(&self, _obs: &[f64], n: usize) -> Vec<f64> {
        let mut rng = self.rng.lock().expect("random policy lock");
        (0..n)
            .flat_map(|_| self.low.iter().zip(&self.high))
            .map(|(&lo, &hi)| rng.gen_range(lo..=hi))
            .collect()
    }
}
