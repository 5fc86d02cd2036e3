//! The one-command demonstration, in acts: each records confounded demonstrations with
//! the shipped expert, trains learners on them (BC, DoubIL, ResiduIL, 2SLS, and the oracle:
//! the same network fitted to the clean expert actions), evaluates all against the expert,
//! and prints one comparison table with the share of BC's bias each removes. The first act
//! shows the confounding at the paper's sigma 3, the second the returns at a noise where
//! the expert still runs. An act is one cell of the sweep's pipeline and uses its pieces ([`crate::experiments::sweep::record_expert`], [`crate::experiments::sweep::score`]).

use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::time::Instant;

use serde::{Deserialize, Serialize};

use crate::data::eval::bias_removed;
use crate::data::record::RecordConfig;
use crate::data::{Recording, RecordingInfo};
use crate::env::noise::{NoiseConfig, NoiseDims};
use crate::env::EnvName;
use crate::error::Result;
use crate::experiments::sweep::{record_expert, record_to, score, TestSets};
use crate::learn::train::{train, TrainConfig};
use crate::learn::{Algo, FitConfig, FitContext, Validation};
use crate::policy::network::NetPolicy;
use crate::policy::Policy;

mod report;
pub use report::{ActReport, DemoReport, DemoRow};

/// One act of the demo: demonstrations recorded under one noise, the learners trained on
/// them, and each scored against the expert.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Act {
    /// What the act shows, in a line.
    pub title: String,
    /// The robot.
    pub env: EnvName,
    /// Training demonstrations (episodes).
    pub episodes: usize,
    /// Held-out test episodes, recorded once with and once without noise.
    pub test_episodes: usize,
    /// The confounding noise of the demonstrations and of the TCN evaluation.
    pub noise: NoiseConfig,
    /// Gradient steps of BC, the oracle and DoubIL's stage 1 (early-stopped); the IV
    /// learners' own budgets are their defaults'.
    pub steps: usize,
    /// Evaluation episodes per learner and noise setting.
    pub eval_episodes: usize,
    /// The learners, in the table's order (the expert comes first).
    pub algos: Vec<Algo>,
    /// Episodes of each policy under the noise written with the robot's scene, to watch in
    /// Foxglove (0: none).
    pub watch_episodes: usize,
}

/// What the demo runs.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DemoConfig {
    /// The acts, in order.
    pub acts: Vec<Act>,
    /// Seed of everything.
    pub seed: u64,
    /// Where the recordings and policies go (a folder per act).
    pub out_dir: PathBuf,
    /// The expert's policy file (None: the shipped expert).
    pub expert: Option<PathBuf>,
}

impl Act {
    /// The first act of the shipped demo: 20 half-cheetah demonstrations at the paper's
    /// sigma 3, where the confounding is plain (BC's action error is several times the zero
    /// policy's) but no policy runs, the expert's included; every standard learner.
    pub fn confounding() -> Act {
        Act {
            title: "the confounding: BC learns the noise".into(),
            env: EnvName::HalfCheetah,
            episodes: 20,
            test_episodes: 5,
            noise: NoiseConfig::new(3.0, 1, NoiseDims::Shared),
            steps: 20_000,
            eval_episodes: 20,
            algos: Algo::STANDARD.to_vec(),
            watch_episodes: 0,
        }
    }

    /// The second act: half-cheetah at sigma 0.5, where the expert still runs under the
    /// noise, so the bias shows in the returns; BC, the IV learners and the oracle, one
    /// episode of each written for Foxglove.
    pub fn returns() -> Act {
        Act {
            title: "where policies run: the returns under the noise".into(),
            noise: NoiseConfig::new(0.5, 1, NoiseDims::Shared),
            episodes: SECOND_ACT_EPISODES,
            algos: vec![Algo::Bc, Algo::Doubil, Algo::Residuil, Algo::Oracle],
            watch_episodes: 1,
            ..Act::confounding()
        }
    }

    /// One act of `env` at its default noise, every standard learner (what `causil demo
    /// --env` runs).
    pub fn of(env: EnvName) -> Act {
        Act {
            title: format!("{env} at its default noise"),
            env,
            noise: NoiseConfig::new(env.default_sigma(), 1, NoiseDims::Shared),
            ..Act::confounding()
        }
    }

    /// The act reduced for CI: a few episodes and short fits.
    pub fn quick(self) -> Act {
        Act {
            episodes: 4,
            test_episodes: 2,
            steps: 300,
            eval_episodes: 2,
            ..self
        }
    }
}

/// Demonstrations of the second act: the sigma-0.5 grid's smallest size, where its IV
/// learners already return several times BC's under the noise (with 20 BC's return is
/// near zero and the contrast is in the sign alone).
const SECOND_ACT_EPISODES: usize = 50;

impl DemoConfig {
    /// The shipped defaults: [`Act::confounding`] and [`Act::returns`]; a few minutes on
    /// two cores.
    pub fn standard(out_dir: PathBuf) -> DemoConfig {
        DemoConfig {
            acts: vec![Act::confounding(), Act::returns()],
            seed: 0,
            out_dir,
            expert: None,
        }
    }
}

/// How the demo is stopped and what it tells its caller as it runs.
#[derive(Clone, Copy)]
pub struct Hooks<'a> {
    /// Set by a Ctrl-C handler: the demo stops at the next safe point.
    pub interrupted: &'a AtomicBool,
    /// Hears of each stage as it starts.
    pub status: &'a dyn Fn(&str),
    /// Hears of the fits, from the threads they run on (as a fit's
    /// [`FitContext::progress`]).
    pub progress: &'a (dyn Fn(&str, usize, usize, &Validation) + Sync),
}

/// Runs the demo.
pub fn run(config: &DemoConfig, hooks: Hooks<'_>) -> Result<DemoReport> {
    let start = Instant::now();
    let mut acts = Vec::new();
    for (i, act) in config.acts.iter().enumerate() {
        (hooks.status)(&format!("act {}: {}", i + 1, act.title));
        let dir = config.out_dir.join(format!("act{}", i + 1));
        acts.push(run_act(act, config, &dir, hooks)?);
    }
    Ok(DemoReport {
        config: config.clone(),
        acts,
        total_s: start.elapsed().as_secs_f64(),
    })
}

/// Runs one act in `dir`.
fn run_act(act: &Act, config: &DemoConfig, dir: &Path, hooks: Hooks<'_>) -> Result<ActReport> {
    let Hooks {
        interrupted,
        status,
        ..
    } = hooks;
    let start = Instant::now();
    std::fs::create_dir_all(dir).map_err(|e| crate::Error::io(dir, e))?;
    let env = act.env.make(None)?;
    let expert = crate::policy::experts::load(env.spec(), config.expert.as_deref())?;
    status("recording demonstrations and test sets");
    let t = Instant::now();
    let train_path = dir.join("train.mcap");
    let record = |episodes, noise, seed, path: &Path| {
        let record_config = RecordConfig {
            episodes,
            noise,
            seed,
        };
        record_expert(act.env, &expert, &record_config, path, &[interrupted])
    };
    let data = record(act.episodes, act.noise, config.seed, &train_path)?;
    let test_seed = crate::seeds::derive(config.seed, "demo-test", 0);
    let tests = TestSets {
        noisy: record(
            act.test_episodes,
            act.noise,
            test_seed,
            &dir.join("test-noisy.mcap"),
        )?,
        noiseless: record(
            act.test_episodes,
            NoiseConfig::none(),
            test_seed,
            &dir.join("test-noiseless.mcap"),
        )?,
    };
    let record_s = t.elapsed().as_secs_f64();

    let learned = train_learners(act, config.seed, &data, dir, hooks)?;

    status("evaluating");
    let t = Instant::now();
    let eval_seed = crate::seeds::derive(config.seed, "demo-eval", 0);
    let mut rows = Vec::new();
    let mut watch = Vec::new();
    let candidates = std::iter::once((
        "expert".to_string(),
        expert.policy,
        expert.hash.clone(),
        0.0,
    ))
    .chain(learned);
    for (name, policy, hash, train_s) in candidates {
        let scores = score(
            env.as_ref(),
            policy.as_ref(),
            act.noise,
            act.eval_episodes,
            eval_seed,
            &tests,
        )?;
        if act.watch_episodes > 0 {
            let path = dir.join(format!("watch-{name}.mcap"));
            let info = RecordingInfo {
                scene: true,
                ..RecordingInfo::new(env.spec(), act.noise, &name, &hash, eval_seed)
            };
            let watch_config = RecordConfig {
                episodes: act.watch_episodes,
                noise: act.noise,
                seed: eval_seed,
            };
            record_to(
                env.as_ref(),
                policy.as_ref(),
                info,
                &watch_config,
                &path,
                &[interrupted],
            )?;
            watch.push(path);
        }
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
    Ok(ActReport {
        act: act.clone(),
        dir: dir.to_path_buf(),
        record_s,
        eval_s: t.elapsed().as_secs_f64(),
        total_s: start.elapsed().as_secs_f64(),
        rows,
        watch,
    })
}

/// A trained learner: its name, policy, the policy file's hash and the training seconds.
type Learned = (String, Box<dyn Policy>, String, f64);

/// A finished fit: its policy, the policy file's hash and the training seconds.
type Fitted = (NetPolicy, String, f64);

/// What a worker of [`train_learners`] tells: a fit started, or ended.
enum Fit {
    Started(usize),
    Ended(usize, Result<Fitted>),
}

/// Trains the learners of `act` on `data` and saves each policy in `dir`, as many at once
/// as there are cores, each on one thread; in the act's order. Each fit seeds its own
/// draws, so no policy depends on what ran beside it. After a failed fit no new one
/// starts, and the first error is returned.
fn train_learners(
    act: &Act,
    seed: u64,
    data: &Recording,
    dir: &Path,
    hooks: Hooks<'_>,
) -> Result<Vec<Learned>> {
    // Apart: the fits' threads share the two that are Sync, the status stays on this one.
    let Hooks {
        interrupted,
        status,
        progress,
    } = hooks;
    let fit = |algo: Algo| -> Result<Fitted> {
        let fit_config = FitConfig {
            steps: act.steps,
            val_every: (act.steps / 10).max(1),
            seed,
            ..FitConfig::default()
        };
        let mut ctx = FitContext {
            log: None,
            progress,
            interrupted,
        };
        let outcome = train(
            data,
            &data.hash,
            &TrainConfig::new(algo, fit_config),
            &mut ctx,
        )?;
        let path = dir.join(format!("{}.policy", algo.as_str()));
        let hash = crate::policy::file::save(&path, &outcome.policy, &outcome.meta)?;
        Ok((outcome.policy, hash, outcome.wall_s))
    };
    let workers = std::thread::available_parallelism()
        .map_or(1, |n| n.get())
        .min(act.algos.len());
    let (next, failed) = (AtomicUsize::new(0), AtomicBool::new(false));
    let mut trained: Vec<Option<Fitted>> = act.algos.iter().map(|_| None).collect();
    let mut first_error = None;
    std::thread::scope(|scope| {
        let (send, receive) = std::sync::mpsc::channel();
        // Every send succeeds: the receiver is read to the end below, within the scope.
        for _ in 0..workers {
            let send = send.clone();
            let (next, failed, fit) = (&next, &failed, &fit);
            scope.spawn(move || {
                while !failed.load(Ordering::SeqCst) {
                    let i = next.fetch_add(1, Ordering::SeqCst);
                    let Some(&algo) = act.algos.get(i) else {
                        break;
                    };
                    let _ = send.send(Fit::Started(i));
                    let result = fit(algo);
                    failed.fetch_or(result.is_err(), Ordering::SeqCst);
                    let _ = send.send(Fit::Ended(i, result));
                }
            });
        }
        drop(send);
        for event in receive {
            match event {
                Fit::Started(i) => status(&format!("training {}", act.algos[i].as_str())),
                Fit::Ended(i, Ok(fitted)) => trained[i] = Some(fitted),
                Fit::Ended(_, Err(e)) => {
                    first_error.get_or_insert(e);
                }
            }
        }
    });
    if let Some(e) = first_error {
        return Err(e);
    }
    Ok(act
        .algos
        .iter()
        .zip(trained)
        .map(|(algo, fitted)| {
            let (policy, hash, train_s) = fitted.expect("every fit ended without an error");
            let policy: Box<dyn Policy> = Box::new(policy);
            (algo.as_str().to_string(), policy, hash, train_s)
        })
        .collect())
}
