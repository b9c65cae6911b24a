//! The `eha-sweep` binary: parse the flags, run, print the error chain and
//! map it to an exit status (0 success, 2 bad input, 1 anything else).

use clap::Parser;
use std::process::ExitCode;

fn main() -> ExitCode {
    let cli = match eha_sweep::cli::Cli::try_parse() {
        Ok(c) => c,
        Err(e) => {
            let code = if e.use_stderr() { 2 } else { 0 };
            let _ = e.print();
            return ExitCode::from(code);
        }
    };
    match eha_sweep::cli::run(cli) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::from(eha_sweep::cli::exit_status(&e))
        }
    }
}
