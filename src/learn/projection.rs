//! The held-out projected error `E_z[|E[r | z]|^2]` of residuals `r = a - pi(s)` given the
//! instrument `z`: the objective an offline IV learner (ResiduIL, 2SLS) is scored on,
//! without a simulator to draw fresh states from.
//!
//! `E[r | z]` is estimated by a ridge regression of `r` on features of the instrument
//! (`z` itself and [`FEATURES`] fixed random ReLU features of it, so the estimate sees more
//! than the conditional mean's linear part), cross-fitted: the rows are cut into [`FOLDS`]
//! contiguous folds, each fold's conditional mean `g` is fitted on the other folds, and row
//! `i` scores `r_i . g(z_i)`. Its expectation is `E[E[r | z] . g(z)]`, the projected error
//! where `g` is right, with none of the upward bias of scoring a regression on the rows it
//! was fitted to (which fits the recorded noise, most of `r`). The ridge strength of each
//! fold is chosen by generalised cross-validation on its training rows, so it adapts to the
//! number of rows and the noise. Contiguous folds keep an episode's rows together: only
//! rows within the noise's reach of a fold boundary share noise with the other side.
//!
//! The features and each fold's eigendecomposition depend on the instrument alone, so they
//! are computed once per validation set ([`Projection::new`]) and every candidate policy is
//! scored on the same regression basis: what candidates share cancels in their paired
//! differences.

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};
use tch::{Kind, Tensor};

use crate::seeds;

/// Random ReLU features of the instrument, beside the instrument itself.
pub(crate) const FEATURES: usize = 256;

/// Contiguous folds of the cross-fit.
pub(crate) const FOLDS: usize = 5;

/// Ridge strengths tried by generalised cross-validation, as multiples of the mean
/// eigenvalue of a fold's Gram matrix.
const RIDGES: [f64; 9] = [1e-6, 1e-5, 1e-4, 1e-3, 1e-2, 1e-1, 1.0, 10.0, 100.0];

/// One fold: its rows, and the regression basis of the rows outside it.
struct Fold {
    /// First row of the fold.
    start: i64,
    /// Rows in the fold.
    len: i64,
    /// Mean feature vector of the training rows (p).
    mean: Tensor,
    /// Eigenvalues of the training rows' centred Gram matrix (p).
    eigenvalues: Tensor,
    /// Its eigenvectors (p x p).
    eigenvectors: Tensor,
}

/// The cross-fitted projection of residuals on one set of instruments.
pub(crate) struct Projection {
    /// Features of the instruments (n x p, f64).
    phi: Tensor,
    folds: Vec<Fold>,
}

/// `[z, relu(z W + b)]` (n x (d + FEATURES), f64) with `W`, `b` standard normal (`W` over
/// `sqrt(d)`) from a fixed seed, each random feature standardised over the rows.
fn features(z: &Tensor) -> Tensor {
    let z = z.to_kind(Kind::Double);
    let d = z.size()[1];
    let mut rng = ChaCha8Rng::seed_from_u64(seeds::derive(0, "projection-features", d as u64));
    let mut draw = |len: usize, scale: f64| -> Tensor {
        let v: Vec<f64> = (0..len)
            .map(|_| StandardNormal.sample(&mut rng))
            .map(|x: f64| x * scale)
            .collect();
        Tensor::of_slice(&v)
    };
    let w = draw(d as usize * FEATURES, 1.0 / (d.max(1) as f64).sqrt()).view([d, -1]);
    let b = draw(FEATURES, 1.0);
    let h = (z.matmul(&w) + b).relu();
    let mean = h.mean_dim(Some(&[0i64][..]), true, Kind::Double);
    let std = h.std_dim(Some(&[0i64][..]), true, true);
    let h = (h - mean) / (std + 1e-8);
    Tensor::cat(&[z, h], 1)
}

impl Projection {
    /// The projection on instruments `z` (n x d, normalised). Fewer than two rows per fold
    /// fall back to fewer folds.
    pub fn new(z: &Tensor) -> Projection {
        let phi = features(z);
        let n = phi.size()[0];
        let folds = (FOLDS as i64).min(n / 2).max(1);
        let bounds: Vec<i64> = (0..=folds).map(|k| k * n / folds).collect();
        let sums: Vec<(Tensor, Tensor)> = bounds
            .windows(2)
            .map(|w| {
                let rows = phi.narrow(0, w[0], w[1] - w[0]);
                (
                    rows.transpose(0, 1).matmul(&rows),
                    rows.sum_dim_intlist(Some(&[0i64][..]), false, Kind::Double),
                )
            })
            .collect();
        let gram_all: Tensor = sums.iter().map(|(g, _)| g).sum();
        let sum_all: Tensor = sums.iter().map(|(_, s)| s).sum();
        let folds = bounds
            .windows(2)
            .zip(&sums)
            .map(|(w, (gram_k, sum_k))| {
                let len = w[1] - w[0];
                // With one fold, the fold is scored on itself.
                let (gram, sum, n_train) = if folds > 1 {
                    (&gram_all - gram_k, &sum_all - sum_k, n - len)
                } else {
                    (gram_all.shallow_clone(), sum_all.shallow_clone(), n)
                };
                let mean = sum / n_train as f64;
                let centred = gram - mean.outer(&mean) * n_train as f64;
                let (eigenvalues, eigenvectors) = centred.linalg_eigh("L");
                Fold {
                    start: w[0],
                    len,
                    mean,
                    eigenvalues: eigenvalues.clamp_min(0.0),
                    eigenvectors,
                }
            })
            .collect();
        Projection { phi, folds }
    }

    /// Each row's `r_i . g(z_i)` (n, f64) for residuals `r` (n x act_dim), `g` the
    /// conditional mean fitted on the other folds.
    pub fn rows(&self, r: &Tensor) -> Tensor {
        let r = r.to_kind(Kind::Double);
        let n = r.size()[0];
        let fold_sums: Vec<(Tensor, Tensor)> = self
            .folds
            .iter()
            .map(|f| {
                let phi = self.phi.narrow(0, f.start, f.len);
                let rk = r.narrow(0, f.start, f.len);
                (
                    phi.transpose(0, 1).matmul(&rk),
                    rk.sum_dim_intlist(Some(&[0i64][..]), false, Kind::Double),
                )
            })
            .collect();
        let cross_all: Tensor = fold_sums.iter().map(|(c, _)| c).sum();
        let sum_all: Tensor = fold_sums.iter().map(|(_, s)| s).sum();
        let sq_all = r.square().sum(Kind::Double);
        let several = self.folds.len() > 1;
        let scored: Vec<Tensor> = self
            .folds
            .iter()
            .zip(&fold_sums)
            .map(|(f, (cross_k, sum_k))| {
                let rk = r.narrow(0, f.start, f.len);
                let (cross, sum, sq, n_train) = if several {
                    (
                        &cross_all - cross_k,
                        &sum_all - sum_k,
                        &sq_all - rk.square().sum(Kind::Double),
                        n - f.len,
                    )
                } else {
                    (
                        cross_all.shallow_clone(),
                        sum_all.shallow_clone(),
                        sq_all.shallow_clone(),
                        n,
                    )
                };
                let r_mean = &sum / n_train as f64;
                // Centred cross products, rotated: c = V^T (Phi - 1 m^T)^T (r - 1 rbar^T).
                let centred = cross - f.mean.outer(&sum);
                let c = f.eigenvectors.transpose(0, 1).matmul(&centred);
                let rss0 = sq - (&sum * &r_mean).sum(Kind::Double);
                let w = ridge_weights(&f.eigenvalues, &c, rss0.double_value(&[]), n_train);
                let beta = f.eigenvectors.matmul(&(w.unsqueeze(1) * c));
                let phi = self.phi.narrow(0, f.start, f.len);
                let g = (phi - &f.mean).matmul(&beta) + r_mean;
                (rk * g).sum_dim_intlist(Some(&[1i64][..]), false, Kind::Double)
            })
            .collect();
        Tensor::cat(&scored, 0)
    }

    /// The mean of [`Projection::rows`].
    pub fn error(&self, r: &Tensor) -> f64 {
        self.rows(r).mean(Kind::Double).double_value(&[])
    }
}

/// The shrinkage `1 / (s_k + lambda)` (p) of the ridge strength in [`RIDGES`] (times the
/// mean eigenvalue) with the least generalised cross-validation score
/// `RSS / (1 - df / n)^2` on `n` training rows, from the eigenvalues `s` (p), the rotated
/// cross products `c` (p x act_dim) and the residuals' centred sum of squares `rss0`.
fn ridge_weights(s: &Tensor, c: &Tensor, rss0: f64, n: i64) -> Tensor {
    let scale = s.mean(Kind::Double).double_value(&[]).max(1e-12);
    let c2 = c.square().sum_dim_intlist(Some(&[1i64][..]), false, Kind::Double);
    let score = |lambda: f64| -> (f64, Tensor) {
        let w = (s + lambda * scale).reciprocal();
        // RSS = |r_c|^2 - sum_k c_k^2 (2 w_k - w_k^2 s_k), the columns of Phi V orthogonal
        // with squared norms s_k.
        let explained = (&c2 * (&w * 2.0 - w.square() * s)).sum(Kind::Double);
        let rss = (rss0 - explained.double_value(&[])).max(0.0);
        let df = (s * &w).sum(Kind::Double).double_value(&[]);
        let gcv = rss / (1.0 - df / n as f64).max(1e-6).powi(2);
        (gcv, w)
    };
    RIDGES
        .iter()
        .map(|&l| score(l))
        .min_by(|a, b| a.0.total_cmp(&b.0))
        .map(|(_, w)| w)
        .expect("RIDGES is not empty")
}

#[cfg(test)]
mod tests {
    use super::*;

    fn normal(n: i64, d: i64, seed: u64) -> Tensor {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let v: Vec<f64> = (0..n * d).map(|_| StandardNormal.sample(&mut rng)).collect();
        Tensor::of_slice(&v).view([n, d])
    }

    #[test]
    fn noise_independent_of_the_instrument_projects_to_about_zero() {
        let z = normal(4000, 3, 1);
        let r = normal(4000, 2, 2);
        let rows = Projection::new(&z).rows(&r);
        let (mean, se) = (
            rows.mean(Kind::Double).double_value(&[]),
            rows.std(true).double_value(&[]) / (4000f64).sqrt(),
        );
        // The in-sample fit would score about p / n * 2 = 0.13 here.
        assert!(mean.abs() < 4.0 * se + 1e-3, "mean {mean} se {se}");
    }

    #[test]
    fn a_nonlinear_conditional_mean_is_seen_beyond_its_linear_part() {
        // r = z0^2 - 1 + noise: no linear part, projected error E[(z0^2 - 1)^2] = 2.
        let z = normal(4000, 3, 3);
        let noise = normal(4000, 1, 4);
        let z0 = z.narrow(1, 0, 1);
        let r = z0.square() - 1.0 + noise;
        let error = Projection::new(&z).error(&r);
        assert!(error > 1.2 && error < 2.2, "{error}");
    }
}
