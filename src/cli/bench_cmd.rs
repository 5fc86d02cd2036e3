//! `causil bench sim|record|eval|train`: throughput benchmarks, each against a baseline
//! measured in the same run.

use std::path::PathBuf;

use clap::{Args, Subcommand};

use super::output::{fields_line, outln, print_json};
use crate::env::EnvName;
use crate::learn::Algo;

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
    /// Wall time and peak memory of recording, each learner's fit (a pass over the rows
    /// per stage) and evaluation against the number of demonstrations and the robot, each
    /// a `causil` child process.
    Scale(ScaleBenchArgs),
}

#[derive(Args)]
pub struct ScaleBenchArgs {
    /// Robots to measure.
    #[arg(long, value_enum, num_args = 1.., value_delimiter = ',', default_values_t = [EnvName::HalfCheetah, EnvName::Ant])]
    env: Vec<EnvName>,
    /// Numbers of demonstrations.
    #[arg(long, num_args = 1.., value_delimiter = ',', default_values_t = [10, 100, 1000], value_parser = super::at_least_one())]
    sizes: Vec<usize>,
    /// Learners (the first one's policy is evaluated).
    #[arg(long, value_enum, num_args = 1.., value_delimiter = ',', default_values_t = [Algo::Bc, Algo::Doubil, Algo::Residuil, Algo::Deepiv, Algo::Dfiv, Algo::Dmliv, Algo::Tsls])]
    algos: Vec<Algo>,
    /// Passes over the training rows per stage (the fit's budget).
    #[arg(long, default_value_t = 1, value_parser = super::at_least_one())]
    passes: usize,
    /// Episodes of each evaluation.
    #[arg(long, default_value_t = 100, value_parser = super::at_least_one())]
    eval_episodes: usize,
    /// Where the recordings and policies are written (and left).
    #[arg(long, default_value = "bench-scale")]
    work_dir: PathBuf,
    /// Print JSON instead of text.
    #[arg(long)]
    json: bool,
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
    /// Torch threads, ours and the peer's (1: as `causil train` and `sweep` run by default).
    #[arg(long, default_value_t = 1)]
    threads: usize,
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

/// Runs `measure` on each env in turn: a line of its fields each as it comes, or all as one
/// JSON array.
fn per_env<T: serde::Serialize>(
    envs: Vec<EnvName>,
    json: bool,
    measure: impl Fn(EnvName) -> crate::Result<T>,
) -> anyhow::Result<()> {
    let mut results = Vec::new();
    for env in envs {
        let r = measure(env)?;
        if !json {
            outln!("{}", fields_line(&r)?);
        }
        results.push(r);
    }
    if json {
        print_json(&results)?;
    }
    Ok(())
}

pub fn bench(cmd: BenchCommand) -> anyhow::Result<()> {
    use crate::analysis::bench;
    match cmd {
        BenchCommand::Sim(args) => per_env(args.env, args.json, |env| bench::sim(env, args.steps)),
        BenchCommand::Record(args) => {
            per_env(args.env, args.json, |env| bench::record(env, args.episodes))
        }
        BenchCommand::Eval(args) => {
            per_env(args.env, args.json, |env| bench::eval(env, args.episodes))
        }
        BenchCommand::Scale(args) => {
            let exe = std::env::current_exe()?;
            let config = crate::analysis::bench::ScaleConfig {
                exe: &exe,
                dir: &args.work_dir,
                envs: args.env,
                sizes: args.sizes,
                algos: args.algos,
                passes: args.passes,
                eval_episodes: args.eval_episodes,
            };
            let r =
                crate::analysis::bench::scale(&config, |phase| eprintln!("bench scale: {phase}"))?;
            if args.json {
                return print_json(&r);
            }
            outln!(
                "{} pass(es) over the training rows per stage, {} evaluation episodes",
                r.passes,
                r.eval_episodes
            );
            r.rows.iter().try_for_each(print_scale_row)
        }
        BenchCommand::Train(args) => {
            let peer = args.peer.then(|| crate::analysis::bench::Peer {
                python: args.peer_python.clone(),
                script: args.peer_script.clone(),
            });
            let r = crate::analysis::bench::train(
                args.episodes,
                args.steps,
                args.threads,
                peer.as_ref(),
            )?;
            if args.json {
                return print_json(&r);
            }
            outln!(
                "half-cheetah, {} demonstrations of {}, {} steps per learner, {} torch thread(s)",
                r.episodes,
                r.expert,
                r.steps,
                r.threads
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
            outln!(
                "  deepiv stage 1   {:.3} ms/step ({:.2}x the same model in plain torch)",
                r.deepiv_stage1_ms,
                r.speedup_deepiv_stage1
            );
            outln!(
                "  dfiv             {:.3} ms/step of {} rows ({:.2}x the same step in plain torch)",
                r.dfiv_ms,
                r.dfiv_batch,
                r.speedup_dfiv
            );
            match &r.peer {
                Some(p) => outln!(
                    "  the peer's loops, measured in this run (torch {}): bc {:.3}, residuil {:.3}, doubil stage 2 {:.3}, deepiv stage 1 {:.3}, dfiv {:.3} ms/step",
                    p.torch, p.bc_ms, p.residuil_ms, p.doubil_stage2_ms, p.deepiv_stage1_ms, p.dfiv_ms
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
            for (step, roof) in &r.rooflines {
                outln!(
                    "  {step:<16} {:.4} GFLOP of products per step at {:.1} GFLOP/s: {:.2} of this machine's {:.1} (floor {:.3} ms)",
                    roof.step_gflop, roof.step_gflops, roof.fraction, roof.peak_gflops, roof.floor_ms
                );
            }
            Ok(())
        }
    }
}

/// The text lines of one robot and size of `bench scale`.
fn print_scale_row(row: &crate::analysis::bench::ScaleRow) -> anyhow::Result<()> {
    let cost =
        |c: &crate::analysis::bench::Cost| format!("{:>7.1} s {:>6.0} MB", c.wall_s, c.peak_mb);
    outln!(
        "{} {} demonstrations ({} steps, {:.1} MB): record {}   eval {}",
        row.env.as_str(),
        row.episodes,
        row.steps,
        row.file_mb,
        cost(&row.record),
        cost(&row.eval)
    );
    for fit in &row.fits {
        let stages: Vec<String> = fit
            .stages
            .iter()
            .map(|s| format!("{} {} steps x {:.2} ms", s.stage, s.steps, s.ms_per_step))
            .collect();
        let resim = fit
            .resim_s
            .map_or(String::new(), |s| format!("   resimulation {s:.1} s"));
        outln!(
            "  {:<9} {}{resim}   {}",
            fit.algo.as_str(),
            cost(&fit.cost),
            stages.join(", ")
        );
    }
    Ok(())
}
