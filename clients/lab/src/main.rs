//! `npid`: offline tools around the controller. Each subcommand lives in its own module with an
//! `Args` struct and a `run` function; adding one is a variant here and a module.

use lab::{demo, import, replay, sim};

use clap::{Parser, Subcommand};
use std::process::ExitCode;

#[derive(Parser)]
#[command(
    name = "npid",
    version,
    about = "NPID controller tools: log replay, virtual-time runs, config import"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Teacher-forced replay of a published log; prints per-column max deviations as JSON.
    Replay(replay::Args),
    /// Turn a companion parameter set (best.json or a run command line) into our TOML config.
    Import(import::Args),
    /// Closed loop around the virtual actuator in virtual time; writes samples.csv and summary.json.
    Sim(sim::Args),
    /// The headline experiment end to end: dxl-sim, npidd, supervisor and logger as processes.
    Demo(demo::Args),
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    let result = match cli.command {
        Command::Replay(a) => replay::run(a),
        Command::Import(a) => import::run(a),
        Command::Sim(a) => sim::run(a),
        Command::Demo(a) => demo::run(a),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("npid: error: {e}");
            ExitCode::from(2)
        }
    }
}
