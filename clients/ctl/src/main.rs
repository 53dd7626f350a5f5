//! `npidctl`: command-line control of npidd. See `npidctl --help` and clients/ctl/README.md.
//! Exit codes: 0 ok, 1 refused, 2 usage, 3 daemon not reachable.

use std::process::ExitCode;

use clap::Parser;
use ctl::cli::Cli;

fn main() -> ExitCode {
    // clap prints usage errors and exits 2 (0 for --help and --version).
    let cli = Cli::parse();
    match ctl::commands::run(cli) {
        Ok(()) => ExitCode::SUCCESS,
        Err(f) => {
            eprintln!("npidctl: {}", f.message);
            ExitCode::from(f.exit.code())
        }
    }
}
