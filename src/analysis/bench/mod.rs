//! Throughput benchmarks that compare against a baseline measured in the same run.
//! Timings on shared machines are noisy, so each figure is the median of several
//! interleaved rounds, and what is reported is mainly the ratio.

use std::time::{Duration, Instant};

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use crate::env::{Ant, Env, EnvName, HalfCheetah, Lander, Robot};
use crate::error::Result;
use crate::learn::sac::Sac;
use crate::nn::scaling::Normalizer;
use crate::policy::network::NetPolicy;
use crate::policy::Policy;
use crate::sim::Data;

mod acting;
mod env_steps;
mod evaluation;
mod peer;
mod recording;
mod roofline;
mod sac;
mod scale;
mod training;

pub use acting::{sac_acting, ActingTimes};
pub use env_steps::{sim, SimBench};
pub use evaluation::{eval, EvalBench};
pub use peer::Peer;
pub use recording::{record, RecordBench};
pub use roofline::{Roofline, PEAK_N};
pub use sac::{sac, SacBench, SplitMs, SB3_STEPS_PER_S};
pub use scale::{scale, Cost, FitCost, ScaleBench, ScaleConfig, ScaleRow, StageCost};
pub use training::{train, PeerTimes, TrainBench};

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
