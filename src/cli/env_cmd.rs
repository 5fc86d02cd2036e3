//! `causil env info|rollout` and `causil bench sim`.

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

#[derive(Subcommand)]
pub enum BenchCommand {
    /// Env steps per second against the bare mj_step loop on the same model.
    Sim(SimBenchArgs),
    /// Recording throughput (2x256 MLP policy, noise, MCAP) against the bare env loop.
    Record(RecordBenchArgs),
    /// Evaluation throughput: episodes batched over the cores against one at a time and
    /// the bare env loop, with a check that both give bit-identical episodes.
    Eval(EvalBenchArgs),
    /// Learner steps per second and resimulation throughput on 50 half-cheetah
    /// demonstrations, against the paper's PyTorch timings and the bare env loop.
    Train(TrainBenchArgs),
}

#[derive(Args)]
pub struct RecordBenchArgs {
    /// Robots to measure.
    #[arg(long, value_enum, num_args = 1.., value_delimiter = ',', default_values_t = [EnvName::HalfCheetah, EnvName::Ant])]
    env: Vec<EnvName>,
    /// Episodes per measurement round.
    #[arg(long, default_value_t = 4, value_parser = super::at_least_one())]
    episodes: usize,
    /// Print JSON instead of text.
    #[arg(long)]
    json: bool,
}

#[derive(Args)]
pub struct EvalBenchArgs {
    /// Robots to measure.
    #[arg(long, value_enum, num_args = 1.., value_delimiter = ',', default_values_t = [EnvName::HalfCheetah, EnvName::Ant])]
    env: Vec<EnvName>,
    /// Episodes per measurement round (at most 64 run in lockstep).
    #[arg(long, default_value_t = 16, value_parser = super::at_least_one())]
    episodes: usize,
    /// Print JSON instead of text.
    #[arg(long)]
    json: bool,
}

#[derive(Args)]
pub struct TrainBenchArgs {
    /// Demonstrations.
    #[arg(long, default_value_t = 50, value_parser = super::at_least_one())]
    episodes: usize,
    /// Gradient steps per learner (long enough to see subnormal slow-downs: 20000).
    #[arg(long, default_value_t = 20_000)]
    steps: usize,
    /// Also run the paper's PyTorch loops (`--peer-script`) on the same data in this run
    /// and compare against them (else against constants measured once).
    #[arg(long)]
    peer: bool,
    /// The peer's interpreter: Debian's python3, whose python3-torch is causil's libtorch.
    #[arg(long, default_value = "/usr/bin/python3")]
    peer_python: PathBuf,
    /// The peer's script [default: the project's bench/peer_train.py, built in].
    #[arg(long)]
    peer_script: Option<PathBuf>,
    /// Print JSON instead of text.
    #[arg(long)]
    json: bool,
}

#[derive(Args)]
pub struct SimBenchArgs {
    /// Robots to measure.
    #[arg(long, value_enum, num_args = 1.., value_delimiter = ',', default_values_t = [EnvName::HalfCheetah, EnvName::Ant, EnvName::Lander])]
    env: Vec<EnvName>,
    /// Env steps per measurement round.
    #[arg(long, default_value_t = 5000)]
    steps: usize,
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

/// Runs `measure` on each env in turn: a `line` each as it comes, or all as one JSON array.
fn per_env<T: serde::Serialize>(
    envs: Vec<EnvName>,
    json: bool,
    measure: impl Fn(EnvName) -> crate::Result<T>,
    line: impl Fn(&T) -> String,
) -> anyhow::Result<()> {
    let mut results = Vec::new();
    for env in envs {
        let r = measure(env)?;
        if !json {
            outln!("{}", line(&r));
        }
        results.push(r);
    }
    if json {
        print_json(&results)?;
    }
    Ok(())
}

pub fn bench(cmd: BenchCommand) -> anyhow::Result<()> {
    match cmd {
        BenchCommand::Sim(args) => per_env(
            args.env,
            args.json,
            |env| crate::analysis::bench::sim(env, args.steps),
            |r| {
                format!(
                    "{:<13} env {:>9.0} steps/s   bare mj_step loop {:>9.0} steps/s ({:>8.0} mj_step/s)   ratio {:.3}",
                    r.env.as_str(),
                    r.env_steps_per_s,
                    r.bare_steps_per_s,
                    r.mj_steps_per_s,
                    r.ratio
                )
            },
        ),
        BenchCommand::Record(args) => per_env(
            args.env,
            args.json,
            |env| crate::analysis::bench::record(env, args.episodes),
            |r| {
                format!(
                    "{:<13} record {:>8.0} steps/s   bare env loop {:>8.0} steps/s   ratio {:.3}   {:.0} kB per 1000 steps",
                    r.env.as_str(),
                    r.record_steps_per_s,
                    r.env_steps_per_s,
                    r.ratio,
                    r.bytes_per_1000_steps / 1e3
                )
            },
        ),
        BenchCommand::Eval(args) => per_env(
            args.env,
            args.json,
            |env| crate::analysis::bench::eval(env, args.episodes),
            |r| {
                format!(
                    "{:<13} eval {:>8.0} steps/s ({} threads)   one at a time {:>8.0}   bare env loop {:>8.0}   speedup {:.2}   ratio to bare {:.2}   episodes identical: {}",
                    r.env.as_str(),
                    r.eval_steps_per_s,
                    r.threads,
                    r.serial_steps_per_s,
                    r.bare_steps_per_s,
                    r.speedup,
                    r.ratio,
                    r.identical
                )
            },
        ),
        BenchCommand::Train(args) => {
            let peer = args.peer.then(|| crate::analysis::bench::Peer {
                python: args.peer_python.clone(),
                script: args.peer_script.clone(),
            });
            let r = crate::analysis::bench::train(args.episodes, args.steps, peer.as_ref())?;
            if args.json {
                return print_json(&r);
            }
            outln!(
                "half-cheetah, {} demonstrations of {}, {} steps per learner",
                r.episodes,
                r.expert,
                r.steps
            );
            outln!(
                "  bc               {:.3} ms/step ({:.2}x the paper's loop)",
                r.bc_ms,
                r.speedup_bc
            );
            outln!("  doubil stage 1   {:.3} ms/step", r.doubil_stage1_ms);
            outln!(
                "  doubil stage 2   {:.3} ms/step ({:.2}x the paper's loop); with --variance 0.5, which it has not: {:.3} ms/step ({:.2}x)",
                r.doubil_stage2_ms, r.speedup_doubil_stage2, r.doubil_stage2_penalty_ms, r.speedup_doubil_stage2_penalty
            );
            outln!(
                "  residuil         {:.3} ms/step ({:.2}x the paper's loop)",
                r.residuil_ms,
                r.speedup_residuil
            );
            match &r.peer {
                Some(p) => outln!(
                    "  the paper's loops, measured in this run (torch {}): bc {:.3}, residuil {:.3}, doubil stage 2 {:.3} ms/step",
                    p.torch, p.bc_ms, p.residuil_ms, p.doubil_stage2_ms
                ),
                None => outln!("  the paper's loops: {} (--peer runs them here)", r.baseline),
            }
            outln!(
                "  resimulation     {:.0} fresh states/s on all cores ({:.1} s); one core {:.0}/s vs bare env loop {:.0}/s: ratio {:.3}",
                r.resim_states_per_s, r.resim_s, r.resim_states_per_s_one_core, r.env_steps_per_s_one_core, r.resim_ratio
            );
            for (stage, s) in &r.stage_s {
                outln!("  wall {stage:<18} {s:.1} s");
            }
            Ok(())
        }
    }
}
