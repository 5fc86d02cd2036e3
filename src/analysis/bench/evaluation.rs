//! Evaluation batched over the cores against the same episodes one at a time.

use super::*;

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
