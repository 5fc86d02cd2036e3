//! Env steps through the `Env` trait against the bare physics loop.

use super::*;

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
        EnvName::Lqg | EnvName::External => {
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
