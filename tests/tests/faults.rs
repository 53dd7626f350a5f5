//! The fault matrix (issue 8): npidd against dxl-sim under the faults an adversary would try,
//! each outcome checked on the device's registers through dxl-sim's control socket (not on what
//! npidd says), and on what npidd publishes. Every test has its own link, prefix and lock folder.

use std::process::{Command, Stdio};
use std::time::Duration;

use ipc::{
    ClientRole, ControlKind, ControlRequest, EventKind, LinkState, ReferenceSpec, RefusalReason,
    RunState, SafeCheck, TripReason,
};
use nix::sys::signal::Signal;
use system_tests::*;

const S: Duration = Duration::from_secs(1);

/// Waits for a state sample of the joint satisfying `f`.
fn wait_state(
    ipc: &Ipc,
    sub: &ipc::StateSubscriber,
    within: Duration,
    f: impl Fn(&ipc::State) -> bool,
) -> Option<ipc::State> {
    let mut hit = None;
    eventually(within, || {
        hit = ipc.states(sub, 8, S / 5).into_iter().find(|s| f(s));
        hit.is_some()
    });
    hit
}

fn running(s: &ipc::State) -> bool {
    s.run_state == RunState::Running as u8
}

/// The device is in the safe state (torque off, goal 0, watchdog cleared), read back.
fn device_is_safe(sim: &DxlSim) -> bool {
    sim.safe_registers(6) == (0, 0, 0)
}

fn status(ipc: &Ipc) -> ipc::ControlResponse {
    ipc.request(ControlRequest::new(ControlKind::Status, 1))
}

#[test]
fn a_second_daemon_on_the_prefix_exits_8_naming_the_first() {
    let scratch = Scratch::new("twodaemons");
    let sim_a = DxlSim::start(&scratch, &[]);
    let cfg_a = daemon_config(&scratch, &sim_a.link, "config/headline.toml", "");
    let p = prefix("twodaemons");
    let first = start_npidd(&cfg_a, &p, false);
    let ipc = Ipc::connect(&p, 20 * S);
    // A second bus, the same prefix.
    let other = Scratch::new("twodaemons-b");
    let sim_b = DxlSim::start(&other, &[]);
    let untouched = sim_b.safe_registers(6);
    let text = std::fs::read_to_string(&cfg_a)
        .unwrap()
        .replace(&sim_a.link.display().to_string(), &sim_b.link.display().to_string());
    let cfg_b = scratch.path("npidd-b.toml");
    std::fs::write(&cfg_b, text).unwrap();
    let out = Command::new(bin("npidd"))
        .arg("--config")
        .arg(&cfg_b)
        .args(["--ipc-prefix", &p])
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(8), "{}", String::from_utf8_lossy(&out.stderr));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains(&p) && err.contains(&first.0.id().to_string()), "{err}");
    // The second bus was never touched, and one command reaches one daemon only.
    assert_eq!(sim_b.safe_registers(6), untouched);
    let r = ipc.request(ControlRequest::start_run(7, ReferenceSpec::default()));
    assert_eq!(r.ok, 1, "{}", r.detail());
    std::thread::sleep(3 * S);
    assert_eq!(sim_b.safe_registers(6), untouched, "the other robot was driven");
    assert_eq!(sim_a.safe_registers(6).0, 1, "the first daemon did not run");
}

#[test]
fn a_silent_bus_then_its_return_leaves_the_device_verified_safe() {
    let scratch = Scratch::new("silent");
    let sim = DxlSim::start(&scratch, &[]);
    let cfg = daemon_config(&scratch, &sim.link, "config/headline.toml", "");
    let p = prefix("silent");
    let _daemon = start_npidd(&cfg, &p, true);
    let ipc = Ipc::connect(&p, 20 * S);
    let sub = ipc.client.state_subscriber("wrist").unwrap();
    let lifecycle = ipc.client.lifecycle_subscriber().unwrap();
    assert!(wait_state(&ipc, &sub, 40 * S, running).is_some(), "no run");
    assert_eq!(sim.ctl("fault 6 silent on"), "ok");
    // The servo's watchdog (500 ms here) expires while nobody reaches it.
    assert!(eventually(10 * S, || sim.reg(6, 98, 1)[0] == 0xFF), "watchdog did not expire");
    let down = wait_state(&ipc, &sub, 10 * S, |s| s.link == LinkState::Down as u8);
    assert!(down.is_some(), "npidd did not report the outage");
    std::thread::sleep(S);
    assert_eq!(sim.ctl("clear 6"), "ok");
    // Back: re-identified, made safe and read back, without a person.
    assert!(eventually(20 * S, || device_is_safe(&sim)), "device left {:?}", sim.safe_registers(6));
    let s = wait_state(&ipc, &sub, 10 * S, |s| {
        s.link == LinkState::Up as u8 && s.safe == SafeCheck::Verified as u8
    })
    .expect("not verified safe after the bus came back");
    assert_eq!((s.device_torque_enable, s.device_goal_current, s.device_bus_watchdog), (0, 0, 0));
    assert_eq!(s.run_state, RunState::Tripped as u8);
    assert_eq!(s.trip_reason, TripReason::BusErrors as u8);
    // The run does not resume by itself; the history keeps the causes.
    let mut kinds = Vec::new();
    eventually(5 * S, || {
        while let Ok(Some(e)) = lifecycle.receive() {
            kinds.push(e.kind().unwrap());
        }
        kinds.contains(&EventKind::BusRecovered)
    });
    for k in [EventKind::GuardTrip, EventKind::BusLost, EventKind::BusRecovered] {
        assert!(kinds.contains(&k), "{k} missing from {kinds:?}");
    }
    let r = ipc.request(ControlRequest::start_run(2, ReferenceSpec::default()));
    assert_eq!((r.ok, r.refusal), (0, RefusalReason::Tripped as u8));
}

#[test]
fn sigstop_is_a_watchdog_trip_and_the_device_is_made_safe() {
    let scratch = Scratch::new("sigstop");
    let sim = DxlSim::start(&scratch, &[]);
    let cfg = daemon_config(&scratch, &sim.link, "config/headline.toml", "");
    let p = prefix("sigstop");
    let daemon = start_npidd(&cfg, &p, true);
    let ipc = Ipc::connect(&p, 20 * S);
    let sub = ipc.client.state_subscriber("wrist").unwrap();
    let events = ipc.client.events_subscriber().unwrap();
    assert!(wait_state(&ipc, &sub, 40 * S, running).is_some(), "no run");
    daemon.signal(Signal::SIGSTOP);
    std::thread::sleep(3 * S / 2);
    // The servo stopped by itself (watchdog 500 ms).
    assert_eq!(sim.reg(6, 98, 1)[0], 0xFF);
    daemon.signal(Signal::SIGCONT);
    let trip = ipc.wait_event(&events, EventKind::GuardTrip, 10 * S).expect("no trip");
    assert_eq!(trip.reason, TripReason::Watchdog as u8, "{}", trip.detail());
    assert!(eventually(10 * S, || device_is_safe(&sim)), "device left {:?}", sim.safe_registers(6));
}

#[test]
fn foreign_writes_while_idle_are_undone_and_reported() {
    let scratch = Scratch::new("foreign");
    let sim = DxlSim::start(&scratch, &[]);
    let cfg = daemon_config(&scratch, &sim.link, "config/headline.toml", "");
    let p = prefix("foreign");
    let _daemon = start_npidd(&cfg, &p, false);
    let ipc = Ipc::connect(&p, 20 * S);
    let sub = ipc.client.state_subscriber("wrist").unwrap();
    let events = ipc.client.events_subscriber().unwrap();
    wait_state(&ipc, &sub, 10 * S, |s| s.safe == SafeCheck::Verified as u8).expect("not verified");
    let q0 = sim.reg(6, 132, 4);
    // Another master: current mode, torque on, 200 LSB of goal current.
    assert_eq!(sim.ctl("write 6 11 00"), "ok");
    assert_eq!(sim.ctl("write 6 64 01"), "ok");
    assert_eq!(sim.ctl("write 6 102 C800"), "ok");
    let e = ipc.wait_event(&events, EventKind::ForeignWrite, 5 * S).expect("not noticed");
    assert!(e.detail().contains("Torque Enable"), "{}", e.detail());
    assert!(eventually(5 * S, || device_is_safe(&sim)), "device left {:?}", sim.safe_registers(6));
    let q1 = sim.reg(6, 132, 4);
    let ticks = |b: &[u8]| i32::from_le_bytes([b[0], b[1], b[2], b[3]]);
    let moved_deg = (ticks(&q1) - ticks(&q0)).abs() as f64 * 360.0 / 4096.0;
    assert!(moved_deg < 30.0, "the joint spun {moved_deg:.1} deg before it was stopped");
    assert_eq!(status(&ipc).run_state, RunState::Idle as u8);
}

#[test]
fn unplugged_and_back_reconnects_reidentifies_and_waits_for_a_clear() {
    let scratch = Scratch::new("unplug");
    let sim = DxlSim::start(&scratch, &[]);
    let cfg = daemon_config(&scratch, &sim.link, "config/headline.toml", "");
    let p = prefix("unplug");
    let mut daemon = start_npidd(&cfg, &p, true);
    let ipc = Ipc::connect(&p, 20 * S);
    let sub = ipc.client.state_subscriber("wrist").unwrap();
    assert!(wait_state(&ipc, &sub, 40 * S, running).is_some(), "no run");
    drop(sim); // kill -9 of the virtual servo: the PTY and its link vanish
    wait_state(&ipc, &sub, 10 * S, |s| s.link == LinkState::Down as u8).expect("no outage");
    std::thread::sleep(2 * S);
    assert!(daemon.0.try_wait().unwrap().is_none(), "npidd exited on bus loss");
    let sim = DxlSim::start(&scratch, &[]);
    let back = wait_state(&ipc, &sub, 20 * S, |s| {
        s.link == LinkState::Up as u8 && s.safe == SafeCheck::Verified as u8
    });
    assert!(back.is_some(), "did not reconnect");
    assert!(device_is_safe(&sim));
    let r = status(&ipc);
    assert_eq!(
        (r.run_state, r.trip_reason),
        (RunState::Tripped as u8, TripReason::BusErrors as u8)
    );
    // Only an explicit command runs it again.
    assert_eq!(ipc.request(ControlRequest::new(ControlKind::ClearTrip, 3)).ok, 1);
    let r = ipc.request(ControlRequest::start_run(4, ReferenceSpec::default()));
    assert_eq!(r.ok, 1, "{}", r.detail());
    assert!(wait_state(&ipc, &sub, 40 * S, running).is_some(), "no run after the clear");
}

#[test]
fn an_absent_port_at_start_is_waited_for() {
    let scratch = Scratch::new("absent");
    let link = scratch.path("ttyDXL");
    let cfg = daemon_config(&scratch, &link, "config/headline.toml", "");
    let p = prefix("absent");
    let mut daemon = start_npidd(&cfg, &p, false);
    let ipc = Ipc::connect(&p, 20 * S);
    let sub = ipc.client.state_subscriber("wrist").unwrap();
    wait_state(&ipc, &sub, 5 * S, |s| s.link == LinkState::Down as u8).expect("no Down state");
    let r = ipc.request(ControlRequest::new(ControlKind::Arm, 1));
    assert_eq!((r.ok, r.refusal), (0, RefusalReason::BusDown as u8));
    assert!(r.detail().contains("reconnecting"), "{}", r.detail());
    let sim = DxlSim::start(&scratch, &[]);
    wait_state(&ipc, &sub, 20 * S, |s| s.safe == SafeCheck::Verified as u8).expect("not connected");
    assert!(device_is_safe(&sim));
    assert!(daemon.0.try_wait().unwrap().is_none());
}

#[test]
fn a_wrong_model_exits_3_and_says_so_every_time() {
    let scratch = Scratch::new("model");
    for k in 0..3 {
        let link = scratch.path(&format!("tty{k}"));
        let mut child = Command::new(bin("dxl-sim"))
            .arg("--link")
            .arg(&link)
            .args(["--id", "6", "--model", "XH430-W210", "--baud", "1000000"])
            .stdout(Stdio::piped())
            .spawn()
            .unwrap();
        let mut line = String::new();
        std::io::BufRead::read_line(
            &mut std::io::BufReader::new(child.stdout.take().unwrap()),
            &mut line,
        )
        .unwrap();
        let _sim = Proc(child);
        let cfg = daemon_config(&scratch, &link, "config/headline.toml", "");
        let out = Command::new(bin("npidd"))
            .arg("--config")
            .arg(&cfg)
            .args(["--ipc-prefix", &prefix(&format!("model{k}"))])
            .output()
            .unwrap();
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(3), "{err}");
        assert!(err.contains("XH430-W210") && err.contains("XM430-W350"), "run {k}: {err}");
    }
}

#[test]
fn an_unwritable_trip_file_is_a_config_error_at_start() {
    let scratch = Scratch::new("tripfile");
    let cfg = daemon_config(&scratch, &scratch.path("ttyX"), "config/headline.toml", "");
    let text = std::fs::read_to_string(&cfg).unwrap();
    let bad =
        text.replace(&scratch.path("trip.json").display().to_string(), "/proc/npid/trip.json");
    std::fs::write(&cfg, bad).unwrap();
    let out = Command::new(bin("npidd")).arg("--config").arg(&cfg).output().unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{err}");
    assert!(err.contains("state.trip_file"), "{err}");
}

#[test]
fn a_foreign_opener_is_named_and_refused_when_configured() {
    let scratch = Scratch::new("opener");
    let sim = DxlSim::start(&scratch, &[]);
    let cfg = daemon_config(&scratch, &sim.link, "config/headline.toml", "");
    let text = std::fs::read_to_string(&cfg)
        .unwrap()
        .replace("[bus]\n", "[bus]\nforeign_open = \"refuse\"\n");
    std::fs::write(&cfg, text).unwrap();
    // This test process opens the link like a stray script would (not lock-aware).
    let stray = std::fs::OpenOptions::new().read(true).write(true).open(&sim.link).unwrap();
    let p = prefix("opener");
    let _daemon = start_npidd(&cfg, &p, false);
    let ipc = Ipc::connect(&p, 20 * S);
    let sub = ipc.client.state_subscriber("wrist").unwrap();
    let events = ipc.client.events_subscriber().unwrap();
    let e = ipc.wait_event(&events, EventKind::ForeignOpener, 10 * S).expect("not named");
    assert!(e.detail().contains(&format!("pid {}", std::process::id())), "{}", e.detail());
    wait_state(&ipc, &sub, 5 * S, |s| s.link == LinkState::Down as u8).expect("used the bus");
    drop(stray);
    wait_state(&ipc, &sub, 20 * S, |s| s.safe == SafeCheck::Verified as u8).expect("not connected");
}

#[test]
fn a_device_alert_trip_carries_the_hardware_error_status() {
    let scratch = Scratch::new("alert");
    let sim = DxlSim::start(&scratch, &[]);
    let cfg = daemon_config(&scratch, &sim.link, "config/headline.toml", "");
    let p = prefix("alert");
    let _daemon = start_npidd(&cfg, &p, true);
    let ipc = Ipc::connect(&p, 20 * S);
    let sub = ipc.client.state_subscriber("wrist").unwrap();
    let events = ipc.client.events_subscriber().unwrap();
    assert!(wait_state(&ipc, &sub, 40 * S, running).is_some(), "no run");
    assert_eq!(sim.ctl("fault 6 hwerror 0x20"), "ok");
    let trip = ipc.wait_event(&events, EventKind::GuardTrip, 10 * S).expect("no trip");
    assert_eq!(trip.reason, TripReason::DeviceAlert as u8);
    assert_eq!(trip.value, 32.0, "{}", trip.detail());
    assert!(eventually(5 * S, || sim.safe_registers(6).0 == 0));
}

#[test]
fn reserved_control_services_answer_when_the_general_one_is_full() {
    let scratch = Scratch::new("slots");
    let sim = DxlSim::start(&scratch, &[]);
    let cfg = daemon_config(&scratch, &sim.link, "config/headline.toml", "");
    let p = prefix("slots");
    let _daemon = start_npidd(&cfg, &p, false);
    let ipc = Ipc::connect(&p, 20 * S);
    // A foreign program takes every client slot of the general control service.
    let mut hog = Vec::new();
    while let Ok(c) = ipc.client.control_client() {
        hog.push(c);
        assert!(hog.len() <= ipc::qos::CONTROL_MAX_CLIENTS, "no client limit");
    }
    assert_eq!(hog.len(), ipc::qos::CONTROL_MAX_CLIENTS);
    for role in [ClientRole::Supervisor, ClientRole::Ctl] {
        let c = ipc.client.control_client_as(role).unwrap();
        let r =
            ipc.client.request(&c, ControlRequest::new(ControlKind::Status, 9), 10 * S).unwrap();
        assert_eq!(r.ok, 1, "{role:?}");
    }
    // And a refusal's text is whole: the allowed range survives.
    let ctl = ipc.client.control_client_as(ClientRole::Ctl).unwrap();
    let mut req = ControlRequest::new(ControlKind::SetParams, 10);
    req.push_param(ipc::ParamKey::MaxControl, -1.0).unwrap();
    let r = ipc.client.request(&ctl, req, 10 * S).unwrap();
    assert_eq!(r.ok, 0);
    assert!(r.detail().contains("allowed") && r.detail().len() > 96, "{}", r.detail());
}

#[test]
fn a_client_of_another_user_is_told_why_it_cannot_attach() {
    // iceoryx2 0.10 has no group permissions: the boundary is "same user", said plainly.
    // SAFETY: geteuid has no preconditions.
    if unsafe { libc::geteuid() } != 0 {
        eprintln!("skipped: needs root to run a client as another user");
        return;
    }
    let _ipc = ipc::node::<ipc::Ipc>("faults-access").unwrap(); // the iceoryx2 root exists now
    let out = Command::new("setpriv")
        .args(["--reuid=65534", "--regid=65534", "--clear-groups"])
        .arg(bin("npidctl"))
        .args(["--ipc-prefix", &prefix("access"), "status"])
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(3), "{err}");
    assert!(err.contains("uid 65534") && err.contains("same user"), "{err}");
}

#[test]
fn a_flood_of_events_cannot_push_a_run_out_of_the_lifecycle_history() {
    let scratch = Scratch::new("flood");
    let sim = DxlSim::start(&scratch, &[]);
    let cfg = daemon_config(&scratch, &sim.link, "config/headline.toml", "");
    let p = prefix("flood");
    let _daemon = start_npidd(&cfg, &p, true);
    let ipc = Ipc::connect(&p, 20 * S);
    let sub = ipc.client.state_subscriber("wrist").unwrap();
    let events = ipc.client.events_subscriber().unwrap();
    assert!(wait_state(&ipc, &sub, 40 * S, running).is_some(), "no run");
    // 2 x the events history of refused setpoints (the run has no external reference).
    let publisher = ipc.client.setpoint_publisher("wrist").unwrap();
    let n = 2 * ipc::qos::EVENTS_HISTORY;
    let mut refused = 0;
    for k in 0..n as u64 {
        publisher.send_copy(ipc::Setpoint { seq: k, q_ref_rad: 2.4, qd_ref_rad_s: 0.0 }).unwrap();
        std::thread::sleep(S / 20);
        while let Ok(Some(e)) = events.receive() {
            if e.kind() == Ok(EventKind::SetpointRefused) {
                assert_eq!(e.reason_name(), Some("NotRunning"), "{}", e.detail());
                refused += 1;
            }
        }
    }
    assert!(eventually(5 * S, || {
        while let Ok(Some(e)) = events.receive() {
            refused += (e.kind() == Ok(EventKind::SetpointRefused)) as usize;
        }
        refused == n
    }));
    // A late subscriber (npidctl runs) still finds the run's start.
    let late = ipc.client.lifecycle_subscriber().unwrap();
    let mut kinds = Vec::new();
    eventually(5 * S, || {
        while let Ok(Some(e)) = late.receive() {
            kinds.push(e.kind().unwrap());
        }
        kinds.contains(&EventKind::RunStarted)
    });
    assert!(kinds.contains(&EventKind::RunStarted), "{kinds:?}");
    assert!(!kinds.contains(&EventKind::SetpointRefused));
}

#[test]
fn a_noisy_bus_is_survived_or_tripped_and_sigterm_leaves_it_verified_safe() {
    let scratch = Scratch::new("noisy");
    let sim = DxlSim::start(&scratch, &[]);
    let cfg = daemon_config(&scratch, &sim.link, "config/headline.toml", "");
    let p = prefix("noisy");
    let mut daemon = start_npidd(&cfg, &p, true);
    let ipc = Ipc::connect(&p, 20 * S);
    let sub = ipc.client.state_subscriber("wrist").unwrap();
    assert!(wait_state(&ipc, &sub, 40 * S, running).is_some(), "no run");
    // Corrupted and dropped replies and a slow device, for 3 s of the run.
    for f in ["fault 6 corrupt 0.05", "fault 6 drop 0.05", "fault 6 delay_ms 5"] {
        assert_eq!(sim.ctl(f), "ok");
    }
    let during = ipc.states(&sub, 72, 4 * S);
    assert!(!during.is_empty());
    // No sample ever carries a position that was not the joint's (corruption is never read as data).
    let q_true = |s: &str| -> f64 {
        s.split_whitespace().find_map(|kv| kv.strip_prefix("q_rad=")).unwrap().parse().unwrap()
    };
    let q_now = q_true(&sim.ctl("state 6"));
    assert!(during.iter().all(|s| (s.q_rad - q_now).abs() < 0.5), "a wild position was read");
    assert_eq!(sim.ctl("clear 6"), "ok");
    daemon.signal(Signal::SIGTERM);
    let st = daemon.wait_timeout(10 * S).expect("no exit");
    assert_eq!(st.code(), Some(0));
    assert!(device_is_safe(&sim), "device left {:?}", sim.safe_registers(6));
}

#[test]
fn sigterm_while_the_bus_is_away_exits_4_naming_the_joint() {
    let scratch = Scratch::new("away");
    let sim = DxlSim::start(&scratch, &[]);
    let cfg = daemon_config(&scratch, &sim.link, "config/headline.toml", "");
    let p = prefix("away");
    let daemon = start_npidd_piped(&cfg, &p);
    let ipc = Ipc::connect(&p, 20 * S);
    let sub = ipc.client.state_subscriber("wrist").unwrap();
    wait_state(&ipc, &sub, 10 * S, |s| s.safe == SafeCheck::Verified as u8).expect("not verified");
    assert_eq!(sim.ctl("fault 6 silent on"), "ok");
    std::thread::sleep(S / 2);
    let mut daemon = daemon;
    nix::sys::signal::kill(nix::unistd::Pid::from_raw(daemon.id() as i32), Signal::SIGTERM)
        .unwrap();
    let out = daemon_output(&mut daemon, 15 * S);
    assert_eq!(out.0, Some(4), "{}", out.1);
    assert!(out.1.contains("`wrist` (ID 6)") && out.1.contains("verified"), "{}", out.1);
}

/// npidd with stderr captured (for tests that check what it says on the way out).
fn start_npidd_piped(cfg: &std::path::Path, prefix: &str) -> std::process::Child {
    Command::new(bin("npidd"))
        .arg("--config")
        .arg(cfg)
        .args(["--ipc-prefix", prefix])
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap()
}

/// Exit code and stderr of a child, waiting at most `within` (then it is killed).
fn daemon_output(child: &mut std::process::Child, within: Duration) -> (Option<i32>, String) {
    let end = std::time::Instant::now() + within;
    let status = loop {
        if let Some(s) = child.try_wait().unwrap() {
            break Some(s);
        }
        if std::time::Instant::now() > end {
            let _ = child.kill();
            break child.wait().ok();
        }
        std::thread::sleep(S / 50);
    };
    let mut err = String::new();
    if let Some(mut e) = child.stderr.take() {
        let _ = std::io::Read::read_to_string(&mut e, &mut err);
    }
    (status.and_then(|s| s.code()), err)
}
