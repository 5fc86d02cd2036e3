//! `causil expert train|bench`: soft actor-critic experts for the robots.

use std::path::PathBuf;

use clap::{Args, Subcommand};
use serde::Serialize;

use super::interrupt_flag;
use super::output::{outln, print_json, progress};
use crate::env::EnvName;
use crate::learn::sac::{self, Finish, SacConfig, Timings};

/// The `expert` subcommands.
#[derive(Subcommand)]
pub enum ExpertCommand {
    /// Trains an expert with soft actor-critic, on the noiseless robot or with TCN noise
    /// in the loop (--noise tcn; resumable).
    Train(Box<TrainArgs>),
    /// SAC throughput: env and gradient steps per second, and where the time goes.
    Bench(BenchArgs),
    /// How experts hold up under the noise: return, forward reward and episode length
    /// under TCN at several noise scales, as a table, JSON lines or figures.
    Profile(ProfileArgs),
}

/// Arguments of `expert profile`.
#[derive(Args)]
pub struct ProfileArgs {
    /// The robot.
    #[arg(long, value_enum)]
    env: EnvName,
    /// Experts, each profiled in turn: shipped experts' names or policy files [default:
    /// every shipped expert of the env].
    #[arg(long, num_args = 1..)]
    expert: Vec<PathBuf>,
    /// Noise scales to run at (0: noiseless).
    #[arg(long, num_args = 1.., value_delimiter = ',', default_value = "0,0.5,1,2,3")]
    sigmas: Vec<f64>,
    /// Episodes per expert and noise scale.
    #[arg(long, default_value_t = 100, value_parser = super::at_least_one())]
    episodes: usize,
    /// Seed of the episodes (the same at every scale and for every expert).
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// How many past draws each step's noise carries (H).
    #[arg(long = "noise-horizon", default_value_t = 1)]
    noise_horizon: usize,
    /// One draw per step shared by every action dimension, or one per dimension.
    #[arg(long, value_enum, default_value = "shared")]
    noise_dims: crate::env::noise::NoiseDims,
    /// Also draw the return, forward and length figures into this folder
    /// (`<env>-experts-{return,forward,length}.png`).
    #[arg(long)]
    plot_dir: Option<PathBuf>,
    /// Print one JSON line per expert and scale instead of the table.
    #[arg(long)]
    json: bool,
}

/// Arguments of `expert train`.
#[derive(Args)]
pub struct TrainArgs {
    /// The robot (half-cheetah, ant or lander).
    #[arg(long, value_enum)]
    env: EnvName,
    /// A user MJCF file for the same robot instead of the shipped model.
    #[arg(long)]
    model: Option<PathBuf>,
    /// Output policy file: the best evaluated deterministic policy, written at the end.
    #[arg(short, long)]
    output: PathBuf,
    /// Overwrite the output if it exists (implied by --resume).
    #[arg(long)]
    force: bool,
    /// Continue the run in --run-dir from its last checkpoint, with its stored settings
    /// (only --steps and --target-return are taken from this command line).
    #[arg(long)]
    resume: bool,
    /// Run directory: checkpoints, log.jsonl, best.policy (default runs/sac-<env>-seed<seed>).
    #[arg(long)]
    run_dir: Option<PathBuf>,
    /// Also write the log's rows as TensorBoard scalars (`<kind>/<name>`) to a new event
    /// file in this folder, as they come (a resumed run starts another file; TensorBoard
    /// drops the first run's rows past the step it resumed from).
    #[arg(long, value_name = "DIR")]
    tensorboard: Option<PathBuf>,
    /// Threads for libtorch (1: run two trainings on two cores instead).
    #[arg(long, default_value_t = 1)]
    threads: usize,
    #[command(flatten)]
    sac: SacConfig,
    /// Noise the environment adds to the expert's actions while it trains: none (the
    /// noiseless robot), or the TCN process (--sigma, --noise-horizon, --noise-dims), so
    /// that the expert learns to keep going under it. Evaluations then run both noiseless
    /// and under this noise, and the best policy is chosen under the noise (by its return
    /// less the control cost of the executed actions, which is mostly the noise's).
    #[arg(long, value_enum, default_value = "none")]
    noise: TrainNoise,
    #[command(flatten)]
    noise_args: super::NoiseArgs,
    /// Print a JSON report.
    #[arg(long)]
    json: bool,
}

/// The noise of `expert train --noise`.
#[derive(Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
enum TrainNoise {
    /// The noiseless robot.
    None,
    /// The TCN process in the loop.
    Tcn,
}

/// Arguments of `expert bench`.
#[derive(Args)]
pub struct BenchArgs {
    /// The robot.
    #[arg(long, value_enum, default_value = "half-cheetah")]
    env: EnvName,
    /// Random warm-up steps before learning (fills the buffer; not timed).
    #[arg(long, default_value_t = 1000)]
    warmup: usize,
    /// Timed env steps, each with one gradient step.
    #[arg(long, default_value_t = 2000)]
    steps: usize,
    /// Calls per acting method in the acting comparison.
    #[arg(long, default_value_t = 2000)]
    act_calls: usize,
    /// Threads for libtorch, ours and the peer's (1: as `expert train` runs by default).
    #[arg(long, default_value_t = 1)]
    threads: usize,
    /// Also run Stable-Baselines3's SAC on Gymnasium's robot (`bench/peer_sac.py`) with
    /// the same settings and steps in this run, and compare against it (else against a
    /// constant measured once).
    #[arg(long)]
    peer: bool,
    /// The peer's interpreter: the environment `scripts/setup.sh` makes (Debian's
    /// python3-torch with SB3 2.4.1, Gymnasium 1.0 and mujoco).
    #[arg(long, default_value = ".venv-peer/bin/python")]
    peer_python: PathBuf,
    /// The peer's script [default: the project's bench/peer_sac.py, built in].
    #[arg(long)]
    peer_script: Option<PathBuf>,
    /// Print JSON instead of text.
    #[arg(long)]
    json: bool,
}

#[derive(Serialize)]
struct TrainReport {
    output: String,
    run_dir: String,
    finish: Finish,
    steps: usize,
    best_eval_return: Option<f64>,
    best_eval_step: Option<usize>,
    wall_s: f64,
    timings: Timings,
}

/// Runs an `expert` subcommand.
pub fn run(cmd: ExpertCommand) -> anyhow::Result<()> {
    match cmd {
        ExpertCommand::Train(args) => train(*args),
        ExpertCommand::Bench(args) => bench(args),
        ExpertCommand::Profile(args) => profile(args),
    }
}

fn check_robot(env: EnvName) -> anyhow::Result<()> {
    if env == EnvName::Lqg {
        anyhow::bail!(
            "SAC experts are for the MuJoCo robots (half-cheetah, ant, lander); the lqg system's expert is its optimal controller"
        );
    }
    Ok(())
}

fn train(args: TrainArgs) -> anyhow::Result<()> {
    check_robot(args.env)?;
    crate::files::check_output(&args.output, args.force || args.resume)?;
    let mut config = args.sac.clone();
    config.noise = match args.noise {
        TrainNoise::None => {
            if args.noise_args.sigma.is_some() {
                anyhow::bail!("--sigma sets the training noise: pass --noise tcn with it");
            }
            crate::env::noise::NoiseConfig::none()
        }
        TrainNoise::Tcn => args.noise_args.config(args.env)?,
    };
    if args.resume && args.noise == TrainNoise::Tcn {
        eprintln!(
            "--resume continues with the run's stored noise; --noise and --sigma are ignored"
        );
    }
    config.validate()?;
    crate::nn::nets::init_torch(args.threads)?;
    let run_dir = args
        .run_dir
        .clone()
        .unwrap_or_else(|| sac::default_run_dir(args.env, args.sac.seed));
    let env = args.env.make(args.model.as_deref())?;
    let bar = progress(args.sac.steps as u64, &format!("sac {}", args.env));
    let outcome = sac::train(
        env,
        config,
        &run_dir,
        args.resume,
        args.tensorboard.as_deref(),
        interrupt_flag(),
        &|p| {
            bar.set_position(p.step as u64);
            let ret = p.recent_return.map_or("-".into(), |r| format!("{r:.0}"));
            let eval = p
                .last_eval
                .map_or("-".into(), |(r, s)| format!("{r:.0} @{}k", s / 1000));
            let alpha = p.alpha.map_or("-".into(), |a| format!("{a:.3}"));
            bar.set_message(format!("return {ret} eval {eval} alpha {alpha}"));
        },
    )?;
    bar.finish_and_clear();
    if outcome.finish == Finish::Interrupted {
        eprintln!(
            "interrupted at step {}: checkpointed in {}; continue with the same command and --resume",
            outcome.steps,
            run_dir.display()
        );
        return Err(crate::Error::Interrupted.into());
    }
    crate::policy::file::save(&args.output, &outcome.policy, &outcome.meta)?;
    let report = TrainReport {
        output: args.output.display().to_string(),
        run_dir: run_dir.display().to_string(),
        finish: outcome.finish,
        steps: outcome.steps,
        best_eval_return: outcome.best_eval.map(|b| b.0),
        best_eval_step: outcome.best_eval.map(|b| b.1),
        wall_s: outcome.wall_s,
        timings: outcome.timings,
    };
    if args.json {
        print_json(&report)?;
    } else {
        let best = outcome.best_eval.map_or("no evaluation".into(), |(r, s)| {
            format!("best evaluation {r:.1} at step {s}")
        });
        outln!(
            "{} after {} steps ({:.0} s): {best}; wrote {} (run {})",
            outcome.finish,
            outcome.steps,
            outcome.wall_s,
            args.output.display(),
            run_dir.display()
        );
    }
    Ok(())
}

fn profile(args: ProfileArgs) -> anyhow::Result<()> {
    check_robot(args.env)?;
    let env = args.env.make(None)?;
    let noise = crate::env::noise::NoiseConfig::new(0.0, args.noise_horizon, args.noise_dims);
    let files: Vec<Option<PathBuf>> = if args.expert.is_empty() {
        crate::policy::experts::SHIPPED
            .iter()
            .filter(|s| s.env == args.env)
            .map(|s| Some(PathBuf::from(s.name)))
            .collect()
    } else {
        args.expert.iter().cloned().map(Some).collect()
    };
    let bar = progress((files.len() * args.sigmas.len()) as u64, "profile");
    let mut rows = Vec::new();
    for file in &files {
        let expert = crate::policy::experts::load(env.spec(), file.as_deref())?;
        for &sigma in &args.sigmas {
            if interrupt_flag().load(std::sync::atomic::Ordering::SeqCst) {
                return Err(crate::Error::Interrupted.into());
            }
            rows.extend(crate::analysis::profile::profile(
                env.as_ref(),
                expert.policy.as_ref(),
                (&expert.description, &expert.hash),
                noise,
                &[sigma],
                args.episodes,
                args.seed,
            )?);
            bar.inc(1);
        }
    }
    bar.finish_and_clear();
    if let Some(dir) = &args.plot_dir {
        std::fs::create_dir_all(dir).map_err(|e| crate::Error::io(dir, e))?;
        for (stem, plot) in crate::analysis::profile::figures(args.env.as_str(), &rows) {
            plot.render(&dir.join(format!("{}-experts-{stem}.png", args.env)))?;
        }
    }
    if args.json {
        for row in &rows {
            outln!("{}", serde_json::to_string(row)?);
        }
        return Ok(());
    }
    outln!(
        "{:<40} {:>5} {:>18} {:>18} {:>14}",
        "expert",
        "sigma",
        "return",
        "forward",
        "length"
    );
    for r in &rows {
        outln!(
            "{:<40} {:>5} {:>10.0} ± {:<5.0} {:>10.0} ± {:<5.0} {:>7.0} ± {:<4.0}",
            r.expert,
            r.sigma,
            r.return_mean,
            r.return_se,
            r.forward_mean,
            r.forward_se,
            r.length_mean,
            r.length_se
        );
    }
    Ok(())
}

fn bench(args: BenchArgs) -> anyhow::Result<()> {
    check_robot(args.env)?;
    crate::nn::nets::init_torch(args.threads)?;
    let bar = progress((args.warmup + args.steps) as u64, "bench sac");
    let peer = args.peer.then(|| crate::analysis::bench::Peer {
        python: args.peer_python.clone(),
        script: args.peer_script.clone(),
    });
    let report = crate::analysis::bench::sac(
        args.env,
        (args.warmup, args.steps, args.act_calls),
        peer.as_ref(),
        interrupt_flag(),
        &|step| bar.set_position(step as u64),
    )?;
    bar.finish_and_clear();
    if args.json {
        return print_json(&report);
    }
    let s = &report.split_ms;
    outln!(
        "{} on {} torch thread(s): {:.1} env+update steps/s ({:.2}x SB3's {:.1}: {}), {:.1} gradient steps/s of update time",
        args.env, report.threads, report.env_steps_per_s, report.ratio_vs_sb3, report.sb3_steps_per_s, report.baseline, report.grad_steps_per_s
    );
    outln!(
        "{:.1} env+update steps per CPU second ({:.2}x the reference): the wall-clock figure is lower when other work shares the cores",
        report.env_steps_per_cpu_s, report.cpu_ratio_vs_sb3
    );
    outln!(
        "per step (ms): env {:.3}  act {:.3}  sample {:.3}  alpha {:.3}  critic {:.3}  actor {:.3}  polyak {:.3}  other {:.3}",
        s.env, s.act, s.sample, s.alpha, s.critic, s.actor, s.polyak, s.other
    );
    let r = &report.update_roofline;
    outln!(
        "update: {:.3} GFLOP of matrix products at {:.1} GFLOP/s, {:.2} of this machine's {:.1} (a {} x {} f32 product); at that rate the step would reach {:.2}x SB3",
        r.step_gflop, r.step_gflops, r.fraction, r.peak_gflops, crate::analysis::bench::PEAK_N, crate::analysis::bench::PEAK_N, report.ceiling_ratio_vs_sb3
    );
    let a = &report.acting_us;
    outln!(
        "acting, one observation (us): torch no-grad forward {:.1}, NetPolicy forward {:.1}, NetPolicy export+forward {:.1}",
        a.torch_no_grad, a.net_policy, a.net_policy_with_export
    );
    Ok(())
}
