//! The command line: clap parses, each command builds its validated config before any
//! work, and `main` prints the error chain and returns an exit code.

mod bench_cmd;
mod demo_cmd;
mod detect_cmd;
mod env_cmd;
mod eval_cmd;
mod expert_cmd;
mod kappa_cmd;
mod output;
mod record_cmd;
mod sweep_cmd;
mod train_cmd;

use std::process::ExitCode;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::OnceLock;

use clap::{Args, Parser, Subcommand};

use crate::env::noise::{NoiseConfig, NoiseDims};
use crate::env::EnvName;

/// Causal imitation learning under temporally correlated noise, with MuJoCo in the loop.
///
/// Experts recorded under temporally correlated noise leave spurious state-action
/// correlations in their demonstrations, and behavioural cloning learns the noise.
/// causil records such demonstrations, learns from them with instrumental-variable
/// regression (DoubIL, ResiduIL) or plain BC, and evaluates the result headlessly.
#[derive(Parser)]
#[command(name = "causil", version, about, long_about)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Inspect the environments and run simple baseline policies.
    #[command(subcommand)]
    Env(env_cmd::EnvCommand),
    /// Record confounded expert demonstrations to an MCAP file.
    Record(record_cmd::RecordArgs),
    /// Summarise a recording.
    Inspect(record_cmd::InspectArgs),
    /// Train BC, DoubIL, ResiduIL, 2SLS or the oracle on a recording.
    Train(Box<train_cmd::TrainArgs>),
    /// Evaluate a policy: returns with and without noise, action error on test files.
    Eval(eval_cmd::EvalArgs),
    /// Test a recording for temporally correlated noise, and say where it acts.
    Detect(Box<detect_cmd::DetectArgs>),
    /// The whole method on shipped defaults: record, train every learner, evaluate.
    Demo(demo_cmd::DemoArgs),
    /// LQG ill-posedness bound kappa against the confounding horizon H (paper Fig. 7).
    Kappa(kappa_cmd::KappaArgs),
    /// Train the robots' experts (soft actor-critic) and measure SAC's throughput.
    #[command(subcommand)]
    Expert(expert_cmd::ExpertCommand),
    /// The paper's experiment grid: BC vs DoubIL vs ResiduIL over data sizes, seeds and
    /// noise scales; resumable, shardable (`sweep merge` joins shards).
    Sweep(Box<sweep_cmd::SweepArgs>),
    /// Figures and a summary table from a sweep's results file, or training curves from
    /// a training log (--log).
    Plot(sweep_cmd::PlotArgs),
    /// Throughput benchmarks, each against a baseline measured in the same run.
    #[command(subcommand)]
    Bench(bench_cmd::BenchCommand),
}

/// The learners' settings, shared by the commands that train.
#[derive(Args)]
pub struct LearnerArgs {
    #[command(flatten)]
    fit: crate::learn::FitConfig,
    #[command(flatten)]
    doubil: crate::learn::doubil::DoubilConfig,
    #[command(flatten)]
    deepiv: crate::learn::deepiv::DeepivConfig,
    #[command(flatten)]
    residuil: crate::learn::residuil::ResiduilConfig,
    #[command(flatten)]
    dfiv: crate::learn::dfiv::DfivConfig,
    #[command(flatten)]
    dmliv: crate::learn::dmliv::DmlivConfig,
    #[command(flatten)]
    tsls: crate::learn::tsls::TslsConfig,
    /// Older (state, action) pairs in the instrument after the state H steps back, for
    /// deepiv, dmliv, residuil, dfiv and 2sls: z = (s_{t-H}, s_{t-H-1}, a_{t-H-1}, ..., s_{t-H-N},
    /// a_{t-H-N}), every action in it older than the noise's reach (0: the state alone).
    /// Every learner's rows then start at step H + N, so that a sweep compares them on the
    /// same rows
    #[arg(long = "instrument-history", default_value_t = 0, value_parser = count(0, 64))]
    history: usize,
}

impl LearnerArgs {
    /// The training config of `algo` with these settings.
    pub fn config(
        self,
        algo: crate::learn::Algo,
        horizon: Option<usize>,
        model: Option<std::path::PathBuf>,
    ) -> crate::learn::train::TrainConfig {
        crate::learn::train::TrainConfig {
            algo,
            horizon,
            history: self.history,
            fit: self.fit,
            doubil: self.doubil,
            deepiv: self.deepiv,
            residuil: self.residuil,
            dfiv: self.dfiv,
            dmliv: self.dmliv,
            tsls: self.tsls,
            model,
        }
    }
}

/// Parses a count that must be at least 1 (episodes: a mean over none is no number).
pub fn at_least_one() -> clap::builder::RangedU64ValueParser<usize> {
    clap::builder::RangedU64ValueParser::<usize>::new().range(1..)
}

/// Parses a count in `low..=high`: the one parser of every bounded count flag, so that a
/// value whose work or memory cannot fit is refused before anything runs.
pub fn count(low: u64, high: u64) -> clap::builder::RangedU64ValueParser<usize> {
    clap::builder::RangedU64ValueParser::<usize>::new().range(low..=high)
}

/// Parses a number that must lie in `[low, high]`, or in `(low, high)` when `open`: the
/// one check behind [`probability`], [`fraction`] and [`cosine`]. NaN is in no range.
fn number_in(text: &str, low: f64, high: f64, open: bool) -> std::result::Result<f64, String> {
    let v: f64 = text
        .trim()
        .parse()
        .map_err(|e| format!("{text:?} is not a number: {e}"))?;
    let inside = if open {
        low < v && v < high
    } else {
        low <= v && v <= high
    };
    if inside {
        Ok(v)
    } else if open {
        Err(format!(
            "must be strictly between {low} and {high}, got {text}"
        ))
    } else {
        Err(format!("must be in [{low}, {high}], got {text}"))
    }
}

/// Parses a probability strictly between 0 and 1 (a significance level: 0 never rejects,
/// 1 always does).
pub fn probability(text: &str) -> std::result::Result<f64, String> {
    number_in(text, 0.0, 1.0, true)
}

/// Parses a fraction strictly between 0 and 1 (a share of the episodes, which leaves both
/// parts some).
pub fn fraction(text: &str) -> std::result::Result<f64, String> {
    number_in(text, 0.0, 1.0, true)
}

/// Parses a cosine similarity, in [-1, 1].
pub fn cosine(text: &str) -> std::result::Result<f64, String> {
    number_in(text, -1.0, 1.0, false)
}

/// The confounding noise of a recording or an evaluation. Each flag left out takes its
/// value from a base: the defaults below for `record`, the policy's training noise for
/// `eval`.
#[derive(Args)]
pub struct NoiseArgs {
    /// Standard deviation of each noise draw (default: 3 for half-cheetah, 2 for ant, 0.5
    /// for lander, 1 for lqg, as in the paper).
    #[arg(long)]
    pub(crate) sigma: Option<f64>,
    #[command(flatten)]
    pub(crate) shape: NoiseShapeArgs,
    /// `--noise-horizon`'s old spelling (in `sweep`, `--horizon` was the lag's).
    #[arg(long = "horizon", hide = true, conflicts_with = "horizon_shape")]
    old_horizon: Option<usize>,
}

/// The noise's shape, apart from its scale: the flags every command that makes noise takes
/// (`sweep` with its list of sigmas, the others with [`NoiseArgs`]).
#[derive(Args)]
pub struct NoiseShapeArgs {
    /// How many past draws each step's noise carries (H): a_t = pi(s_t) + u_t + ... + u_{t-H}
    /// [default: 1].
    #[arg(
        id = "horizon_shape",
        long = "noise-horizon",
        value_name = "NOISE_HORIZON"
    )]
    horizon: Option<usize>,
    /// One draw per step shared by every action dimension, or one per dimension [default:
    /// shared].
    #[arg(long, value_enum)]
    noise_dims: Option<NoiseDims>,
    /// Weights W0,W1 of the newest draw and of each older one: a_t = pi(s_t) + W0 u_t +
    /// W1 (u_{t-1} + ... + u_{t-H}) (the paper's reference code, lander: 0.1,8) [default:
    /// 1,1].
    #[arg(long, value_parser = parse_weights, allow_hyphen_values = true)]
    noise_weights: Option<[f64; 2]>,
}

impl NoiseShapeArgs {
    /// `base` with each parameter given by a flag replaced (not checked); the names of
    /// the flags given are pushed to `given`.
    pub fn over(&self, base: NoiseConfig, given: &mut Vec<&'static str>) -> NoiseConfig {
        let mut config = base;
        given_over(&mut config.horizon, self.horizon, "--noise-horizon", given);
        given_over(&mut config.dims, self.noise_dims, "--noise-dims", given);
        given_over(
            &mut config.weights, self.noise_weights, "--noise-weights", given,
        );
        config
    }
}

/// Replaces `field` by the flag's `value` where the flag was given, and pushes its `flag`
/// name to `given`.
fn given_over<T>(
    field: &mut T,
    value: Option<T>,
    flag: &'static str,
    given: &mut Vec<&'static str>,
) {
    if let Some(value) = value {
        *field = value;
        given.push(flag);
    }
}

/// Parses noise weights `W0,W1` (finite, >= 0).
pub fn parse_weights(text: &str) -> std::result::Result<[f64; 2], String> {
    let numbers = text
        .split(',')
        .map(|w| w.trim().parse::<f64>().map_err(|e| format!("{w:?}: {e}")))
        .collect::<std::result::Result<Vec<_>, _>>()?;
    let [w0, w1] = numbers[..] else {
        return Err(format!("want two weights as W0,W1, got {text:?}"));
    };
    crate::env::noise::check_weights(&[w0, w1])?;
    Ok([w0, w1])
}

impl NoiseArgs {
    /// The noise for `env` when no flag is given: the env's sigma, horizon 1, shared
    /// draws, unit weights.
    pub fn defaults(env: EnvName) -> NoiseConfig {
        NoiseConfig::new(env.default_sigma(), 1, NoiseDims::Shared)
    }

    /// The noise for `env`: the flags given, the defaults for the rest.
    pub fn config(&self, env: EnvName) -> crate::Result<NoiseConfig> {
        Ok(self.over(NoiseArgs::defaults(env))?.0)
    }

    /// `base` with each parameter given by a flag replaced, checked; and the names of the
    /// flags that were given (empty: `base` itself).
    pub fn over(&self, base: NoiseConfig) -> crate::Result<(NoiseConfig, Vec<&'static str>)> {
        let mut given = Vec::new();
        let mut config = base;
        given_over(&mut config.sigma, self.sigma, "--sigma", &mut given);
        given_over(
            &mut config.horizon, self.old_horizon, "--noise-horizon", &mut given,
        );
        let config = self.shape.over(config, &mut given);
        config.validate()?;
        Ok((config, given))
    }
}

/// The process's interrupt flag: the first Ctrl-C (SIGINT), SIGTERM (what `timeout`, SLURM
/// and `kill` send) or SIGHUP sets it, and long work stops at a safe point and keeps what
/// it has; a second one ends the process at once with code 130, running nothing more
/// (see [`crate::sim::process::exit_now`]).
pub fn interrupt_flag() -> &'static AtomicBool {
    static FLAG: OnceLock<&'static AtomicBool> = OnceLock::new();
    FLAG.get_or_init(|| {
        let flag: &'static AtomicBool = Box::leak(Box::new(AtomicBool::new(false)));
        let handler = ctrlc::set_handler(move || {
            if flag.swap(true, Ordering::SeqCst) {
                crate::sim::process::exit_now(130);
            }
            eprintln!("\ninterrupted: finishing the current step (Ctrl-C again to quit now)");
        });
        if let Err(e) = handler {
            eprintln!("warning: cannot catch Ctrl-C: {e}");
        }
        flag
    })
}

/// Flags renamed during 0.1 (command, old, new): the old spellings still parse, as hidden
/// aliases, until 0.2.
const RENAMED: [(&str, &str, &str); 8] = [
    ("record", "--horizon", "--noise-horizon"),
    ("eval", "--horizon", "--noise-horizon"),
    ("train", "--horizon", "--lag"),
    ("detect", "--horizon", "--lag"),
    ("sweep", "--horizon", "--lag"),
    ("kappa", "--horizon", "--horizons"),
    ("plot", "--out", "--output"),
    ("demo", "--out-dir", "--output"),
];

/// Warns on stderr about each old spelling of a renamed flag in `args`.
fn warn_old_spellings(args: &[String]) {
    let Some(command) = args.iter().skip(1).find(|a| !a.starts_with('-')) else {
        return;
    };
    for (cmd, old, new) in RENAMED {
        let used = args
            .iter()
            .any(|a| a == old || a.starts_with(&format!("{old}=")));
        if cmd == command && used {
            eprintln!(
                "warning: `causil {cmd} {old}` is now `{new}`; the old spelling goes in the next release"
            );
        }
    }
}

/// Prints clap's help, version or usage error, as `Cli::parse` would, but with an exit
/// code 1 when the help cannot be written (`causil --help > /dev/full`); a closed pipe
/// is quiet.
fn usage(e: &clap::Error) -> ExitCode {
    use std::io::Write;
    let printed = e.print().and_then(|()| std::io::stdout().flush());
    match printed {
        Err(io) if io.kind() != std::io::ErrorKind::BrokenPipe => {
            eprintln!("error: standard output: {io}");
            ExitCode::from(1)
        }
        _ => ExitCode::from(e.exit_code().clamp(0, 255) as u8),
    }
}

/// Parses the command line, runs the command, and maps errors to exit code 1 (2 for a
/// usage error, as clap does; 130 after Ctrl-C).
pub fn main() -> ExitCode {
    warn_old_spellings(&std::env::args().collect::<Vec<_>>());
    let cli = match Cli::try_parse() {
        Ok(cli) => cli,
        Err(e) => return usage(&e),
    };
    let result = match cli.command {
        Command::Env(cmd) => env_cmd::run(cmd),
        Command::Record(args) => record_cmd::run_record(args),
        Command::Inspect(args) => record_cmd::run_inspect(args),
        Command::Train(args) => train_cmd::run(*args),
        Command::Eval(args) => eval_cmd::run(args),
        Command::Kappa(args) => kappa_cmd::run(args),
        Command::Demo(args) => demo_cmd::run_demo(args),
        Command::Detect(args) => detect_cmd::run(*args),
        Command::Bench(cmd) => bench_cmd::bench(cmd),
        Command::Expert(cmd) => expert_cmd::run(cmd),
        Command::Sweep(args) => sweep_cmd::run_sweep(*args),
        Command::Plot(args) => sweep_cmd::run_plot(args),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(err) => {
            let stdout = err
                .chain()
                .find_map(|e| e.downcast_ref::<output::StdoutError>());
            if stdout.is_some_and(|e| e.0.kind() == std::io::ErrorKind::BrokenPipe) {
                // The reader has gone (`causil ... | head`): nothing more to say to anyone.
                return ExitCode::SUCCESS;
            }
            let interrupted = err
                .chain()
                .any(|e| matches!(e.downcast_ref(), Some(crate::Error::Interrupted)));
            eprintln!("error: {err}");
            // A cause that the message above already quotes (an I/O error inside "path:
            // error") is not repeated.
            let mut shown = err.to_string();
            for cause in err.chain().skip(1) {
                let text = cause.to_string();
                if !shown.contains(&text) {
                    eprintln!("  caused by: {text}");
                }
                shown = text;
            }
            ExitCode::from(if interrupted { 130 } else { 1 })
        }
    }
}

#[cfg(test)]
mod tests {
    use clap::Parser;

    use super::LearnerArgs;
    use crate::learn::doubil::DoubilConfig;
    use crate::learn::residuil::ResiduilConfig;
    use crate::learn::tsls::TslsConfig;
    use crate::learn::FitConfig;

    #[derive(Parser)]
    struct Probe {
        #[command(flatten)]
        learner: LearnerArgs,
    }

    #[derive(Parser)]
    struct SacProbe {
        #[command(flatten)]
        sac: crate::learn::sac::SacConfig,
    }

    /// Every flag of every command that takes several values takes them both ways,
    /// `--sizes 10 20` and `--sizes 10,20`, except lists of files (a file name may hold a
    /// comma) and fixed-length pairs.
    #[test]
    fn every_list_flag_takes_its_values_spaced_or_comma_separated() {
        use clap::CommandFactory;
        fn walk(command: &clap::Command, path: String, bad: &mut Vec<String>) {
            for arg in command.get_arguments() {
                let many = arg.get_num_args().is_some_and(|n| n.max_values() > 1);
                let listed = arg.get_value_delimiter() == Some(',');
                let files = matches!(
                    arg.get_value_hint(),
                    clap::ValueHint::FilePath | clap::ValueHint::AnyPath
                ) || arg.is_positional();
                if (many || listed) && !files && !(many && listed) {
                    bad.push(format!("{path} --{}", arg.get_id()));
                }
            }
            for sub in command.get_subcommands() {
                walk(sub, format!("{path} {}", sub.get_name()), bad);
            }
        }
        let mut bad = Vec::new();
        walk(&super::Cli::command(), "causil".into(), &mut bad);
        assert!(bad.is_empty(), "list flags of one spelling only: {bad:?}");
        // Both spellings parse to the same list, and a range where a list of horizons is
        // asked for.
        let parsed = |args: &[&str], id: &str| -> Vec<usize> {
            let mut all = vec!["causil", "sweep", "--env", "lqg", "--results", "r.jsonl"];
            all.extend(args);
            let matches = super::Cli::command().try_get_matches_from(all).unwrap();
            let (_, sweep) = matches.subcommand().unwrap();
            sweep.get_many::<usize>(id).unwrap().copied().collect()
        };
        assert_eq!(parsed(&["--sizes", "10", "20"], "sizes"), [10, 20]);
        assert_eq!(parsed(&["--sizes", "10,20"], "sizes"), [10, 20]);
        assert_eq!(parsed(&["--hidden", "8", "4"], "hidden"), [8, 4]);
        assert_eq!(parsed(&["--hidden", "8,4"], "hidden"), [8, 4]);
        let horizons = |items: &[&str]| -> Vec<String> {
            let mut all = vec!["causil", "kappa", "--horizons"];
            all.extend(items);
            let matches = super::Cli::command().try_get_matches_from(all).unwrap();
            let (_, kappa) = matches.subcommand().unwrap();
            kappa
                .get_many::<String>("horizons")
                .unwrap()
                .cloned()
                .collect()
        };
        assert_eq!(horizons(&["1..3", "8"]), horizons(&["1..3,8"]));
    }

    /// `Default` is taken from the clap attributes (what `train` and `sweep` parse): it
    /// must build for every config, and give the settings the docs state.
    #[test]
    fn the_defaults_are_the_documented_settings() {
        use crate::learn::Select;
        let parsed = Probe::parse_from(["probe"]).learner;
        assert_eq!(parsed.fit, FitConfig::default());
        assert_eq!(parsed.doubil, DoubilConfig::default());
        assert_eq!(parsed.residuil, ResiduilConfig::default());
        assert_eq!(parsed.tsls, TslsConfig::default());
        let sac = SacProbe::parse_from(["probe"]).sac;
        assert_eq!(sac, crate::learn::sac::SacConfig::default());
        let fit = FitConfig::default();
        assert_eq!((fit.steps, fit.batch, fit.lr), (50_000, 128, 3e-4));
        assert_eq!(fit.hidden, vec![256, 256]);
        let d = DoubilConfig::default();
        assert_eq!(
            (d.samples, d.pool, d.variance, d.stage2_epochs, d.select),
            (4, Some(32), 0.0, 512, Select::Path)
        );
        let r = ResiduilConfig::default();
        assert_eq!(
            (r.game_lr, r.game_beta2, r.game_epochs, r.select),
            (5e-4, 0.01, 512, Select::Path)
        );
        assert_eq!(TslsConfig::default().tsls_ridge, 1e-3);
    }
}
