//! Throughput benchmarks that compare against a baseline measured in the same run.
//! Timings on shared machines are noisy, so each figure is the median of several
//! interleaved rounds, and what is reported is mainly the ratio.

use std::time::{Duration, Instant};

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use crate::env::{Ant, Env, EnvName, HalfCheetah, Lander, Robot};
use crate::error::Result;
use crate::learn::sac::Sac;
use crate::nn::nets::Normalizer;
use crate::policy::network::NetPolicy;
use crate::policy::Policy;
use crate::sim::Data;

/// Rounds per measurement (interleaved, the median is kept).
const ROUNDS: usize = 5;

/// A measured piece of work: it returns the items it processed and the time they took.
type Round<'a> = &'a mut dyn FnMut() -> Result<(usize, Duration)>;

/// Items per second of each round: each the median of `ROUNDS` measurements, taken in
/// turn so that drifts in machine load hit all alike.
fn interleaved_all(rounds: &mut [Round<'_>]) -> Result<Vec<f64>> {
    let rate = |(items, elapsed): (usize, Duration)| items as f64 / elapsed.as_secs_f64();
    let mut rates = vec![Vec::new(); rounds.len()];
    for _ in 0..ROUNDS {
        for (round, rates) in rounds.iter_mut().zip(&mut rates) {
            rates.push(rate(round()?));
        }
    }
    Ok(rates
        .into_iter()
        .map(|mut r| {
            r.sort_by(f64::total_cmp);
            r[ROUNDS / 2]
        })
        .collect())
}

/// Items per second of `a` and of `b` ([`interleaved_all`] of the two).
pub fn interleaved(
    mut a: impl FnMut() -> Result<(usize, Duration)>,
    mut b: impl FnMut() -> Result<(usize, Duration)>,
) -> Result<(f64, f64)> {
    let rates = interleaved_all(&mut [&mut a, &mut b])?;
    Ok((rates[0], rates[1]))
}

/// Env throughput against the bare physics loop on the same model.
#[derive(Debug, Clone, Serialize)]
pub struct SimBench {
    /// Which robot.
    pub env: EnvName,
    /// Env steps per second through the [`Env`] trait (each `frame_skip` physics steps).
    pub env_steps_per_s: f64,
    /// Bare loop: the same physics steps (ctrl set, `mj_step` x frame_skip, reset every
    /// episode) without observation, reward or checks, in env steps per second.
    pub bare_steps_per_s: f64,
    /// env / bare (goal: at least 0.95).
    pub ratio: f64,
    /// Raw `mj_step` calls per second in the bare loop.
    pub mj_steps_per_s: f64,
}

/// A fixed, state-independent action table (steps x act_dim) that keeps the robot moving.
fn action_table(steps: usize, act_dim: usize) -> Vec<Vec<f64>> {
    (0..steps)
        .map(|t| {
            (0..act_dim)
                .map(|i| (t as f64 * 0.31 + i as f64 * 1.7).sin())
                .collect()
        })
        .collect()
}

/// Measures `steps` env steps per round of `env` against the bare loop.
pub fn sim(name: EnvName, steps: usize) -> Result<SimBench> {
    let mut env = name.make(None)?;
    let spec = env.spec().clone();
    let actions = action_table(spec.max_steps, spec.act_dim);
    let episode = spec.max_steps;

    let env_round = |env: &mut dyn Env| -> Result<(usize, Duration)> {
        let start = Instant::now();
        let mut t = 0;
        env.reset(0)?;
        for _ in 0..steps {
            let step = env.step(&actions[t])?;
            t += 1;
            if step.terminated || step.truncated {
                env.reset(0)?;
                t = 0;
            }
        }
        Ok((steps, start.elapsed()))
    };

    let model = crate::sim::Model::from_xml(match name {
        EnvName::HalfCheetah => HalfCheetah::XML,
        EnvName::Ant => Ant::XML,
        EnvName::Lander => Lander::XML,
        EnvName::Lqg => {
            return Err(crate::Error::Invalid(
                "the sim benchmark is for the MuJoCo robots".into(),
            ))
        }
    })?;
    let mut data = Data::new(&model)?;
    let bare_round = |data: &mut Data| -> Result<(usize, Duration)> {
        let start = Instant::now();
        data.reset();
        for i in 0..steps {
            let t = i % episode;
            if t == 0 {
                data.reset();
            }
            data.ctrl_mut().copy_from_slice(&actions[t]);
            data.step(spec.frame_skip)?;
        }
        Ok((steps, start.elapsed()))
    };

    let (env_steps_per_s, bare_steps_per_s) =
        interleaved(|| env_round(env.as_mut()), || bare_round(&mut data))?;
    Ok(SimBench {
        env: name,
        env_steps_per_s,
        bare_steps_per_s,
        ratio: env_steps_per_s / bare_steps_per_s,
        mj_steps_per_s: bare_steps_per_s * spec.frame_skip as f64,
    })
}

/// The bare env loop: `episodes` episodes of the fixed `actions` (from reset, until a
/// terminal state or the table's end), on this thread; the steps taken and their time.
fn bare_env_loop(
    env: &mut dyn Env,
    episodes: usize,
    actions: &[Vec<f64>],
) -> Result<(usize, Duration)> {
    let start = Instant::now();
    let mut n = 0;
    for _ in 0..episodes {
        env.reset(0)?;
        for a in actions {
            n += 1;
            if env.step(a)?.terminated {
                break;
            }
        }
    }
    Ok((n, start.elapsed()))
}

/// Evaluation throughput: episodes in lockstep (one batched policy call per step, the
/// envs stepping on all cores) against the same episodes one at a time, and against the
/// bare env loop on one core.
#[derive(Debug, Clone, Serialize)]
pub struct EvalBench {
    /// Which robot.
    pub env: EnvName,
    /// Episodes per measurement round (a 2x256 MLP under the env's default TCN).
    pub episodes: usize,
    /// Worker threads of the parallel env steps.
    pub threads: usize,
    /// `evaluate`: env steps per second.
    pub eval_steps_per_s: f64,
    /// The same episodes one after another, one policy call per step, on this thread.
    pub serial_steps_per_s: f64,
    /// The bare env loop (fixed actions, no policy, no noise) on this thread.
    pub bare_steps_per_s: f64,
    /// eval / serial: what batching and the cores buy.
    pub speedup: f64,
    /// eval / bare.
    pub ratio: f64,
    /// Whether every episode's steps and return are bit-identical in both runs.
    pub identical: bool,
}

/// Measures evaluating `episodes` episodes of `name` three ways (see [`EvalBench`]).
pub fn eval(name: EnvName, episodes: usize) -> Result<EvalBench> {
    use crate::data::eval::{evaluate, EvalConfig};
    use crate::data::rollout::{episode_seeds, run_episode};
    use crate::env::noise::{NoiseConfig, NoiseDims, Tcn};
    let env = name.make(None)?;
    let spec = env.spec().clone();
    let policy = NetPolicy::random(spec.obs_dim, spec.act_dim, &Default::default(), 7)?;
    let config = EvalConfig {
        episodes,
        noise: NoiseConfig::new(name.default_sigma(), 1, NoiseDims::Shared),
        seed: 0,
    };
    let steps = |summaries: &[crate::data::rollout::EpisodeSummary]| {
        summaries.iter().map(|s| s.steps).sum::<usize>()
    };
    let mut batched = Vec::new();
    let mut eval_round = || -> Result<(usize, Duration)> {
        let start = Instant::now();
        batched = evaluate(env.as_ref(), &policy, &config)?;
        Ok((steps(&batched), start.elapsed()))
    };
    let mut serial_env = env.fork()?;
    let mut serial = Vec::new();
    let mut serial_round = || -> Result<(usize, Duration)> {
        let start = Instant::now();
        serial = (0..episodes)
            .map(|i| {
                let mut noise = Tcn::new(config.noise, spec.act_dim);
                let seeds = episode_seeds(config.seed, i as u64);
                run_episode(
                    serial_env.as_mut(),
                    &policy,
                    &mut noise,
                    seeds,
                    false,
                    &mut |_| Ok(()),
                )
            })
            .collect::<Result<Vec<_>>>()?;
        Ok((steps(&serial), start.elapsed()))
    };
    let mut bare = env.fork()?;
    let actions = action_table(spec.max_steps, spec.act_dim);
    let mut bare_round = || bare_env_loop(bare.as_mut(), episodes, &actions);
    let rates = interleaved_all(&mut [&mut eval_round, &mut serial_round, &mut bare_round])?;
    let (eval_steps_per_s, serial_steps_per_s, bare_steps_per_s) = (rates[0], rates[1], rates[2]);
    let identical = batched.len() == serial.len()
        && batched
            .iter()
            .zip(&serial)
            .all(|(b, s)| b.steps == s.steps && b.ret().to_bits() == s.ret().to_bits());
    Ok(EvalBench {
        env: name,
        episodes,
        threads: rayon::current_num_threads(),
        eval_steps_per_s,
        serial_steps_per_s,
        bare_steps_per_s,
        speedup: eval_steps_per_s / serial_steps_per_s,
        ratio: eval_steps_per_s / bare_steps_per_s,
        identical,
    })
}

/// Recording throughput against the bare env loop.
#[derive(Debug, Clone, Serialize)]
pub struct RecordBench {
    /// Which robot.
    pub env: EnvName,
    /// Bare env loop: env steps per second with fixed actions.
    pub env_steps_per_s: f64,
    /// `record` with a 2x256 MLP policy, TCN noise, state capture and MCAP writing.
    pub record_steps_per_s: f64,
    /// record / env (goal: at least 0.7).
    pub ratio: f64,
    /// File size per 1000 recorded steps (one full episode) in bytes, zstd-compressed MCAP.
    pub bytes_per_1000_steps: f64,
}

/// Measures recording `episodes` episodes of `name` against the same number of bare steps.
pub fn record(name: EnvName, episodes: usize) -> Result<RecordBench> {
    use crate::data::{Recorder, RecordingInfo};
    use crate::env::noise::NoiseConfig;
    let dir = std::env::temp_dir().join(format!("causil-bench-{}", std::process::id()));
    std::fs::create_dir_all(&dir).map_err(|e| crate::Error::io(&dir, e))?;
    let mut env = name.make(None)?;
    let spec = env.spec().clone();
    let policy = NetPolicy::random(spec.obs_dim, spec.act_dim, &Default::default(), 7)?;
    let noise = NoiseConfig::new(
        name.default_sigma(),
        1,
        crate::env::noise::NoiseDims::Shared,
    );
    let path = dir.join("bench.mcap");
    let never = std::sync::atomic::AtomicBool::new(false);
    let mut bytes = 0u64;
    let mut steps_recorded = 0;
    let mut record_round = || -> Result<(usize, Duration)> {
        let start = Instant::now();
        let info = RecordingInfo::new(&spec, noise, "random 2x256 MLP", "none", 0);
        let mut recorder = Recorder::create(&path, info, true)?;
        let config = crate::data::record::RecordConfig {
            episodes,
            noise,
            seed: 0,
        };
        let steps = std::cell::Cell::new(0);
        crate::data::record::record(
            env.as_mut(),
            &policy,
            &config,
            &mut recorder,
            &[&never],
            &|_, s| steps.set(steps.get() + s.steps),
        )?;
        let written = recorder.finish()?;
        bytes = std::fs::metadata(&written)
            .map_err(|e| crate::Error::io(&written, e))?
            .len();
        steps_recorded = steps.get();
        Ok((steps.get(), start.elapsed()))
    };
    let mut bare = name.make(None)?;
    let actions = action_table(spec.max_steps, spec.act_dim);
    let bare_round = || bare_env_loop(bare.as_mut(), episodes, &actions);
    let (record_steps_per_s, env_steps_per_s) = interleaved(&mut record_round, bare_round)?;
    let _ = std::fs::remove_dir_all(&dir);
    Ok(RecordBench {
        env: name,
        env_steps_per_s,
        record_steps_per_s,
        ratio: record_steps_per_s / env_steps_per_s,
        bytes_per_1000_steps: 1000.0 * bytes as f64 / steps_recorded.max(1) as f64,
    })
}

/// Training throughput of the learners and resimulation throughput, on one dataset.
#[derive(Debug, Clone, Serialize)]
pub struct TrainBench {
    /// Demonstrations used.
    pub episodes: usize,
    /// Who acted in them.
    pub expert: String,
    /// Gradient steps per learner.
    pub steps: usize,
    /// Milliseconds per step: BC.
    pub bc_ms: f64,
    /// DoubIL stage 1 (BC on the same data).
    pub doubil_stage1_ms: f64,
    /// DoubIL stage 2 with its default, the paper's double-sample loss (the K = 4 fresh
    /// samples of every row through the network with gradient, where the paper's sends two
    /// of them without).
    pub doubil_stage2_ms: f64,
    /// DoubIL stage 2 with the conditional-variance penalty (`--variance 0.5`).
    pub doubil_stage2_penalty_ms: f64,
    /// ResiduIL (two players, OAdam).
    pub residuil_ms: f64,
    /// The paper's PyTorch loops from Python (`bench/peer_train.py` on Debian's
    /// python3-torch, the libtorch causil links), when `--peer` ran them in this run.
    pub peer: Option<PeerTimes>,
    /// What the speedups divide: "peer measured in this run", or "constants measured once
    /// on this kind of machine" (BC 1.35, ResiduIL 3.9, DoubIL stage 2 2.8 ms).
    pub baseline: String,
    /// The paper's BC loop's ms per step over ours.
    pub speedup_bc: f64,
    /// See `speedup_bc`.
    pub speedup_residuil: f64,
    /// See `speedup_bc`: the like-for-like ratio for DoubIL's stage 2.
    pub speedup_doubil_stage2: f64,
    /// See `speedup_bc`: with the variance penalty, which the paper's loop has not.
    pub speedup_doubil_stage2_penalty: f64,
    /// Wall time of DoubIL's resimulation on all cores in seconds.
    pub resim_s: f64,
    /// Fresh states per second on all cores.
    pub resim_states_per_s: f64,
    /// Fresh states per second on one core.
    pub resim_states_per_s_one_core: f64,
    /// Bare env loop on one core, env steps per second.
    pub env_steps_per_s_one_core: f64,
    /// Resimulation per core over the bare loop (goal: at least 0.8; H = 1, so one env
    /// step per fresh state, plus a restore and a policy call).
    pub resim_ratio: f64,
    /// Wall time of each stage in seconds: record, bc, doubil (both stages and
    /// resimulation), residuil.
    pub stage_s: Vec<(String, f64)>,
}

/// Milliseconds per step of the paper's loops, measured by `bench/peer_train.py`.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct PeerTimes {
    /// BC.
    pub bc_ms: f64,
    /// ResiduIL (one move of each player).
    pub residuil_ms: f64,
    /// DoubIL stage 2, the paper's loss (half of the K samples without gradient).
    pub doubil_stage2_ms: f64,
    /// The torch version that ran them.
    pub torch: String,
}

/// How to run the peer: the Python interpreter with torch, and the script.
pub struct Peer {
    /// The interpreter (Debian's `/usr/bin/python3`, whose python3-torch is causil's
    /// libtorch).
    pub python: PathBuf,
    /// The script; `None`: the project's `bench/peer_train.py`, compiled in (as the
    /// shipped experts are), so that it runs from any directory.
    pub script: Option<PathBuf>,
}

/// The project's peer script.
const PEER_SCRIPT: &str = include_str!("../../bench/peer_train.py");

impl Peer {
    /// Checks that the interpreter and a given script are files, before any work.
    fn check(&self) -> Result<()> {
        for path in std::iter::once(&self.python).chain(&self.script) {
            if !path.is_file() {
                return Err(crate::Error::file(
                    path,
                    "the peer's interpreter or script is not a file here",
                ));
            }
        }
        Ok(())
    }
}

/// The paper's constants, measured once on this kind of machine (the fallback baseline).
const PAPER_MS: PeerTimes = PeerTimes {
    bc_ms: 1.35,
    residuil_ms: 3.9,
    doubil_stage2_ms: 2.8,
    torch: String::new(),
};

/// Writes the peer's data (normalised `z`, `obs`, `act` and `samples` fresh states per row,
/// little-endian f32) and settings into `dir`, runs it for `steps` timed steps and reads
/// its times.
fn run_peer(
    peer: &Peer,
    dir: &Path,
    data: (&[f64], &[f64], &[f64], &[f64]),
    dims: (usize, usize, usize),
    steps: usize,
) -> Result<PeerTimes> {
    let (z, obs, act, fresh) = data;
    let (n, obs_dim, act_dim) = dims;
    let samples = fresh.len() / (n * obs_dim);
    let write = |name: &str, values: &[f64]| -> Result<()> {
        let bytes: Vec<u8> = values
            .iter()
            .flat_map(|&v| (v as f32).to_le_bytes())
            .collect();
        let path = dir.join(name);
        std::fs::write(&path, bytes).map_err(|e| crate::Error::io(&path, e))
    };
    write("z.f32", z)?;
    write("obs.f32", obs)?;
    write("act.f32", act)?;
    write("fresh.f32", fresh)?;
    let fit = crate::learn::FitConfig::default();
    let residuil = crate::learn::residuil::ResiduilConfig::default();
    let settings = serde_json::json!({
        "rows": n, "obs_dim": obs_dim, "act_dim": act_dim, "z_dim": obs_dim,
        "samples": samples, "batch": fit.batch, "hidden": [256, 256],
        // The paper's optimisers: Adam with L2 weight decay 1e-3, OAdam for the game.
        "bc": {"lr": 3e-4, "weight_decay": 1e-3},
        "residuil": {"lr": residuil.game_lr, "betas": [0.0, 0.01],
                     "adversary_penalty": 1e-3, "bc_reg": 0.0},
        "doubil": {"lr": 3e-4, "weight_decay": 1e-3},
    });
    let path = dir.join("peer.json");
    std::fs::write(&path, settings.to_string()).map_err(|e| crate::Error::io(&path, e))?;
    let script = match &peer.script {
        Some(script) => script.clone(),
        None => {
            let path = dir.join("peer_train.py");
            std::fs::write(&path, PEER_SCRIPT).map_err(|e| crate::Error::io(&path, e))?;
            path
        }
    };
    let out = std::process::Command::new(&peer.python)
        .arg(&script)
        .arg(dir)
        .args(["--steps", &steps.to_string()])
        .output()
        .map_err(|e| crate::Error::io(&peer.python, e))?;
    if !out.status.success() {
        return Err(crate::Error::Invalid(format!(
            "the peer {} failed: {}",
            script.display(),
            String::from_utf8_lossy(&out.stderr).trim()
        )));
    }
    serde_json::from_slice(&out.stdout).map_err(|e| {
        crate::Error::Invalid(format!("the peer's output is not its JSON report: {e}"))
    })
}

/// Runs the training benchmark on half-cheetah with `episodes` demonstrations of the
/// shipped expert (a random 2x256 MLP if there is none yet) at the default noise; with
/// `peer`, the paper's loops run on the same data in the same run and the speedups are
/// against them, else against the constants.
pub fn train(episodes: usize, steps: usize, peer: Option<&Peer>) -> Result<TrainBench> {
    use crate::data::{Recorder, Recording, RecordingInfo};
    use crate::learn::doubil::{self, Anchors};
    use crate::learn::train::TrainConfig;
    use crate::learn::{FitConfig, FitContext};
    let name = EnvName::HalfCheetah;
    if let Some(peer) = peer {
        peer.check()?;
    }
    crate::nn::nets::init_torch(1)?;
    let mut stage_s = Vec::new();
    let t = Instant::now();
    let mut env = name.make(None)?;
    let spec = env.spec().clone();
    let (policy, expert): (Box<dyn Policy>, String) =
        match crate::policy::experts::load(&spec, None) {
            Ok(e) => (e.policy, e.description),
            Err(_) => (
                Box::new(NetPolicy::random(
                    spec.obs_dim,
                    spec.act_dim,
                    &Default::default(),
                    7,
                )?),
                "random 2x256 MLP".into(),
            ),
        };
    let noise = crate::env::noise::NoiseConfig::new(
        name.default_sigma(),
        1,
        crate::env::noise::NoiseDims::Shared,
    );
    let dir = std::env::temp_dir().join(format!("causil-bench-train-{}", std::process::id()));
    std::fs::create_dir_all(&dir).map_err(|e| crate::Error::io(&dir, e))?;
    let path = dir.join("demos.mcap");
    let mut recorder = Recorder::create(
        &path,
        RecordingInfo::new(&spec, noise, &expert, "-", 0),
        true,
    )?;
    let never = std::sync::atomic::AtomicBool::new(false);
    let config = crate::data::record::RecordConfig {
        episodes,
        noise,
        seed: 0,
    };
    crate::data::record::record(
        env.as_mut(),
        policy.as_ref(),
        &config,
        &mut recorder,
        &[&never],
        &|_, _| {},
    )?;
    recorder.finish()?;
    let recording = Recording::open(&path)?;
    let _ = std::fs::remove_dir_all(&dir);
    stage_s.push(("record".to_string(), t.elapsed().as_secs_f64()));

    let fit = FitConfig {
        steps,
        val_every: steps,
        patience: 0,
        ..FitConfig::default()
    };
    // The IV learners' budgets are passes over the training rows: as many as make `steps`,
    // all of them run (the whole budget averaged, not the ladder, which may stop early).
    let rows = crate::data::Dataset::new(&recording, 1)?.len() as f64 * (1.0 - fit.val_fraction);
    let epochs = ((steps * fit.batch) as f64 / rows).ceil().max(1.0) as usize;
    let run = |algo, doubil: DoubilConfig| -> Result<crate::learn::train::Outcome> {
        let config = TrainConfig {
            algo,
            horizon: None,
            fit: fit.clone(),
            doubil: DoubilConfig {
                stage2_epochs: epochs,
                select: Select::Average,
                ..doubil
            },
            residuil: crate::learn::residuil::ResiduilConfig {
                game_epochs: epochs,
                select: Select::Average,
                ..Default::default()
            },
            tsls: Default::default(),
            model: None,
        };
        crate::learn::train::train(&recording, "bench", &config, &mut FitContext::quiet())
    };
    use crate::learn::{doubil::DoubilConfig, Algo, Select};
    let bc = run(Algo::Bc, DoubilConfig::default())?;
    stage_s.push(("bc".to_string(), bc.wall_s));
    let doubil = run(Algo::Doubil, DoubilConfig::default())?;
    stage_s.push(("doubil".to_string(), doubil.wall_s));
    let penalty = DoubilConfig {
        variance: 0.5,
        ..DoubilConfig::default()
    };
    let doubil_penalty = run(Algo::Doubil, penalty)?;
    stage_s.push(("doubil --variance 0.5".to_string(), doubil_penalty.wall_s));
    let residuil = run(Algo::Residuil, DoubilConfig::default())?;
    stage_s.push(("residuil".to_string(), residuil.wall_s));

    // Resimulation on one core against the bare env loop on one core.
    let dataset = crate::data::Dataset::new(&recording, 1)?;
    let n = dataset.len().min(10_000);
    let anchors = Anchors {
        z_obs: &dataset.z[..n * spec.obs_dim],
        z_states: &dataset.z_state[..n],
    };
    let fresh = doubil::FreshNoise {
        dims: noise.dims,
        scale: vec![vec![1.0; spec.act_dim]],
    };
    let one = rayon::ThreadPoolBuilder::new()
        .num_threads(1)
        .build()
        .map_err(|e| crate::Error::Invalid(e.to_string()))?;
    let samples = 4;
    let mut bare = name.make(None)?;
    let actions = action_table(spec.max_steps, spec.act_dim);
    let (resim_one, bare_one) = interleaved(
        || {
            let start = Instant::now();
            one.install(|| {
                doubil::resimulate(
                    env.as_ref(),
                    &[policy.as_ref()],
                    &anchors,
                    &fresh,
                    samples,
                    0,
                )
            })?;
            Ok((n * samples, start.elapsed()))
        },
        || {
            let start = Instant::now();
            bare.reset(0)?;
            for i in 0..n * samples {
                bare.step(&actions[i % spec.max_steps])?;
            }
            Ok((n * samples, start.elapsed()))
        },
    )?;
    let peer_times = match peer {
        Some(peer) => {
            let normalizer =
                crate::nn::nets::Normalizer::fit(&dataset.obs, dataset.len(), spec.obs_dim)?;
            let norm = |rows: &[f64]| {
                let mut rows = rows.to_vec();
                normalizer.apply(&mut rows);
                rows
            };
            let fresh = doubil::resimulate(
                env.as_ref(),
                &[policy.as_ref()],
                &anchors,
                &fresh,
                samples,
                0,
            )?;
            let peer_dir = dir.join("peer");
            std::fs::create_dir_all(&peer_dir).map_err(|e| crate::Error::io(&peer_dir, e))?;
            let o = spec.obs_dim;
            let times = run_peer(
                peer,
                &peer_dir,
                (
                    &norm(&dataset.z[..n * o]),
                    &norm(&dataset.obs[..n * o]),
                    &dataset.act[..n * spec.act_dim],
                    &norm(&fresh),
                ),
                (n, o, spec.act_dim),
                steps,
            );
            let _ = std::fs::remove_dir_all(&dir);
            Some(times?)
        }
        None => None,
    };
    let base = peer_times.clone().unwrap_or(PAPER_MS);
    let ms = |o: &crate::learn::train::Outcome, i: usize| o.stages[i].ms_per_step;
    Ok(TrainBench {
        baseline: if peer_times.is_some() {
            "peer measured in this run".into()
        } else {
            "constants measured once on this kind of machine".into()
        },
        peer: peer_times,
        episodes,
        expert,
        steps,
        bc_ms: ms(&bc, 0),
        doubil_stage1_ms: ms(&doubil, 0),
        doubil_stage2_ms: ms(&doubil, 1),
        doubil_stage2_penalty_ms: ms(&doubil_penalty, 1),
        residuil_ms: ms(&residuil, 0),
        speedup_bc: base.bc_ms / ms(&bc, 0),
        speedup_residuil: base.residuil_ms / ms(&residuil, 0),
        speedup_doubil_stage2: base.doubil_stage2_ms / ms(&doubil, 1),
        speedup_doubil_stage2_penalty: base.doubil_stage2_ms / ms(&doubil_penalty, 1),
        resim_s: doubil.resim_s,
        resim_states_per_s: doubil.fresh_states as f64 / doubil.resim_s,
        resim_states_per_s_one_core: resim_one,
        env_steps_per_s_one_core: bare_one,
        resim_ratio: resim_one / bare_one,
        stage_s,
    })
}

/// Microseconds per call of the ways to sample the actor for one observation.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ActingTimes {
    /// A no-grad torch forward (what training uses).
    pub torch_no_grad: f64,
    /// A [`NetPolicy`] forward with weights exported beforehand.
    pub net_policy: f64,
    /// Exporting the weights to a fresh [`NetPolicy`], then its forward.
    pub net_policy_with_export: f64,
}

/// Times the ways to sample the actor for one observation, `calls` times each: the
/// no-grad torch forward used in training, a [`NetPolicy`] of the actor with weights
/// exported once, and one whose weights are exported before every call (what keeping
/// a NetPolicy in step with an actor updated every step costs). Advances the learner's RNG.
pub fn sac_acting(learner: &mut Sac, calls: usize) -> Result<ActingTimes> {
    let calls = calls.max(1);
    let obs = learner.obs().to_vec();
    let per_call = |t: Instant| 1e6 * t.elapsed().as_secs_f64() / calls as f64;
    let start = Instant::now();
    for _ in 0..calls {
        let out = learner.actor_out(&obs);
        learner.squash_sample(&out);
    }
    let torch_no_grad = per_call(start);
    let identity = Normalizer::identity(obs.len());
    let net = NetPolicy::from_mlp(learner.actor(), identity.clone(), None)?;
    let start = Instant::now();
    for _ in 0..calls {
        let out: Vec<f32> = net.act(&obs).iter().map(|&v| v as f32).collect();
        learner.squash_sample(&out);
    }
    let net_policy = per_call(start);
    let start = Instant::now();
    for _ in 0..calls {
        let net = NetPolicy::from_mlp(learner.actor(), identity.clone(), None)?;
        let out: Vec<f32> = net.act(&obs).iter().map(|&v| v as f32).collect();
        learner.squash_sample(&out);
    }
    Ok(ActingTimes {
        torch_no_grad,
        net_policy,
        net_policy_with_export: per_call(start),
    })
}
