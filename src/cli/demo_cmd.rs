//! `causil demo`: the whole method on shipped defaults, one comparison table.

use std::collections::BTreeMap;
use std::path::PathBuf;
use std::sync::Mutex;

use clap::Args;

use super::interrupt_flag;
use super::output::{outln, print_json, progress};
use crate::env::EnvName;
use crate::experiments::demo::{run, Act, DemoConfig, Hooks};
use crate::learn::Validation;

/// The whole method on shipped defaults, in two acts. Each records confounded
/// demonstrations with the shipped expert, trains learners on them (at once, one per
/// core), evaluates them and prints one comparison table (returns under TCN and without
/// noise, action error against the expert raw and clamped, the share of BC's bias removed,
/// wall time). Act 1: 20 half-cheetah demonstrations at the paper's sigma 3, BC, DoubIL,
/// ResiduIL, 2SLS and the oracle (the network fitted to the clean expert actions: the best
/// this policy class does on these states); the confounding is plain, but no policy runs
/// under such noise. Act 2: 50 demonstrations at sigma 0.5, where the expert runs, so BC's
/// bias shows in the returns; one episode of each policy under the noise is written with
/// the robot's scene (`act2/watch-*.mcap`, for Foxglove). `--env` or `--sigma` runs one
/// act with those settings instead; `--algos` picks the learners.
#[derive(Args)]
pub struct DemoArgs {
    /// A reduced run (a few episodes, short fits) that checks the pipeline in seconds.
    #[arg(long)]
    quick: bool,
    /// One act on this robot (or lqg) at its default noise.
    #[arg(long, value_enum)]
    env: Option<EnvName>,
    /// Training demonstrations of every act.
    #[arg(long)]
    episodes: Option<usize>,
    /// One act at this confounding noise scale.
    #[arg(long)]
    sigma: Option<f64>,
    /// Gradient steps of BC, the oracle and DoubIL's stage 1 (at most; early-stopped).
    #[arg(long)]
    steps: Option<usize>,
    /// Evaluation episodes per learner and noise setting.
    #[arg(long)]
    eval_episodes: Option<usize>,
    /// The learners of every act, in the table's order [default: act 1 bc doubil residuil
    /// 2sls oracle, act 2 bc doubil residuil oracle]; the share of BC's bias removed needs
    /// bc and oracle among them.
    #[arg(long, value_enum, num_args = 1.., value_delimiter = ',')]
    algos: Vec<crate::learn::Algo>,
    /// Seed of everything.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Folder for the recordings and policies.
    #[arg(short, long = "output", alias = "out-dir", default_value = "runs/demo")]
    output: PathBuf,
    /// The expert: a shipped expert's name (a file of models/experts/ without `.policy`:
    /// half-cheetah, ant, ant-tcn2, lander) or a policy file [default: the env's shipped
    /// expert; the optimal controller for lqg]
    #[arg(long)]
    expert: Option<PathBuf>,
    /// Print JSON instead of the table.
    #[arg(long)]
    json: bool,
}

pub fn run_demo(args: DemoArgs) -> anyhow::Result<()> {
    crate::nn::nets::init_torch(1)?;
    let standard = DemoConfig::standard(args.output);
    let mut acts = if args.env.is_some() || args.sigma.is_some() {
        let mut act = Act::of(args.env.unwrap_or(EnvName::HalfCheetah));
        if let Some(sigma) = args.sigma {
            act.noise.sigma = sigma;
            act.title = format!("{} at sigma {sigma}", act.env);
        }
        vec![act]
    } else {
        standard.acts
    };
    for act in &mut acts {
        if args.quick {
            *act = act.clone().quick();
        }
        act.episodes = args.episodes.unwrap_or(act.episodes);
        act.steps = args.steps.unwrap_or(act.steps);
        act.eval_episodes = args.eval_episodes.unwrap_or(act.eval_episodes);
        if !args.algos.is_empty() {
            act.algos = args.algos.clone();
        }
    }
    let config = DemoConfig {
        acts,
        seed: args.seed,
        expert: args.expert,
        ..standard
    };
    let bar = progress(0, "demo");
    // The latest progress of each fit under way (an act trains its learners at once), by
    // learner: the bar counts the fit heard from last, its message names the others.
    let running = Mutex::new(BTreeMap::<String, String>::new());
    let fit_progress = |stage: &str, step: usize, total: usize, val: &Validation| {
        let learner = stage.split('-').next().unwrap_or(stage).to_string();
        let mut running = running.lock().unwrap_or_else(|p| p.into_inner());
        running.insert(learner.clone(), format!("{stage} {step}/{total}"));
        let others: Vec<&str> = (running.iter())
            .filter(|(name, _)| **name != learner)
            .map(|(_, line)| line.as_str())
            .collect();
        bar.set_prefix(format!("  {stage}"));
        bar.set_length(total as u64);
        bar.set_message(format!("{val} {}", others.join(" ")));
        bar.set_position(step as u64);
    };
    let status = |stage: &str| {
        if stage == "evaluating" {
            running.lock().unwrap_or_else(|p| p.into_inner()).clear();
            bar.set_message(String::new());
        }
        bar.println(format!("{stage} ..."));
    };
    let hooks = Hooks {
        interrupted: interrupt_flag(),
        status: &status,
        progress: &fit_progress,
    };
    let report = run(&config, hooks)?;
    bar.finish_and_clear();
    if args.json {
        print_json(&report)
    } else {
        outln!("{report}");
        Ok(())
    }
}
