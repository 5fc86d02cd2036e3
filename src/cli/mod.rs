//! The command line: clap parses, each command builds its validated config before any
//! work, and `main` prints the error chain and returns an exit code.

mod env_cmd;
mod output;

use std::process::ExitCode;

use clap::{Parser, Subcommand};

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
    /// Throughput benchmarks, each against a baseline measured in the same run.
    #[command(subcommand)]
    Bench(env_cmd::BenchCommand),
}

/// Parses the command line, runs the command, and maps errors to exit code 1 (2 for a
/// usage error, as clap does; 130 after Ctrl-C).
pub fn main() -> ExitCode {
    let cli = Cli::parse();
    let result = match cli.command {
        Command::Env(cmd) => env_cmd::run(cmd),
        Command::Bench(cmd) => env_cmd::bench(cmd),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(err) => {
            let interrupted = err
                .chain()
                .any(|e| matches!(e.downcast_ref(), Some(crate::Error::Interrupted)));
            eprintln!("error: {err}");
            for cause in err.chain().skip(1) {
                eprintln!("  caused by: {cause}");
            }
            ExitCode::from(if interrupted { 130 } else { 1 })
        }
    }
}
