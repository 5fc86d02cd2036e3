//! `causil eval`: returns with and without noise, and the action error on test files.

use std::path::PathBuf;

use clap::{Args, ValueEnum};
use serde::Serialize;

use super::env_cmd::RolloutReport;
use super::output::{outln, print_json};
use super::NoiseArgs;
use crate::data::eval::{action_error, evaluate, EvalConfig};
use crate::data::Recording;
use crate::env::noise::NoiseConfig;

/// Which noise the evaluation episodes run under.
#[derive(Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum NoiseMode {
    /// The policy acts alone.
    None,
    /// Under the TCN process (--sigma, --noise-horizon, --noise-dims; default: the noise of
    /// the policy's training data).
    Tcn,
    /// Both, reported side by side.
    Both,
}

/// Evaluates a policy headlessly: returns (mean, standard error, lengths, reward terms)
/// and the action error against the expert on recorded test states.
#[derive(Args)]
pub struct EvalArgs {
    /// The policy file.
    #[arg(long)]
    policy: PathBuf,
    /// A user MJCF file for the same robot instead of the shipped model.
    #[arg(long)]
    model: Option<PathBuf>,
    /// Number of episodes per noise setting (at most 1000000).
    #[arg(long, default_value_t = 100, value_parser = super::count(1, crate::data::eval::MAX_EPISODES as u64))]
    episodes: usize,
    /// Noise during the episodes.
    #[arg(long, value_enum, default_value = "both")]
    noise: NoiseMode,
    #[command(flatten)]
    tcn: NoiseArgs,
    /// Recordings whose states measure the action error against the expert's clean actions.
    /// Record them with a --seed of their own: one that shares episodes with the policy's
    /// training data (the same seed) is warned about, or with --strict-test refused.
    #[arg(long)]
    test: Vec<PathBuf>,
    /// Refuse a --test recording that shares episodes with the policy's training data.
    #[arg(long)]
    strict_test: bool,
    /// Seed of the evaluation episodes.
    #[arg(long, default_value_t = 12345)]
    seed: u64,
    /// Also record the episodes evaluated (as `record` records an expert's, with the
    /// `/scene` topic) to this MCAP file, to watch them in Foxglove beside another's: those
    /// without noise with `--noise none`, those under TCN otherwise.
    #[arg(long)]
    record_to: Option<PathBuf>,
    /// Overwrite the --record-to file if it exists.
    #[arg(long)]
    force: bool,
    /// Print JSON instead of text.
    #[arg(long)]
    json: bool,
}

#[derive(Serialize)]
struct ActionError {
    file: String,
    steps: usize,
    /// How many of its episodes the policy was trained or validated on (absent where the
    /// policy file does not say which episodes it was trained on).
    #[serde(skip_serializing_if = "Option::is_none")]
    shared_with_training: Option<usize>,
    /// Of the raw outputs.
    mse: f64,
    /// Of the outputs clamped to the action box.
    mse_clamped: f64,
}

#[derive(Serialize)]
struct EvalReport {
    /// The policy file.
    policy: String,
    algo: String,
    env: crate::env::EnvName,
    noiseless: Option<RolloutReport>,
    tcn: Option<TcnReport>,
    action_error: Vec<ActionError>,
}

/// The episodes under TCN and the noise they ran under.
#[derive(Serialize)]
struct TcnReport {
    noise: NoiseConfig,
    /// Where the parameters the flags do not give came from: "policy" (the noise of its
    /// training data) or "defaults" (a policy file that does not say).
    noise_from: &'static str,
    /// The noise flags given, each used over the policy's or the default value.
    flags: Vec<&'static str>,
    results: RolloutReport,
}

pub fn run(args: EvalArgs) -> anyhow::Result<()> {
    let (policy, meta, policy_hash) = crate::policy::file::load_hashed(&args.policy)?;
    let env = meta.env.make(args.model.as_deref())?;
    crate::policy::file::check_env(&meta, env.spec())?;
    if let Some(path) = &args.record_to {
        let mut inputs = vec![args.policy.as_path()];
        inputs.extend(args.model.as_deref());
        inputs.extend(args.test.iter().map(PathBuf::as_path));
        crate::files::check_not_input(path, &inputs)?;
        crate::files::check_output(path, args.force)?;
    }
    // The test recordings are read before any episode runs.
    let tests = args
        .test
        .iter()
        .map(|file| {
            let recording = Recording::open(file)?;
            recording.check_env(env.spec())?;
            // Episodes the policy was trained on, where its file says which.
            let shared = meta
                .data_episodes
                .map(|trained| (recording.shared_with(&trained), trained.seed));
            if let Some((n, seed)) = shared.filter(|&(n, _)| n > 0) {
                let problem = format!(
                    "{}: {n} of its {} episodes are episodes the policy was trained or \
                     validated on (recorded with seed {seed}, as its training data): record \
                     the test set with another --seed",
                    file.display(),
                    recording.episodes.len(),
                );
                if args.strict_test {
                    anyhow::bail!("{problem}");
                }
                eprintln!("warning: {problem}");
            }
            Ok((file, recording, shared.map(|(n, _)| n)))
        })
        .collect::<anyhow::Result<Vec<_>>>()?;
    // Each noise flag given over the noise of the policy's own training data (if its file
    // says; the defaults otherwise).
    let (tcn, flags, noise_from) = match meta.noise {
        Some(noise) => {
            let (tcn, flags) = args.tcn.over(noise)?;
            (tcn, flags, "policy")
        }
        None => {
            let (tcn, flags) = args.tcn.over(NoiseArgs::defaults(meta.env))?;
            (tcn, flags, "defaults")
        }
    };
    let name = args.policy.display().to_string();
    let run = |noise: NoiseConfig| -> anyhow::Result<RolloutReport> {
        let config = EvalConfig {
            episodes: args.episodes,
            noise,
            seed: args.seed,
        };
        let episodes = evaluate(env.as_ref(), &policy, &config)?;
        Ok(RolloutReport::new(env.as_ref(), name.clone(), episodes))
    };
    let noiseless = match args.noise {
        NoiseMode::None | NoiseMode::Both => Some(run(NoiseConfig::none())?),
        NoiseMode::Tcn => None,
    };
    let under_tcn = match args.noise {
        NoiseMode::Tcn | NoiseMode::Both => {
            if noise_from == "policy" && flags.is_empty() && !args.json {
                eprintln!(
                    "tcn: the noise of the policy's training data (sigma {}, horizon {}, {}); \
                     --sigma, --noise-horizon, --noise-dims and --noise-weights override it",
                    tcn.sigma, tcn.horizon, tcn.dims
                );
            }
            Some(TcnReport {
                noise: tcn,
                noise_from,
                flags,
                results: run(tcn)?,
            })
        }
        NoiseMode::None => None,
    };
    if let Some(path) = &args.record_to {
        let evaluated = match args.noise {
            NoiseMode::None => NoiseConfig::none(),
            NoiseMode::Tcn | NoiseMode::Both => tcn,
        };
        record_policy(
            path,
            args.force,
            env.as_ref(),
            &policy,
            &policy_hash,
            evaluated,
            &args,
        )?;
    }
    let mut errors = Vec::new();
    for (file, recording, shared) in &tests {
        let error = action_error(&policy, recording, env.spec())?;
        errors.push(ActionError {
            file: file.display().to_string(),
            steps: recording.steps(),
            shared_with_training: *shared,
            mse: error.raw,
            mse_clamped: error.clamped,
        });
    }
    let report = EvalReport {
        policy: name.clone(),
        algo: meta.algo.clone(),
        env: meta.env,
        noiseless,
        tcn: under_tcn,
        action_error: errors,
    };
    if args.json {
        return print_json(&report);
    }
    outln!("{} ({}, {})", report.policy, report.algo, meta.env);
    if let Some(r) = &report.noiseless {
        outln!("  noiseless:");
        r.print_summary()?;
    }
    if let Some(t) = &report.tcn {
        if t.flags.is_empty() {
            outln!("  under tcn: {} (from the {})", t.noise, t.noise_from);
        } else {
            outln!(
                "  under tcn: {} ({} from the flags, the rest from the {})",
                t.noise,
                t.flags.join(", "),
                t.noise_from
            );
        }
        t.results.print_summary()?;
    }
    for e in &report.action_error {
        outln!(
            "  action error {:.5} ({:.5} clamped) on {} ({} steps)",
            e.mse,
            e.mse_clamped,
            e.file,
            e.steps
        );
    }
    Ok(())
}

/// Records `args.episodes` episodes of the policy (the file `args.policy`, whose hash is
/// `policy_hash`) under `noise` into `path`, with the scene topic.
fn record_policy(
    path: &std::path::Path,
    force: bool,
    env: &dyn crate::env::Env,
    policy: &crate::policy::network::NetPolicy,
    policy_hash: &str,
    noise: NoiseConfig,
    args: &EvalArgs,
) -> anyhow::Result<()> {
    let name = args.policy.display().to_string();
    let info = crate::data::RecordingInfo {
        scene: true,
        ..crate::data::RecordingInfo::new(
            env.spec(),
            noise,
            name,
            policy_hash.to_string(),
            args.seed,
        )
    };
    let mut recorder = crate::data::Recorder::create(path, info, force)?;
    let config = crate::data::record::RecordConfig {
        episodes: args.episodes,
        noise,
        seed: args.seed,
    };
    let mut env = env.fork()?;
    crate::data::record::record(
        env.as_mut(),
        policy,
        &config,
        &mut recorder,
        &[super::interrupt_flag()],
        &|_, _| {},
    )?;
    recorder.finish()?;
    Ok(())
}
