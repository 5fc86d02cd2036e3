//! SAC's throughput: env and gradient steps per second and where a step's time goes.

use std::sync::atomic::{AtomicBool, Ordering};

use super::roofline::{backward_macs, forward_macs, peak_gflops, Roofline};
use super::*;

/// The Stable-Baselines3 SAC reference: env + update steps per second on half-cheetah from
/// Python on a 2-core machine like ours (one torch thread), measured once (the baseline
/// without `--peer`).
pub const SB3_STEPS_PER_S: f64 = 84.0;

/// The project's SB3 peer script, compiled in.
const PEER_SCRIPT: &str = include_str!("../../../bench/peer_sac.py");

/// What `bench/peer_sac.py` reports.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct SacPeer {
    /// Gymnasium's id of the robot it ran.
    pub env: String,
    /// Timed env steps.
    pub steps: usize,
    /// Env + update steps per second, wall clock.
    pub steps_per_s: f64,
    /// Stable-Baselines3's version.
    pub sb3: String,
    /// Torch's version.
    pub torch: String,
    /// Torch threads it ran on (the same as ours).
    pub threads: usize,
}

/// Gymnasium's robot for one of ours, where there is one.
fn gymnasium_id(env: EnvName) -> Result<&'static str> {
    match env {
        EnvName::HalfCheetah => Ok("HalfCheetah-v5"),
        EnvName::Ant => Ok("Ant-v5"),
        other => Err(crate::Error::Invalid(format!(
            "no Stable-Baselines3 peer for {other}: Gymnasium's MuJoCo robots are half-cheetah and ant"
        ))),
    }
}

/// Per env step, in milliseconds.
#[derive(Debug, Clone, Serialize)]
pub struct SplitMs {
    /// Stepping the environment.
    pub env: f64,
    /// The actor's forward pass to act.
    pub act: f64,
    /// Sampling the replay buffer.
    pub sample: f64,
    /// The temperature's update.
    pub alpha: f64,
    /// The critics' update.
    pub critic: f64,
    /// The actor's update.
    pub actor: f64,
    /// The target networks' Polyak averaging.
    pub polyak: f64,
    /// The rest of the wall time.
    pub other: f64,
}

/// What `causil expert bench` reports.
#[derive(Debug, Clone, Serialize)]
pub struct SacBench {
    /// The robot.
    pub env: EnvName,
    /// Timed env steps.
    pub steps: usize,
    /// Torch threads of both sides (`--threads`).
    pub threads: usize,
    /// Env steps (each with one gradient step) per second, wall clock.
    pub env_steps_per_s: f64,
    /// Gradient steps per second of update time.
    pub grad_steps_per_s: f64,
    /// Env steps per second of this process's CPU time (robust to a shared machine).
    pub env_steps_per_cpu_s: f64,
    /// env_steps_per_s over the SB3 reference.
    pub ratio_vs_sb3: f64,
    /// env_steps_per_cpu_s over the SB3 reference.
    pub cpu_ratio_vs_sb3: f64,
    /// The SB3 reference, env + update steps per second.
    pub sb3_steps_per_s: f64,
    /// What the ratios divide: "SB3 measured in this run" or the constant measured once.
    pub baseline: String,
    /// SB3 run side by side (`--peer`).
    pub peer: Option<SacPeer>,
    /// Where a step's time goes.
    pub split_ms: SplitMs,
    /// The update's matrix products against this machine's product rate, measured before
    /// and after the timed steps ([`update_macs`]).
    pub update_roofline: Roofline,
    /// The ratio over the SB3 reference that a step with the update at the peak rate (and
    /// the rest as measured) would reach: what these products allow on this machine.
    pub ceiling_ratio_vs_sb3: f64,
    /// One observation's action by the ways SAC can act.
    pub acting_us: ActingTimes,
}

/// Multiply-adds of one SAC update of `batch` rows (the steps of [`Sac`]'s update, per row):
/// the actor's sample for the temperature and the actor loss (one forward pass), the
/// critics' target (the actor and both target critics forward), both critics forward and
/// back to their weights, then both critics forward on the actor's sample and back to that
/// sample (not to their weights), and the actor back to its weights.
pub fn update_macs(obs_dim: usize, act_dim: usize, hidden: &[usize], batch: usize) -> f64 {
    let net = crate::nn::nets::NetConfig {
        hidden: hidden.to_vec(),
        ..Default::default()
    };
    let (actor, critic) = (
        net.widths(obs_dim, 2 * act_dim),
        net.widths(obs_dim + act_dim, 1),
    );
    let per_row = 2.0 * forward_macs(&actor)
        + 6.0 * forward_macs(&critic)
        + 2.0 * backward_macs(&critic, true, false)
        + 2.0 * backward_macs(&critic, false, true)
        + backward_macs(&actor, true, false);
    per_row * batch as f64
}

/// Runs SAC with the default settings on `env`: `warmup` random steps (not timed), then
/// `steps` timed env steps with one gradient step each, then `act_calls` calls of each
/// acting method; with `peer`, then Stable-Baselines3's SAC on Gymnasium's robot with the
/// same settings, step counts and torch threads (`bench/peer_sac.py`), the ratios against
/// it. `progress` hears the step count every 100 steps; `interrupted` stops it.
pub fn sac(
    env: EnvName,
    (warmup, steps, act_calls): (usize, usize, usize),
    peer: Option<&Peer>,
    interrupted: &AtomicBool,
    progress: &dyn Fn(usize),
) -> Result<SacBench> {
    if let Some(peer) = peer {
        peer.check()?;
        gymnasium_id(env)?;
    }
    let config = crate::learn::sac::SacConfig {
        warmup,
        steps: warmup + steps,
        ..Default::default()
    };
    config.validate()?;
    let (obs_dim, act_dim) = env.dims().expect("a robot of causil's");
    let macs = update_macs(obs_dim, act_dim, &config.hidden, config.batch);
    let mut learner = Sac::new(env.make(None)?, config)?;
    while learner.steps() < warmup {
        learner.step()?;
    }
    let peak_before = peak_gflops();
    let before = learner.timings();
    let cpu_before = cpu_seconds()?;
    let start = Instant::now();
    for i in 0..steps {
        if interrupted.load(Ordering::SeqCst) {
            return Err(crate::Error::Interrupted);
        }
        learner.step()?;
        if i % 100 == 0 {
            progress(learner.steps());
        }
    }
    let wall = start.elapsed().as_secs_f64();
    let env_steps_per_cpu_s = steps as f64 / (cpu_seconds()? - cpu_before);
    let after = learner.timings();
    let acting_us = sac_acting(&mut learner, act_calls)?;
    let per = |a: f64, b: f64| 1e3 * (a - b) / steps as f64;
    let mut split_ms = SplitMs {
        env: per(after.env_s, before.env_s),
        act: per(after.act_s, before.act_s),
        sample: per(after.sample_s, before.sample_s),
        alpha: per(after.alpha_s, before.alpha_s),
        critic: per(after.critic_s, before.critic_s),
        actor: per(after.actor_s, before.actor_s),
        polyak: per(after.polyak_s, before.polyak_s),
        other: 0.0,
    };
    let s = &split_ms;
    let accounted = s.env + s.act + s.sample + s.alpha + s.critic + s.actor + s.polyak;
    split_ms.other = 1e3 * wall / steps as f64 - accounted;
    let env_steps_per_s = steps as f64 / wall;
    let update_ms = 1e3 * (after.update_s() - before.update_s()) / steps as f64;
    let update_roofline = Roofline::new(peak_before.max(peak_gflops()), macs, update_ms);
    let ceiling_steps_per_s = 1e3 / (1e3 / env_steps_per_s - update_ms + update_roofline.floor_ms);
    let threads = tch::get_num_threads() as usize;
    let peer = match peer {
        Some(peer) => {
            let dir = std::env::temp_dir().join(format!("causil-bench-sac-{}", std::process::id()));
            std::fs::create_dir_all(&dir).map_err(|e| crate::Error::io(&dir, e))?;
            let args = [
                gymnasium_id(env)?.to_string(),
                "--steps".into(),
                steps.to_string(),
                "--warmup".into(),
                warmup.to_string(),
                "--threads".into(),
                threads.to_string(),
            ];
            let args: Vec<&std::ffi::OsStr> = args.iter().map(|a| a.as_ref()).collect();
            let report = peer.run::<SacPeer>(("peer_sac.py", PEER_SCRIPT), &dir, &args);
            let _ = std::fs::remove_dir_all(&dir);
            Some(report?)
        }
        None => None,
    };
    let (sb3, baseline) = match &peer {
        Some(p) => (
            p.steps_per_s,
            format!(
                "SB3 {} on {} measured in this run (torch {})",
                p.sb3, p.env, p.torch
            ),
        ),
        None => (
            SB3_STEPS_PER_S,
            "SB3 on HalfCheetah-v5 on one torch thread, a constant measured once".into(),
        ),
    };
    Ok(SacBench {
        env,
        steps,
        threads,
        env_steps_per_s,
        grad_steps_per_s: 1e3 / update_ms,
        env_steps_per_cpu_s,
        ratio_vs_sb3: env_steps_per_s / sb3,
        cpu_ratio_vs_sb3: env_steps_per_cpu_s / sb3,
        sb3_steps_per_s: sb3,
        baseline,
        peer,
        split_ms,
        update_roofline,
        ceiling_ratio_vs_sb3: ceiling_steps_per_s / sb3,
        acting_us,
    })
}

/// User plus system CPU seconds of this process so far, from `/proc/self/stat` (clock
/// ticks of 1/100 s, Linux's USER_HZ).
fn cpu_seconds() -> Result<f64> {
    let path = Path::new("/proc/self/stat");
    let stat = std::fs::read_to_string(path).map_err(|e| crate::Error::io(path, e))?;
    let unexpected = || crate::Error::file(path, format!("unexpected contents: {stat}"));
    // Fields after the parenthesised command name, starting at field 3 (state); utime and
    // stime are fields 14 and 15.
    let (_, rest) = stat.rsplit_once(')').ok_or_else(unexpected)?;
    let fields: Vec<&str> = rest.split_whitespace().collect();
    let ticks = |i: usize| -> Result<f64> {
        fields
            .get(i)
            .and_then(|f| f.parse::<f64>().ok())
            .ok_or_else(unexpected)
    };
    Ok((ticks(11)? + ticks(12)?) / 100.0)
}
