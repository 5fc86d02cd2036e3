//! Soft actor-critic (Haarnoja et al. 2018, with the automatic temperature of "SAC:
//! Algorithms and Applications"), which trains the shipped experts, on the noiseless robots
//! or with the TCN process in the loop (`noise`): then the environment executes the
//! clamped `scale(y) + n_t`, the noise being part of the environment's dynamics (reset
//! and seeded with each episode, like the robot), the buffer holds the actor's `y`, and
//! the reward's control term is that of the commanded `scale(y)` (see [`Sac::step`]).
//!
//! Per env step, after `warmup` uniform random steps, one gradient step on a minibatch of
//! `B` transitions `(s, y, r, s', d)` drawn uniformly from the replay buffer (`y` is the
//! action in the actor's tanh space, `(-1, 1)^A`; the env executes it scaled to its box):
//!
//! ```text
//! actor      pi(s) = (mu, log_std) (B x 2A),  u = mu + exp(log_std) eps,  y = tanh(u)
//!            log pi(y|s) = sum_j [ -eps_j^2/2 - log_std_j - ln(2 pi)/2 - ln(1 - tanh(u_j)^2) ]
//! alpha      L = -mean( log_alpha (log pi(y|s) - A) )         (target entropy -A)
//! critics    q_hat = r + gamma (1 - d) [ min_k Qbar_k(s', y') - alpha log pi(y'|s') ],  y' ~ pi(s')
//!            L = (mse(Q_1(s, y), q_hat) + mse(Q_2(s, y), q_hat)) / 2
//! actor      L = mean( alpha log pi(y|s) - min_k Q_k(s, y) ),   y ~ pi(s), reparameterised
//! targets    Qbar_k <- (1 - tau) Qbar_k + tau Q_k
//! ```
//!
//! Every random number (warm-up actions, exploration noise, minibatch indices, the noise
//! `eps` of the reparameterisation, the initial weights) comes from one seeded
//! [`ChaCha8Rng`] whose position is checkpointed, so torch's global generator decides
//! nothing. A run is resumable from its run directory ([`train`], [`Sac::load`]); the
//! shipped policy is the deterministic `tanh(mu)`, scaled to the action box.
//!
//! This file is the learner (networks, acting, stepping the env); beside it `config` (the
//! settings), `update` (the gradient step), `replay` (the buffer), `checkpoint` (saving
//! and restoring a run exactly), `run` (the training loop: logs, evaluations, the best
//! policy); its acting costs are
//! measured in [`crate::analysis::bench::sac_acting`].

use std::collections::BTreeMap;
use std::fs;
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Instant;

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::StandardNormal;
use serde::{Deserialize, Serialize};
use tch::{nn, Device, Kind, Tensor};

use crate::data::eval::{evaluate, EvalConfig};
use crate::data::rollout::{episode_seeds, EpisodeSummary};
use crate::env::noise::{NoiseConfig, Tcn};
use crate::env::{Env, EnvName, EnvSpec, Reward};
use crate::error::{Error, Result};
use crate::nn::nets::{Layer, Mlp, NetConfig, Output};
use crate::nn::optim::{Adam, OAdamConfig};
use crate::nn::scaling::{ActionScale, Normalizer};
use crate::policy::file::PolicyMeta;
use crate::policy::network::NetPolicy;
use crate::seeds;
use crate::sim::SimState;
use crate::tensors::{TensorFile, TensorsOut};

mod checkpoint;
mod config;
mod replay;
mod run;
mod update;

pub use checkpoint::*;
pub use config::*;
pub use replay::*;
pub use run::*;

/// Bounds of the actor's log standard deviation (as Stable-Baselines3).
const LOG_STD_MIN: f64 = -20.0;
/// Upper bound of the actor's log standard deviation.
const LOG_STD_MAX: f64 = 2.0;

/// Where the time of a run went, in seconds.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct Timings {
    /// Stepping the env (and resetting it at episode ends).
    pub env_s: f64,
    /// Choosing the action to explore with (actor inference, noise).
    pub act_s: f64,
    /// Drawing minibatches from the replay buffer and building their tensors.
    pub sample_s: f64,
    /// Temperature loss and step.
    pub alpha_s: f64,
    /// Critic target, loss, backward and Adam step.
    pub critic_s: f64,
    /// Actor forward, loss through the critics, backward and Adam step.
    pub actor_s: f64,
    /// Polyak update of the target critics.
    pub polyak_s: f64,
}

impl Timings {
    /// Time spent in gradient steps (sample, alpha, critic, actor, polyak).
    pub fn update_s(&self) -> f64 {
        self.sample_s + self.alpha_s + self.critic_s + self.actor_s + self.polyak_s
    }
}

/// The statistics of one gradient step.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct UpdateStats {
    /// Critic loss (the mean of the two critics' squared errors).
    pub critic_loss: f64,
    /// Actor loss.
    pub actor_loss: f64,
    /// Temperature loss.
    pub alpha_loss: f64,
    /// The temperature used in this step.
    pub alpha: f64,
    /// Mean `-log pi(y|s)` over the batch (the entropy estimate).
    pub entropy: f64,
    /// Mean `Q_1(s, y)` over the batch.
    pub q: f64,
}

/// The episode in progress.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
struct Episode {
    /// Episode index within the run (seeds its reset).
    index: u64,
    /// Steps taken in it.
    t: usize,
    /// The current observation (obs_dim).
    obs: Vec<f64>,
    /// The reward so far, by term.
    reward: Reward,
}

/// A SAC learner: its networks, optimisers, replay buffer, env and RNG.
pub struct Sac {
    config: SacConfig,
    env: Box<dyn Env>,
    spec: EnvSpec,
    scale: ActionScale,
    actor_vs: nn::VarStore,
    /// `s (B x obs_dim) -> (mu, log_std) (B x 2A)`.
    actor: Mlp,
    critic_vs: nn::VarStore,
    /// `(s, y) (B x (obs_dim + A)) -> Q (B x 1)`, twice.
    critics: [Mlp; 2],
    target_vs: nn::VarStore,
    targets: [Mlp; 2],
    /// `(target, critic)` variable pairs for the Polyak update, by name.
    polyak_pairs: Vec<(Tensor, Tensor)>,
    alpha_vs: nn::VarStore,
    /// `ln alpha` (1).
    log_alpha: Tensor,
    actor_opt: Adam,
    critic_opt: Adam,
    alpha_opt: Adam,
    replay: Replay,
    rng: ChaCha8Rng,
    /// The environment's action noise (`config.noise`), reset with each episode.
    tcn: Tcn,
    step: usize,
    updates: usize,
    episode: Episode,
    batch: HostBatch,
    idx: Vec<usize>,
    timings: Timings,
}

impl Sac {
    /// A fresh learner on `env` (its first episode reset), weights drawn from the seed.
    pub fn new(env: Box<dyn Env>, config: SacConfig) -> Result<Sac> {
        config.validate()?;
        let seed = config.seed;
        let mut sac = Sac::build(env, config)?;
        crate::learn::seeded_init(&mut sac.actor, seeds::derive(seed, "sac-actor", 0))?;
        for (k, q) in sac.critics.iter_mut().enumerate() {
            crate::learn::seeded_init(q, seeds::derive(seed, "sac-critic", k as u64))?;
        }
        sac.target_vs.copy(&sac.critic_vs)?;
        Ok(sac)
    }

    /// Networks, optimisers and buffer, with torch's default weights; the env reset for
    /// episode 0.
    fn build(mut env: Box<dyn Env>, config: SacConfig) -> Result<Sac> {
        let spec = env.spec().clone();
        let (o, a) = (spec.obs_dim, spec.act_dim);
        let scale = ActionScale::from_box(&spec.act_low, &spec.act_high)?;
        let actor_vs = nn::VarStore::new(Device::Cpu);
        let actor = Mlp::new(&actor_vs.root(), o, 2 * a, &config.net(Output::Identity))?;
        let critic_net = config.net(Output::Identity);
        let critic_vs = nn::VarStore::new(Device::Cpu);
        let critics = [
            Mlp::new(&(critic_vs.root() / "q1"), o + a, 1, &critic_net)?,
            Mlp::new(&(critic_vs.root() / "q2"), o + a, 1, &critic_net)?,
        ];
        let mut target_vs = nn::VarStore::new(Device::Cpu);
        let targets = [
            Mlp::new(&(target_vs.root() / "q1"), o + a, 1, &critic_net)?,
            Mlp::new(&(target_vs.root() / "q2"), o + a, 1, &critic_net)?,
        ];
        target_vs.freeze();
        let sources = critic_vs.variables();
        let mut polyak_pairs: Vec<(String, Tensor, Tensor)> = target_vs
            .variables()
            .into_iter()
            .map(|(name, t)| {
                let s = sources[&name].shallow_clone();
                (name, t, s)
            })
            .collect();
        polyak_pairs.sort_by(|x, y| x.0.cmp(&y.0));
        let alpha_vs = nn::VarStore::new(Device::Cpu);
        let log_alpha =
            alpha_vs
                .root()
                .var("log_alpha", &[1], nn::Init::Const(config.init_alpha.ln()));
        let adam = OAdamConfig::adam(config.lr);
        let (reset_seed, noise_seed) = episode_seeds(config.seed, 0);
        let obs = env.reset(reset_seed)?;
        let mut tcn = Tcn::new(config.episode_noise(0), a);
        tcn.reset(noise_seed);
        Ok(Sac {
            tcn,
            actor_opt: Adam::new(&actor_vs, adam)?,
            critic_opt: Adam::new(&critic_vs, adam)?,
            alpha_opt: Adam::new(&alpha_vs, adam)?,
            replay: Replay::new(o, a, config.buffer),
            rng: ChaCha8Rng::seed_from_u64(seeds::derive(config.seed, "sac", 0)),
            step: 0,
            updates: 0,
            episode: Episode {
                index: 0,
                t: 0,
                obs,
                reward: Reward::default(),
            },
            batch: HostBatch::default(),
            idx: Vec::with_capacity(config.batch),
            timings: Timings::default(),
            polyak_pairs: polyak_pairs.into_iter().map(|(_, t, s)| (t, s)).collect(),
            config,
            env,
            spec,
            scale,
            actor_vs,
            actor,
            critic_vs,
            critics,
            target_vs,
            targets,
            alpha_vs,
            log_alpha,
        })
    }

    /// The configuration.
    pub fn config(&self) -> &SacConfig {
        &self.config
    }

    /// Env steps taken.
    pub fn steps(&self) -> usize {
        self.step
    }

    /// Gradient steps taken.
    pub fn updates(&self) -> usize {
        self.updates
    }

    /// The replay buffer.
    pub fn replay(&self) -> &Replay {
        &self.replay
    }

    /// The observation the next step acts on (obs_dim).
    pub(crate) fn obs(&self) -> &[f64] {
        &self.episode.obs
    }

    /// The actor network.
    pub(crate) fn actor(&self) -> &Mlp {
        &self.actor
    }

    /// Where the time went so far.
    pub fn timings(&self) -> Timings {
        self.timings
    }

    /// The word position of the learner's RNG (how many 32-bit words it has drawn).
    pub fn rng_position(&self) -> u128 {
        self.rng.get_word_pos()
    }

    /// The networks' variable stores, by the prefix of their tensors in a checkpoint.
    fn stores(&self) -> [(&'static str, &nn::VarStore); 4] {
        [
            ("actor", &self.actor_vs),
            ("critic", &self.critic_vs),
            ("target", &self.target_vs),
            ("alpha", &self.alpha_vs),
        ]
    }

    /// Every variable (actor, critics, target critics, temperature) by a qualified name,
    /// as f32 numbers in row-major order.
    pub fn parameters(&self) -> BTreeMap<String, Vec<f32>> {
        self.stores()
            .iter()
            .flat_map(|(prefix, vs)| {
                vs.variables().into_iter().map(move |(name, t)| {
                    (
                        format!("{prefix}.{name}"),
                        Vec::<f32>::from(&t.detach().contiguous()),
                    )
                })
            })
            .collect()
    }

    /// The deterministic policy `a = scale(tanh(mu(s)))`: the actor's mean rows only.
    pub fn policy(&self) -> Result<NetPolicy> {
        let a = self.spec.act_dim;
        let mut layers = self.actor.export();
        let last: &mut Layer = layers.last_mut().expect("the actor has layers");
        last.weight.truncate(a * last.in_dim);
        last.bias.truncate(a);
        last.out_dim = a;
        NetPolicy::new(
            Normalizer::identity(self.spec.obs_dim),
            &layers,
            Output::Tanh,
            Some(self.scale.clone()),
        )
    }

    /// The metadata of [`Sac::policy`]'s file: algo "sac", config this run's, noise the
    /// training noise if any.
    pub fn policy_meta(&self) -> Result<PolicyMeta> {
        let config =
            serde_json::to_value(&self.config).map_err(|e| Error::Invalid(e.to_string()))?;
        Ok(PolicyMeta {
            noise: (self.config.noise.sigma > 0.0).then_some(self.config.noise),
            ..PolicyMeta::new(&self.spec, self.config.net(Output::Tanh), "sac", config)
        })
    }

    /// Evaluates the deterministic policy over `episodes` episodes under `noise`, seeded
    /// by `seed` (in forks of the env; the training episode is untouched).
    pub fn evaluate(
        &self,
        episodes: usize,
        noise: NoiseConfig,
        seed: u64,
    ) -> Result<Vec<EpisodeSummary>> {
        let policy = self.policy()?;
        evaluate(
            self.env.as_ref(),
            &policy,
            &EvalConfig {
                episodes,
                noise,
                seed,
            },
        )
    }

    /// The action to explore with, in tanh space (act_dim): uniform during the warm-up,
    /// then a sample of the actor.
    fn explore(&mut self) -> Vec<f32> {
        let a = self.spec.act_dim;
        if self.step < self.config.warmup {
            return (0..a).map(|_| self.rng.gen_range(-1.0f32..1.0)).collect();
        }
        let out = self.actor_out(&self.episode.obs);
        self.squash_sample(&out)
    }

    /// The actor's output `(mu, log_std)` (2A) for one observation, by a no-grad torch
    /// forward (faster than exporting the weights to a [`NetPolicy`] after every update:
    /// see [`crate::analysis::bench::sac_acting`]).
    pub(crate) fn actor_out(&self, obs: &[f64]) -> Vec<f32> {
        let obs: Vec<f32> = obs.iter().map(|&x| x as f32).collect();
        let out = tch::no_grad(|| {
            self.actor
                .forward(&Tensor::of_slice(&obs).view([1, obs.len() as i64]))
        });
        Vec::<f32>::from(&out)
    }

    /// `tanh(mu + exp(log_std) eps)` (A) from the actor's output `out` (2A), `eps` from the
    /// learner's RNG.
    pub(crate) fn squash_sample(&mut self, out: &[f32]) -> Vec<f32> {
        let a = self.spec.act_dim;
        (0..a)
            .map(|j| {
                let eps: f32 = self.rng.sample(StandardNormal);
                let log_std = f64::from(out[a + j]).clamp(LOG_STD_MIN, LOG_STD_MAX) as f32;
                (out[j] + log_std.exp() * eps).tanh()
            })
            .collect()
    }

    /// One env step (then, after the warm-up, `updates_per_step` gradient steps). Returns
    /// the episode that this step finished, if any, and the statistics of the last
    /// gradient step, if any.
    pub fn step(&mut self) -> Result<(Option<EpisodeSummary>, Option<UpdateStats>)> {
        let t0 = Instant::now();
        let y = self.explore();
        let t1 = Instant::now();
        let commanded: Vec<f64> = y
            .iter()
            .zip(self.scale.offset.iter().zip(&self.scale.scale))
            .map(|(&y, (o, s))| o + s * f64::from(y))
            .collect();
        let step = if self.config.noise.sigma > 0.0 {
            let noise = self.tcn.sample();
            let executed: Vec<f64> = commanded.iter().zip(&noise).map(|(a, n)| a + n).collect();
            let mut step = self.env.step(&executed)?;
            // The learner pays the control cost of what it commands, not of the noise: the
            // wind's energy is not the pilot's. Charged for the noise (about 3.2 per step
            // for the ant at sigma 2, against a healthy bonus of 1) SAC learns to fall.
            step.reward.control = self.env.control_reward(&commanded);
            step
        } else {
            self.env.step(&commanded)?
        };
        let reward = step.reward.total();
        if !reward.is_finite() {
            return Err(Error::Diverged(format!(
                "the env returned a non-finite reward at step {}",
                self.step
            )));
        }
        self.replay
            .push(&self.episode.obs, &y, reward, &step.obs, step.terminated);
        self.step += 1;
        let ep = &mut self.episode;
        ep.t += 1;
        ep.reward.accumulate(&step.reward);
        ep.obs = step.obs;
        let mut finished = None;
        if step.terminated || step.truncated {
            finished = Some(EpisodeSummary {
                steps: ep.t,
                reward: ep.reward,
                terminated: step.terminated,
            });
            ep.index += 1;
            ep.t = 0;
            ep.reward = Reward::default();
            let (reset_seed, noise_seed) = episode_seeds(self.config.seed, ep.index);
            ep.obs = self.env.reset(reset_seed)?;
            self.tcn = Tcn::new(self.config.episode_noise(self.step), self.spec.act_dim);
            self.tcn.reset(noise_seed);
        }
        let t2 = Instant::now();
        self.timings.act_s += (t1 - t0).as_secs_f64();
        self.timings.env_s += (t2 - t1).as_secs_f64();
        let mut stats = None;
        if self.step >= self.config.warmup {
            for _ in 0..self.config.updates_per_step {
                stats = Some(self.update()?);
            }
        }
        Ok((finished, stats))
    }
}
