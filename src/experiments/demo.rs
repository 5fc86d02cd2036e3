//! The one-command demonstration: record confounded demonstrations with the shipped
//! expert, train BC, DoubIL, ResiduIL, 2SLS and the oracle (the same network fitted to the
//! clean expert actions) on them, evaluate all against the expert, and print one
//! comparison table with the share of BC's bias each removes. It is one cell of the
//! sweep's pipeline and uses its pieces ([`crate::experiments::sweep::record_expert`], [`crate::experiments::sweep::score`]).

use std::path::PathBuf;
use std::time::Instant;

use serde::{Deserialize, Serialize};

use crate::data::eval::bias_removed;
use crate::data::record::RecordConfig;
use crate::env::noise::{NoiseConfig, NoiseDims};
use crate::env::{short_hash, EnvName, Reward};
use crate::error::Result;
use crate::experiments::sweep::{record_expert, score, TestSets};
use crate::learn::train::{train, TrainConfig};
use crate::learn::{Algo, FitConfig, FitContext};
use crate::policy::Policy;

/// What the demo runs.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DemoConfig {
    /// The robot.
    pub env: EnvName,
    /// Training demonstrations (episodes).
    pub episodes: usize,
    /// Held-out test episodes, recorded once with and once without noise.
    pub test_episodes: usize,
    /// The confounding noise of the demonstrations and of the TCN evaluation.
    pub noise: NoiseConfig,
    /// Gradient steps of BC, the oracle and DoubIL's stage 1 (early-stopped); the IV
    /// learners' own budgets are their defaults' passes over the data.
    pub steps: usize,
    /// Evaluation episodes per learner and noise setting.
    pub eval_episodes: usize,
    /// Seed of everything.
    pub seed: u64,
    /// Where the recordings and policies go.
    pub out_dir: PathBuf,
    /// The expert's policy file (None: the shipped expert).
    pub expert: Option<PathBuf>,
}

impl DemoConfig {
    /// The shipped defaults: half-cheetah, 20 demonstrations at the paper's sigma 3 (where
    /// the confounding is plain: BC's action error is several times the zero policy's),
    /// 20k steps per fit at most; a few minutes on two cores.
    pub fn standard(out_dir: PathBuf) -> DemoConfig {
        DemoConfig {
            env: EnvName::HalfCheetah,
            episodes: 20,
            test_episodes: 5,
            noise: NoiseConfig::new(3.0, 1, NoiseDims::Shared),
            steps: 20_000,
            eval_episodes: 20,
            seed: 0,
            out_dir,
            expert: None,
        }
    }

    /// A reduced run for CI: the whole pipeline on a few episodes and short fits.
    pub fn quick(out_dir: PathBuf) -> DemoConfig {
        DemoConfig {
            episodes: 4,
            test_episodes: 2,
            steps: 300,
            eval_episodes: 2,
            ..DemoConfig::standard(out_dir)
        }
    }
}

/// One row of the comparison table.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DemoRow {
    /// "expert", "bc", "doubil", "residuil", "2sls" or "oracle".
    pub name: String,
    /// Mean return under the TCN noise.
    pub return_tcn: f64,
    /// Mean reward terms per episode under TCN.
    pub terms_tcn: Reward,
    /// Mean return without noise.
    pub return_noiseless: f64,
    /// Mean reward terms per episode without noise.
    pub terms_noiseless: Reward,
    /// Action error against the expert on the noisy test states.
    pub action_error_noisy: f64,
    /// Action error on the noiseless test states.
    pub action_error_noiseless: f64,
    /// Action error of the outputs clamped to the action box, on the noisy test states.
    pub action_error_noisy_clamped: f64,
    /// Share of BC's bias removed on the noisy test states, `(err_BC - err) / (err_BC -
    /// err_oracle)` (none for the expert).
    pub bias_removed: Option<f64>,
    /// Training wall time in seconds (0 for the expert).
    pub train_s: f64,
}

/// The demo's results.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DemoReport {
    /// What ran.
    pub config: DemoConfig,
    /// Wall time of recording in seconds.
    pub record_s: f64,
    /// Wall time of evaluation in seconds.
    pub eval_s: f64,
    /// Total wall time in seconds.
    pub total_s: f64,
    /// Expert first, then the learners.
    pub rows: Vec<DemoRow>,
}

/// Runs the demo; `status` hears of each stage as it starts.
pub fn run(
    config: &DemoConfig,
    ctx: &mut FitContext<'_>,
    status: &dyn Fn(&str),
) -> Result<DemoReport> {
    let start = Instant::now();
    std::fs::create_dir_all(&config.out_dir).map_err(|e| crate::Error::io(&config.out_dir, e))?;
    let expert =
        crate::policy::experts::load(config.env.make(None)?.spec(), config.expert.as_deref())?;
    status("recording demonstrations and test sets");
    let t = Instant::now();
    let dir = &config.out_dir;
    let train_path = dir.join("train.mcap");
    let record = |episodes, noise, seed, path: &std::path::Path| {
        let record_config = RecordConfig {
            episodes,
            noise,
            seed,
        };
        record_expert(
            config.env,
            &expert,
            &record_config,
            path,
            &[ctx.interrupted],
        )
    };
    let data = record(config.episodes, config.noise, config.seed, &train_path)?;
    let test_seed = crate::seeds::derive(config.seed, "demo-test", 0);
    let tests = TestSets {
        noisy: record(
            config.test_episodes,
            config.noise,
            test_seed,
            &dir.join("test-noisy.mcap"),
        )?,
        noiseless: record(
            config.test_episodes,
            NoiseConfig::none(),
            test_seed,
            &dir.join("test-noiseless.mcap"),
        )?,
    };
    let record_s = t.elapsed().as_secs_f64();
    let data_hash =
        short_hash(&std::fs::read(&train_path).map_err(|e| crate::Error::io(&train_path, e))?);

    let mut learned: Vec<(String, Box<dyn Policy>, f64)> = Vec::new();
    for algo in Algo::STANDARD {
        status(&format!("training {}", algo.as_str()));
        let train_config = TrainConfig {
            algo,
            horizon: None,
            fit: FitConfig {
                steps: config.steps,
                val_every: (config.steps / 10).max(1),
                seed: config.seed,
                ..FitConfig::default()
            },
            doubil: Default::default(),
            residuil: Default::default(),
            tsls: Default::default(),
            model: None,
        };
        let outcome = train(&data, &data_hash, &train_config, ctx)?;
        crate::policy::file::save(
            &dir.join(format!("{}.policy", algo.as_str())),
            &outcome.policy,
            &outcome.meta,
        )?;
        learned.push((
            algo.as_str().to_string(),
            Box::new(outcome.policy),
            outcome.wall_s,
        ));
    }

    status("evaluating");
    let t = Instant::now();
    let env = config.env.make(None)?;
    let eval_seed = crate::seeds::derive(config.seed, "demo-eval", 0);
    let mut rows = Vec::new();
    let candidates = std::iter::once(("expert".to_string(), expert.policy, 0.0)).chain(learned);
    for (name, policy, train_s) in candidates {
        let scores = score(
            env.as_ref(),
            policy.as_ref(),
            config.noise,
            config.eval_episodes,
            eval_seed,
            &tests,
        )?;
        rows.push(DemoRow {
            name,
            return_tcn: scores.tcn.mean,
            terms_tcn: scores.tcn.terms,
            return_noiseless: scores.noiseless.mean,
            terms_noiseless: scores.noiseless.terms,
            action_error_noisy: scores.action_error_noisy,
            action_error_noiseless: scores.action_error_noiseless,
            action_error_noisy_clamped: scores.action_error_noisy_clamped,
            bias_removed: None,
            train_s,
        });
    }
    let error_of = |name: &str| {
        rows.iter()
            .find(|r| r.name == name)
            .map(|r| r.action_error_noisy)
    };
    if let (Some(bc), Some(oracle)) = (error_of("bc"), error_of("oracle")) {
        for row in rows.iter_mut().filter(|r| r.name != "expert") {
            row.bias_removed = Some(bias_removed(bc, row.action_error_noisy, oracle));
        }
    }
    Ok(DemoReport {
        config: config.clone(),
        record_s,
        eval_s: t.elapsed().as_secs_f64(),
        total_s: start.elapsed().as_secs_f64(),
        rows,
    })
}

impl std::fmt::Display for DemoReport {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let c = &self.config;
        writeln!(
            f,
            "{}: {} demonstrations under TCN (sigma {}, H {}), {} steps per fit, {} evaluation episodes per cell",
            c.env, c.episodes, c.noise.sigma, c.noise.horizon, c.steps, c.eval_episodes
        )?;
        writeln!(
            f,
            "{:<9} {:>11} {:>11} {:>12} {:>10} {:>10} {:>10} {:>10} {:>9} {:>8}",
            "",
            "return tcn",
            "forward tcn",
            "return clean",
            "fwd clean",
            "err noisy",
            "clamped",
            "err clean",
            "bias gone",
            "train s"
        )?;
        for r in &self.rows {
            writeln!(
                f,
                "{:<9} {:>11.1} {:>11.1} {:>12.1} {:>10.1} {:>10.4} {:>10.4} {:>10.4} {:>9} {:>8.1}",
                r.name,
                r.return_tcn,
                r.terms_tcn.forward,
                r.return_noiseless,
                r.terms_noiseless.forward,
                r.action_error_noisy,
                r.action_error_noisy_clamped,
                r.action_error_noiseless,
                r.bias_removed.map_or("-".into(), |b| format!("{:.2}", b)),
                r.train_s
            )?;
        }
        write!(
            f,
            "recording {:.1} s, evaluation {:.1} s, total {:.1} s (results in {})",
            self.record_s,
            self.eval_s,
            self.total_s,
            c.out_dir.display()
        )
    }
}
