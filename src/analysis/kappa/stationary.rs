//! The exact bound under the stationary distribution of the confounded closed loop (the
//! second of the two routes in [`super`]).

use nalgebra::{DMatrix, DVector, Matrix2};

use super::{eigen_ratio, KappaConfig};
use crate::error::{Error, Result};

/// Largest number of Lyapunov iterations before [`kappa_stationary`] gives up.
const LYAPUNOV_MAX_ITERATIONS: usize = 1_000_000;

/// The exact bound under the stationary distribution of the confounded closed loop, from
/// `config.lqg`, `config.sigma` and `config.weights` (the Monte Carlo settings are not used;
/// sigma cancels in the ratio).
///
/// The augmented state `x_t = (s_t, u_{t-1}, ..., u_{t-H})` evolves as
/// `x_{t+1} = F x_t + G u_t` with
/// `s_{t+1} = (A + B K*) s_t + B (W0 u_t + W1 (u_{t-1} + ... + u_{t-H}))`;
/// its stationary covariance solves the discrete Lyapunov equation
/// `Sigma = F Sigma F^T + sigma^2 G G^T`, found by iterating from zero to a fixed point.
/// Its state block is `E[s s^T] = Sigma_s`, and `E[M s s^T M^T] = M Sigma_s M^T`.
///
/// Errors when the LQG constants are invalid or the closed loop is not stable.
pub fn kappa_stationary(config: &KappaConfig, horizon: usize) -> Result<f64> {
    config.validate_system()?;
    let [w0, w1] = config.weights;
    let closed_loop = config.lqg.closed_loop();
    let radius = closed_loop
        .complex_eigenvalues()
        .iter()
        .map(|e| e.norm())
        .fold(0.0, f64::max);
    if radius.is_nan() || radius >= 1.0 {
        return Err(Error::Invalid(format!(
            "kappa: the closed loop A + B K* is not stable (spectral radius {radius})"
        )));
    }
    let b = config.lqg.b();
    let n = 2 + horizon;
    let mut f = DMatrix::<f64>::zeros(n, n);
    f.view_mut((0, 0), (2, 2)).copy_from(&closed_loop);
    for j in 0..horizon {
        // s_{t+1} gets W1 B u_{t-1-j} from slot 2 + j; slot 2 + j shifts to slot 3 + j.
        f.view_mut((0, 2 + j), (2, 1)).copy_from(&(b * w1));
        if j + 1 < horizon {
            f[(3 + j, 2 + j)] = 1.0;
        }
    }
    let mut g = DVector::<f64>::zeros(n);
    g.rows_mut(0, 2).copy_from(&(b * w0));
    if horizon > 0 {
        g[2] = 1.0;
    }
    let noise = &g * g.transpose() * (config.sigma * config.sigma);
    let mut sigma = DMatrix::<f64>::zeros(n, n);
    let mut converged = false;
    for _ in 0..LYAPUNOV_MAX_ITERATIONS {
        let next = &f * &sigma * f.transpose() + &noise;
        let change = (&next - &sigma).abs().max();
        sigma = next;
        if change <= 1e-15 * sigma.abs().max() {
            converged = true;
            break;
        }
    }
    if !converged {
        return Err(Error::Invalid(format!(
            "kappa: the Lyapunov iteration did not converge in {LYAPUNOV_MAX_ITERATIONS} \
             steps (spectral radius {radius})"
        )));
    }
    let sigma_s: Matrix2<f64> = sigma.fixed_view::<2, 2>(0, 0).into_owned();
    let m = closed_loop.pow(horizon as u32);
    Ok(eigen_ratio(&sigma_s, &(m * sigma_s * m.transpose())).0)
}
