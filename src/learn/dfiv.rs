//! DFIV, Deep Feature Instrumental Variable regression (Xu, Chen, Srinivasan, de Freitas,
//! Doucet and Gretton, ICLR 2021): 2SLS on learned features of the state and of the
//! instrument, both stages closed-form ridge regressions, the feature networks trained in
//! alternation through them.
//!
//! ```text
//! phi(s) = [1, the policy's last hidden layer]  (n x q)   ([1, s] for a linear policy)
//! psi(z) = [1, z, relu(g(z))]                   (n x p)   z = s_{t-H}
//! stage 1:  V = (psi1' psi1 / n + lambda I)^-1 psi1' phi1 / n                  (p x q)
//!           L1 = mean_rows |phi1 - psi1 V|^2 + lambda |V|^2          -> g    (phi fixed)
//! stage 2:  u = (phi2^' phi2^ / n + lambda I)^-1 phi2^' a2 / n,  phi2^ = psi2 V  (q x k)
//!           L2 = mean_rows |a2 - phi2^ u|^2 + lambda |u|^2     -> phi's layers (psi fixed)
//! pi(s) = phi(s) u: the policy network, u its output layer
//! ```
//!
//! Stage 1 regresses the state's features on the instrument's, so `psi V` estimates
//! `E[phi(s_t) | z]`; stage 2 regresses the actions on that, so `u` minimises the projected
//! error `|E[a - pi(s) | z]|^2` for the current features, and the gradient of its loss
//! through `V` shapes `phi` to suit. Each step draws one minibatch and gives its first
//! half to stage 1 and its second to stage 2, the paper's split of the data into two
//! independent samples (a stage 1 fitted on stage 2's rows would hand stage 2 the noise it
//! shares with the state). The instrument's features keep `z` itself beside the learned
//! ones, so their span holds 2SLS's. As in the paper's code: one ridge `lambda` for both
//! stages, relative to the rows, Adam at 1e-3 on both networks, a constant column in both
//! feature sets. Unlike it: `lambda` 0.01, not 0.1 (on the LQG system 0.1 left the MLP
//! policy's error about 1.5 times 0.01's; results/README.md, "Why the defaults are what
//! they are"), and one stage-1 step per stage-2 step on minibatches of 1024 rows (the
//! paper's code takes 20 full-batch stage-1 steps per stage-2 step, on datasets of 1,000
//! to 10,000 rows; half-cheetah's 50 demonstrations are 45,000).
//!
//! Regularisation as for ResiduIL: the number of steps, chosen by the ladder of
//! [`super::path`] on the held-out projected error ([`Projection`]). Each step writes its
//! minibatch's `u` into the output layer; a budget's tail average has its output layer
//! refitted on every training row for the averaged features (one minibatch's `u` is too
//! noisy to keep).
//!
//! Both stage losses are the ridge objectives their closed-form solutions minimise, so
//! (the envelope theorem) their gradient in the features with the solution held fixed is
//! the whole gradient: stage 1's loss holds `V` fixed and stage 2's `u`, and no backward
//! pass runs through those solves (the paper's code differentiates through them; a test
//! checks the two gradients agree). Stage 2 still differentiates through `V`, which is not
//! stage 2's minimiser.

use serde::{Deserialize, Serialize};
use tch::{nn, Kind, Tensor};

use super::bc::Trained;
use super::projection::Projection;
use super::{fit, seeded_net, seeded_policy, Fit, FitConfig, FitContext, Learner, Rows, Select};
use crate::error::{Error, Result};
use crate::nn::nets::{Mlp, NetConfig};
use crate::nn::optim::{Adam, OAdamConfig};
use crate::seeds;

/// DFIV's own settings; from the shared [`FitConfig`] it takes the policy's shape, the
/// validation split and the seed.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, clap::Args)]
pub struct DfivConfig {
    /// Rows per DFIV step, the first half for stage 1 and the second for stage 2 (the
    /// closed-form regressions need many more rows than features).
    #[arg(id = "dfiv_batch", long = "dfiv-batch", default_value_t = 1024)]
    pub batch: usize,
    /// Ridge penalty of both stages' regressions, relative to the rows (the paper: 0.1).
    #[arg(id = "dfiv_ridge", long = "dfiv-ridge", default_value_t = 0.01)]
    pub ridge: f64,
    /// Adam learning rate of both feature networks (the paper's code: 1e-3).
    #[arg(id = "dfiv_lr", long = "dfiv-lr", default_value_t = 1e-3)]
    pub lr: f64,
    /// Hidden widths of the instrument's feature network g; the last is the number of
    /// learned instrument features.
    #[arg(
        id = "dfiv_instrument_hidden",
        long = "dfiv-instrument-hidden",
        num_args = 1..,
        value_delimiter = ',',
        default_value = "256,256"
    )]
    pub instrument_hidden: Vec<usize>,
    /// Passes over the training rows: the largest budget of the ladder.
    #[arg(id = "dfiv_epochs", long = "dfiv-epochs", default_value_t = 256)]
    pub epochs: usize,
}

crate::defaults::default_from_args!(DfivConfig);

impl DfivConfig {
    /// Checks the settings.
    pub fn validate(&self) -> Result<()> {
        let bad = |what: String| Err(Error::Invalid(what));
        if self.batch < 4 || self.epochs == 0 {
            return bad(format!(
                "dfiv-batch must be at least 4 and dfiv-epochs at least 1, got {} and {}",
                self.batch, self.epochs
            ));
        }
        if !(self.ridge.is_finite() && self.ridge > 0.0) {
            return bad(format!("dfiv-ridge must be > 0, got {}", self.ridge));
        }
        if !(self.lr.is_finite() && self.lr > 0.0) {
            return bad(format!("dfiv-lr must be > 0, got {}", self.lr));
        }
        if self.instrument_hidden.is_empty() {
            return bad("dfiv-instrument-hidden needs at least one width".into());
        }
        self.instrument_net().check()
    }

    /// The shape of g without its last layer's width (which is its output).
    fn instrument_net(&self) -> NetConfig {
        NetConfig {
            hidden: self.instrument_hidden[..self.instrument_hidden.len() - 1].to_vec(),
            ..NetConfig::default()
        }
    }
}

/// `x` (n x d) with a leading column of ones (n x (1 + d)).
fn with_ones(x: &Tensor) -> Tensor {
    Tensor::cat(&[&x.ones_like().narrow(1, 0, 1), x], 1)
}

/// The ridge regression of `y` (n x q) on `x` (n x p), `(x'x / n + ridge I)^-1 x'y / n`
/// (p x q), differentiable in both: `x'x` and `x'y` summed in `sums` (f32 on a
/// minibatch, f64 on every training row), the system solved in f64.
fn ridge(x: &Tensor, y: &Tensor, ridge: f64, sums: Kind) -> Tensor {
    let (x, y) = (x.to_kind(sums), y.to_kind(sums));
    let n = x.size()[0] as f64;
    let p = x.size()[1];
    let xt = x.transpose(0, 1);
    let gram = (xt.matmul(&x) / n).to_kind(Kind::Double)
        + Tensor::eye(p, (Kind::Double, x.device())) * ridge;
    let moment = (xt.matmul(&y) / n).to_kind(Kind::Double);
    Tensor::linalg_solve(&gram, &moment, true).to_kind(Kind::Float)
}

/// `mean_rows |y - x w|^2 + ridge |w|^2`, the loss each stage's regression minimises.
fn ridge_loss(x: &Tensor, y: &Tensor, w: &Tensor, ridge: f64) -> Tensor {
    (y - x.matmul(w))
        .square()
        .sum_dim_intlist(Some(&[1i64][..]), false, Kind::Float)
        .mean(Kind::Float)
        + ridge * w.square().sum(Kind::Float)
}

struct Dfiv<'a> {
    /// The policy: its hidden layers are phi, its output layer u.
    pi: Mlp,
    /// The instrument's feature network g.
    g: Mlp,
    opt_pi: Adam,
    opt_g: Adam,
    /// Whether phi has layers to train (not for a linear policy).
    learned_phi: bool,
    ridge: f64,
    train: &'a Rows,
    val: &'a Rows,
    /// The held-out rows' projection on their instruments.
    projection: Projection,
}

impl Dfiv<'_> {
    /// `psi(z)` (n x p).
    fn psi(&self, z: &Tensor) -> Tensor {
        with_ones(&Tensor::cat(&[z, &self.g.forward(z).relu()], 1))
    }

    /// `phi(s)` (n x q).
    fn phi(&self, obs: &Tensor) -> Tensor {
        with_ones(&self.pi.features(obs))
    }

    /// Both stages' regressions for the current features, stage 1 on the rows `(psi1,
    /// phi1)` and stage 2 on `(psi2, act2)`: `u` (q x k) and stage 2's loss,
    /// differentiable in `phi1` (through `V`; `u` minimises the loss, so held fixed it
    /// gives the loss's whole gradient); the regressions' sums in `sums` ([`ridge`]).
    fn stages(
        &self,
        psi1: &Tensor,
        phi1: &Tensor,
        psi2: &Tensor,
        act2: &Tensor,
        sums: Kind,
    ) -> (Tensor, Tensor) {
        let v = ridge(psi1, phi1, self.ridge, sums);
        let phi2_hat = psi2.matmul(&v);
        let u = tch::no_grad(|| ridge(&phi2_hat, act2, self.ridge, sums));
        let loss = ridge_loss(&phi2_hat, act2, &u, self.ridge);
        (u, loss)
    }

    /// Writes `u` (q x k) into the policy's output layer: its rows after the constant's,
    /// transposed (k x (q - 1)), and the constant's row as the bias.
    fn write_output(&mut self, u: &Tensor) {
        let u = u.detach();
        let q = u.size()[0];
        self.pi.set_output_layer(
            &u.narrow(0, 1, q - 1).transpose(0, 1).contiguous(),
            &u.get(0),
        );
    }
}

impl Learner for Dfiv<'_> {
    fn step(&mut self, idx: &Tensor) -> Result<f64> {
        let half = idx.size()[0] / 2;
        let rows = |t: &Tensor, from: i64, len: i64| t.index_select(0, &idx.narrow(0, from, len));
        let (z1, obs1) = (rows(&self.train.z, 0, half), rows(&self.train.obs, 0, half));
        let rest = idx.size()[0] - half;
        let (z2, act2) = (
            rows(&self.train.z, half, rest),
            rows(&self.train.act, half, rest),
        );

        // The state's features once: fixed in stage 1, differentiated through in stage 2.
        let phi1 = self.phi(&obs1);

        // Stage 1: the instrument's features, the state's fixed (and V, which minimises
        // the loss: held fixed, it gives the loss's whole gradient).
        self.opt_g.zero_grad();
        let psi1 = self.psi(&z1);
        let phi1_fixed = phi1.detach();
        let v = tch::no_grad(|| ridge(&psi1, &phi1_fixed, self.ridge, Kind::Float));
        self.opt_g
            .backward_step(&ridge_loss(&psi1, &phi1_fixed, &v, self.ridge));

        // Stage 2: the state's features through stage 1's V, the instrument's fixed (at
        // g after stage 1's step).
        self.opt_pi.zero_grad();
        let (psi1, psi2) = tch::no_grad(|| (self.psi(&z1), self.psi(&z2)));
        let (u, loss2) = self.stages(&psi1, &phi1, &psi2, &act2, Kind::Float);
        if self.learned_phi {
            self.opt_pi.backward_step(&loss2);
        }
        self.write_output(&u);
        Ok(loss2.double_value(&[]))
    }

    /// The output layer refitted on every training row for the averaged features (stage 1
    /// on the first half, stage 2 on the second: in episode order, so nearly a split by
    /// episode), so that a budget keeps the features' `u`, not an average of minibatches'.
    fn finish_average(&mut self) {
        let t = self.train;
        let half = t.len() as i64 / 2;
        let rest = t.len() as i64 - half;
        let (u, _) = tch::no_grad(|| {
            self.stages(
                &self.psi(&t.z.narrow(0, 0, half)),
                &self.phi(&t.obs.narrow(0, 0, half)),
                &self.psi(&t.z.narrow(0, half, rest)),
                &t.act.narrow(0, half, rest),
                Kind::Double,
            )
        });
        self.write_output(&u);
    }

    /// The held-out projected error, as ResiduIL's ([`Projection`]).
    fn objective_rows(&self) -> Tensor {
        self.projection.policy_rows(&self.pi, self.val)
    }

    fn parts(&mut self) -> (&mut Mlp, &Rows) {
        (&mut self.pi, self.val)
    }
}

/// Fits DFIV on `data.train`, validating on `data.val`. The policy is the shared shape's network
/// with an identity output (DFIV's last stage is linear in the features).
pub fn train(data: Fit<'_>, config: &DfivConfig, ctx: &mut FitContext<'_>) -> Result<Trained> {
    let (train, val, fit_config) = (data.train, data.val, data.config);
    let (vs, pi) = seeded_policy(train, fit_config, "dfiv-phi")?;
    let features = *config
        .instrument_hidden
        .last()
        .expect("validated: not empty");
    let (vs_g, g) = seeded_net(
        train.z.size()[1] as usize,
        features,
        &config.instrument_net(),
        seeds::derive(fit_config.seed, "dfiv-psi", 0),
    )?;
    let adam = |vs: &nn::VarStore| Adam::new(vs, OAdamConfig::adam(config.lr));
    let mut learner = Dfiv {
        opt_pi: adam(&vs)?,
        opt_g: adam(&vs_g)?,
        learned_phi: !fit_config.net().hidden.is_empty(),
        pi,
        g,
        ridge: config.ridge,
        train,
        val,
        projection: Projection::new(&val.z),
    };
    let steps = FitConfig {
        batch: config.batch,
        ..fit_config.clone()
    }
    .for_epochs(config.epochs, train.len());
    let report = fit(&mut learner, train.len(), &steps, Select::Path, "dfiv", ctx)?;
    Ok(Trained {
        vs,
        pi: learner.pi,
        report,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::nn::nets::Layer;
    use nalgebra::DMatrix;
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;
    use rand_distr::{Distribution, StandardNormal};
    use tch::Device;

    /// `n x d` standard normal numbers (f32 tensor).
    fn normal(n: i64, d: i64, rng: &mut ChaCha8Rng) -> Tensor {
        let v: Vec<f32> = (0..n * d)
            .map(|_| StandardNormal.sample(&mut *rng))
            .collect();
        Tensor::of_slice(&v).view([n, d])
    }

    /// A tensor's rows with a leading one, as an f64 matrix.
    fn ones_and(t: &Tensor) -> DMatrix<f64> {
        let (n, d) = (t.size()[0] as usize, t.size()[1] as usize);
        let v = Vec::<f32>::from(&t.contiguous().view([-1]));
        DMatrix::from_fn(
            n,
            d + 1,
            |i, j| if j == 0 { 1.0 } else { v[i * d + j - 1] as f64 },
        )
    }

    /// `(x'x / n + ridge I)^-1 x'y / n` in f64.
    fn ridge_expected(x: &DMatrix<f64>, y: &DMatrix<f64>, ridge: f64) -> DMatrix<f64> {
        let n = x.nrows() as f64;
        let gram = x.transpose() * x / n + DMatrix::identity(x.ncols(), x.ncols()) * ridge;
        gram.cholesky().unwrap().solve(&(x.transpose() * y / n))
    }

    // Each stage's loss is the objective its ridge solution minimises, so holding the
    // solution fixed must leave its gradient in the regressors what it is through the solve
    // (the envelope theorem DFIV's steps rely on). A loss that is not at its optimum (the
    // solution of another ridge strength) must not pass, or the check could not fail.
    #[test]
    fn a_stage_loss_has_the_same_gradient_with_its_solution_held_fixed() {
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        let (n, p, q) = (300, 12, 4);
        let x0 = normal(n, p, &mut rng);
        let y = x0.matmul(&normal(p, q, &mut rng)) + normal(n, q, &mut rng);
        let gradient = |solve_ridge: f64, through_solve: bool| {
            let x = x0.copy().set_requires_grad(true);
            let w = ridge(&x, &y, solve_ridge, Kind::Double);
            let w = if through_solve { w } else { w.detach() };
            ridge_loss(&x, &y, &w, 0.05).backward();
            x.grad()
        };
        let full = gradient(0.05, true);
        let scale = full.abs().max().double_value(&[]);
        let gap = |g: &Tensor| (g - &full).abs().max().double_value(&[]) / scale;
        let (held, other) = (gap(&gradient(0.05, false)), gap(&gradient(0.5, false)));
        assert!(held < 1e-4, "held fixed: {held}");
        assert!(other > 1e-2, "another ridge's solution: {other}");
    }

    // With a linear policy and an instrument network whose features are all zero, DFIV's
    // two stages are 2SLS with the instrument [1, z], stage 1 on the first half of the
    // rows and stage 2 on the second: the refitted output layer must be that estimate.
    #[test]
    fn without_learned_features_the_refit_is_2sls_on_the_two_halves() {
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let n = 400;
        let z = normal(n, 2, &mut rng);
        let obs: Tensor = z.matmul(&normal(2, 3, &mut rng)) + normal(n, 3, &mut rng) * 0.5;
        let act = obs.matmul(&normal(3, 2, &mut rng)) + normal(n, 2, &mut rng);
        let rows = || Rows {
            z: z.shallow_clone(),
            obs: obs.shallow_clone(),
            act: act.shallow_clone(),
            expert: None,
        };
        let (train, val) = (rows(), rows());
        let vs = nn::VarStore::new(Device::Cpu);
        let pi = Mlp::new(&vs.root(), 3, 2, &NetConfig::linear(Default::default())).unwrap();
        let vs_g = nn::VarStore::new(Device::Cpu);
        let g_config = NetConfig {
            hidden: vec![4],
            ..NetConfig::default()
        };
        let mut g = Mlp::new(&vs_g.root(), 2, 8, &g_config).unwrap();
        let zero = |in_dim: usize, out_dim: usize| Layer {
            in_dim,
            out_dim,
            weight: vec![0.0; in_dim * out_dim],
            bias: vec![0.0; out_dim],
        };
        g.import(&[zero(2, 4), zero(4, 8)]).unwrap();
        let ridge_strength = 0.01;
        let adam = |vs: &nn::VarStore| Adam::new(vs, OAdamConfig::adam(1e-3)).unwrap();
        let mut dfiv = Dfiv {
            opt_pi: adam(&vs),
            opt_g: adam(&vs_g),
            learned_phi: false,
            pi,
            g,
            ridge: ridge_strength,
            train: &train,
            val: &val,
            projection: Projection::new(&val.z),
        };
        dfiv.finish_average();
        let layer = dfiv.pi.export().remove(0);

        let (zf, xf) = (ones_and(&z), ones_and(&obs));
        let a = ones_and(&act).columns(1, 2).into_owned();
        let h = (n / 2) as usize;
        let v = ridge_expected(&zf.rows(0, h).into(), &xf.rows(0, h).into(), ridge_strength);
        let x_hat = zf.rows(h, h) * v;
        let u = ridge_expected(&x_hat, &a.rows(h, h).into(), ridge_strength); // 4 x 2
        for k in 0..2 {
            let bias = layer.bias[k] as f64;
            assert!(
                (bias - u[(0, k)]).abs() < 1e-4,
                "bias {k}: {bias} vs {}",
                u[(0, k)]
            );
            for i in 0..3 {
                let w = layer.weight[k * 3 + i] as f64;
                let expected = u[(i + 1, k)];
                assert!(
                    (w - expected).abs() < 1e-4 * (1.0 + expected.abs()),
                    "weight ({k}, {i}): {w} vs {expected}"
                );
            }
        }
    }
}
