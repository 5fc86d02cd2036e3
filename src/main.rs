//! The `causil` command line: parsing and dispatch live in `causil::cli`.

fn main() -> std::process::ExitCode {
    causil::cli::main()
}
