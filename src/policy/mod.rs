//! Policies: observation in, action out, batched. Shared by experts, learners and the
//! simple baselines of `env rollout`.

pub mod baselines;
pub mod experts;
pub mod file;
pub mod network;

/// A deterministic map from observations to actions. `Sync`, so parallel rollouts share
/// one policy.
pub trait Policy: Send + Sync {
    /// Observation length.
    fn obs_dim(&self) -> usize;
    /// Action length.
    fn act_dim(&self) -> usize;
    /// Actions for `n` observations: `obs` is `n x obs_dim` row-major, the result
    /// `n x act_dim` row-major.
    fn act_batch(&self, obs: &[f64], n: usize) -> Vec<f64>;
    /// The action for one observation (obs_dim -> act_dim).
    fn act(&self, obs: &[f64]) -> Vec<f64> {
        self.act_batch(obs, 1)
    }
}
