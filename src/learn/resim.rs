//! Resimulation, DoubIL's use of the simulator: from recorded states, fresh states drawn
//! from `P(s_t | s_{t-H})` by rolling H steps with stage 1's policies plus fresh noise,
//! exactly restored and seeded per anchor and sample, on every core.

use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use tch::Tensor;

use super::tensor_by_chunks;

use crate::env::noise::{NoiseConfig, NoiseDims, Tcn};
use crate::env::Env;
use crate::error::{Error, Result};
use crate::policy::Policy;
use crate::seeds;
use crate::sim::SimState;

/// The recorded steps to resimulate from: the instrument's observation and simulator state.
pub struct Anchors<'a> {
    /// Observations `s_{t-H}` (n x obs_dim, row-major, raw).
    pub z_obs: &'a [f64],
    /// Simulator states at `t - H` (n).
    pub z_states: &'a [&'a SimState],
}

/// The fresh noise of the resimulation: at step j of the H rolled from the anchor,
/// `a = pi_1^(j)(..) + scale_j * xi` with `xi ~ N(0, 1)` drawn anew (stage 1 models the
/// action's distribution as a Gaussian around its regression), shared or independent
/// across action dimensions as in the recording.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FreshNoise {
    /// Shared or independent draws, as in the recording.
    pub dims: NoiseDims,
    /// Standard deviation of stage 1's residuals per action dimension, for each of the H
    /// steps (H x act_dim).
    pub scale: Vec<Vec<f64>>,
}

/// Resimulates K fresh observations for each anchor: restore its state, then H steps,
/// step j acting with `stage1[j]` plus noise. `stage1[0]` sees the anchor's observation;
/// for j >= 1, `stage1[j]` sees the current observation followed by the anchor's
/// (`2 obs_dim` numbers). Returns `n x K x obs_dim` in f32 (what the networks take; a pool
/// of many states per row is the largest thing a fit holds). Runs on all cores (one
/// forked env per worker); anchor i, sample k uses its own noise seed, so the result does
/// not depend on the number of workers.
pub fn resimulate(
    env: &dyn Env,
    stage1: &[&dyn Policy],
    anchors: &Anchors<'_>,
    noise: &FreshNoise,
    samples: usize,
    seed: u64,
) -> Result<Tensor> {
    let spec = env.spec().clone();
    let (obs_dim, act_dim) = (spec.obs_dim, spec.act_dim);
    let n = anchors.z_states.len();
    let horizon = stage1.len();
    let sizes_fit = anchors.z_obs.len() == n * obs_dim
        && noise.scale.len() == horizon
        && noise.scale.iter().all(|s| s.len() == act_dim)
        && stage1.iter().enumerate().all(|(j, p)| {
            p.obs_dim() == obs_dim * if j == 0 { 1 } else { 2 } && p.act_dim() == act_dim
        });
    if horizon == 0 || !sizes_fit {
        return Err(Error::Invalid(format!(
            "resimulation: {} observation numbers for {n} anchors of {obs_dim}, {} stage-1 policies and {} noise scales (need H >= 1 of each, sized obs {obs_dim}, act {act_dim})",
            anchors.z_obs.len(),
            stage1.len(),
            noise.scale.len()
        )));
    }
    // Unit-variance draws, independent across steps, shared or not across dimensions as
    // in the recording; scaled per dimension below.
    let unit = NoiseConfig::new(1.0, 0, noise.dims);
    let workers = rayon::current_num_threads().max(1).min(n.max(1));
    let mut envs = (0..workers)
        .map(|_| env.fork())
        .collect::<Result<Vec<_>>>()?;
    let per_anchor = samples * obs_dim;
    let pool = tensor_by_chunks(n, per_anchor, |rows, buffer| {
        let chunk = rows.len().div_ceil(workers);
        envs.par_iter_mut()
            .zip(buffer.par_chunks_mut(chunk * per_anchor))
            .enumerate()
            .try_for_each(|(w, (env, out))| -> Result<()> {
                let mut tcn = Tcn::new(unit, act_dim);
                for (j, fresh) in out.chunks_exact_mut(per_anchor).enumerate() {
                    let i = rows.start + w * chunk + j;
                    let z = &anchors.z_obs[i * obs_dim..(i + 1) * obs_dim];
                    // Every sample's first step acts from the anchor: its mean action is
                    // shared.
                    let first = stage1[0].act(z);
                    for (k, sample) in fresh.chunks_exact_mut(obs_dim).enumerate() {
                        env.restore(anchors.z_states[i])?;
                        tcn.reset(seeds::derive(
                            seed,
                            "doubil-resim",
                            (i * samples + k) as u64,
                        ));
                        let mut obs = z.to_vec();
                        for (j, (policy, scale)) in stage1.iter().zip(&noise.scale).enumerate() {
                            let mut action = if j == 0 {
                                first.clone()
                            } else {
                                policy.act(&[obs.as_slice(), z].concat())
                            };
                            for ((a, u), s) in action.iter_mut().zip(tcn.sample()).zip(scale) {
                                *a += s * u;
                            }
                            let step = env.step(&action)?;
                            obs = step.obs;
                            if step.terminated {
                                break;
                            }
                        }
                        for (to, from) in sample.iter_mut().zip(&obs) {
                            *to = *from as f32;
                        }
                    }
                }
                Ok(())
            })
    })?;
    Ok(pool.view([n as i64, samples as i64, obs_dim as i64]))
}
