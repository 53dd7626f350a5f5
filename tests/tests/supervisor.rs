//! The supervisor against the real npidd and dxl-sim: a breach of its own (tighter) envelope
//! stops the run; kill -9 of npidd is detected, the servo's Bus Watchdog stops the joint, and
//! the supervisor takes the bus and leaves the actuator torque-off.

use std::process::{Command, Stdio};
use std::time::Duration;

use ipc::{EventKind, RunState};
use nix::sys::signal::Signal;
use system_tests::*;

const S: Duration = Duration::from_secs(1);

fn supervisor(cfg: &std::path::Path, prefix: &str, extra: &[&str]) -> Piped {
    Piped::spawn(
        Command::new(bin("npid-supervisor"))
            .arg("--config")
            .arg(cfg)
            .args(["--ipc-prefix", prefix])
            .args(extra)
            .stderr(Stdio::inherit()),
    )
}

#[test]
fn a_supervisor_breach_stops_the_run() {
    let scratch = Scratch::new("sup-breach");
    let sim = DxlSim::start(&scratch, &[]);
    let cfg = daemon_config(&scratch, &sim.link, "config/headline.toml", "");
    let p = prefix("sup-breach");
    let _daemon = start_npidd(&cfg, &p, true);
    let ipc = Ipc::connect(&p, 20 * S);
    let events = ipc.client.events_subscriber().unwrap();
    // The supervisor's envelope is tighter than the daemon's 35 deg: the 10 deg sine leaves it.
    let mut sup = supervisor(&cfg, &p, &["--q-abs-guard-deg", "2.0", "--stale-periods", "48"]);
    let (breach, _) = sup.expect("breach joint=", 40 * S);
    assert!(breach.contains("position") || breach.contains("Position"), "{breach}");
    let ended = ipc.wait_event(&events, EventKind::RunEnded, 20 * S).expect("the run did not end");
    let _ = ended;
    let sub = ipc.client.state_subscriber("wrist").unwrap();
    let s = ipc.states(&sub, 3, 5 * S);
    assert_eq!(s.last().unwrap().run_state, RunState::Stopped as u8);
    assert_eq!(sim.safe_registers(6), (0, 0, 0));
}

#[test]
fn kill_9_of_npidd_watchdog_stops_the_joint_and_the_supervisor_makes_it_safe() {
    let scratch = Scratch::new("sup-kill");
    let sim = DxlSim::start(&scratch, &[]);
    let cfg = daemon_config(&scratch, &sim.link, "config/headline.toml", "");
    let p = prefix("sup-kill");
    let daemon = start_npidd(&cfg, &p, true);
    let ipc = Ipc::connect(&p, 20 * S);
    let sub = ipc.client.state_subscriber("wrist").unwrap();
    assert!(
        eventually(40 * S, || ipc
            .states(&sub, 1, S)
            .iter()
            .any(|s| s.run_state == RunState::Running as u8)),
        "never running"
    );
    let mut sup = supervisor(&cfg, &p, &["--stale-periods", "48"]);
    sup.expect("daemon alive", 10 * S);
    assert_eq!(sim.torque_and_goal(6).0, 1);
    daemon.signal(Signal::SIGKILL);
    // The servo's own watchdog (100 ms) stops the motor; the supervisor reports and takes over.
    let (dead, _) = sup.expect("daemon dead", 10 * S);
    assert!(dead.contains("daemon dead"), "{dead}");
    let (taken, _) = sup.expect("takeover port=", 15 * S);
    assert!(taken.contains("result=ok"), "{taken}");
    assert!(
        eventually(5 * S, || sim.safe_registers(6) == (0, 0, 0)),
        "the actuator was not left safe: {:?}",
        sim.safe_registers(6)
    );
}

#[test]
fn the_take_over_honours_a_hold_safe_state() {
    // A gravity-loaded joint configured `safe_state = "hold"`: the supervisor's take-over uses
    // npidd's own verified sequence, so it holds position instead of dropping the joint.
    let scratch = Scratch::new("sup-hold");
    let sim = DxlSim::start(&scratch, &[]);
    let cfg = daemon_config(&scratch, &sim.link, "config/headline.toml", "safe_state = \"hold\"");
    let p = prefix("sup-hold");
    let daemon = start_npidd(&cfg, &p, true);
    let ipc = Ipc::connect(&p, 20 * S);
    let sub = ipc.client.state_subscriber("wrist").unwrap();
    assert!(
        eventually(40 * S, || ipc
            .states(&sub, 1, S)
            .iter()
            .any(|s| s.run_state == RunState::Running as u8)),
        "never running"
    );
    let mut sup = supervisor(&cfg, &p, &["--stale-periods", "48"]);
    sup.expect("daemon alive", 10 * S);
    daemon.signal(Signal::SIGKILL);
    let (taken, _) = sup.expect("takeover port=", 15 * S);
    assert!(taken.contains("result=ok"), "{taken}");
    // Position mode (3), torque on, Goal Current 0, watchdog 0: holding, read on the device.
    assert_eq!(sim.reg(6, 11, 1)[0], 3);
    assert_eq!(sim.safe_registers(6), (1, 0, 0));
}
