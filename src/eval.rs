//! Headless evaluation: returns of a policy over many episodes, run in lockstep with
//! batched inference and the envs stepping in parallel.

use serde::{Deserialize, Serialize};

use crate::env::Env;
use crate::error::Result;
use crate::noise::{NoiseConfig, Tcn};
use crate::policy::Policy;
use crate::rollout::{episode_seeds, run_episodes, EpisodeSummary, Lane};

/// Episodes evaluated in lockstep at once (bounds the memory of the forked envs).
const LANES: usize = 64;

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
/// `episode_seeds(seed, i)`, so results do not depend on how episodes are batched.
pub fn evaluate(
    env: &dyn Env,
    policy: &dyn Policy,
    config: &EvalConfig,
) -> Result<Vec<EpisodeSummary>> {
    config.noise.validate()?;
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::env::EnvName;
    use crate::rollout::run_episode;

    #[test]
    fn batched_evaluation_matches_one_episode_at_a_time() {
        let env = EnvName::Lqg.make(None).unwrap();
        let expert = crate::env::lqg::LqgExpert::new(&Default::default());
        let noise = NoiseConfig {
            sigma: 0.5,
            horizon: 1,
            dims: crate::noise::NoiseDims::Shared,
        };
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
