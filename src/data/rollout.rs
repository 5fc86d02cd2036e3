//! The one env x policy x noise loop, used by record, eval and the learners.
//!
//! Per step: the expert (or learner) acts on the observation, the noise process adds
//! `n_t`, the env executes the sum (clamped to the actuator range by the env). The
//! recorded action is the unclamped noisy one; the clean action and the noise are kept
//! apart so a recording can tell them apart.

use serde::{Deserialize, Serialize};

use crate::env::noise::Tcn;
use crate::env::{Env, Reward, Step};
use crate::error::{Error, Result};
use crate::policy::Policy;
use crate::seeds;
use crate::sim::SimState;

/// One step of an episode, as recorded.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct StepRecord {
    /// Step index within the episode.
    pub t: usize,
    /// Observation before the step (obs_dim).
    pub obs: Vec<f64>,
    /// The executed action before clamping: policy action plus noise (act_dim).
    pub action: Vec<f64>,
    /// The policy's clean action (act_dim): ground truth for evaluation only.
    pub expert_action: Vec<f64>,
    /// The noise added, `action - expert_action` (act_dim).
    pub noise: Vec<f64>,
    /// The reward of the step, by term.
    pub reward: Reward,
    /// The episode ended in a terminal state after this step.
    pub terminated: bool,
    /// The episode reached its step limit after this step.
    pub truncated: bool,
    /// The full simulator state before the step (matches `obs`), when captured.
    pub state: Option<SimState>,
}

/// What an episode amounted to.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct EpisodeSummary {
    /// Steps taken.
    pub steps: usize,
    /// Sum of the reward terms.
    pub reward: Reward,
    /// Whether it ended in a terminal state (rather than at the step limit).
    pub terminated: bool,
}

impl EpisodeSummary {
    /// The return: the sum of all rewards.
    pub fn ret(&self) -> f64 {
        self.reward.total()
    }
}

/// The seeds of episode `index` of a run seeded with `seed`: (env reset, noise).
pub fn episode_seeds(seed: u64, index: u64) -> (u64, u64) {
    (
        seeds::derive(seed, "env-reset", index),
        seeds::derive(seed, "noise", index),
    )
}

/// Runs one episode (to termination or the step limit). `capture` keeps the simulator
/// state of every step in the records passed to `on_step`.
pub fn run_episode(
    env: &mut dyn Env,
    policy: &dyn Policy,
    noise: &mut Tcn,
    seeds: (u64, u64),
    capture: bool,
    on_step: &mut dyn FnMut(StepRecord) -> Result<()>,
) -> Result<EpisodeSummary> {
    let mut lanes = [Lane { env, noise, seeds }];
    let summaries = run_episodes(&mut lanes, policy, capture, &mut |_, record| {
        on_step(record)
    })?;
    Ok(summaries[0])
}

/// A lane's step in the making: the policy's action, the noise and the state before it.
struct Pending {
    lane: usize,
    expert_action: Vec<f64>,
    noise: Vec<f64>,
    state: Option<SimState>,
}

/// One episode of a batched rollout: its env, its noise process and its seeds
/// (env reset, noise).
pub struct Lane<'a> {
    /// The env this episode runs in.
    pub env: &'a mut dyn Env,
    /// The episode's noise process.
    pub noise: &'a mut Tcn,
    /// Seeds of the env reset and the noise.
    pub seeds: (u64, u64),
}

/// Runs one episode in each lane, in lockstep: one batched policy call per step for all
/// running episodes, the env steps in parallel. `on_step(lane, record)` sees every step
/// in lane order. Returns each lane's summary.
pub fn run_episodes(
    lanes: &mut [Lane<'_>],
    policy: &dyn Policy,
    capture: bool,
    on_step: &mut dyn FnMut(usize, StepRecord) -> Result<()>,
) -> Result<Vec<EpisodeSummary>> {
    use rayon::prelude::*;
    let Some(first) = lanes.first() else {
        return Ok(Vec::new());
    };
    let spec = first.env.spec().clone();
    if policy.obs_dim() != spec.obs_dim || policy.act_dim() != spec.act_dim {
        return Err(Error::Invalid(format!(
            "the policy maps {} -> {} numbers, but {} has observations of {} and actions of {}",
            policy.obs_dim(),
            policy.act_dim(),
            spec.name,
            spec.obs_dim,
            spec.act_dim
        )));
    }
    let mut obs = Vec::with_capacity(lanes.len());
    for lane in lanes.iter_mut() {
        obs.push(lane.env.reset(lane.seeds.0)?);
        lane.noise.reset(lane.seeds.1);
    }
    let mut summaries = vec![EpisodeSummary::default(); lanes.len()];
    let mut running: Vec<usize> = (0..lanes.len()).collect();
    for t in 0..spec.max_steps {
        if running.is_empty() {
            break;
        }
        let batch: Vec<f64> = running
            .iter()
            .flat_map(|&i| obs[i].iter().copied())
            .collect();
        let expert = policy.act_batch(&batch, running.len());
        if let Some(bad) = expert.iter().position(|a| !a.is_finite()) {
            return Err(Error::Diverged(format!(
                "the policy produced a non-finite action ({}) at step {t}",
                expert[bad]
            )));
        }
        // Noise and state in lane order, then the env steps in parallel.
        let mut work: Vec<Pending> = running
            .iter()
            .zip(expert.chunks_exact(spec.act_dim))
            .map(|(&i, a)| {
                let lane = &mut lanes[i];
                Pending {
                    lane: i,
                    expert_action: a.to_vec(),
                    noise: lane.noise.sample(),
                    state: capture.then(|| lane.env.state()),
                }
            })
            .collect();
        let mut envs: Vec<&mut Lane<'_>> = lanes
            .iter_mut()
            .enumerate()
            .filter(|(i, _)| running.binary_search(i).is_ok())
            .map(|(_, lane)| lane)
            .collect();
        let execute = |lane: &mut &mut Lane<'_>, p: &Pending| -> Result<(Vec<f64>, Step)> {
            let action: Vec<f64> = p
                .expert_action
                .iter()
                .zip(&p.noise)
                .map(|(a, n)| a + n)
                .collect();
            let step = lane.env.step(&action)?;
            Ok((action, step))
        };
        // One lane steps on this thread: handing a single step to the pool costs more than
        // the step.
        let steps: Vec<Result<(Vec<f64>, Step)>> = if envs.len() > 1 {
            envs.par_iter_mut()
                .zip(work.par_iter())
                .map(|(l, p)| execute(l, p))
                .collect()
        } else {
            envs.iter_mut()
                .zip(&work)
                .map(|(l, p)| execute(l, p))
                .collect()
        };
        let mut still = Vec::with_capacity(running.len());
        for (p, step) in work.drain(..).zip(steps) {
            let (action, step) = step?;
            let i = p.lane;
            let summary = &mut summaries[i];
            summary.steps += 1;
            summary.reward.accumulate(&step.reward);
            summary.terminated = step.terminated;
            let done = step.terminated || step.truncated;
            on_step(
                i,
                StepRecord {
                    t,
                    obs: std::mem::replace(&mut obs[i], step.obs),
                    action,
                    expert_action: p.expert_action,
                    noise: p.noise,
                    reward: step.reward,
                    terminated: step.terminated,
                    truncated: step.truncated,
                    state: p.state,
                },
            )?;
            if !done {
                still.push(i);
            }
        }
        running = still;
    }
    Ok(summaries)
}
