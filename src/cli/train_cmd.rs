//! `causil train`: a policy from recorded demonstrations.

use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::PathBuf;

use clap::Args;
use serde::Serialize;

use super::interrupt_flag;
use super::output::{outln, print_json, progress};
use super::LearnerArgs;
use crate::data::Recording;
use crate::files::short_hash;
use crate::learn::train::train;
use crate::learn::{Algo, FitContext, FitReport, Stop};
use crate::logs::{EventFile, Tensorboard};

/// Trains BC, DoubIL, ResiduIL, 2SLS or the oracle (the network fitted to the clean expert
/// actions, a reference) on an MCAP recording and writes a policy file.
#[derive(Args)]
pub struct TrainArgs {
    /// The learner.
    #[arg(long, value_enum, required_unless_present = "config_from")]
    algo: Option<Algo>,
    /// Re-run the training configuration stored in this policy file (algorithm, lag,
    /// every learner setting, model) on --data; the learner flags are then not used, and
    /// --model replaces the stored model (which is used only if it is the recording's).
    #[arg(long, conflicts_with = "algo")]
    config_from: Option<PathBuf>,
    /// The recording (from `causil record`).
    #[arg(long)]
    data: PathBuf,
    /// Output policy file (safetensors with a JSON header).
    #[arg(short, long)]
    output: PathBuf,
    /// Overwrite the output if it exists.
    #[arg(long)]
    force: bool,
    /// Instrument lag H (default: the recording's noise horizon).
    #[arg(long = "lag", alias = "horizon")]
    lag: Option<usize>,
    /// JSON-lines training log (default: <output>.log.jsonl).
    #[arg(long)]
    log: Option<PathBuf>,
    /// Also write the log's rows as TensorBoard scalars (`<stage>/<name>`) to a new event
    /// file in this folder, as they come (`tensorboard --logdir DIR`).
    #[arg(long, value_name = "DIR")]
    tensorboard: Option<PathBuf>,
    /// A user MJCF for DoubIL's resimulation (must match the recording's model hash).
    #[arg(long)]
    model: Option<PathBuf>,
    /// Threads for libtorch (1 is fastest for these network sizes on 2 cores).
    #[arg(long, default_value_t = 1)]
    threads: usize,
    #[command(flatten)]
    learner: LearnerArgs,
    /// Print a JSON report.
    #[arg(long)]
    json: bool,
}

#[derive(Serialize)]
struct Report<'a> {
    output: String,
    algo: Algo,
    stages: &'a [FitReport],
    resim_s: f64,
    fresh_states: usize,
    wall_s: f64,
}

pub fn run(args: TrainArgs) -> anyhow::Result<()> {
    let log_path = args.log.clone().unwrap_or_else(|| {
        let mut p = args.output.clone().into_os_string();
        p.push(".log.jsonl");
        p.into()
    });
    let inputs: Vec<&std::path::Path> = [&args.data]
        .into_iter()
        .chain(&args.config_from)
        .chain(&args.model)
        .map(PathBuf::as_path)
        .collect();
    crate::files::check_not_input(&args.output, &inputs)?;
    for path in [&args.output, &log_path] {
        crate::files::check_output(path, args.force)?;
    }
    if same_file(&log_path, &args.data) || same_file(&log_path, &args.output) {
        anyhow::bail!(
            "the log {} would overwrite the recording or the policy: name another --log",
            log_path.display()
        );
    }
    crate::nn::nets::init_torch(args.threads)?;
    let recording = Recording::open(&args.data)?;
    let config = match (&args.config_from, args.algo) {
        (Some(path), _) => {
            let mut config = stored_config(path)?;
            config.model = match args.model.clone() {
                Some(model) => Some(model),
                None => stored_model(path, config.model.take(), &recording)?,
            };
            config
        }
        (None, Some(algo)) => args.learner.config(algo, args.lag, args.model.clone()),
        (None, None) => unreachable!("clap requires --algo or --config-from"),
    };
    // Created only once the data and settings have passed their checks; removed again if
    // the run fails before writing a line.
    let events = args
        .tensorboard
        .as_deref()
        .map(EventFile::create)
        .transpose()?;
    let mut log = Tensorboard::new(
        BufWriter::new(File::create(&log_path).map_err(|e| crate::Error::io(&log_path, e))?),
        events,
    );
    let result = train_and_save(
        &args.output, args.json, &recording, &config, &mut log, &log_path,
    );
    let flushed = log.flush().map_err(|e| crate::Error::io(&log_path, e));
    let events = log.event_path().map(std::path::Path::to_path_buf);
    drop(log);
    if result.is_err() && std::fs::metadata(&log_path).is_ok_and(|m| m.len() == 0) {
        // Nor an event file without a row.
        for path in std::iter::once(log_path.clone()).chain(events) {
            let _ = std::fs::remove_file(path);
        }
    }
    result?;
    flushed?;
    Ok(())
}

/// The training configuration a policy file stores.
fn stored_config(path: &std::path::Path) -> anyhow::Result<crate::learn::train::TrainConfig> {
    let (_, meta) = crate::policy::file::load(path)?;
    serde_json::from_value(meta.config).map_err(|e| {
        anyhow::anyhow!(
            "{}: holds no training configuration causil can re-run ({} policy: {e})",
            path.display(),
            meta.algo
        )
    })
}

/// The largest model file a stored path may name (the shipped models are a few KiB).
const MAX_MODEL_BYTES: u64 = 64 << 20;

/// The model path `stored` in the policy file `policy`, once checked against the
/// recording: never read for an env without model files (lqg); used only if it is a
/// regular file whose hash is the recording's model hash; dropped if it is not, when the
/// recording was made on the shipped model (which the run then uses); an error otherwise.
fn stored_model(
    policy: &std::path::Path,
    stored: Option<PathBuf>,
    recording: &Recording,
) -> anyhow::Result<Option<PathBuf>> {
    let Some(model) = stored else {
        return Ok(None);
    };
    if recording.info.env == crate::env::EnvName::Lqg {
        return Ok(None);
    }
    let fits = crate::files::read_input(&model, MAX_MODEL_BYTES, "a model file")
        .is_ok_and(|bytes| short_hash(&bytes) == recording.info.model_hash);
    if fits {
        return Ok(Some(model));
    }
    let shipped = recording.info.env.make(None)?.spec().model_hash.clone();
    if shipped == recording.info.model_hash {
        return Ok(None);
    }
    anyhow::bail!(
        "{}: its stored model {} is not the model {} was recorded on (hash {}): pass --model",
        policy.display(),
        model.display(),
        recording.path.display(),
        recording.info.model_hash
    )
}

/// Whether `a` and `b` name one existing file.
fn same_file(a: &std::path::Path, b: &std::path::Path) -> bool {
    match (a.canonicalize(), b.canonicalize()) {
        (Ok(a), Ok(b)) => a == b,
        _ => a == b,
    }
}

fn train_and_save(
    output: &std::path::Path,
    json: bool,
    recording: &Recording,
    config: &crate::learn::train::TrainConfig,
    log: &mut dyn Write,
    log_path: &std::path::Path,
) -> anyhow::Result<()> {
    let bar = progress(config.fit.steps as u64, config.algo.as_str());
    let mut ctx = FitContext {
        log: Some(log),
        progress: &|stage, step, total, val| {
            bar.set_prefix(stage.to_string());
            bar.set_length(total as u64);
            bar.set_position(step as u64);
            bar.set_message(val.to_string());
        },
        interrupted: interrupt_flag(),
    };
    let outcome = match train(recording, &recording.hash, config, &mut ctx) {
        Err(crate::Error::Interrupted) => {
            bar.finish_and_clear();
            eprintln!(
                "interrupted before {} had a policy of its own: nothing written",
                config.algo.as_str()
            );
            return Err(crate::Error::Interrupted.into());
        }
        other => other?,
    };
    bar.finish_and_clear();
    let interrupted = outcome.stages.iter().any(|s| s.stop == Stop::Interrupted);
    crate::policy::file::save(output, &outcome.policy, &outcome.meta)?;
    let report = Report {
        output: output.display().to_string(),
        algo: config.algo,
        stages: &outcome.stages,
        resim_s: outcome.resim_s,
        fresh_states: outcome.fresh_states,
        wall_s: outcome.wall_s,
    };
    if json {
        print_json(&report)?;
    } else {
        for s in &outcome.stages {
            outln!(
                "{:<14} {:>6} steps ({}), kept step {} with val {:.5} (bc mse {:.5}), {:.1} s, {:.3} ms a step without validation",
                s.stage, s.steps, s.stop, s.best_step, s.best.objective, s.best.bc_mse, s.wall_s, s.ms_per_step
            );
            if let Some(path) = &s.path {
                let c = &path.candidates;
                outln!(
                    "{:<14} chose {:.0} passes, the fewest within one standard error of the best ({:.0} passes, val {:.5}); tried {}",
                    "",
                    c[path.chosen].epochs,
                    c[path.best].epochs,
                    c[path.best].objective,
                    c.iter()
                        .map(|c| format!("{:.0}: {:.5} ± {:.5}", c.epochs, c.objective, c.se))
                        .collect::<Vec<_>>()
                        .join(", ")
                );
            }
        }
        if outcome.resim_s > 0.0 {
            outln!(
                "resimulation   {} fresh states in {:.1} s ({:.0}/s)",
                outcome.fresh_states,
                outcome.resim_s,
                outcome.fresh_states as f64 / outcome.resim_s
            );
        } else if outcome.fresh_states > 0 {
            outln!(
                "fresh states   {} drawn from the learned model of the states",
                outcome.fresh_states
            );
        }
        outln!("wrote {} (log {})", output.display(), log_path.display());
    }
    if interrupted {
        eprintln!(
            "interrupted: saved the weights so far (the file's metadata says where it stopped)"
        );
        return Err(crate::Error::Interrupted.into());
    }
    Ok(())
}
