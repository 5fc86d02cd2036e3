//! What recording, each learner's fit and evaluation cost against the number of
//! demonstrations and the robot: wall time and peak memory (the kernel's VmHWM), each
//! phase a `causil` child process so that its peak is its own.
//!
//! A fit's time is its budget's: every stage runs `passes` passes over the training rows
//! (BC and the first stages `--steps`, the ladders `--stage2-epochs`,
//! `--game-epochs`, `--dfiv-epochs`), so the figures are a pass's cost, which a user
//! multiplies by the passes the ladder keeps (its choice is printed by `causil train`).
//! Fixed costs (DoubIL's resimulation, reading the file, building the rows) come once, and
//! memory does not depend on the budget.

use std::io::Read;
use std::process::{Command, Stdio};

use super::*;
use crate::learn::Algo;

/// Wall time and peak memory of one child process.
#[derive(Debug, Clone, Copy, Serialize)]
pub struct Cost {
    /// Seconds from spawn to exit.
    pub wall_s: f64,
    /// Peak resident memory (VmHWM, polled every 10 ms), MB.
    pub peak_mb: f64,
}

/// One stage of a fit, from `causil train --json`.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct StageCost {
    /// The stage's name (`doubil-stage2`, ...).
    pub stage: String,
    /// Gradient steps it took.
    pub steps: usize,
    /// Its time per gradient step, the step alone (validation and selection apart), ms.
    pub ms_per_step: f64,
}

/// One learner's fit on one recording.
#[derive(Debug, Clone, Serialize)]
pub struct FitCost {
    /// The learner.
    pub algo: Algo,
    /// The whole `causil train` process.
    pub cost: Cost,
    /// Its stages.
    pub stages: Vec<StageCost>,
    /// DoubIL's resimulation, s.
    pub resim_s: Option<f64>,
}

/// Everything measured on one robot at one number of demonstrations.
#[derive(Debug, Clone, Serialize)]
pub struct ScaleRow {
    /// The robot.
    pub env: EnvName,
    /// Demonstrations recorded.
    pub episodes: usize,
    /// Their steps (the rows the learners train on, validation split included).
    pub steps: usize,
    /// The recording's file size, MB.
    pub file_mb: f64,
    /// `causil record`.
    pub record: Cost,
    /// `causil train` of each learner.
    pub fits: Vec<FitCost>,
    /// `causil eval` of the first learner's policy over `eval_episodes` episodes under the
    /// noise (it does not depend on the demonstrations).
    pub eval: Cost,
}

/// The scaling table.
#[derive(Debug, Clone, Serialize)]
pub struct ScaleBench {
    /// Passes over the rows per stage.
    pub passes: usize,
    /// Episodes of each evaluation.
    pub eval_episodes: usize,
    /// One row per robot and size.
    pub rows: Vec<ScaleRow>,
}

/// What to measure.
pub struct ScaleConfig<'a> {
    /// The `causil` binary the phases run on.
    pub exe: &'a Path,
    /// Where recordings and policies go (left there).
    pub dir: &'a Path,
    /// Robots.
    pub envs: Vec<EnvName>,
    /// Numbers of demonstrations.
    pub sizes: Vec<usize>,
    /// Learners.
    pub algos: Vec<Algo>,
    /// Passes over the rows per stage.
    pub passes: usize,
    /// Episodes of each evaluation.
    pub eval_episodes: usize,
}

/// The peak resident memory of process `pid` so far, kB, if it still has one.
fn vm_hwm_kb(pid: u32) -> Option<u64> {
    let status = std::fs::read_to_string(format!("/proc/{pid}/status")).ok()?;
    let line = status.lines().find(|l| l.starts_with("VmHWM:"))?;
    line.split_whitespace().nth(1)?.parse().ok()
}

/// Runs `exe args`, polling its peak memory until it exits: its stdout and cost; an error
/// with the tail of its stderr if it fails.
fn measured(exe: &Path, args: &[String]) -> Result<(String, Cost)> {
    let start = Instant::now();
    let mut child = Command::new(exe)
        .args(args)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .map_err(|e| crate::Error::io(exe, e))?;
    let drain = |mut pipe: Box<dyn Read + Send>| {
        std::thread::spawn(move || {
            let mut text = String::new();
            pipe.read_to_string(&mut text).map(|_| text)
        })
    };
    let stdout = drain(Box::new(child.stdout.take().expect("piped")));
    let stderr = drain(Box::new(child.stderr.take().expect("piped")));
    let mut peak_kb = 0;
    let status = loop {
        if let Some(status) = child.try_wait().map_err(|e| crate::Error::io(exe, e))? {
            break status;
        }
        peak_kb = peak_kb.max(vm_hwm_kb(child.id()).unwrap_or(0));
        std::thread::sleep(Duration::from_millis(10));
    };
    let wall_s = start.elapsed().as_secs_f64();
    let joined = |h: std::thread::JoinHandle<std::io::Result<String>>| {
        h.join()
            .expect("a pipe reader does not panic")
            .map_err(|e| crate::Error::io(exe, e))
    };
    let (out, err) = (joined(stdout)?, joined(stderr)?);
    if !status.success() {
        let tail: Vec<&str> = err.lines().rev().take(5).collect();
        return Err(crate::Error::Invalid(format!(
            "`causil {}` failed ({status}): {}",
            args.join(" "),
            tail.into_iter().rev().collect::<Vec<_>>().join(" / ")
        )));
    }
    let cost = Cost {
        wall_s,
        peak_mb: peak_kb as f64 / 1024.0,
    };
    Ok((out, cost))
}

/// Parses a child's `--json` output.
fn json<T: serde::de::DeserializeOwned>(what: &str, out: &str) -> Result<T> {
    serde_json::from_str(out)
        .map_err(|e| crate::Error::Invalid(format!("{what}: unreadable JSON output: {e}")))
}

/// Measures every phase on every robot and size, saying which it starts to `progress`.
pub fn scale(config: &ScaleConfig<'_>, mut progress: impl FnMut(&str)) -> Result<ScaleBench> {
    #[derive(Deserialize)]
    struct Recorded {
        steps: usize,
    }
    #[derive(Deserialize)]
    struct Trained {
        stages: Vec<StageCost>,
        resim_s: Option<f64>,
    }
    if config.passes == 0 || config.algos.is_empty() {
        return Err(crate::Error::Invalid(
            "bench scale needs at least one pass and one learner".into(),
        ));
    }
    std::fs::create_dir_all(config.dir).map_err(|e| crate::Error::io(config.dir, e))?;
    let path = |name: String| config.dir.join(name).to_string_lossy().into_owned();
    let args = |words: &[&str]| words.iter().map(|w| w.to_string()).collect::<Vec<_>>();
    let fit = crate::learn::FitConfig::default();
    let passes = config.passes.to_string();
    let mut rows = Vec::new();
    for &env in &config.envs {
        for &episodes in &config.sizes {
            let data = path(format!("{}-{episodes}.mcap", env.as_str()));
            let policy = |algo: Algo| {
                path(format!(
                    "{}-{episodes}-{}.policy",
                    env.as_str(),
                    algo.as_str()
                ))
            };
            progress(&format!("{} {episodes}: record", env.as_str()));
            let (out, record) = measured(
                config.exe,
                &args(&[
                    "record",
                    "--env",
                    env.as_str(),
                    "--episodes",
                    &episodes.to_string(),
                    "--seed",
                    "1",
                    "--output",
                    &data,
                    "--force",
                    "--json",
                ]),
            )?;
            let steps = json::<Recorded>("record", &out)?.steps;
            let file_mb = std::fs::metadata(&data)
                .map_err(|e| crate::Error::io(&data, e))?
                .len() as f64
                / 1e6;
            let train_rows = (steps as f64 * (1.0 - fit.val_fraction)).ceil() as usize;
            let bc_steps = (config.passes * train_rows).div_ceil(fit.batch).to_string();
            let mut fits = Vec::new();
            for &algo in &config.algos {
                let policy = policy(algo);
                progress(&format!(
                    "{} {episodes}: train {}",
                    env.as_str(),
                    algo.as_str()
                ));
                let (out, cost) = measured(
                    config.exe,
                    &args(&[
                        "train",
                        "--algo",
                        algo.as_str(),
                        "--data",
                        &data,
                        "--output",
                        &policy,
                        "--force",
                        "--json",
                        "--steps",
                        &bc_steps,
                        "--stage2-epochs",
                        &passes,
                        "--game-epochs",
                        &passes,
                        "--dfiv-epochs",
                        &passes,
                    ]),
                )?;
                let trained = json::<Trained>("train", &out)?;
                fits.push(FitCost {
                    algo,
                    cost,
                    stages: trained.stages,
                    resim_s: trained.resim_s,
                });
            }
            let first = policy(config.algos[0]);
            let (_, eval) = measured(
                config.exe,
                &args(&[
                    "eval",
                    "--policy",
                    &first,
                    "--episodes",
                    &config.eval_episodes.to_string(),
                    "--json",
                ]),
            )?;
            rows.push(ScaleRow {
                env,
                episodes,
                steps,
                file_mb,
                record,
                fits,
                eval,
            });
        }
    }
    Ok(ScaleBench {
        passes: config.passes,
        eval_episodes: config.eval_episodes,
        rows,
    })
}
