//! `causil env info|rollout`.

use std::path::PathBuf;

use clap::{Args, Subcommand, ValueEnum};
use serde::Serialize;

use super::output::{outln, print_json, progress};
use crate::data::eval::mean_se;
use crate::data::rollout::{episode_seeds, run_episode, EpisodeSummary};
use crate::env::noise::{NoiseConfig, Tcn};
use crate::env::{Env, EnvName, EnvSpec, Reward};
use crate::policy::baselines::{RandomPolicy, ZeroPolicy};
use crate::policy::Policy;

#[derive(Subcommand)]
pub enum EnvCommand {
    /// Dimensions, timing, actuator ranges and model hash of an environment.
    Info(InfoArgs),
    /// Runs a baseline policy (zero or uniform random actions) headlessly.
    Rollout(RolloutArgs),
}

#[derive(Args)]
pub struct EnvArgs {
    /// Which environment.
    #[arg(long, value_enum)]
    pub env: EnvName,
    /// A user MJCF file for the same robot (same joints and actuators) instead of the
    /// shipped model.
    #[arg(long)]
    pub model: Option<PathBuf>,
}

#[derive(Args)]
pub struct InfoArgs {
    #[command(flatten)]
    env: EnvArgs,
    /// Print JSON instead of text.
    #[arg(long)]
    json: bool,
}

/// The baseline policies of `env rollout`.
#[derive(Clone, Copy, ValueEnum)]
pub enum Baseline {
    /// Always the zero action.
    Zero,
    /// Uniform random actions in the action box.
    Random,
}

#[derive(Args)]
pub struct RolloutArgs {
    #[command(flatten)]
    env: EnvArgs,
    /// The policy to run.
    #[arg(long, value_enum, default_value = "zero")]
    policy: Baseline,
    /// Number of episodes.
    #[arg(long, default_value_t = 10, value_parser = super::at_least_one())]
    episodes: usize,
    /// Seed of the episode resets (and of the random policy).
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Print JSON instead of text.
    #[arg(long)]
    json: bool,
}

#[derive(Serialize)]
struct Info {
    #[serde(flatten)]
    spec: EnvSpec,
    mujoco: Option<String>,
}

/// Per-episode results and their means, as `env rollout` and `eval` report them.
#[derive(Serialize)]
pub struct RolloutReport {
    /// Environment.
    pub env: EnvName,
    /// What acted.
    pub policy: String,
    /// Episodes run.
    pub episodes: usize,
    /// Mean return.
    pub return_mean: f64,
    /// Standard error of the mean return.
    pub return_se: f64,
    /// Mean episode length.
    pub length_mean: f64,
    /// Mean of each reward term per episode.
    pub terms_mean: Reward,
    /// The env's goal state, if it has one (the lander's "landed").
    pub goal: Option<&'static str>,
    /// Episodes that reached it.
    pub reached: usize,
    /// Every episode's return, length, ending and reward terms.
    pub per_episode: Vec<EpisodeRow>,
}

/// One episode of a [`RolloutReport`].
#[derive(Serialize)]
pub struct EpisodeRow {
    /// The return.
    #[serde(rename = "return")]
    pub ret: f64,
    /// Steps taken.
    pub steps: usize,
    /// Whether it ended in a terminal state (rather than at the step limit).
    pub terminated: bool,
    /// The reward terms' sums.
    pub reward: Reward,
}

/// `± se`, or `(n/a)` where a standard error does not exist (a single episode).
pub fn plus_minus(se: f64, episodes: usize) -> String {
    if episodes < 2 {
        "(s.e. n/a: one episode)".into()
    } else {
        format!("± {se:.2} (s.e.)")
    }
}

impl RolloutReport {
    /// Summarises episodes run on `env`.
    pub fn new(env: &dyn Env, policy: String, per_episode: Vec<EpisodeSummary>) -> Self {
        let returns: Vec<f64> = per_episode.iter().map(EpisodeSummary::ret).collect();
        let (return_mean, return_se) = mean_se(&returns);
        let n = per_episode.len().max(1) as f64;
        let mut terms = Reward::default();
        for e in &per_episode {
            terms.accumulate(&e.reward);
        }
        let terms_mean = Reward {
            forward: terms.forward / n,
            control: terms.control / n,
            contact: terms.contact / n,
            healthy: terms.healthy / n,
        };
        RolloutReport {
            env: env.spec().name,
            goal: env.goal(),
            reached: per_episode
                .iter()
                .filter(|e| env.succeeded(e.terminated, &e.reward))
                .count(),
            policy,
            episodes: per_episode.len(),
            return_mean,
            return_se,
            length_mean: per_episode.iter().map(|e| e.steps as f64).sum::<f64>() / n,
            terms_mean,
            per_episode: per_episode
                .iter()
                .map(|e| EpisodeRow {
                    ret: e.ret(),
                    steps: e.steps,
                    terminated: e.terminated,
                    reward: e.reward,
                })
                .collect(),
        }
    }

    /// Prints the means as text.
    pub fn print_summary(&self) -> anyhow::Result<()> {
        outln!(
            "{} x {} episodes: return {:.2} {}, length {:.1}",
            self.policy,
            self.episodes,
            self.return_mean,
            plus_minus(self.return_se, self.episodes),
            self.length_mean
        );
        let t = &self.terms_mean;
        outln!(
            "  per episode: forward {:.2}, control {:.2}, contact {:.2}, healthy {:.2}",
            t.forward,
            t.control,
            t.contact,
            t.healthy
        );
        if let Some(goal) = self.goal {
            outln!("  {goal}: {} of {} episodes", self.reached, self.episodes);
        }
        Ok(())
    }

    /// Prints the means and every episode as text.
    pub fn print(&self) -> anyhow::Result<()> {
        self.print_summary()?;
        for (i, e) in self.per_episode.iter().enumerate() {
            outln!(
                "  episode {i:>3}: return {:>10.2}  length {:>4}{}",
                e.ret,
                e.steps,
                if e.terminated { "  (terminated)" } else { "" }
            );
        }
        Ok(())
    }
}

pub fn run(cmd: EnvCommand) -> anyhow::Result<()> {
    match cmd {
        EnvCommand::Info(args) => {
            let env = args.env.env.make(args.env.model.as_deref())?;
            let info = Info {
                spec: env.spec().clone(),
                mujoco: (args.env.env != EnvName::Lqg).then(|| crate::sim::version().1),
            };
            if args.json {
                return print_json(&info);
            }
            let s = &info.spec;
            outln!("env          {}", s.name);
            outln!("observation  {}", s.obs_dim);
            outln!(
                "action       {} in [{:?}, {:?}]",
                s.act_dim,
                s.act_low,
                s.act_high
            );
            outln!("dt           {} s ({} physics steps)", s.dt, s.frame_skip);
            outln!("episode      {} steps", s.max_steps);
            outln!("model hash   {}", s.model_hash);
            outln!("obs names    {}", s.obs_names.join(", "));
            outln!("act names    {}", s.act_names.join(", "));
            if let Some(v) = &info.mujoco {
                outln!("mujoco       {v}");
            }
            Ok(())
        }
        EnvCommand::Rollout(args) => {
            let mut env = args.env.env.make(args.env.model.as_deref())?;
            let spec = env.spec().clone();
            let policy: Box<dyn Policy> = match args.policy {
                Baseline::Zero => Box::new(ZeroPolicy {
                    obs_dim: spec.obs_dim,
                    act_dim: spec.act_dim,
                }),
                Baseline::Random => Box::new(RandomPolicy::new(
                    spec.obs_dim,
                    spec.act_low.clone(),
                    spec.act_high.clone(),
                    crate::seeds::derive(args.seed, "random-policy", 0),
                )),
            };
            let mut noise = Tcn::new(NoiseConfig::none(), spec.act_dim);
            let bar = progress(args.episodes as u64, "rollout");
            let mut episodes = Vec::new();
            for i in 0..args.episodes {
                let seeds = episode_seeds(args.seed, i as u64);
                let summary = run_episode(
                    env.as_mut(),
                    policy.as_ref(),
                    &mut noise,
                    seeds,
                    false,
                    &mut |_| Ok(()),
                )?;
                bar.set_message(format!("return {:.1}", summary.ret()));
                bar.inc(1);
                episodes.push(summary);
            }
            bar.finish_and_clear();
            let name = match args.policy {
                Baseline::Zero => "zero",
                Baseline::Random => "random",
            };
            let report = RolloutReport::new(env.as_ref(), name.into(), episodes);
            if args.json {
                print_json(&report)
            } else {
                report.print()?;
                Ok(())
            }
        }
    }
}
