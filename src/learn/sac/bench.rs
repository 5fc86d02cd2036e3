//! Timing the ways to sample the actor (for `causil expert bench`).

use super::*;

impl Sac {
    /// Times the ways to sample the actor for one observation, `calls` times each: the
    /// no-grad torch forward used in training, a [`NetPolicy`] of the actor with weights
    /// exported once, and one whose weights are exported before every call (what keeping
    /// a NetPolicy in step with an actor updated every step costs). Advances the RNG.
    pub fn bench_acting(&mut self, calls: usize) -> Result<ActingTimes> {
        let calls = calls.max(1);
        let obs = self.episode.obs.clone();
        let per_call = |t: Instant| 1e6 * t.elapsed().as_secs_f64() / calls as f64;
        let start = Instant::now();
        for _ in 0..calls {
            let out = self.actor_out(&obs);
            self.squash_sample(&out);
        }
        let torch_no_grad = per_call(start);
        let identity = Normalizer::identity(self.spec.obs_dim);
        let net = NetPolicy::from_mlp(&self.actor, identity.clone(), None)?;
        let start = Instant::now();
        for _ in 0..calls {
            let out: Vec<f32> = net.act(&obs).iter().map(|&v| v as f32).collect();
            self.squash_sample(&out);
        }
        let net_policy = per_call(start);
        let start = Instant::now();
        for _ in 0..calls {
            let net = NetPolicy::from_mlp(&self.actor, identity.clone(), None)?;
            let out: Vec<f32> = net.act(&obs).iter().map(|&v| v as f32).collect();
            self.squash_sample(&out);
        }
        Ok(ActingTimes {
            torch_no_grad,
            net_policy,
            net_policy_with_export: per_call(start),
        })
    }
}
