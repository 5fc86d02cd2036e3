//! Throughput benchmarks that compare against a baseline measured in the same run.
//! Timings on shared machines are noisy, so each figure is the median of several
//! interleaved rounds, and what is reported is mainly the ratio.

use std::time::{Duration, Instant};

use serde::Serialize;

use crate::env::{Ant, Env, EnvName, HalfCheetah, Robot};
use crate::error::Result;
use crate::sim::Data;

/// Rounds per measurement (interleaved, the median is kept).
const ROUNDS: usize = 5;

/// Items per second of `a` and of `b`: each the median of `ROUNDS` measurements, taken
/// alternately so that drifts in machine load hit both alike. Each closure returns the
/// items it processed and the time they took.
pub fn interleaved(
    mut a: impl FnMut() -> Result<(usize, Duration)>,
    mut b: impl FnMut() -> Result<(usize, Duration)>,
) -> Result<(f64, f64)> {
    let rate = |(items, elapsed): (usize, Duration)| items as f64 / elapsed.as_secs_f64();
    let (mut ra, mut rb) = (Vec::new(), Vec::new());
    for _ in 0..ROUNDS {
        ra.push(rate(a()?));
        rb.push(rate(b()?));
    }
    ra.sort_by(f64::total_cmp);
    rb.sort_by(f64::total_cmp);
    Ok((ra[ROUNDS / 2], rb[ROUNDS / 2]))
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
