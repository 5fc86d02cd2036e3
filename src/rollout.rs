//! The one env x policy x noise loop, used by record, eval and the learners.
//!
//! Per step: the expert (or learner) acts on the observation, the noise process adds
//! `n_t`, the env executes the sum (clamped to the actuator range by the env). The
//! recorded action is the unclamped noisy one; the clean action and the noise are kept
//! apart so a recording can tell them apart.

use serde::{Deserialize, Serialize};

use crate::env::{Env, Reward};
use crate::error::{Error, Result};
use crate::noise::Tcn;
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
    let spec = env.spec().clone();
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
    let mut obs = env.reset(seeds.0)?;
    noise.reset(seeds.1);
    let mut summary = EpisodeSummary::default();
    for t in 0..spec.max_steps {
        let state = capture.then(|| env.state());
        let expert_action = policy.act(&obs);
        if expert_action.iter().any(|a| !a.is_finite()) {
            return Err(Error::Diverged(format!(
                "the policy produced a non-finite action at step {t}"
            )));
        }
        let n = noise.sample();
        let action: Vec<f64> = expert_action.iter().zip(&n).map(|(a, n)| a + n).collect();
        let step = env.step(&action)?;
        summary.steps += 1;
        summary.reward.accumulate(&step.reward);
        summary.terminated = step.terminated;
        let done = step.terminated || step.truncated;
        on_step(StepRecord {
            t,
            obs: std::mem::replace(&mut obs, step.obs),
            action,
            expert_action,
            noise: n,
            reward: step.reward,
            terminated: step.terminated,
            truncated: step.truncated,
            state,
        })?;
        if done {
            break;
        }
    }
    Ok(summary)
}
