//! The run loop around SAC: logging, evaluations, the best policy, checkpoints on a clock and on Ctrl-C, resuming.

use super::*;
use crate::logs::{EventFile, Tensorboard};

/// What [`train`] reports as it goes, for a progress display.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Progress {
    /// Env steps taken.
    pub step: usize,
    /// The step budget.
    pub total: usize,
    /// Mean return of the last (up to) 10 training episodes.
    pub recent_return: Option<f64>,
    /// The last evaluation's mean return and step.
    pub last_eval: Option<(f64, usize)>,
    /// The current temperature.
    pub alpha: Option<f64>,
}

/// How a run ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Finish {
    /// It used its step budget.
    Budget,
    /// An evaluation reached the target return.
    Target,
    /// Ctrl-C: checkpointed, to be resumed.
    Interrupted,
}

impl std::fmt::Display for Finish {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            Finish::Budget => "used its step budget",
            Finish::Target => "reached its target return",
            Finish::Interrupted => "interrupted",
        })
    }
}

/// The result of [`train`].
pub struct Outcome {
    /// The best evaluated deterministic policy (the latest on ties; the final one when
    /// no evaluation ran). Also in `<run_dir>/best.policy`.
    pub policy: NetPolicy,
    /// Its metadata.
    pub meta: PolicyMeta,
    /// How the run ended.
    pub finish: Finish,
    /// Env steps taken in all (across resumes).
    pub steps: usize,
    /// The best evaluation's mean return and step.
    pub best_eval: Option<(f64, usize)>,
    /// Where this process's time went.
    pub timings: Timings,
    /// Seconds this process trained.
    pub wall_s: f64,
}

/// The seed of the evaluation episodes of a run seeded with `seed` (the same episodes at
/// every evaluation, so that evaluations compare).
pub fn eval_seed(seed: u64) -> u64 {
    seeds::derive(seed, "sac-eval", 0)
}

/// Trains SAC on `env`, checkpointing into `run_dir` (every `checkpoint_minutes`, at the
/// end and on Ctrl-C) and logging JSON lines to `<run_dir>/log.jsonl`: one line per
/// episode (`"kind": "episode"`), every `log_every` steps the mean losses, alpha and
/// steps/s (`"train"`), and every evaluation (`"eval"`). With `resume`, continues the run
/// of `run_dir` at its checkpoint's step with its stored configuration, except the step
/// budget and target return, which `config`'s replace (to extend a run); without it,
/// `run_dir` must hold no checkpoint. With `tensorboard`, the log's rows also go to a new
/// event file in that folder.
pub fn train(
    env: Box<dyn Env>,
    config: SacConfig,
    run_dir: &Path,
    resume: bool,
    tensorboard: Option<&Path>,
    interrupted: &AtomicBool,
    progress: &dyn Fn(&Progress),
) -> Result<Outcome> {
    config.validate()?;
    let log_path = run_dir.join("log.jsonl");
    let best_path = run_dir.join("best.policy");
    let (mut sac, mut run) = if resume {
        if !Sac::has_checkpoint(run_dir) {
            return Err(Error::file(run_dir, "no checkpoint to resume from"));
        }
        let (mut sac, run) = Sac::load(env, run_dir)?;
        // A resumed run cuts its log back to what the checkpoint saw: never extends it.
        let log_len = fs::metadata(&log_path).map_or(0, |m| m.len());
        if run.log_bytes > log_len {
            return Err(Error::file(
                &log_path,
                format!(
                    "holds {log_len} bytes, but the checkpoint says {}: the run directory \
                     does not match its checkpoint",
                    run.log_bytes
                ),
            ));
        }
        sac.config.steps = config.steps;
        sac.config.target_return = config.target_return;
        (sac, run)
    } else {
        if Sac::has_checkpoint(run_dir) {
            return Err(Error::file(
                run_dir,
                "holds a checkpoint: resume it (--resume) or choose another run directory",
            ));
        }
        fs::create_dir_all(run_dir).map_err(|e| Error::io(run_dir, e))?;
        (Sac::new(env, config)?, RunRecord::default())
    };
    let events = tensorboard.map(EventFile::create).transpose()?;
    let mut log = Tensorboard::new(open_log(&log_path, run.log_bytes)?, events);
    if !resume {
        // At once, so that a run killed before its first interval can still be resumed.
        checkpoint(&sac, run_dir, &mut run, &mut log, &log_path)?;
    }
    let config = sac.config.clone();
    let started = Instant::now();
    let mut last_checkpoint = Instant::now();
    let mut recent: std::collections::VecDeque<f64> = Default::default();
    let mut window = StatsWindow::default();
    let mut last_eval = run.best_eval;
    let mut best_policy = if best_path.is_file() {
        Some(crate::policy::file::load(&best_path)?.0)
    } else {
        None
    };
    let mut finish = Finish::Budget;
    let mut step_clock = (Instant::now(), sac.steps());
    while sac.steps() < config.steps {
        if interrupted.load(Ordering::SeqCst) {
            finish = Finish::Interrupted;
            break;
        }
        let (episode, stats) = sac.step()?;
        let step = sac.steps();
        if let Some(ep) = episode {
            run.episodes += 1;
            recent.push_back(ep.ret());
            if recent.len() > 10 {
                recent.pop_front();
            }
            log_line(
                &mut log,
                &log_path,
                &serde_json::json!({
                    "kind": "episode", "step": step, "episode": run.episodes,
                    "return": ep.ret(), "length": ep.steps, "terminated": ep.terminated,
                    "reward": ep.reward,
                }),
            )?;
        }
        if let Some(s) = stats {
            window.add(&s);
        }
        if step % config.log_every == 0 {
            let (t, s0) = step_clock;
            let steps_per_s = (step - s0) as f64 / t.elapsed().as_secs_f64();
            step_clock = (Instant::now(), step);
            if let Some(mean) = window.mean() {
                log_line(
                    &mut log,
                    &log_path,
                    &serde_json::json!({
                        "kind": "train", "step": step, "updates": sac.updates(),
                        "steps_per_s": steps_per_s, "stats": mean,
                    }),
                )?;
            }
            progress(&Progress {
                step,
                total: config.steps,
                recent_return: (!recent.is_empty())
                    .then(|| recent.iter().sum::<f64>() / recent.len() as f64),
                last_eval,
                alpha: window.last_alpha,
            });
            window = StatsWindow {
                last_alpha: window.last_alpha,
                ..Default::default()
            };
        }
        let eval_due = config.eval_every > 0 && step % config.eval_every == 0;
        if eval_due || step == config.steps {
            let mean = evaluate_and_log(&sac, &mut log, &log_path)?;
            last_eval = Some((mean, step));
            if run.best_eval.is_none_or(|(best, _)| mean >= best) {
                run.best_eval = Some((mean, step));
                let policy = sac.policy()?;
                crate::policy::file::save(&best_path, &policy, &sac.policy_meta()?)?;
                best_policy = Some(policy);
            }
            if config.target_return.is_some_and(|target| mean >= target) {
                finish = Finish::Target;
                break;
            }
        }
        if last_checkpoint.elapsed().as_secs_f64() >= 60.0 * config.checkpoint_minutes {
            checkpoint(&sac, run_dir, &mut run, &mut log, &log_path)?;
            last_checkpoint = Instant::now();
        }
    }
    checkpoint(&sac, run_dir, &mut run, &mut log, &log_path)?;
    let policy = match best_policy {
        Some(p) => p,
        None => sac.policy()?,
    };
    Ok(Outcome {
        policy,
        meta: sac.policy_meta()?,
        finish,
        steps: sac.steps(),
        best_eval: run.best_eval,
        timings: sac.timings(),
        wall_s: started.elapsed().as_secs_f64(),
    })
}

/// Evaluates `sac`'s deterministic policy on the run's evaluation episodes, noiseless
/// and, for a run with noise, under its training noise; logs both and returns the number
/// that selects the best policy and meets the target. Without noise, the mean return.
/// Under the training noise (what the expert is trained for), the mean return less its
/// control term: that term is charged on the executed actions, which the noise dominates
/// (about -3.2 per step for the ant at sigma 2, against a healthy bonus of 1), so with it
/// the longest-lived policies would score worst and be passed over.
fn evaluate_and_log(sac: &Sac, log: &mut Log, log_path: &Path) -> Result<f64> {
    let config = sac.config();
    let summary = |noise: NoiseConfig| -> Result<(f64, f64, serde_json::Value)> {
        let episodes = sac.evaluate(config.eval_episodes, noise, eval_seed(config.seed))?;
        let n = episodes.len() as f64;
        let returns: Vec<f64> = episodes.iter().map(|s| s.ret()).collect();
        let mean = returns.iter().sum::<f64>() / n;
        let mut reward = Reward::default();
        episodes.iter().for_each(|s| reward.accumulate(&s.reward));
        let json = serde_json::json!({
            "mean_return": mean, "returns": returns,
            "mean_length": episodes.iter().map(|s| s.steps as f64).sum::<f64>() / n,
            "reward_sum": reward,
        });
        Ok((mean, mean - reward.control / n, json))
    };
    let (clean_mean, _, mut line) = summary(NoiseConfig::none())?;
    let mut selected = clean_mean;
    if config.noise.sigma > 0.0 {
        let (_, noisy_without_control, noisy) = summary(config.noise)?;
        line["noisy"] = noisy;
        selected = noisy_without_control;
    }
    line["kind"] = "eval".into();
    line["step"] = sac.steps().into();
    line["selected_return"] = selected.into();
    log_line(log, log_path, &line)?;
    Ok(selected)
}

/// Flushes the log and writes a checkpoint recording the log's length.
fn checkpoint(
    sac: &Sac,
    run_dir: &Path,
    run: &mut RunRecord,
    log: &mut Log,
    log_path: &Path,
) -> Result<()> {
    log.flush().map_err(|e| Error::io(log_path, e))?;
    run.log_bytes = log
        .get_ref()
        .get_ref()
        .metadata()
        .map_err(|e| Error::io(log_path, e))?
        .len();
    sac.save_checkpoint(run_dir, run)
}

/// The run's JSON-lines log, with its optional event file.
type Log = Tensorboard<BufWriter<fs::File>>;

/// Opens the log for appending after truncating it to `bytes` (what the checkpoint saw).
fn open_log(path: &Path, bytes: u64) -> Result<BufWriter<fs::File>> {
    let file = fs::OpenOptions::new()
        .create(true)
        .append(true)
        .open(path)
        .map_err(|e| Error::io(path, e))?;
    file.set_len(bytes).map_err(|e| Error::io(path, e))?;
    Ok(BufWriter::new(file))
}

/// Writes one JSON line and flushes it, so the run can be followed as it goes.
fn log_line(log: &mut Log, path: &Path, value: &serde_json::Value) -> Result<()> {
    let line = serde_json::to_string(value).map_err(|e| Error::file(path, e.to_string()))?;
    writeln!(log, "{line}")
        .and_then(|()| log.flush())
        .map_err(|e| Error::io(path, e))
}

/// Means of the gradient-step statistics since the last log line.
#[derive(Default)]
struct StatsWindow {
    sum: UpdateStats,
    n: usize,
    last_alpha: Option<f64>,
}

impl StatsWindow {
    fn add(&mut self, s: &UpdateStats) {
        let sum = &mut self.sum;
        sum.critic_loss += s.critic_loss;
        sum.actor_loss += s.actor_loss;
        sum.alpha_loss += s.alpha_loss;
        sum.alpha += s.alpha;
        sum.entropy += s.entropy;
        sum.q += s.q;
        self.n += 1;
        self.last_alpha = Some(s.alpha);
    }

    fn mean(&self) -> Option<UpdateStats> {
        (self.n > 0).then(|| {
            let n = self.n as f64;
            UpdateStats {
                critic_loss: self.sum.critic_loss / n,
                actor_loss: self.sum.actor_loss / n,
                alpha_loss: self.sum.alpha_loss / n,
                alpha: self.sum.alpha / n,
                entropy: self.sum.entropy / n,
                q: self.sum.q / n,
            }
        })
    }
}

/// The default run directory of a SAC run: `runs/sac-<env>-seed<seed>`.
pub fn default_run_dir(env: EnvName, seed: u64) -> PathBuf {
    PathBuf::from(format!("runs/sac-{env}-seed{seed}"))
}
