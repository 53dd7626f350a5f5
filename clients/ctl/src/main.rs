//! `npidctl`: command-line control of npidd. See `npidctl --help` and clients/ctl/README.md.
//! Exit codes: 0 ok, 1 refused, 2 usage, 3 daemon not reachable.

use std::process::ExitCode;

use clap::Parser;
use ctl::cli::Cli;

fn main() -> ExitCode {
    // clap prints usage errors and exits 2 (0 for --help and --version).
    let cli = Cli::parse();
    // iceoryx2 warns on stderr about its missing config file and about services that do not
    // exist yet; npidctl reports those itself. IOX2_LOG_LEVEL still overrides.
    ipc::iceoryx2::prelude::set_log_level_from_env_or(ipc::iceoryx2::prelude::LogLevel::Fatal);
    match ctl::commands::run(cli) {
        Ok(()) => ExitCode::SUCCESS,
        Err(f) => {
            eprintln!("npidctl: {}", f.message);
            ExitCode::from(f.exit.code())
        }
    }
}
