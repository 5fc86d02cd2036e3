//! Simple policies: the zero and random baselines of `env rollout` and the LQG system's
//! optimal controller (its expert).

use std::sync::Mutex;

use nalgebra::RowVector2;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use super::Policy;
use crate::env::lqg::LqgConfig;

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

/// The optimal controller `a = K* x` of an LQG system: its expert.
pub struct LqgExpert {
    /// The gain K* (1 x 2).
    pub gain: RowVector2<f64>,
}

impl LqgExpert {
    /// The optimal controller of `config`.
    pub fn new(config: &LqgConfig) -> Self {
        LqgExpert {
            gain: config.optimal_gain(),
        }
    }
}

impl Policy for LqgExpert {
    fn obs_dim(&self) -> usize {
        2
    }
    fn act_dim(&self) -> usize {
        1
    }
    fn act_batch(&self, obs: &[f64], n: usize) -> Vec<f64> {
        obs.chunks_exact(2)
            .take(n)
            .map(|x| self.gain[0] * x[0] + self.gain[1] * x[1])
            .collect()
    }
}
