//! npidctl against npidd and dxl-sim, each test on its own link, IPC prefix and trip file (the
//! helpers of the `system-tests` crate). dxl-sim and npidd come from the workspace build
//! (`cargo build --workspace --all-targets`, which ops/test runs first).

use std::path::Path;
use std::process::{Command, Output};
use std::time::Duration;

use system_tests::*;

const S: Duration = Duration::from_secs(1);

fn npidctl(prefix: &str, args: &[&str]) -> Output {
    let out = Command::new(env!("CARGO_BIN_EXE_npidctl"))
        .args(["--ipc-prefix", prefix])
        .args(args)
        .output()
        .unwrap();
    eprintln!(
        "npidctl {args:?} -> {:?}\n--- stdout\n{}--- stderr\n{}",
        out.status.code(),
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    out
}

/// Waits until npidctl reaches the daemon: `Ipc::connect` returns once the state service exists,
/// and the daemon creates its control service just after it.
fn wait_ready(prefix: &str) {
    let ok = eventually(20 * S, || {
        let out = Command::new(env!("CARGO_BIN_EXE_npidctl"))
            .args(["--ipc-prefix", prefix, "--timeout", "2", "status", "--wait", "0"])
            .output()
            .unwrap();
        out.status.code() == Some(0)
    });
    assert!(ok, "npidctl status never reached the daemon under {prefix}");
}

fn text(b: &[u8]) -> String {
    String::from_utf8_lossy(b).into_owned()
}

#[test]
fn start_status_refused_set_stop_then_torque_is_off_and_the_run_is_listed() {
    let scratch = Scratch::new("ctl");
    let sim = DxlSim::start(&scratch, &[]);
    let cfg = daemon_config(&scratch, &sim.link, "config/headline.toml", "");
    let p = prefix("ctl");
    let _daemon = start_npidd(&cfg, &p, false);
    let _ipc = Ipc::connect(&p, 20 * S);
    wait_ready(&p);

    let out = npidctl(&p, &["start", "--duration", "5", "--amplitude-deg", "5"]);
    assert_eq!(out.status.code(), Some(0), "start failed");
    assert!(text(&out.stdout).contains("Running"), "{}", text(&out.stdout));

    let out = npidctl(&p, &["status", "--json"]);
    assert_eq!(out.status.code(), Some(0));
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).expect("status --json is JSON");
    assert_eq!(v["run_state"], "Running", "{v}");
    assert!(v["run_id"].as_u64().unwrap() > 0, "{v}");
    assert_eq!(v["trip_reason"], "None");
    assert_eq!(v["daemon"]["liveness"], "alive", "{v}");
    assert_eq!(v["joints"][0]["name"], "wrist");
    assert_eq!(v["joints"][0]["sample"], true, "{v}");

    let out = npidctl(&p, &["set", "max_control=-1"]);
    assert_eq!(out.status.code(), Some(1), "a refusal exits 1");
    let err = text(&out.stderr);
    assert!(err.contains("OutOfEnvelope") && err.contains("max_control"), "{err}");

    let out = npidctl(&p, &["stop"]);
    assert_eq!(out.status.code(), Some(0), "stop failed");
    assert!(text(&out.stdout).contains("Stopped"), "{}", text(&out.stdout));
    assert!(
        eventually(5 * S, || sim.safe_registers(6) == (0, 0, 0)),
        "stopped but torque {:?}",
        sim.safe_registers(6)
    );

    // A second stop is refused with its reason.
    let out = npidctl(&p, &["stop"]);
    assert_eq!(out.status.code(), Some(1));
    assert!(text(&out.stderr).contains("NotRunning"), "{}", text(&out.stderr));

    // The run is in the history with its end.
    let out = npidctl(&p, &["runs", "--json"]);
    assert_eq!(out.status.code(), Some(0));
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let runs = v["runs"].as_array().unwrap();
    assert_eq!(runs.len(), 1, "{v}");
    assert!(runs[0]["started_unix_s"].is_f64() && runs[0]["ended_unix_s"].is_f64(), "{v}");
    assert_eq!(runs[0]["outcome"], "ended");

    // watch without a terminal: line output, ended by --for.
    let out = npidctl(&p, &["watch", "--for", "1", "--interval", "0.2"]);
    assert_eq!(out.status.code(), Some(0));
    let lines = text(&out.stdout);
    assert!(
        lines.lines().count() >= 3 && lines.lines().all(|l| l.starts_with("joint=wrist ")),
        "{lines}"
    );
    assert!(lines.contains("state=Stopped"), "{lines}");
}

#[test]
fn arm_disarm_and_a_run_from_a_config_file() {
    let scratch = Scratch::new("ctl-arm");
    let sim = DxlSim::start(&scratch, &[]);
    let cfg = daemon_config(&scratch, &sim.link, "config/headline.toml", "");
    let p = prefix("ctl-arm");
    let _daemon = start_npidd(&cfg, &p, false);
    let _ipc = Ipc::connect(&p, 20 * S);
    wait_ready(&p);

    let out = npidctl(&p, &["arm"]);
    assert_eq!(out.status.code(), Some(0));
    assert!(text(&out.stdout).contains("Armed"));
    assert!(eventually(5 * S, || sim.torque_and_goal(6).0 == 1), "armed without torque");
    let out = npidctl(&p, &["disarm"]);
    assert_eq!(out.status.code(), Some(0));
    assert!(eventually(5 * S, || sim.torque_and_goal(6).0 == 0), "disarmed with torque");

    let controller = repo("config/headline.toml");
    let controller = controller.to_str().unwrap();
    let out = npidctl(
        &p,
        &["start", "--config", controller, "--param", "k_delta=0.12", "--duration", "30"],
    );
    assert_eq!(out.status.code(), Some(0));
    let out = npidctl(&p, &["status"]);
    assert_eq!(out.status.code(), Some(0));
    let s = text(&out.stdout);
    assert!(
        s.contains("run state Running") && s.contains("joint wrist") && s.contains("timing"),
        "{s}"
    );
    assert_eq!(npidctl(&p, &["stop"]).status.code(), Some(0));
    assert!(eventually(5 * S, || sim.safe_registers(6) == (0, 0, 0)));
}

#[test]
fn usage_errors_exit_2_and_an_absent_daemon_exits_3() {
    let p = prefix("ctl-none");
    let out = npidctl(&p, &["set", "kdelta=1"]);
    assert_eq!(out.status.code(), Some(2));
    let err = text(&out.stderr);
    assert!(
        err.contains("`kdelta`") && err.contains("k_delta") && err.contains("q_abs_guard_deg"),
        "{err}"
    );
    assert_eq!(npidctl(&p, &["start", "--shape", "square"]).status.code(), Some(2));
    assert_eq!(
        npidctl(&p, &["start", "--config", "/nonexistent/controller.toml"]).status.code(),
        Some(2)
    );
    assert_eq!(npidctl(&p, &["frobnicate"]).status.code(), Some(2));
    assert_eq!(npidctl("bad//prefix", &["status"]).status.code(), Some(2));
    for cmd in [&["status"][..], &["stop"], &["start"], &["runs"], &["watch", "--for", "0.2"]] {
        let out = npidctl(&p, cmd);
        assert_eq!(out.status.code(), Some(3), "{cmd:?}");
        assert!(text(&out.stderr).contains("not reachable"), "{cmd:?}: {}", text(&out.stderr));
    }
    let out = npidctl(&p, &["status", "--json"]);
    assert_eq!(out.status.code(), Some(3));
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(v["reachable"], false);
    assert!(Path::new(env!("CARGO_BIN_EXE_npidctl")).exists());
}

#[test]
fn a_guard_trip_shows_in_status_and_runs_refuses_starts_and_clears() {
    let scratch = Scratch::new("ctl-trip");
    let sim = DxlSim::start(&scratch, &[]);
    // A tiny position guard and big gains: the joint leaves the guard within seconds.
    let extra = "[joint.overrides]\nguard = { q_abs_guard_deg = 1.5 }\nreference = { amplitude_deg = 1.0 }\n";
    let cfg = daemon_config(&scratch, &sim.link, "config/headline.toml", extra);
    let p = prefix("ctl-trip");
    let _daemon = start_npidd(&cfg, &p, false);
    let _ipc = Ipc::connect(&p, 20 * S);
    wait_ready(&p);

    assert_eq!(
        npidctl(&p, &["start", "--param", "k_delta=3", "--param", "gamma_link=6"]).status.code(),
        Some(0)
    );
    let mut status = serde_json::Value::Null;
    let tripped = eventually(60 * S, || {
        let out = Command::new(env!("CARGO_BIN_EXE_npidctl"))
            .args(["--ipc-prefix", &p, "status", "--json", "--wait", "0.1"])
            .output()
            .unwrap();
        status = serde_json::from_slice(&out.stdout).unwrap_or_default();
        status["run_state"] == "Tripped"
    });
    assert!(tripped, "no trip: {status}");
    assert_eq!(status["trip_reason"], "PositionGuard", "{status}");
    assert!(eventually(5 * S, || sim.safe_registers(6) == (0, 0, 0)), "tripped but not safe");

    let out = npidctl(&p, &["start"]);
    assert_eq!(out.status.code(), Some(1));
    assert!(text(&out.stderr).contains("Tripped"), "{}", text(&out.stderr));

    let out = npidctl(&p, &["runs"]);
    assert_eq!(out.status.code(), Some(0));
    let s = text(&out.stdout);
    assert!(s.contains("tripped: PositionGuard") && s.contains("guard trip PositionGuard"), "{s}");

    let out = npidctl(&p, &["clear-trip"]);
    assert_eq!(out.status.code(), Some(0));
    assert!(text(&out.stdout).contains("Idle"), "{}", text(&out.stdout));
}
