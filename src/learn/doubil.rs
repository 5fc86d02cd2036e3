//! DoubIL: instrumental-variable regression by resimulation.
//!
//! Stage 1 is BC, `pi_1`, with the spread `sigma_hat` of its residuals per action
//! dimension. For every recorded step `t >= H` the simulator is restored to the recorded
//! state at `t - H` (exactly: no replay from the episode start) and rolled H steps with
//! `pi_1(s) + fresh noise`, K times, giving fresh states `s~_t^(k)` drawn from
//! `P(s_t | s_{t-H})` but independent of the noise in the recorded `a_t`.
//!
//! For H >= 2 the rolled path needs more than `pi_1`: the action at step j of the path
//! carries noise draws shared with the noise that moved the state there, so its
//! distribution depends on the path since the anchor, not on the current state alone.
//! Rolling every step with `pi_1` (the paper's method) is biased there: on the LQG system
//! at H = 2 it left a gain error of 0.4 to 0.8 (|K*| = 4.3; BC's 2.2). Stage 1 therefore
//! also regresses the action on (current state, anchor state) for the steps j >= 1,
//! each with its own residual spread; at H = 2 that is the whole path, and for
//! linear-Gaussian systems the resimulation is then exact.
//!
//! Stage 2 minimises the projected error `E_z[(E[a_t - pi(s_t) | z])^2]` with the
//! double-sample loss (optionally plus penalties, both off by default):
//!
//! ```text
//! L = mean_rows( stopgrad(mean_A pi(s~) - a) . (mean_B pi(s~) - a) )      double sample
//!   + mu mean_rows Var_k pi(s~_k)                                         E[Var(pi(s~) | z)]
//!   + lambda mean_rows |pi(s_t) - a|^2                                    BC anchor
//! ```
//!
//! with A and B disjoint random halves of K samples: the first term's gradient is an
//! unbiased gradient of the projected error. Each row has a pool of P >= K fresh states
//! (`--pool`, 32), and every step draws its K from it anew. With the paper's P = K the
//! same few states meet the network at every step, and it learns to fit each row's
//! recorded noise through them (the held-out objective sees it, and the ladder stops
//! early); a larger pool removes that, as more samples in every step would, at the cost
//! of the resimulation alone (results/README.md, "Why the defaults are what they are").
//!
//! Why stage 2 needs regularising, and why not towards BC. The projected error does not
//! see any change of `pi` whose conditional mean given the instrument vanishes (the
//! problem is ill-posed), and on a finite set of rows an MLP can drive the double-sample
//! loss down by fitting each row's recorded noise through its fixed fresh samples: the
//! training loss keeps falling while the held-out projected error rises (the reference
//! implementation's 1e7 action error). BC's bias `E[u | s]` lies mostly in those unseen
//! directions, so every stabiliser centred on BC keeps most of it (a BC anchor, early
//! stopping from the BC weights). The regulariser is instead the number of steps from a
//! fresh network (what the instrument cannot see stays near its small initial outputs),
//! chosen from the data by the ladder of [`super::path`]: budgets of 1, 2, 4, ... passes,
//! each ending in the average of its second half, the smallest within one standard error
//! of the best held-out projected error kept. A fixed budget and a conditional-variance
//! penalty `mu` (the earlier defaults) were a regularisation of fixed strength that did
//! not shrink with the data. The measurements behind each choice are in
//! results/README.md ("Why the defaults are what they are").
//!
//! The fit loop's guard (held-out BC error grown tenfold) still stops a run gone astray.
//! The paper's stage 2 is `--stage2-init bc --doubil-select best --pool 4`.

use serde::{Deserialize, Serialize};
use tch::{Kind, Tensor};

use super::bc::{self, Trained};
use super::resim::{resimulate, Anchors, FreshNoise};
use super::{
    fit, mse, seeded_policy, Fit, FitConfig, FitContext, FitReport, Learner, Rows, Select,
};
use crate::env::noise::NoiseDims;
use crate::env::Env;
use crate::error::{Error, Result};
use crate::nn::nets::Mlp;
use crate::nn::optim::Adam;
use crate::nn::scaling::Normalizer;
use crate::policy::network::NetPolicy;
use crate::policy::Policy;
use crate::seeds;

/// DoubIL's own settings (the optimiser's are the shared [`FitConfig`], used for both
/// stages, as in the paper).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, clap::Args)]
pub struct DoubilConfig {
    /// Fresh states per recorded step in each training step (K, even): two halves of K/2
    /// for the double-sample loss (paper: 4, 8 on the ant).
    #[arg(long, default_value_t = 4)]
    pub samples: usize,
    /// Fresh states drawn per recorded step (P, at least K): each training step takes its K
    /// from them at random, the held-out objective all of them. More than K keeps the
    /// network from fitting each row's recorded noise through a few fixed states (the
    /// paper: P = K, the same states at every step).
    // `None` only in files written before the setting: P = K, as they were trained.
    #[arg(long, default_value = "32")]
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub pool: Option<usize>,
    /// Weight of a BC anchor `|pi(s_t) - a_t|^2` in stage 2 (off: it keeps most of BC's
    /// bias, which lies where the instrument cannot see).
    #[arg(long, default_value_t = 0.0)]
    pub anchor: f64,
    /// Weight of the conditional-variance penalty `E[Var(pi(s~) | z)]` in stage 2 (1: the
    /// one-sample loss `E|pi(s~) - a|^2`; 0, the default: the paper's pure double-sample
    /// loss). A penalty of fixed weight is a bias that does not shrink with the data.
    #[arg(long, default_value_t = 0.0)]
    pub variance: f64,
    /// Passes of stage 2 over the training rows: the largest budget of the ladder (with
    /// `--doubil-select path`), or the budget (otherwise). Stage 1 takes the shared `--steps`.
    #[arg(long, default_value_t = 512)]
    pub stage2_epochs: usize,
    /// Where stage 2 starts: a fresh network (what the instrument cannot see stays near
    /// its small initial outputs), or stage 1's BC weights (the paper; keeps BC's bias there).
    #[arg(long, value_enum, default_value = "fresh")]
    pub stage2_init: Stage2Init,
    /// Which stage-2 weights DoubIL returns: the ladder's choice of budget by the held-out
    /// projected error (one-standard-error rule), the average over the second half of the
    /// whole budget, or the best single validation (too noisy to rank weights).
    #[arg(
        id = "doubil_select",
        long = "doubil-select",
        value_enum,
        default_value = "path"
    )]
    pub select: Select,
}

/// Where DoubIL's stage 2 starts.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "kebab-case")]
pub enum Stage2Init {
    /// Stage 1's BC weights.
    Bc,
    /// A freshly initialised network.
    Fresh,
}

crate::defaults::default_from_args!(DoubilConfig);

impl DoubilConfig {
    /// Fresh states drawn per recorded step: the pool, or K without one.
    pub fn pool_size(&self) -> usize {
        self.pool.unwrap_or(self.samples)
    }

    /// Checks the settings.
    pub fn validate(&self) -> Result<()> {
        if self.samples < 2 || !self.samples.is_multiple_of(2) {
            return Err(Error::Invalid(format!(
                "DoubIL needs an even number of samples >= 2, got {}",
                self.samples
            )));
        }
        crate::defaults::check_range("pool", self.pool_size(), self.samples..=1024)?;
        for (name, v) in [("anchor", self.anchor), ("variance", self.variance)] {
            if !(v.is_finite() && v >= 0.0) {
                return Err(Error::Invalid(format!("{name} must be >= 0, got {v}")));
            }
        }
        if self.stage2_epochs == 0 {
            return Err(Error::Invalid("stage2-epochs must be at least 1".into()));
        }
        Ok(())
    }
}

/// Per-dimension standard deviation of the residuals `a - pi(s)` (rows: n x act_dim).
pub fn residual_scale(pi: &Mlp, rows: &Rows) -> Vec<f64> {
    tch::no_grad(|| {
        let r = &rows.act - pi.forward(&rows.obs);
        Vec::<f64>::from(
            &r.std_dim(Some(&[0i64][..]), false, false)
                .to_kind(Kind::Double),
        )
    })
}

/// Stage 2's rows: the recorded rows plus K fresh, normalised observations each.
struct Stage2<'a> {
    pi: Mlp,
    opt: Adam,
    config: &'a DoubilConfig,
    train: &'a Rows,
    /// Fresh observations, normalised (n x P x obs_dim: the pool of each row).
    train_fresh: Tensor,
    val: &'a Rows,
    /// Fresh observations of the held-out rows, normalised (n_val x P x obs_dim).
    val_fresh: Tensor,
    rng: rand_chacha::ChaCha8Rng,
}

/// Fresh states per forward pass of the held-out objective. Its activations over the whole
/// held-out pool (two `states x 256` f32 layers) were the peak of a fit on many
/// demonstrations (results/README.md, the scaling table); a pass of 2^20 states holds 2 GiB
/// of them. Every committed grid's held-out pool fits one pass, so its objectives keep
/// their bits (a forward pass over part of the rows need not give the same ones).
const OBJECTIVE_STATES: i64 = 1 << 20;

/// The unbiased per-row projected error `|E^[pi | z] - a|^2` of rows whose pools are
/// `fresh` (m x K x obs_dim) and actions `act` (m x act_dim): (m). The square of the
/// conditional mean is the U-statistic over all pairs of samples,
/// `((sum_k pi_k)^2 - sum_k pi_k^2) / (K (K - 1))`. The rows go through `pi` in passes of
/// at most `states_per_pass` states.
fn pair_errors(pi: &Mlp, fresh: &Tensor, act: &Tensor, states_per_pass: i64) -> Tensor {
    let (m, k, d) = {
        let s = fresh.size();
        (s[0], s[1], s[2])
    };
    let rows = (states_per_pass / k).max(1);
    let parts: Vec<Tensor> = (0..m)
        .step_by(rows as usize)
        .map(|lo| {
            let len = rows.min(m - lo);
            let a = act.narrow(0, lo, len);
            let p = pi
                .forward(&fresh.narrow(0, lo, len).reshape(&[len * k, d]))
                .view([len, k, -1]);
            let sum = p.sum_dim_intlist(Some(&[1i64][..]), false, Kind::Float);
            let sum_sq = p
                .square()
                .sum_dim_intlist(Some(&[1i64][..]), false, Kind::Float);
            let mean_sq = (sum.square() - sum_sq) / (k * (k - 1)) as f64;
            let per_dim: Tensor = mean_sq - (&a * (&sum / k as f64)) * 2.0 + a.square();
            per_dim.sum_dim_intlist(Some(&[1i64][..]), false, Kind::Float)
        })
        .collect();
    Tensor::cat(&parts, 0)
}

/// The per-row mean over every sample of `out` (b x K x act_dim): b x act_dim.
fn sample_mean(out: &Tensor) -> Tensor {
    out.mean_dim(Some(&[1i64][..]), false, Kind::Float)
}

/// Sums over action dimensions, averages over rows: `mean_rows sum_dims x` (b x act_dim).
fn row_mean(x: Tensor) -> Tensor {
    x.sum_dim_intlist(Some(&[1i64][..]), false, Kind::Float)
        .mean(Kind::Float)
}

impl Learner for Stage2<'_> {
    fn step(&mut self, idx: &Tensor) -> Result<f64> {
        use rand::seq::SliceRandom;
        let k = self.config.samples;
        // This step's K of the row's pool (the same for every row), in two halves.
        let mut order: Vec<i64> = (0..self.train_fresh.size()[1]).collect();
        order.shuffle(&mut self.rng);
        let drawn = &order[..k];
        let (a_half, b_half) = drawn.split_at(k / 2);
        let act = self.train.act.index_select(0, idx);
        let (pool, d) = (self.train_fresh.size()[1], self.train_fresh.size()[2]);
        let b = idx.size()[0];
        // The pool as one row per state (n P x obs_dim): a gather takes just the states
        // a step uses, row by row in the order `which` lists them.
        let states = self.train_fresh.view([-1, d]);
        // The samples whose outputs need a gradient: the B half, or all K drawn for the
        // variance term. One forward pass over them and, with an anchor, the recorded
        // observations.
        let variance = self.config.variance > 0.0;
        let pick = |which: &[i64]| {
            let flat = idx.unsqueeze(1) * pool + Tensor::of_slice(which).unsqueeze(0);
            states.index_select(0, &flat.view([-1]))
        };
        let (graded, g) = if variance {
            (pick(drawn), k as i64)
        } else {
            (pick(b_half), b_half.len() as i64)
        };
        let input = if self.config.anchor > 0.0 {
            Tensor::cat(&[graded, self.train.obs.index_select(0, idx)], 0)
        } else {
            graded
        };
        let out = self.pi.forward(&input);
        let samples = out.narrow(0, 0, b * g).view([b, g, -1]);
        // The double-sample loss: the A half's factor is held fixed, so the gradient is
        // 2 (E^_A[pi | z] - a) . grad E^_B[pi | z], unbiased for the projected error's.
        // Without the variance term the A half needs no gradient: its forward pass runs
        // without one, and the backward pass covers the B half alone.
        let half = k as i64 / 2;
        let (mean_a, mean_b) = if variance {
            (
                sample_mean(&samples.narrow(1, 0, half)).detach(),
                sample_mean(&samples.narrow(1, half, half)),
            )
        } else {
            let a_out = tch::no_grad(|| self.pi.forward(&pick(a_half)));
            let a_samples = a_out.view([b, a_half.len() as i64, -1]);
            (sample_mean(&a_samples), sample_mean(&samples))
        };
        let mut loss = row_mean((mean_a - &act) * (mean_b - &act));
        if variance {
            // Unbiased within-row sample variance over the K samples drawn.
            let variance = row_mean(samples.var_dim(Some(&[1i64][..]), true, false));
            loss += self.config.variance * variance;
        }
        if self.config.anchor > 0.0 {
            loss += self.config.anchor * mse(&out.narrow(0, b * g, b), &act);
        }
        self.opt.backward_step(&loss);
        Ok(loss.double_value(&[]))
    }

    /// The objective is the held-out projected error, estimated without bias:
    /// [`pair_errors`] over the held-out pools, [`OBJECTIVE_STATES`] states at a time.
    fn objective_rows(&self) -> Tensor {
        pair_errors(&self.pi, &self.val_fresh, &self.val.act, OBJECTIVE_STATES)
    }

    fn parts(&mut self) -> (&mut Mlp, &Rows) {
        (&mut self.pi, self.val)
    }
}

/// The outcome of DoubIL: the stage-2 policy and what each stage did.
pub struct Doubil {
    /// Stage 2's policy network.
    pub trained: Trained,
    /// Stage 1: BC, then the path regressions of the steps j >= 1.
    pub stage1: Vec<FitReport>,
    /// The fresh noise used (scale estimated from the stage-1 residuals).
    pub noise: FreshNoise,
    /// Fresh states generated (train and validation).
    pub fresh_states: usize,
    /// Wall time of the resimulation in seconds.
    pub resim_s: f64,
}

/// The data DoubIL learns from: the training and held-out rows with their anchors.
pub struct DoubilData<'a> {
    /// Training rows.
    pub train: &'a Rows,
    /// Their anchors (same order).
    pub train_anchors: Anchors<'a>,
    /// Held-out rows.
    pub val: &'a Rows,
    /// Their anchors.
    pub val_anchors: Anchors<'a>,
    /// Whether the recording's noise draws are shared across action dimensions; the
    /// fresh noise follows it.
    pub dims: NoiseDims,
    /// The observation normaliser the rows were built with.
    pub normalizer: &'a Normalizer,
    /// For an instrument lag H >= 2 (H - 1 entries; none for H = 1): the training and held-out rows of the later
    /// resimulation steps j = 1 .. H-1, whose `obs` is the observation followed by the one
    /// j steps earlier (`n x 2 obs_dim`, normalised) and `act` the action at the first.
    pub history: &'a [(Rows, Rows)],
}

/// Runs both stages. `env` must simulate the recorded model (the caller checks the hash).
pub fn train(
    env: &dyn Env,
    data: &DoubilData<'_>,
    fit_config: &FitConfig,
    config: &DoubilConfig,
    ctx: &mut FitContext<'_>,
) -> Result<Doubil> {
    let on = |train, val| Fit {
        train,
        val,
        config: fit_config,
    };
    let stage1 = bc::train(on(data.train, data.val), "doubil-stage1", ctx)?;
    let mut stage1_reports = vec![stage1.report.clone()];
    let mut policies = vec![NetPolicy::from_mlp(
        &stage1.pi,
        data.normalizer.clone(),
        None,
    )?];
    let mut scale = vec![residual_scale(&stage1.pi, data.train)];
    // The later steps' actions depend on the path since the anchor, not on the current
    // state alone: their noise shares draws with the noise that moved the state there.
    // Regressing them on (current state, anchor) models that; the path has no other
    // states at H = 2, where this is exact for linear-Gaussian systems.
    let twice = Normalizer {
        mean: [data.normalizer.mean.as_slice(), &data.normalizer.mean].concat(),
        std: [data.normalizer.std.as_slice(), &data.normalizer.std].concat(),
    };
    for (j, (train, val)) in data.history.iter().enumerate() {
        let fitted = bc::train(on(train, val), &format!("doubil-stage1-step{}", j + 1), ctx)?;
        policies.push(NetPolicy::from_mlp(&fitted.pi, twice.clone(), None)?);
        stage1_reports.push(fitted.report);
        scale.push(residual_scale(&fitted.pi, train));
    }
    let noise = FreshNoise {
        dims: data.dims,
        scale,
    };
    let stage1_policies: Vec<&dyn Policy> = policies.iter().map(|p| p as &dyn Policy).collect();

    let start = std::time::Instant::now();
    let k = config.pool_size();
    let fresh = |anchors: &Anchors<'_>, stream: u64| -> Result<Tensor> {
        let n = anchors.z_states.len() as i64;
        let d = env.spec().obs_dim as i64;
        // The pool is the largest thing a fit holds: normalised in place, not copied.
        let mut pool = resimulate(
            env,
            &stage1_policies,
            anchors,
            &noise,
            k,
            seeds::derive(fit_config.seed, "doubil", stream),
        )?
        .view([n * k as i64, d]);
        data.normalizer.forward_in_place(&mut pool);
        Ok(pool.view([n, k as i64, d]))
    };
    let train_fresh = fresh(&data.train_anchors, 0)?;
    let val_fresh = fresh(&data.val_anchors, 1)?;
    let resim_s = start.elapsed().as_secs_f64();

    let init = match config.stage2_init {
        Stage2Init::Bc => Some(&stage1.pi),
        Stage2Init::Fresh => None,
    };
    let trained = stage2(
        "doubil",
        [(data.train, train_fresh), (data.val, val_fresh)],
        init,
        fit_config,
        config,
        ctx,
    )?;
    Ok(Doubil {
        trained,
        stage1: stage1_reports,
        fresh_states: (data.train_anchors.z_states.len() + data.val_anchors.z_states.len()) * k,
        noise,
        resim_s,
    })
}

/// The double-sample stage 2 that DoubIL (`name` "doubil") and DeepIV share: the policy
/// fitted on the training and held-out `rows`, each row with its pool of P >= K fresh
/// normalised states (`n x P x obs_dim`), from `init`'s weights or a fresh network, the weights kept as
/// `config.select` says. The stage is logged as `<name>-stage2`.
pub(crate) fn stage2(
    name: &str,
    [(train, train_fresh), (val, val_fresh)]: [(&Rows, Tensor); 2],
    init: Option<&Mlp>,
    fit_config: &FitConfig,
    config: &DoubilConfig,
    ctx: &mut FitContext<'_>,
) -> Result<Trained> {
    let stage = format!("{name}-stage2");
    let (vs, mut pi) = seeded_policy(train, fit_config, &stage)?;
    if let Some(from) = init {
        pi.import(&from.export())?;
    }
    let opt = fit_config.optimizer(&vs)?;
    let halves = seeds::derive(fit_config.seed, &format!("{name}-halves"), 0);
    let mut learner = Stage2 {
        pi,
        opt,
        config,
        train,
        train_fresh,
        val,
        val_fresh,
        rng: rand::SeedableRng::seed_from_u64(halves),
    };
    let report = fit(
        &mut learner,
        train.len(),
        &fit_config.for_epochs(config.stage2_epochs, train.len()),
        config.select,
        &stage,
        ctx,
    )?;
    Ok(Trained {
        vs,
        pi: learner.pi,
        report,
    })
}

#[cfg(test)]
mod tests;
