//! The command line.

use std::path::PathBuf;

use clap::{Args, Parser, Subcommand, ValueEnum};
use ipc::{ReferenceShape, ReferenceSpec};

const AFTER_HELP: &str = "\
Exit codes: 0 ok, 1 refused by the daemon (reason and detail on stderr), 2 usage (bad arguments,
unknown parameter key, invalid config), 3 daemon not reachable (no services under the prefix, or
no answer in time).

Parameters use the controller config's names: gamma_link, k_delta, zeta0, zeta_leak, zeta_soft,
tail_kd, tail_err_thresh_deg, tail_err_full_deg, fric_coulomb, fric_vel_scale, alpha, gamma_adapt,
sigma_mod, rbf_width, max_control, torque_to_current, control_output_scale, command_sign,
current_bias_raw, max_current_raw, max_current_slew, predict_horizon_sec, qd_lpf_alpha,
max_abs_e_dot, integral_limit, q_abs_guard_deg.";

#[derive(Debug, Parser)]
#[command(name = "npidctl", version, about = "Control and watch npidd, the Nussbaum-PID servo daemon", after_help = AFTER_HELP)]
pub struct Cli {
    /// The daemon's IPC prefix (npidd --ipc-prefix).
    #[arg(long, global = true, default_value = ipc::Services::DEFAULT_PREFIX, value_name = "NAME")]
    pub ipc_prefix: String,
    /// How long to wait for the daemon's answer to a command, s.
    #[arg(long, global = true, default_value_t = 10.0, value_name = "S")]
    pub timeout: f64,
    #[command(subcommand)]
    pub command: Command,
}

#[derive(Debug, Subcommand)]
pub enum Command {
    /// Run state, run id, trip, the latest sample of each joint, loop timing and liveness.
    Status(StatusArgs),
    /// Start a run (from Idle, Armed or Stopped).
    Start(StartArgs),
    /// Stop the running run: the joints are left torque-off with Goal Current 0.
    Stop,
    /// Enable torque and hold, ready to run.
    Arm,
    /// Leave Armed: torque off.
    Disarm,
    /// Clear a latched guard trip (and its persisted trip file).
    ClearTrip,
    /// Set parameters (KEY=VALUE...): validated as a whole, applied from the next run.
    Set(SetArgs),
    /// A live view of error, current, zeta and loop jitter (q or Ctrl-C quits).
    Watch(WatchArgs),
    /// The runs in the daemon's recent event history, with their ends and trips.
    Runs(RunsArgs),
}

#[derive(Debug, Args)]
pub struct StatusArgs {
    /// Print one JSON object instead of text.
    #[arg(long)]
    pub json: bool,
    /// How long to collect the latest samples, timing and heartbeats, s.
    #[arg(long, default_value_t = 0.6, value_name = "S")]
    pub wait: f64,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum Shape {
    Sine,
    Step,
    Hold,
    External,
}

impl From<Shape> for ReferenceShape {
    fn from(s: Shape) -> Self {
        match s {
            Shape::Sine => ReferenceShape::Sine,
            Shape::Step => ReferenceShape::Step,
            Shape::Hold => ReferenceShape::Hold,
            Shape::External => ReferenceShape::External,
        }
    }
}

#[derive(Debug, Args)]
pub struct StartArgs {
    /// A controller config (TOML): its tunable values are sent as the run's parameters.
    #[arg(long, value_name = "FILE")]
    pub config: Option<PathBuf>,
    /// Reference shape (default: the joint's configured one).
    #[arg(long, value_enum)]
    pub shape: Option<Shape>,
    /// Sine amplitude, deg.
    #[arg(long, value_name = "A", allow_negative_numbers = true, value_parser = finite)]
    pub amplitude_deg: Option<f64>,
    /// Sine frequency, Hz.
    #[arg(long, value_name = "F", value_parser = finite)]
    pub frequency_hz: Option<f64>,
    /// Run duration, s: 0 = as configured, `inf` = until stopped.
    #[arg(long, value_name = "S", value_parser = duration)]
    pub duration: Option<f64>,
    /// Step size, deg.
    #[arg(long, value_name = "D", allow_negative_numbers = true, value_parser = finite)]
    pub step_deg: Option<f64>,
    /// Time of the step after the start, s.
    #[arg(long, value_name = "S", value_parser = finite)]
    pub step_time: Option<f64>,
    /// Centre of the motion, deg.
    #[arg(long, value_name = "DEG", allow_negative_numbers = true, value_parser = finite)]
    pub center_deg: Option<f64>,
    /// Soft-start time, s.
    #[arg(long, value_name = "S", value_parser = finite)]
    pub soft_start: Option<f64>,
    /// A parameter override for this run, by its config name (repeatable; after --config's).
    #[arg(long = "param", value_name = "KEY=VALUE")]
    pub params: Vec<String>,
}

/// A finite number: NaN on the wire means "as configured", so `nan` typed by a user is refused
/// instead of silently meaning the configured value.
fn finite(s: &str) -> Result<f64, String> {
    let v: f64 = s.trim().parse().map_err(|e| format!("`{s}` is not a number: {e}"))?;
    if v.is_finite() {
        Ok(v)
    } else {
        Err(format!("`{s}` is not a finite number"))
    }
}

/// A run duration: finite and >= 0 (0 = as configured), or `inf` (until stopped).
fn duration(s: &str) -> Result<f64, String> {
    let v: f64 = s.trim().parse().map_err(|e| format!("`{s}` is not a number: {e}"))?;
    if v.is_nan() || v < 0.0 {
        Err(format!("`{s}`: a duration is >= 0 s, or inf (until stopped)"))
    } else {
        Ok(v)
    }
}

impl StartArgs {
    /// The reference of the StartRun: unset options stay NaN ("as configured").
    pub fn reference(&self) -> ReferenceSpec {
        let mut r = ReferenceSpec::default();
        if let Some(s) = self.shape {
            r.shape = ReferenceShape::from(s) as u8;
        }
        let set = |dst: &mut f64, v: Option<f64>| {
            if let Some(v) = v {
                *dst = v;
            }
        };
        set(&mut r.amplitude_deg, self.amplitude_deg);
        set(&mut r.frequency_hz, self.frequency_hz);
        set(&mut r.duration_s, self.duration);
        set(&mut r.step_deg, self.step_deg);
        set(&mut r.step_time_s, self.step_time);
        set(&mut r.center_deg, self.center_deg);
        set(&mut r.soft_start_s, self.soft_start);
        r
    }
}

#[derive(Debug, Args)]
pub struct SetArgs {
    /// KEY=VALUE pairs by config name (e.g. k_delta=0.15 max_control=0.05).
    #[arg(required = true, value_name = "KEY=VALUE", allow_hyphen_values = true)]
    pub params: Vec<String>,
}

#[derive(Debug, Args)]
pub struct WatchArgs {
    /// Only this joint (by name).
    #[arg(long, value_name = "J")]
    pub joint: Option<String>,
    /// Refresh interval, s.
    #[arg(long, default_value_t = 0.25, value_name = "S")]
    pub interval: f64,
    /// Stop after this many seconds (default: until q or Ctrl-C).
    #[arg(long = "for", value_name = "S")]
    pub for_s: Option<f64>,
    /// Line output even on a terminal.
    #[arg(long)]
    pub lines: bool,
}

#[derive(Debug, Args)]
pub struct RunsArgs {
    /// Print JSON instead of a table.
    #[arg(long)]
    pub json: bool,
    /// Also list every event received.
    #[arg(long)]
    pub events: bool,
    /// How long to collect the event history, s.
    #[arg(long, default_value_t = 0.5, value_name = "S")]
    pub wait: f64,
}

#[cfg(test)]
mod tests {
    use super::*;
    use clap::CommandFactory;

    fn parse(args: &[&str]) -> Result<Cli, clap::Error> {
        Cli::try_parse_from(std::iter::once("npidctl").chain(args.iter().copied()))
    }

    #[test]
    fn the_command_line_is_consistent() {
        Cli::command().debug_assert();
    }

    #[test]
    fn start_options_map_to_the_reference() {
        let cli = parse(&[
            "--ipc-prefix",
            "p1",
            "start",
            "--duration",
            "5",
            "--amplitude-deg",
            "5",
            "--shape",
            "sine",
            "--param",
            "k_delta=0.2",
        ])
        .unwrap();
        assert_eq!(cli.ipc_prefix, "p1");
        let Command::Start(a) = cli.command else { panic!("not start") };
        let r = a.reference();
        assert_eq!(r.shape, ReferenceShape::Sine as u8);
        assert_eq!((r.duration_s, r.amplitude_deg), (5.0, 5.0));
        assert!(
            r.frequency_hz.is_nan()
                && r.step_deg.is_nan()
                && r.center_deg.is_nan()
                && r.soft_start_s.is_nan()
        );
        assert_eq!(a.params, vec!["k_delta=0.2"]);
    }

    #[test]
    fn a_bare_start_is_the_configured_reference() {
        let Command::Start(a) = parse(&["start"]).unwrap().command else { panic!() };
        let r = a.reference();
        assert_eq!(r.shape, ReferenceShape::Config as u8);
        assert!(r.amplitude_deg.is_nan() && r.duration_s.is_nan());
    }

    #[test]
    fn nan_is_refused_and_durations_take_0_and_inf() {
        // NaN on the wire means "as configured": typed by a user it is an error, not a default.
        for opt in ["--amplitude-deg", "--frequency-hz", "--step-deg", "--soft-start"] {
            let e = parse(&["start", opt, "nan"]).err().unwrap_or_else(|| panic!("{opt} nan"));
            assert!(e.to_string().contains("not a finite number"), "{e}");
        }
        assert!(parse(&["start", "--amplitude-deg", "inf"]).is_err());
        for (text, want) in [("0", 0.0), ("inf", f64::INFINITY), ("2.5", 2.5)] {
            let Command::Start(a) = parse(&["start", "--duration", text]).unwrap().command else {
                panic!()
            };
            assert_eq!(a.reference().duration_s, want);
        }
        for bad in ["nan", "-1"] {
            assert!(parse(&["start", "--duration", bad]).is_err(), "--duration {bad}");
        }
    }

    #[test]
    fn negative_numbers_and_every_shape_parse() {
        let Command::Start(a) =
            parse(&["start", "--shape", "step", "--step-deg", "-3.5", "--step-time", "1"])
                .unwrap()
                .command
        else {
            panic!()
        };
        let r = a.reference();
        assert_eq!((r.shape, r.step_deg, r.step_time_s), (ReferenceShape::Step as u8, -3.5, 1.0));
        for (s, want) in [("hold", ReferenceShape::Hold), ("external", ReferenceShape::External)] {
            let Command::Start(a) = parse(&["start", "--shape", s]).unwrap().command else {
                panic!()
            };
            assert_eq!(a.reference().shape, want as u8);
        }
        assert!(parse(&["start", "--shape", "square"]).is_err());
    }

    #[test]
    fn set_takes_assignments_and_needs_one() {
        let Command::Set(a) = parse(&["set", "max_control=-1", "k_delta=0.1"]).unwrap().command
        else {
            panic!()
        };
        assert_eq!(a.params, vec!["max_control=-1", "k_delta=0.1"]);
        assert!(parse(&["set"]).is_err());
    }

    #[test]
    fn usage_errors_exit_2() {
        for bad in [&["frobnicate"][..], &["start", "--duration"], &["status", "--bogus"], &[]] {
            let e = parse(bad).unwrap_err();
            assert_eq!(e.exit_code(), 2, "{bad:?}: {e}");
        }
    }

    #[test]
    fn the_other_commands_parse() {
        for (args, ok) in [
            (&["stop"][..], matches!(parse(&["stop"]).unwrap().command, Command::Stop)),
            (&["arm"], matches!(parse(&["arm"]).unwrap().command, Command::Arm)),
            (&["disarm"], matches!(parse(&["disarm"]).unwrap().command, Command::Disarm)),
            (
                &["clear-trip"],
                matches!(parse(&["clear-trip"]).unwrap().command, Command::ClearTrip),
            ),
        ] {
            assert!(ok, "{args:?}");
        }
        let Command::Status(s) = parse(&["status", "--json"]).unwrap().command else { panic!() };
        assert!(s.json);
        let Command::Watch(w) =
            parse(&["watch", "--joint", "wrist", "--for", "2"]).unwrap().command
        else {
            panic!()
        };
        assert_eq!((w.joint.as_deref(), w.for_s), (Some("wrist"), Some(2.0)));
        let Command::Runs(r) = parse(&["runs", "--json"]).unwrap().command else { panic!() };
        assert!(r.json);
        // The prefix is global: it may come after the subcommand.
        assert_eq!(parse(&["status", "--ipc-prefix", "x"]).unwrap().ipc_prefix, "x");
    }
}
