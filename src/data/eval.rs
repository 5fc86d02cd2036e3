//! Headless evaluation: returns of a policy over many episodes, run in lockstep with
//! batched inference and the envs stepping in parallel.

use serde::{Deserialize, Serialize};

use crate::data::rollout::{episode_seeds, run_episodes, EpisodeSummary, Lane};
use crate::data::Recording;
use crate::env::noise::{NoiseConfig, Tcn};
use crate::env::{Env, EnvSpec};
use crate::error::{Error, Result};
use crate::policy::Policy;

/// Episodes evaluated in lockstep at once (bounds the memory of the forked envs).
const LANES: usize = 64;

/// The most episodes one evaluation runs (each keeps its summary: 10^12 of them aborted the
/// process on a 48 TB allocation).
pub const MAX_EPISODES: usize = 1_000_000;

/// What an evaluation runs.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct EvalConfig {
    /// Number of episodes.
    pub episodes: usize,
    /// Noise added to the policy's actions (`NoiseConfig::none()` for a clean run).
    pub noise: NoiseConfig,
    /// Seed of the episode resets and the noise.
    pub seed: u64,
}

/// Runs `config.episodes` episodes of `policy` in forks of `env`; episode i uses
/// `episode_seeds(seed, i)`. Each episode is bit-identical to the same episode run alone
/// (the policy computes an observation's action with the same bits in any batch), so the
/// number of episodes evaluated together changes none of them (`causil bench eval` checks
/// that the two agree).
pub fn evaluate(
    env: &dyn Env,
    policy: &dyn Policy,
    config: &EvalConfig,
) -> Result<Vec<EpisodeSummary>> {
    config.noise.validate()?;
    if config.episodes > MAX_EPISODES {
        return Err(Error::Invalid(format!(
            "an evaluation runs at most {MAX_EPISODES} episodes, got {}",
            config.episodes
        )));
    }
    let act_dim = env.spec().act_dim;
    let mut summaries = Vec::with_capacity(config.episodes);
    let mut start = 0;
    while start < config.episodes {
        let n = LANES.min(config.episodes - start);
        let mut envs = (0..n).map(|_| env.fork()).collect::<Result<Vec<_>>>()?;
        let mut noises: Vec<Tcn> = (0..n).map(|_| Tcn::new(config.noise, act_dim)).collect();
        let mut lanes: Vec<Lane<'_>> = envs
            .iter_mut()
            .zip(noises.iter_mut())
            .enumerate()
            .map(|(j, (env, noise))| Lane {
                env: env.as_mut(),
                noise,
                seeds: episode_seeds(config.seed, (start + j) as u64),
            })
            .collect();
        summaries.extend(run_episodes(&mut lanes, policy, false, &mut |_, _| Ok(()))?);
        start += n;
    }
    Ok(summaries)
}

/// A policy's action error on a recording's states, of its raw outputs and of the outputs
/// clamped to the action box (what the actuators execute).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ActionError {
    /// Mean over steps of `|pi(s_t) - pi_E(s_t)|^2`, summed over action dimensions.
    pub raw: f64,
    /// The same with `pi(s_t)` clamped to the action box first.
    pub clamped: f64,
}

/// The action error of `policy` on a recording: the mean over its steps of
/// `|pi(s_t) - pi_E(s_t)|^2` (summed over action dimensions) against the expert's clean
/// actions, on the recorded states; raw and with the outputs clamped by `spec`'s box.
pub fn action_error(
    policy: &dyn Policy,
    recording: &Recording,
    spec: &EnvSpec,
) -> Result<ActionError> {
    let info = &recording.info;
    if policy.obs_dim() != info.obs_dim || policy.act_dim() != info.act_dim {
        return Err(Error::file(
            &recording.path,
            format!(
                "recorded with observations of {} and actions of {}, but the policy maps {} -> {}",
                info.obs_dim,
                info.act_dim,
                policy.obs_dim(),
                policy.act_dim()
            ),
        ));
    }
    let steps: Vec<&crate::data::rollout::StepRecord> =
        recording.episodes.iter().flat_map(|e| &e.steps).collect();
    if steps.is_empty() {
        return Err(Error::file(&recording.path, "the recording holds no steps"));
    }
    let obs: Vec<f64> = steps.iter().flat_map(|s| s.obs.iter().copied()).collect();
    let actions = policy.act_batch(&obs, steps.len());
    if let Some(bad) = actions.iter().position(|a| !a.is_finite()) {
        return Err(Error::Diverged(format!(
            "the policy gives a non-finite action ({}) on recorded step {} of {}",
            actions[bad],
            bad / info.act_dim,
            recording.path.display()
        )));
    }
    let sq = |a: &[f64], e: &[f64]| a.iter().zip(e).map(|(a, e)| (a - e).powi(2)).sum::<f64>();
    let (mut raw, mut clamped) = (0.0, 0.0);
    for (a, s) in actions.chunks_exact(info.act_dim).zip(&steps) {
        raw += sq(a, &s.expert_action);
        clamped += sq(&spec.clamp(a), &s.expert_action);
    }
    let n = steps.len() as f64;
    Ok(ActionError {
        raw: raw / n,
        clamped: clamped / n,
    })
}

/// The share of BC's bias a learner removes, `(err_BC - err) / (err_BC - err_oracle)`: 0 for
/// BC itself, 1 for the oracle (the policy class fitted to the clean expert actions).
pub fn bias_removed(err_bc: f64, err: f64, err_oracle: f64) -> f64 {
    (err_bc - err) / (err_bc - err_oracle)
}

/// Mean and standard error of the mean (sample standard deviation over `sqrt(n)`; 0 for
/// a single value, NaN for none).
pub fn mean_se(values: &[f64]) -> (f64, f64) {
    if values.is_empty() {
        return (f64::NAN, f64::NAN);
    }
    let n = values.len() as f64;
    let mean = values.iter().sum::<f64>() / n;
    if values.len() < 2 {
        return (mean, 0.0);
    }
    let var = values.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / (n - 1.0);
    (mean, (var / n).sqrt())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::data::rollout::run_episode;
    use crate::env::EnvName;

    #[test]
    fn batched_evaluation_matches_one_episode_at_a_time() {
        let env = EnvName::Lqg.make(None).unwrap();
        let expert = crate::policy::baselines::LqgExpert::new(&Default::default());
        let noise = NoiseConfig::new(0.5, 1, crate::env::noise::NoiseDims::Shared);
        let config = EvalConfig {
            episodes: 70,
            noise,
            seed: 9,
        };
        let batched = evaluate(env.as_ref(), &expert, &config).unwrap();
        let mut single = env.fork().unwrap();
        let mut tcn = Tcn::new(noise, 1);
        for (i, b) in batched.iter().enumerate() {
            let seeds = episode_seeds(9, i as u64);
            let s = run_episode(
                single.as_mut(),
                &expert,
                &mut tcn,
                seeds,
                false,
                &mut |_| Ok(()),
            )
            .unwrap();
            assert_eq!(&s, b, "episode {i}");
        }
    }
}
