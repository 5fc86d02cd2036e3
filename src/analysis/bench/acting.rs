//! Sampling the SAC actor for one observation, three ways.

use super::*;

/// Microseconds per call of the ways to sample the actor for one observation.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ActingTimes {
    /// A no-grad torch forward (what training uses).
    pub torch_no_grad: f64,
    /// A [`NetPolicy`] forward with weights exported beforehand.
    pub net_policy: f64,
    /// Exporting the weights to a fresh [`NetPolicy`], then its forward.
    pub net_policy_with_export: f64,
}

/// Times the ways to sample the actor for one observation, `calls` times each: the
/// no-grad torch forward used in training, a [`NetPolicy`] of the actor with weights
/// exported once, and one whose weights are exported before every call (what keeping
/// a NetPolicy in step with an actor updated every step costs). Advances the learner's RNG.
pub fn sac_acting(learner: &mut Sac, calls: usize) -> Result<ActingTimes> {
    let calls = calls.max(1);
    let obs = learner.obs().to_vec();
    let per_call = |t: Instant| 1e6 * t.elapsed().as_secs_f64() / calls as f64;
    let start = Instant::now();
    for _ in 0..calls {
        let out = learner.actor_out(&obs);
        learner.squash_sample(&out);
    }
    let torch_no_grad = per_call(start);
    let identity = Normalizer::identity(obs.len());
    let net = NetPolicy::from_mlp(learner.actor(), identity.clone(), None)?;
    let start = Instant::now();
    for _ in 0..calls {
        let out: Vec<f32> = net.act(&obs).iter().map(|&v| v as f32).collect();
        learner.squash_sample(&out);
    }
    let net_policy = per_call(start);
    let start = Instant::now();
    for _ in 0..calls {
        let net = NetPolicy::from_mlp(learner.actor(), identity.clone(), None)?;
        let out: Vec<f32> = net.act(&obs).iter().map(|&v| v as f32).collect();
        learner.squash_sample(&out);
    }
    Ok(ActingTimes {
        torch_no_grad,
        net_policy,
        net_policy_with_export: per_call(start),
    })
}
