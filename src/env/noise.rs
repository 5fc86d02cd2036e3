//! Temporally correlated noise (TCN): `n_t = w_0 u_t + w_1 (u_{t-1} + ... + u_{t-H})`,
//! `u ~ N(0, sigma^2)`, added to the expert's action; the weights are 1 unless set (the
//! paper's reference code weighs its lander's noise 0.1 and 8). Consecutive steps share H
//! draws, so the noise that pushed the state `s_t` (through `a_{t-1}`) also sits in `a_t`.

use std::collections::VecDeque;

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};
use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};

/// The longest noise horizon H accepted: the process keeps H + 1 draws per step.
pub const MAX_HORIZON: usize = 10_000;

/// How the noise draws map onto action dimensions.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "kebab-case")]
pub enum NoiseDims {
    /// One scalar draw per step, added to every action dimension (the paper's experiments).
    Shared,
    /// One draw per action dimension per step.
    Independent,
}

impl std::fmt::Display for NoiseDims {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            NoiseDims::Shared => "shared",
            NoiseDims::Independent => "independent",
        })
    }
}

/// The TCN process's parameters.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct NoiseConfig {
    /// Standard deviation of each draw u.
    pub sigma: f64,
    /// How many past draws each step carries (H); the instrument lag.
    pub horizon: usize,
    /// Shared or independent draws across action dimensions.
    pub dims: NoiseDims,
    /// Weights `[w_0, w_1]` of the newest draw `u_t` and of each older one `u_{t-1}` ..
    /// `u_{t-H}` (`[1, 1]`, the plain sum, is left out of files).
    #[serde(default = "unit_weights", skip_serializing_if = "is_unit")]
    pub weights: [f64; 2],
}

/// The plain sum's weights.
pub const UNIT_WEIGHTS: [f64; 2] = [1.0, 1.0];

pub(crate) fn unit_weights() -> [f64; 2] {
    UNIT_WEIGHTS
}

pub(crate) fn is_unit(weights: &[f64; 2]) -> bool {
    *weights == UNIT_WEIGHTS
}

/// Refuses weights that are not finite and >= 0.
pub fn check_weights(weights: &[f64; 2]) -> std::result::Result<(), String> {
    if weights.iter().all(|w| w.is_finite() && *w >= 0.0) {
        return Ok(());
    }
    Err(format!(
        "noise weights must be finite and >= 0 (W0 for the newest draw, W1 for the older ones), got {weights:?}"
    ))
}

impl NoiseConfig {
    /// Noise of scale `sigma` over `horizon` past draws, plain sum.
    pub const fn new(sigma: f64, horizon: usize, dims: NoiseDims) -> Self {
        NoiseConfig {
            sigma,
            horizon,
            dims,
            weights: UNIT_WEIGHTS,
        }
    }

    /// The same noise with the draws weighted `weights` (newest, older).
    pub const fn with_weights(self, weights: [f64; 2]) -> Self {
        NoiseConfig { weights, ..self }
    }

    /// No noise at all.
    pub fn none() -> Self {
        NoiseConfig::new(0.0, 0, NoiseDims::Shared)
    }

    /// Checks the parameters.
    pub fn validate(&self) -> Result<()> {
        if !(self.sigma.is_finite() && self.sigma >= 0.0) {
            return Err(Error::Invalid(format!(
                "noise sigma must be finite and >= 0, got {}",
                self.sigma
            )));
        }
        if self.horizon > MAX_HORIZON {
            return Err(Error::Invalid(format!(
                "the noise horizon must be at most {MAX_HORIZON} steps (ten times the robots' \
                 episodes), got {}",
                self.horizon
            )));
        }
        check_weights(&self.weights).map_err(Error::Invalid)
    }

    /// Variance of the summed noise per dimension: `(w_0^2 + H w_1^2) sigma^2`.
    pub fn variance(&self) -> f64 {
        let [w0, w1] = self.weights;
        (w0 * w0 + self.horizon as f64 * w1 * w1) * self.sigma * self.sigma
    }

    /// Covariance per dimension of `n_t` and `n_{t-k}`, k >= 1: they share
    /// `u_{t-k}` (weights `w_1` and `w_0`) and the H - k draws before it (`w_1` both).
    pub fn lag_covariance(&self, k: usize) -> f64 {
        if k == 0 {
            return self.variance();
        }
        if k > self.horizon {
            return 0.0;
        }
        let [w0, w1] = self.weights;
        (w0 * w1 + (self.horizon - k) as f64 * w1 * w1) * self.sigma * self.sigma
    }
}

impl std::fmt::Display for NoiseConfig {
    /// `sigma 0.5, horizon 1, shared draws`, and the weights when they are not 1, 1.
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "sigma {}, horizon {}, {} draws",
            self.sigma, self.horizon, self.dims
        )?;
        if !is_unit(&self.weights) {
            write!(
                f,
                ", weights {} (newest) and {} (older)",
                self.weights[0], self.weights[1]
            )?;
        }
        Ok(())
    }
}

/// The TCN process for one run: seeded, reset per episode.
pub struct Tcn {
    config: NoiseConfig,
    act_dim: usize,
    rng: ChaCha8Rng,
    /// The last H + 1 draws, newest first (each of length 1 or act_dim).
    window: VecDeque<Vec<f64>>,
}

impl Tcn {
    /// A process for actions of length `act_dim`; call [`Tcn::reset`] before each episode.
    pub fn new(config: NoiseConfig, act_dim: usize) -> Self {
        Tcn {
            config,
            act_dim,
            rng: ChaCha8Rng::seed_from_u64(0),
            window: VecDeque::new(),
        }
    }

    /// The parameters.
    pub fn config(&self) -> &NoiseConfig {
        &self.config
    }

    fn draw(&mut self) -> Vec<f64> {
        let n = match self.config.dims {
            NoiseDims::Shared => 1,
            NoiseDims::Independent => self.act_dim,
        };
        (0..n)
            .map(|_| {
                self.config.sigma * Distribution::<f64>::sample(&StandardNormal, &mut self.rng)
            })
            .collect()
    }

    /// Starts an episode: reseeds and draws the H pre-episode terms, so the process is
    /// stationary from the first step.
    pub fn reset(&mut self, seed: u64) {
        self.rng = ChaCha8Rng::seed_from_u64(seed);
        self.window.clear();
        for _ in 0..self.config.horizon {
            let u = self.draw();
            self.window.push_front(u);
        }
    }

    /// Advances one step and returns the weighted sum `n_t` (act_dim).
    pub fn sample(&mut self) -> Vec<f64> {
        let u = self.draw();
        self.window.push_front(u);
        self.window.truncate(self.config.horizon + 1);
        let mut total = vec![0.0; self.act_dim];
        for (age, u) in self.window.iter().enumerate() {
            let w = self.config.weights[age.min(1)];
            for (i, n) in total.iter_mut().enumerate() {
                *n += w * if u.len() == 1 { u[0] } else { u[i] };
            }
        }
        total
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Samples `episodes` x `len` steps of noise (act_dim 2).
    fn samples(config: NoiseConfig, episodes: u64, len: usize) -> Vec<Vec<[f64; 2]>> {
        let mut tcn = Tcn::new(config, 2);
        (0..episodes)
            .map(|e| {
                tcn.reset(e);
                (0..len)
                    .map(|_| {
                        let n = tcn.sample();
                        [n[0], n[1]]
                    })
                    .collect()
            })
            .collect()
    }

    fn lag_correlation(runs: &[Vec<[f64; 2]>], dim: usize, k: usize) -> f64 {
        let (mut xy, mut xx, mut yy) = (0.0, 0.0, 0.0);
        for run in runs {
            for t in k..run.len() {
                let (x, y) = (run[t][dim], run[t - k][dim]);
                xy += x * y;
                xx += x * x;
                yy += y * y;
            }
        }
        xy / (xx * yy).sqrt()
    }

    // 400 episodes x 200 steps = 80k samples per statistic: the standard error of a
    // correlation is about 1/sqrt(80k / (2H+1)) < 0.01 here, so 0.03 is a 3-sigma band; the
    // variance's relative standard error is about sqrt(2 (2H+1) / 80k) < 0.015, band 0.06.
    const EPISODES: u64 = 400;
    const LEN: usize = 200;

    #[test]
    fn mean_variance_and_autocorrelation_match_the_process() {
        // The plain sum at three horizons, and the reference lander's weights (0.1 on the
        // newest draw, 8 on the older ones), whose correlation at lag k <= H is
        // (w0 w1 + (H - k) w1^2) / (w0^2 + H w1^2): 0.0125 at H = 1, 0.67 at H = 3, lag 1.
        let weighted = [0.1, 8.0];
        for (horizon, weights) in [
            (0, UNIT_WEIGHTS),
            (1, UNIT_WEIGHTS),
            (3, UNIT_WEIGHTS),
            (1, weighted),
            (3, weighted),
        ] {
            let sigma = 1.5;
            let config =
                NoiseConfig::new(sigma, horizon, NoiseDims::Independent).with_weights(weights);
            let runs = samples(config, EPISODES, LEN);
            let all: Vec<f64> = runs.iter().flatten().map(|n| n[0]).collect();
            let count = all.len() as f64;
            let mean = all.iter().sum::<f64>() / count;
            let var = all.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / count;
            let expected = config.variance();
            assert!(
                mean.abs() < 4.0 * (expected / count).sqrt(),
                "H={horizon} {weights:?} mean {mean}"
            );
            assert!(
                (var / expected - 1.0).abs() < 0.06,
                "H={horizon} {weights:?} var {var} vs {expected}"
            );
            for k in 1..=horizon + 2 {
                let rho = lag_correlation(&runs, 0, k);
                let truth = config.lag_covariance(k) / expected;
                if weights == UNIT_WEIGHTS && k <= horizon {
                    // The plain sum's closed form, (H + 1 - k) / (H + 1).
                    let plain = (horizon + 1 - k) as f64 / (horizon + 1) as f64;
                    assert!(
                        (truth - plain).abs() < 1e-12,
                        "H={horizon} lag {k}: {truth}"
                    );
                }
                assert!(
                    (rho - truth).abs() < 0.03,
                    "H={horizon} {weights:?} lag {k}: {rho} vs {truth}"
                );
            }
        }
    }

    #[test]
    fn unit_weights_are_left_out_of_files_and_read_back_when_absent() {
        let plain = NoiseConfig::new(0.5, 1, NoiseDims::Shared);
        let text = serde_json::to_string(&plain).unwrap();
        assert!(!text.contains("weights"), "{text}");
        assert_eq!(serde_json::from_str::<NoiseConfig>(&text).unwrap(), plain);
        let weighted = plain.with_weights([0.1, 8.0]);
        let text = serde_json::to_string(&weighted).unwrap();
        assert_eq!(
            serde_json::from_str::<NoiseConfig>(&text).unwrap(),
            weighted
        );
        let negative = plain.with_weights([-1.0, 1.0]);
        assert!(negative.validate().is_err());
    }

    #[test]
    fn shared_noise_is_one_draw_for_every_dimension_and_independent_is_not() {
        let config = |dims| NoiseConfig::new(2.0, 1, dims);
        let shared = samples(config(NoiseDims::Shared), 50, LEN);
        assert!(shared.iter().flatten().all(|n| n[0] == n[1]));
        let independent = samples(config(NoiseDims::Independent), EPISODES, LEN);
        let (mut xy, mut xx, mut yy) = (0.0, 0.0, 0.0);
        for n in independent.iter().flatten() {
            xy += n[0] * n[1];
            xx += n[0] * n[0];
            yy += n[1] * n[1];
        }
        let rho = xy / (xx * yy).sqrt();
        assert!(rho.abs() < 0.03, "cross-dimension correlation {rho}");
    }

    #[test]
    fn reset_with_a_seed_replays_the_same_noise() {
        let config = NoiseConfig::new(1.0, 2, NoiseDims::Shared);
        let a = samples(config, 3, 50);
        let b = samples(config, 3, 50);
        assert_eq!(a, b);
        assert_ne!(a[0], a[1]);
    }
}
