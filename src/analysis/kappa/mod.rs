//! The ill-posedness of instrumental-variable imitation on the LQG system (the paper's
//! section "The Effect of TCN Persistence on Ill-Posedness", Fig. 7, appendix "LQG
//! Experiments").
//!
//! The expert `a_t = K* s_t + W0 u_t + W1 (u_{t-1} + ... + u_{t-H})`, `u ~ N(0, sigma^2)`
//! i.i.d. (weights 1, 1 unless set, as the recorder's `--noise-weights`), drives the
//! sliding brick of [`crate::env::lqg`]. The instrument for `s_t` is `s_{t-H}`,
//! and the measure of ill-posedness is bounded by the eigenvalue ratio
//!
//! ```text
//! kappa(H) <= sqrt( lambda_max(E[s_t s_t^T]) / lambda_min(E[E[s_t|s_{t-H}] E[s_t|s_{t-H}]^T]) )
//! ```
//!
//! with `E[s_t | s_{t-H}] = M s_{t-H}`, `M = (A + B K*)^H`, taken analytically from the
//! sampled `s_{t-H}` as the paper does. (This is the noise-free prediction: the draws
//! `u_{t-2H} .. u_{t-H-1}` that act on both `s_{t-H}` and, through the actions between,
//! `s_t` are not conditioned on; the paper's bound, and so this module, leaves them out.)
//!
//! Beside the bound, the Monte Carlo route measures each instrument set's own ratio: with
//! `E[s_t | z]` the linear projection of `s_t` on the instrument `z` fitted on the pooled
//! rows (the best linear predictor, which also uses how the draws acting on `z` correlate
//! with those still acting on `s_t`), `sqrt(lambda_max(E[s s^T]) / lambda_min(E[P s P
//! s^T]))` for `z = s_{t-H}` and for `z` with 1..N older (state, action) pairs `s_{t-H-j},
//! a_{t-H-j}` (every such action is older than the noise's reach: `--instrument-history`).
//! The weights do not change which lags are valid: with `W1 > 0` the noise in `a_t` holds
//! `u_t .. u_{t-H}` whatever they are, and `a_{t-H-j}`'s draws, `u_{t-H-j} ..
//! u_{t-2H-j}`, are all older for `j >= 1` (with `W1 = 0` the noise is i.i.d. and every
//! past state is valid). They change how strong each instrument is: the share of the
//! state's variance that the newest draw and the older ones each carry.
//!
//! Two routes compute the bound:
//! - [`kappa`]: Monte Carlo over rollouts of the [`Lqg`] environment under the [`Tcn`]
//!   process, as in the paper, with a jackknife standard error over batches of rollouts;
//! - [`kappa_stationary`]: the exact value under the stationary distribution, from the
//!   discrete Lyapunov equation of the augmented state `(s_t, u_{t-1}, ..., u_{t-H})`.

use nalgebra::{DMatrix, DVector, Matrix2, RowVector2, Vector2};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use crate::env::lqg::{Lqg, LqgConfig};
use crate::env::noise::{is_unit, unit_weights, NoiseConfig, NoiseDims, Tcn};
use crate::env::Env;
use crate::error::{Error, Result};
use crate::seeds::derive;

mod stationary;
pub use stationary::kappa_stationary;

/// The Monte Carlo experiment behind [`kappa`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct KappaConfig {
    /// The LQG system: dynamics, cost weights (which fix K*) and the spread of the initial
    /// state; its `max_steps` is not used (see `steps`).
    pub lqg: LqgConfig,
    /// Standard deviation of each confounder draw u (1, the paper's standard normal).
    pub sigma: f64,
    /// Weights of the newest draw and of each older one, `[W0, W1]` (1, 1: the paper's
    /// plain sum).
    #[serde(default = "unit_weights", skip_serializing_if = "is_unit")]
    pub weights: [f64; 2],
    /// Rollouts per horizon (the paper: 1000).
    pub rollouts: usize,
    /// Steps per rollout (the paper: 200).
    pub steps: usize,
    /// Leading steps of each rollout whose states are left out of both moments, so that
    /// the pooled states are close to the stationary distribution: a pair
    /// `(s_t, s_{t-H})` is pooled when `t - H >= burn_in`.
    pub burn_in: usize,
    /// Number of batches of rollouts for the delete-one-batch jackknife standard error.
    pub batches: usize,
    /// Seed of the rollouts; rollout i uses the same seeds at every horizon.
    pub seed: u64,
    /// The largest instrument history N measured: instrument sets with 0..=N older
    /// (state, action) pairs, pooled over the rows with `t - H - N >= burn_in`.
    #[serde(default)]
    pub history: usize,
}

impl Default for KappaConfig {
    fn default() -> Self {
        KappaConfig {
            lqg: LqgConfig::default(),
            sigma: 1.0,
            weights: unit_weights(),
            rollouts: 1000,
            steps: 200,
            burn_in: 50,
            batches: 20,
            seed: 0,
            history: 1,
        }
    }
}

impl KappaConfig {
    /// Checks what the exact bound reads: the LQG constants, sigma and the weights.
    pub(super) fn validate_system(&self) -> Result<()> {
        validate_lqg(&self.lqg)?;
        if !(self.sigma.is_finite() && self.sigma > 0.0) {
            return Err(Error::Invalid(format!(
                "kappa: sigma must be finite and > 0, got {}",
                self.sigma
            )));
        }
        crate::env::noise::check_weights(&self.weights).map_err(Error::Invalid)
    }

    /// Checks the parameters for the given largest horizon.
    pub fn validate(&self, max_horizon: usize) -> Result<()> {
        self.validate_system()?;
        if self.batches < 2 {
            return Err(Error::Invalid(format!(
                "kappa: need at least 2 batches for a standard error, got {}",
                self.batches
            )));
        }
        if self.rollouts < self.batches {
            return Err(Error::Invalid(format!(
                "kappa: {} rollouts cannot fill {} batches",
                self.rollouts, self.batches
            )));
        }
        if self.steps <= self.burn_in + max_horizon + self.history {
            return Err(Error::Invalid(format!(
                "kappa: {} steps leave no sample after a burn-in of {} at horizon {max_horizon} \
                 with an instrument history of {} (need steps > burn-in + H + history)",
                self.steps, self.burn_in, self.history
            )));
        }
        if self.history > MAX_HISTORY {
            return Err(Error::Invalid(format!(
                "kappa: an instrument history of at most {MAX_HISTORY}, got {}",
                self.history
            )));
        }
        Ok(())
    }
}

/// The longest instrument history [`kappa`] measures.
pub const MAX_HISTORY: usize = 16;

/// One instrument set's ratio at one horizon, from [`kappa`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct InstrumentKappa {
    /// Older (state, action) pairs in the instrument after `s_{t-H}`.
    pub history: usize,
    /// `sqrt(lambda_max(E[s s^T]) / lambda_min(E[P s P s^T]))`, `P` the linear projection on
    /// the instrument.
    pub kappa: f64,
    /// Delete-one-batch jackknife standard error of `kappa`.
    pub standard_error: f64,
}

/// The bound at one horizon, from [`kappa`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct KappaRow {
    /// The confounding horizon H (the instrument is `s_{t-H}`).
    pub horizon: usize,
    /// The bound `sqrt(lambda_max / lambda_min)`.
    pub kappa_bound: f64,
    /// Largest eigenvalue of the pooled `E[s_t s_t^T]`.
    pub lambda_max: f64,
    /// Smallest eigenvalue of the pooled `E[M s_{t-H} s_{t-H}^T M^T]`, `M = (A + B K*)^H`.
    pub lambda_min: f64,
    /// Number of pooled `(s_t, s_{t-H})` pairs, over all rollouts.
    pub samples: usize,
    /// Delete-one-batch jackknife standard error of `kappa_bound`.
    pub standard_error: f64,
    /// Each instrument set's own ratio, histories 0..=N.
    pub instruments: Vec<InstrumentKappa>,
}

/// Sums for the projection of `s_t` on an instrument `z` over some pooled rows.
#[derive(Clone)]
struct Projected {
    /// Sum of `s_t s_t^T`.
    ss: Matrix2<f64>,
    /// Sum of `z z^T` (d_z x d_z).
    zz: DMatrix<f64>,
    /// Sum of `z s_t^T` (d_z x 2).
    zs: DMatrix<f64>,
    count: usize,
}

impl Projected {
    fn zero(history: usize) -> Self {
        let d = 2 + 3 * history;
        Projected {
            ss: Matrix2::zeros(),
            zz: DMatrix::zeros(d, d),
            zs: DMatrix::zeros(d, 2),
            count: 0,
        }
    }

    fn add(&self, other: &Projected) -> Projected {
        Projected {
            ss: self.ss + other.ss,
            zz: &self.zz + &other.zz,
            zs: &self.zs + &other.zs,
            count: self.count + other.count,
        }
    }

    fn sub(&self, other: &Projected) -> Projected {
        Projected {
            ss: self.ss - other.ss,
            zz: &self.zz - &other.zz,
            zs: &self.zs - &other.zs,
            count: self.count - other.count,
        }
    }

    /// The ratio of the pooled means. `zz` is singular on the LQG system once the history
    /// holds a pair (`s_{t-H}` is a linear function of the pair before it), so the
    /// projection uses the pseudo-inverse.
    fn kappa(&self) -> f64 {
        let n = self.count as f64;
        let zz = &self.zz / n;
        let tolerance = 1e-12 * zz.abs().max();
        let inverse = zz.pseudo_inverse(tolerance).expect("a tolerance >= 0");
        let zs = &self.zs / n;
        let projected = zs.transpose() * inverse * &zs;
        let projected = Matrix2::from_fn(|i, j| projected[(i, j)]);
        eigen_ratio(&(self.ss / n), &projected).0
    }
}

/// Sums of the two second moments over some pooled pairs.
#[derive(Clone, Copy)]
struct Moments {
    /// Sum of `s_t s_t^T`.
    ss: Matrix2<f64>,
    /// Sum of `s_{t-H} s_{t-H}^T`.
    zz: Matrix2<f64>,
    count: usize,
}

impl Moments {
    fn zero() -> Self {
        Moments {
            ss: Matrix2::zeros(),
            zz: Matrix2::zeros(),
            count: 0,
        }
    }

    fn add(self, other: &Moments) -> Moments {
        Moments {
            ss: self.ss + other.ss,
            zz: self.zz + other.zz,
            count: self.count + other.count,
        }
    }

    fn sub(self, other: &Moments) -> Moments {
        Moments {
            ss: self.ss - other.ss,
            zz: self.zz - other.zz,
            count: self.count - other.count,
        }
    }

    /// `(kappa, lambda_max, lambda_min)` of the pooled means.
    fn bound(&self, m: &Matrix2<f64>) -> (f64, f64, f64) {
        let n = self.count as f64;
        eigen_ratio(&(self.ss / n), &(m * (self.zz / n) * m.transpose()))
    }
}

/// `(sqrt(lambda_max(ss) / lambda_min(zz)), lambda_max(ss), lambda_min(zz))` for
/// symmetric 2 x 2 matrices.
fn eigen_ratio(ss: &Matrix2<f64>, zz: &Matrix2<f64>) -> (f64, f64, f64) {
    let lambda_max = ss.symmetric_eigenvalues().max();
    let lambda_min = zz.symmetric_eigenvalues().min();
    ((lambda_max / lambda_min).sqrt(), lambda_max, lambda_min)
}

fn validate_lqg(lqg: &LqgConfig) -> Result<()> {
    let positive = |v: f64| v.is_finite() && v > 0.0;
    if !(positive(lqg.dt) && positive(lqg.q) && positive(lqg.r)) {
        return Err(Error::Invalid(format!(
            "kappa: the LQG system needs dt, q and r finite and > 0, got dt {}, q {}, r {}",
            lqg.dt, lqg.q, lqg.r
        )));
    }
    if !(lqg.init_std.is_finite() && lqg.init_std >= 0.0) {
        return Err(Error::Invalid(format!(
            "kappa: the initial state spread must be finite and >= 0, got {}",
            lqg.init_std
        )));
    }
    Ok(())
}

/// One rollout's moment sums at `horizon`: reset the [`Lqg`] env (initial state
/// `N(0, init_std^2 I)`), act `a_t = K* s_t + n_t` (`gain` is K*) with `n_t` from the [`Tcn`] process
/// (stationary from the first step), and pool the pairs with `t - H >= burn_in`.
fn rollout(
    config: &KappaConfig,
    gain: &RowVector2<f64>,
    horizon: usize,
    index: u64,
) -> Result<(Moments, Vec<Projected>)> {
    let mut env = Lqg::new(config.lqg.clone());
    let mut tcn = Tcn::new(
        NoiseConfig::new(config.sigma, horizon, NoiseDims::Shared).with_weights(config.weights),
        1,
    );
    tcn.reset(derive(config.seed, "kappa-noise", index));
    let obs = env.reset(derive(config.seed, "kappa-reset", index))?;
    let mut s = Vector2::new(obs[0], obs[1]);
    let mut states = Vec::with_capacity(config.steps);
    let mut actions = Vec::with_capacity(config.steps);
    for _ in 0..config.steps {
        states.push(s);
        let action = (gain * s)[0] + tcn.sample()[0];
        actions.push(action);
        let obs = env.step(&[action])?.obs;
        s = Vector2::new(obs[0], obs[1]);
    }
    let mut moments = Moments::zero();
    for t in config.burn_in + horizon..config.steps {
        let (st, z) = (states[t], states[t - horizon]);
        moments.ss += st * st.transpose();
        moments.zz += z * z.transpose();
        moments.count += 1;
    }
    // Every instrument set is a prefix of the longest one: build that once per row.
    let mut projected: Vec<Projected> = (0..=config.history).map(Projected::zero).collect();
    for t in config.burn_in + horizon + config.history..config.steps {
        let mut z = vec![states[t - horizon][0], states[t - horizon][1]];
        for j in 1..=config.history {
            let (older, a) = (states[t - horizon - j], actions[t - horizon - j]);
            z.extend([older[0], older[1], a]);
        }
        let st = states[t];
        let ss = st * st.transpose();
        for (history, sums) in projected.iter_mut().enumerate() {
            let z = DVector::from_column_slice(&z[..2 + 3 * history]);
            sums.ss += ss;
            sums.zz += &z * z.transpose();
            sums.zs += &z * st.transpose();
            sums.count += 1;
        }
    }
    Ok((moments, projected))
}

/// The Monte Carlo bound at each horizon (rows in the order given): `config.rollouts`
/// rollouts of `config.steps` steps, run in parallel with rayon and summed in rollout
/// order, so the result does not depend on the number of threads.
pub fn kappa(config: &KappaConfig, horizons: &[usize]) -> Result<Vec<KappaRow>> {
    let Some(&max_horizon) = horizons.iter().max() else {
        return Err(Error::Invalid("kappa: no horizon given".into()));
    };
    config.validate(max_horizon)?;
    let gain = config.lqg.optimal_gain();
    let closed_loop = config.lqg.closed_loop();
    horizons
        .iter()
        .map(|&horizon| {
            let per_rollout = (0..config.rollouts as u64)
                .into_par_iter()
                .map(|i| rollout(config, &gain, horizon, i))
                .collect::<Result<Vec<_>>>()?;
            // Rollout i goes to batch i * batches / rollouts: contiguous, sizes within one.
            let mut batches = vec![Moments::zero(); config.batches];
            let mut projected: Vec<Vec<Projected>> = (0..=config.history)
                .map(|h| vec![Projected::zero(h); config.batches])
                .collect();
            for (i, (m, p)) in per_rollout.iter().enumerate() {
                let b = i * config.batches / config.rollouts;
                batches[b] = batches[b].add(m);
                for (sums, rollout) in projected.iter_mut().zip(p) {
                    sums[b] = sums[b].add(rollout);
                }
            }
            let instruments = projected
                .iter()
                .enumerate()
                .map(|(history, batches)| {
                    let total = batches
                        .iter()
                        .fold(Projected::zero(history), |acc, b| acc.add(b));
                    let leave_one_out: Vec<f64> =
                        batches.iter().map(|b| total.sub(b).kappa()).collect();
                    InstrumentKappa {
                        history,
                        kappa: total.kappa(),
                        standard_error: jackknife_se(&leave_one_out),
                    }
                })
                .collect();
            let total = batches.iter().fold(Moments::zero(), |acc, b| acc.add(b));
            let m = closed_loop.pow(horizon as u32);
            let (kappa_bound, lambda_max, lambda_min) = total.bound(&m);
            let leave_one_out: Vec<f64> =
                batches.iter().map(|b| total.sub(b).bound(&m).0).collect();
            Ok(KappaRow {
                horizon,
                kappa_bound,
                lambda_max,
                lambda_min,
                samples: total.count,
                standard_error: jackknife_se(&leave_one_out),
                instruments,
            })
        })
        .collect()
}

/// The delete-one jackknife standard error from the leave-one-out estimates.
fn jackknife_se(leave_one_out: &[f64]) -> f64 {
    let n = leave_one_out.len() as f64;
    let mean = leave_one_out.iter().sum::<f64>() / n;
    let sum_sq: f64 = leave_one_out.iter().map(|v| (v - mean).powi(2)).sum();
    ((n - 1.0) / n * sum_sq).sqrt()
}

/// Parses a list of horizons: comma-separated items, each a number `5` or an inclusive
/// range `1..10`, e.g. `1..10` or `1,2,5` or `1..3,8`. Returns them sorted ascending;
/// errors on an empty item, a reversed range, a non-number or a horizon listed twice.
pub fn parse_horizons(text: &str) -> Result<Vec<usize>> {
    let invalid = |problem: String| Error::Invalid(format!("horizons {text:?}: {problem}"));
    let max = crate::env::noise::MAX_HORIZON;
    let number = |s: &str| {
        let s = s.trim();
        let h = s.parse::<usize>().map_err(|_| {
            invalid(format!(
                "{s:?} is not a non-negative whole number (write e.g. 1..10 or 1,2,5)"
            ))
        })?;
        if h > max {
            return Err(invalid(format!(
                "horizon {h} is more than the noise horizon's limit, {max}"
            )));
        }
        Ok(h)
    };
    let mut horizons = Vec::new();
    for item in text.split(',') {
        if item.trim().is_empty() {
            return Err(invalid(
                "empty item (write e.g. 1..10 or 1,2,5)".to_string(),
            ));
        }
        match item.split_once("..") {
            Some((start, end)) => {
                let (start, end) = (number(start)?, number(end)?);
                if end < start {
                    return Err(invalid(format!(
                        "range {start}..{end} ends before it starts"
                    )));
                }
                horizons.extend(start..=end);
            }
            None => horizons.push(number(item)?),
        }
    }
    horizons.sort_unstable();
    if let Some(w) = horizons.windows(2).find(|w| w[0] == w[1]) {
        return Err(invalid(format!("horizon {} is listed twice", w[0])));
    }
    Ok(horizons)
}
