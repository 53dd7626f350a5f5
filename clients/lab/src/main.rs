//! `npid`: offline tools around the controller. Each subcommand lives in its own module with an
//! `Args` struct and a `run` function; adding one is a variant here and a module.

use lab::{calibrate, demo, import, replay, sim, twin_check};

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
    /// The twin against the hardware: the 24 Stage-A trials and the 300 s headline and baseline.
    TwinCheck(twin_check::Args),
    /// Calibrate the wrist plant in closed loop (even Stage-A trials and the two log windows).
    Calibrate(calibrate::Args),
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    let result = match cli.command {
        Command::Replay(a) => replay::run(a).map(Ok),
        Command::Import(a) => import::run(a).map(Ok),
        Command::Sim(a) => sim::run(a).map(Ok),
        Command::Demo(a) => demo::run(a).map(Ok),
        // These two say "ran, but a target was missed / nothing written" with exit 1.
        Command::TwinCheck(a) => twin_check::run(a).map(|ok| ok.then_some(()).ok_or(1)),
        Command::Calibrate(a) => calibrate::run(a).map(|ok| ok.then_some(()).ok_or(1)),
    };
    match result {
        Ok(Ok(())) => ExitCode::SUCCESS,
        Ok(Err(code)) => ExitCode::from(code),
        Err(e) => {
            eprintln!("npid: error: {e}");
            ExitCode::from(2)
        }
    }
}
