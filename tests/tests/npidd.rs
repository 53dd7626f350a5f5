//! npidd against dxl-sim on a PTY, each test with its own link, IPC prefix and trip file.

use std::process::Command;
use std::time::Duration;

use ipc::{
    ControlKind, ControlRequest, EventKind, ParamKey, ReferenceSpec, RefusalReason, RunState,
    TripReason,
};
use nix::sys::signal::Signal;
use system_tests::*;

const S: Duration = Duration::from_secs(1);

#[test]
fn a_run_reaches_running_streams_in_order_and_tracks_then_sigterm_leaves_it_safe() {
    let scratch = Scratch::new("run");
    let sim = DxlSim::start(&scratch, &[]);
    let cfg = daemon_config(&scratch, &sim.link, "config/headline.toml", "");
    let p = prefix("run");
    let mut daemon = start_npidd(&cfg, &p, true);
    let ipc = Ipc::connect(&p, 20 * S);
    let sub = ipc.client.state_subscriber("wrist").unwrap();
    // Pre-centring takes a few seconds; then 8 s of run at 24 Hz.
    let mut running = Vec::new();
    let got = eventually(40 * S, || {
        for s in ipc.states(&sub, 24, S) {
            if s.run_state == RunState::Running as u8 {
                running.push(s);
            }
        }
        running.len() >= 190
    });
    assert!(got, "only {} running samples", running.len());
    // In order, no gaps.
    for w in running.windows(2) {
        assert_eq!(w[1].seq, w[0].seq + 1, "gap in the state stream");
        assert!(w[1].t_mono_ns > w[0].t_mono_ns);
    }
    // Rate: about 24 Hz on average (generous: this is a shared VM).
    let span = (running.last().unwrap().t_mono_ns - running[0].t_mono_ns) as f64 * 1e-9;
    let rate = (running.len() - 1) as f64 / span;
    assert!((15.0..=30.0).contains(&rate), "rate {rate:.1} Hz");
    // Tracking: after the first second the error stays within a few degrees.
    let worst = running
        .iter()
        .filter(|s| s.t_run_s > 1.0)
        .map(|s| s.e_rad.abs().to_degrees())
        .fold(0.0, f64::max);
    assert!(worst < 5.0, "max |e| {worst:.2} deg");
    assert!(running.iter().all(|s| s.run_id == running[0].run_id && s.run_id > 0));
    assert_eq!(sim.torque_and_goal(6).0, 1, "torque must be on while running");

    daemon.signal(Signal::SIGTERM);
    let status = daemon.wait_timeout(10 * S).expect("npidd did not exit on SIGTERM");
    assert_eq!(status.code(), Some(0), "{status}");
    assert_eq!(sim.safe_registers(6), (0, 0, 0), "SIGTERM must leave torque off and goal 0");
}

#[test]
fn stop_command_leaves_torque_off_and_goal_zero() {
    let scratch = Scratch::new("stop");
    let sim = DxlSim::start(&scratch, &[]);
    let cfg = daemon_config(&scratch, &sim.link, "config/headline.toml", "");
    let p = prefix("stop");
    let _daemon = start_npidd(&cfg, &p, false);
    let ipc = Ipc::connect(&p, 20 * S);
    let events = ipc.client.events_subscriber().unwrap();
    // Idle: Stop is refused with a reason.
    let r = ipc.request(ControlRequest::new(ControlKind::Stop, 7));
    assert_eq!((r.ok, r.refusal()), (0, Ok(RefusalReason::NotRunning)));
    assert_eq!(r.request_id, 7);
    let mut spec = ReferenceSpec::default();
    spec.duration_s = 60.0;
    let r = ipc.request(ControlRequest::start_run(8, spec));
    assert_eq!(r.ok, 1, "start refused: {}", r.detail());
    assert_eq!(r.run_state(), Ok(RunState::Running));
    assert!(ipc.wait_event(&events, EventKind::RunStarted, 5 * S).is_some());
    std::thread::sleep(2 * S);
    assert_eq!(sim.torque_and_goal(6).0, 1);
    let r = ipc.request(ControlRequest::new(ControlKind::Stop, 9));
    assert_eq!(r.ok, 1, "{}", r.detail());
    assert_eq!(r.run_state(), Ok(RunState::Stopped));
    assert!(ipc.wait_event(&events, EventKind::RunEnded, 5 * S).is_some());
    assert_eq!(sim.safe_registers(6), (0, 0, 0));
    // Status answers.
    let r = ipc.request(ControlRequest::new(ControlKind::Status, 10));
    assert_eq!((r.ok, r.run_state()), (1, Ok(RunState::Stopped)));
}

#[test]
fn a_guard_trip_makes_it_safe_publishes_the_reason_persists_and_refuses_runs_until_cleared() {
    let scratch = Scratch::new("trip");
    let sim = DxlSim::start(&scratch, &[]);
    // A tiny position guard: the sine leaves it within seconds.
    let cfg = daemon_config(&scratch, &sim.link, "config/headline.toml", "[joint.overrides]\nguard = { q_abs_guard_deg = 1.5 }\nreference = { amplitude_deg = 1.0 }\n");
    let p = prefix("trip");
    let mut daemon = start_npidd(&cfg, &p, false);
    let ipc = Ipc::connect(&p, 20 * S);
    let events = ipc.client.events_subscriber().unwrap();
    // A run whose reference leaves the envelope is refused up front.
    let mut spec = ReferenceSpec::default();
    spec.amplitude_deg = 5.0;
    let r = ipc.request(ControlRequest::start_run(1, spec));
    assert_eq!((r.ok, r.refusal()), (0, Ok(RefusalReason::OutOfEnvelope)), "{}", r.detail());
    // Push the joint out with a big gain instead.
    let mut req = ControlRequest::start_run(2, ReferenceSpec::default());
    req.push_param(ParamKey::KDelta, 3.0).unwrap();
    req.push_param(ParamKey::GammaLink, 6.0).unwrap();
    let r = ipc.request(req);
    assert_eq!(r.ok, 1, "{}", r.detail());
    let trip = ipc.wait_event(&events, EventKind::GuardTrip, 60 * S);
    let trip = trip.expect("no guard trip");
    assert_eq!(
        TripReason::try_from(trip.reason),
        Ok(TripReason::PositionGuard),
        "{}",
        trip.detail()
    );
    assert!(eventually(5 * S, || sim.safe_registers(6) == (0, 0, 0)), "tripped but not safe");
    // Refused until cleared; the trip is persisted.
    let r = ipc.request(ControlRequest::start_run(3, ReferenceSpec::default()));
    assert_eq!((r.ok, r.refusal()), (0, Ok(RefusalReason::Tripped)));
    assert!(eventually(5 * S, || scratch.path("trip.json").exists()), "trip not persisted");
    // The trip survives a restart.
    daemon.signal(Signal::SIGTERM);
    assert_eq!(daemon.wait_timeout(10 * S).and_then(|s| s.code()), Some(0));
    let _daemon = start_npidd(&cfg, &p, false);
    let ipc = Ipc::connect(&p, 20 * S);
    let r = ipc.request(ControlRequest::new(ControlKind::Status, 4));
    assert_eq!(r.run_state(), Ok(RunState::Tripped));
    let r = ipc.request(ControlRequest::new(ControlKind::ClearTrip, 5));
    assert_eq!(r.ok, 1, "{}", r.detail());
    assert_eq!(r.run_state(), Ok(RunState::Idle));
    assert!(
        eventually(5 * S, || !scratch.path("trip.json").exists()),
        "clear did not remove the trip file"
    );
}

#[test]
fn a_silent_bus_trips() {
    let scratch = Scratch::new("silent");
    let sim = DxlSim::start(&scratch, &[]);
    let cfg = daemon_config(&scratch, &sim.link, "config/headline.toml", "");
    let p = prefix("silent");
    let _daemon = start_npidd(&cfg, &p, false);
    let ipc = Ipc::connect(&p, 20 * S);
    let events = ipc.client.events_subscriber().unwrap();
    let r = ipc.request(ControlRequest::start_run(1, ReferenceSpec::default()));
    assert_eq!(r.ok, 1, "{}", r.detail());
    std::thread::sleep(S);
    assert_eq!(sim.ctl("fault 6 silent on"), "ok");
    let trip =
        ipc.wait_event(&events, EventKind::GuardTrip, 20 * S).expect("no trip on a silent bus");
    assert_eq!(TripReason::try_from(trip.reason), Ok(TripReason::BusErrors), "{}", trip.detail());
    // The device's own watchdog stopped the motor meanwhile.
    let state = sim.ctl("state 6");
    assert!(state.contains("output=0"), "{state}");
}

#[test]
fn nan_and_out_of_range_commands_are_refused_with_a_reason() {
    let scratch = Scratch::new("refuse");
    let sim = DxlSim::start(&scratch, &[]);
    let cfg = daemon_config(&scratch, &sim.link, "config/headline.toml", "");
    let p = prefix("refuse");
    let _daemon = start_npidd(&cfg, &p, false);
    let ipc = Ipc::connect(&p, 20 * S);
    let mut req = ControlRequest::new(ControlKind::SetParams, 1);
    req.push_param(ParamKey::MaxControl, f64::NAN).unwrap();
    let r = ipc.request(req);
    assert_eq!((r.ok, r.refusal()), (0, Ok(RefusalReason::NotFinite)));
    assert!(r.detail().contains("max_control"), "{}", r.detail());
    let mut req = ControlRequest::new(ControlKind::SetParams, 2);
    req.push_param(ParamKey::MaxControl, -3.0).unwrap();
    let r = ipc.request(req);
    assert_eq!((r.ok, r.refusal()), (0, Ok(RefusalReason::OutOfEnvelope)));
    assert!(r.detail().contains("max_control"), "{}", r.detail());
    let mut spec = ReferenceSpec::default();
    spec.frequency_hz = f64::INFINITY;
    let r = ipc.request(ControlRequest::start_run(3, spec));
    assert_eq!((r.ok, r.refusal()), (0, Ok(RefusalReason::NotFinite)));
    let mut req = ControlRequest::new(ControlKind::SetParams, 4);
    req.push_param(ParamKey::MaxControl, 0.05).unwrap();
    let r = ipc.request(req);
    assert_eq!(r.ok, 1, "{}", r.detail());
    // Nothing moved.
    assert_eq!(sim.torque_and_goal(6).0, 0);
}

#[test]
fn a_bad_config_exits_2_naming_the_key() {
    let scratch = Scratch::new("badcfg");
    let cfg = scratch.path("bad.toml");
    std::fs::write(&cfg, "[bus]\nport = \"/dev/null\"\nbaud = 1000000\nbus_watchdog = 500\n[[joint]]\nname = \"w\"\nid = 6\nmodel = \"XM430-W350\"\ncontroller = \"x.toml\"\n").unwrap();
    let out = Command::new(bin("npidd")).arg("--config").arg(&cfg).output().unwrap();
    assert_eq!(out.status.code(), Some(2));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("bus.bus_watchdog"), "{err}");
    let out = Command::new(bin("npidd"))
        .arg("--config")
        .arg(scratch.path("missing.toml"))
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2));
}

#[test]
fn a_silent_device_at_start_is_waited_for_not_an_exit() {
    let scratch = Scratch::new("nodev");
    let sim = DxlSim::start(&scratch, &["--fault", "6 silent on"]);
    let cfg = daemon_config(&scratch, &sim.link, "config/headline.toml", "");
    let p = prefix("nodev");
    let mut daemon = start_npidd(&cfg, &p, false);
    let ipc = Ipc::connect(&p, 20 * S);
    assert!(daemon.wait_timeout(3 * S).is_none(), "npidd exited without its device");
    let r = ipc.request(ControlRequest::new(ControlKind::Arm, 1));
    assert_eq!((r.ok, r.refusal), (0, RefusalReason::BusDown as u8), "{}", r.detail());
    assert_eq!(sim.ctl("clear 6"), "ok");
    assert!(eventually(20 * S, || ipc.request(ControlRequest::new(ControlKind::Arm, 2)).ok == 1));
    assert_eq!(sim.torque_and_goal(6).0, 1);
}

#[test]
fn external_setpoints_are_followed_inside_the_envelope_and_refused_outside() {
    let scratch = Scratch::new("setpoint");
    let sim = DxlSim::start(&scratch, &[]);
    let cfg = daemon_config(&scratch, &sim.link, "config/headline.toml", "");
    let p = prefix("setpoint");
    let _daemon = start_npidd(&cfg, &p, false);
    let ipc = Ipc::connect(&p, 20 * S);
    let events = ipc.client.events_subscriber().unwrap();
    let sub = ipc.client.state_subscriber("wrist").unwrap();
    let mut spec = ReferenceSpec::default();
    spec.shape = ipc::ReferenceShape::External as u8;
    spec.duration_s = 60.0;
    let r = ipc.request(ControlRequest::start_run(1, spec));
    assert_eq!(r.ok, 1, "{}", r.detail());
    let first = ipc.states(&sub, 5, 5 * S);
    let centre =
        first.iter().find(|s| s.run_state == RunState::Running as u8).expect("running").q_ref_rad;
    let publisher = ipc.client.setpoint_publisher("wrist").unwrap();
    let target = centre + 3f64.to_radians();
    for seq in 0..72 {
        publisher.send_copy(ipc::Setpoint { seq, q_ref_rad: target, qd_ref_rad_s: 0.0 }).unwrap();
        std::thread::sleep(Duration::from_millis(40));
    }
    let late = ipc.states(&sub, 24, 3 * S);
    let last = late.last().expect("states");
    assert!(
        (last.q_ref_rad - target).abs() < 1e-9,
        "setpoint not applied: q_ref {} target {target}",
        last.q_ref_rad
    );
    assert!(
        (last.q_rad - target).abs() < 2f64.to_radians(),
        "the joint did not follow: q {} target {target}",
        last.q_rad
    );
    // Outside the 35 deg guard: refused with an event, the reference stays.
    publisher
        .send_copy(ipc::Setpoint {
            seq: 100,
            q_ref_rad: centre + 50f64.to_radians(),
            qd_ref_rad_s: 0.0,
        })
        .unwrap();
    let e = ipc.wait_event(&events, EventKind::SetpointRefused, 5 * S).expect("no refusal event");
    assert!(e.detail().contains("beyond the guard"), "{}", e.detail());
    assert_eq!(e.reason_name(), Some("OutOfEnvelope"));
    publisher
        .send_copy(ipc::Setpoint { seq: 101, q_ref_rad: f64::NAN, qd_ref_rad_s: 0.0 })
        .unwrap();
    let e = ipc
        .wait_event(&events, EventKind::SetpointRefused, 5 * S)
        .expect("no refusal event for NaN");
    assert!(e.detail().contains("not finite"), "{}", e.detail());
    assert_eq!(e.reason_name(), Some("NotFinite"));
    let now = ipc.states(&sub, 5, 2 * S);
    assert!(
        (now.last().unwrap().q_ref_rad - target).abs() < 1e-9,
        "a refused setpoint changed the reference"
    );
}

#[test]
fn kill_9_of_npidd_the_servo_watchdog_stops_the_joint() {
    let scratch = Scratch::new("kill9");
    let sim = DxlSim::start(&scratch, &[]);
    let cfg = daemon_config(&scratch, &sim.link, "config/headline.toml", "");
    let p = prefix("kill9");
    let daemon = start_npidd(&cfg, &p, true);
    let ipc = Ipc::connect(&p, 20 * S);
    let sub = ipc.client.state_subscriber("wrist").unwrap();
    assert!(eventually(40 * S, || ipc
        .states(&sub, 1, S)
        .iter()
        .any(|s| s.run_state == RunState::Running as u8)));
    assert!(sim.ctl("state 6").contains("output=1"));
    daemon.signal(Signal::SIGKILL);
    // Nobody makes it safe: the servo's own Bus Watchdog (100 ms) must stop the motor.
    assert!(
        eventually(3 * S, || sim.ctl("state 6").contains("watchdog_expired=1")),
        "{}",
        sim.ctl("state 6")
    );
    assert!(sim.ctl("state 6").contains("output=0"));
    // A new daemon recovers the expired watchdog (written 0 first) and runs again.
    let _again = start_npidd(&cfg, &p, true);
    assert!(
        eventually(40 * S, || sim.ctl("state 6").contains("output=1")
            && sim.ctl("state 6").contains("watchdog_expired=0")),
        "{}",
        sim.ctl("state 6")
    );
}

#[test]
fn the_health_slot_trips_on_temperature() {
    let scratch = Scratch::new("health");
    let sim = DxlSim::start(&scratch, &[]);
    // dxl-sim reports 35 C; a 30 C limit must trip within the once-a-second health slot.
    let cfg =
        daemon_config(&scratch, &sim.link, "config/headline.toml", "temperature_max_c = 30.0\n");
    let p = prefix("health");
    let _daemon = start_npidd(&cfg, &p, true);
    let ipc = Ipc::connect(&p, 20 * S);
    let events = ipc.client.events_subscriber().unwrap();
    let trip = ipc.wait_event(&events, EventKind::GuardTrip, 40 * S).expect("no health trip");
    assert_eq!(
        TripReason::try_from(trip.reason),
        Ok(TripReason::TemperatureGuard),
        "{}",
        trip.detail()
    );
    assert_eq!(trip.value, 35.0);
    assert!(eventually(5 * S, || sim.safe_registers(6) == (0, 0, 0)));
}

fn mode_of(sim: &DxlSim) -> u8 {
    let r = sim.ctl("get 6 11 1");
    u8::from_str_radix(r.strip_prefix("ok ").unwrap(), 16).unwrap()
}

#[test]
fn stop_restores_the_default_mode_or_holds_position_when_configured() {
    for (name, extra, want_torque, want_mode) in [
        (
            "restore",
            "[joint.overrides]\nstartup = { restore_mode = true, default_mode = 3 }\n",
            0u8,
            3u8,
        ),
        ("hold", "safe_state = \"hold\"\n", 1, 3),
        ("plain", "", 0, 0),
    ] {
        let scratch = Scratch::new(&format!("safe-{name}"));
        let sim = DxlSim::start(&scratch, &[]);
        let cfg = daemon_config(&scratch, &sim.link, "config/headline.toml", extra);
        let p = prefix(&format!("safe-{name}"));
        let _daemon = start_npidd(&cfg, &p, false);
        let ipc = Ipc::connect(&p, 20 * S);
        let r = ipc.request(ControlRequest::start_run(1, ReferenceSpec::default()));
        assert_eq!(r.ok, 1, "{name}: {}", r.detail());
        std::thread::sleep(2 * S);
        assert_eq!(mode_of(&sim), 0, "{name}: runs in current mode");
        let r = ipc.request(ControlRequest::new(ControlKind::Stop, 2));
        assert_eq!(r.ok, 1, "{name}: {}", r.detail());
        let (torque, goal) = sim.torque_and_goal(6);
        assert_eq!((torque, goal, mode_of(&sim)), (want_torque, 0, want_mode), "{name}");
    }
}

#[test]
fn unacknowledged_goal_writes_run_and_an_expired_watchdog_still_trips() {
    let scratch = Scratch::new("noreply");
    let sim = DxlSim::start(&scratch, &[]);
    let cfg = daemon_config(&scratch, &sim.link, "config/headline.toml", "");
    let text = std::fs::read_to_string(&cfg).unwrap().replace(
        "max_consecutive_errors = 25",
        "max_consecutive_errors = 60\ngoal_write = \"no_reply\"",
    );
    std::fs::write(&cfg, text).unwrap();
    let p = prefix("noreply");
    let _daemon = start_npidd(&cfg, &p, true);
    let ipc = Ipc::connect(&p, 20 * S);
    let sub = ipc.client.state_subscriber("wrist").unwrap();
    let events = ipc.client.events_subscriber().unwrap();
    let mut running = Vec::new();
    assert!(eventually(40 * S, || {
        running.extend(
            ipc.states(&sub, 24, S).into_iter().filter(|s| s.run_state == RunState::Running as u8),
        );
        running.len() >= 72
    }));
    assert!(
        running.iter().filter(|s| s.t_run_s > 1.0).all(|s| s.e_rad.abs() < 5f64.to_radians()),
        "does not track with Sync Write"
    );
    // Unplug the device for ~1.2 s: its 500 ms watchdog expires; the bus comes back, but goal
    // writes are now refused without a reply. The health slot must see it.
    assert_eq!(sim.ctl("fault 6 silent on"), "ok");
    std::thread::sleep(Duration::from_millis(1200));
    assert_eq!(sim.ctl("fault 6 silent off"), "ok");
    let trip = ipc
        .wait_event(&events, EventKind::GuardTrip, 10 * S)
        .expect("no trip after the watchdog expired");
    assert_eq!(TripReason::try_from(trip.reason), Ok(TripReason::Watchdog), "{}", trip.detail());
    assert!(eventually(5 * S, || sim.torque_and_goal(6).0 == 0));
}

#[test]
fn stop_disarms_an_armed_joint_and_a_per_run_centre_is_refused() {
    let scratch = Scratch::new("armstop");
    let sim = DxlSim::start(&scratch, &[]);
    let cfg = daemon_config(&scratch, &sim.link, "config/headline.toml", "");
    let p = prefix("armstop");
    let _daemon = start_npidd(&cfg, &p, false);
    let ipc = Ipc::connect(&p, 20 * S);
    let r = ipc.request(ControlRequest::new(ControlKind::Arm, 1));
    assert_eq!((r.ok, r.run_state()), (1, Ok(RunState::Armed)), "{}", r.detail());
    assert_eq!(sim.torque_and_goal(6), (1, 0), "armed: torque on, goal 0");
    let r = ipc.request(ControlRequest::new(ControlKind::Stop, 2));
    assert_eq!((r.ok, r.run_state()), (1, Ok(RunState::Idle)), "{}", r.detail());
    assert_eq!(sim.safe_registers(6), (0, 0, 0));
    let mut spec = ReferenceSpec::default();
    spec.center_deg = 150.0;
    let r = ipc.request(ControlRequest::start_run(3, spec));
    assert_eq!((r.ok, r.refusal()), (0, Ok(RefusalReason::BadRequest)), "{}", r.detail());
    assert!(r.detail().contains("centre"), "{}", r.detail());
}

#[test]
fn sigterm_during_a_pre_centring_stops_it_safely() {
    let scratch = Scratch::new("sigprecentre");
    let sim = DxlSim::start(&scratch, &[]);
    // A pre-centring that holds for 10 s: without an abort, SIGTERM would wait for it.
    let cfg = daemon_config(&scratch, &sim.link, "config/headline.toml", "[joint.overrides]\nstartup = { start_center_hold_sec = 10.0, start_center_wait_sec = 15.0 }\n");
    let p = prefix("sigprecentre");
    let mut daemon = start_npidd(&cfg, &p, false);
    let ipc = Ipc::connect(&p, 20 * S);
    let pp = p.clone();
    let arm = std::thread::spawn(move || {
        let ipc = Ipc::connect(&pp, 20 * S);
        let ctl = ipc.client.control_client().unwrap();
        ipc.client.request(&ctl, ControlRequest::new(ControlKind::Arm, 1), Duration::from_secs(30))
    });
    assert!(eventually(10 * S, || sim.torque_and_goal(6).0 == 1), "the pre-centring never started");
    let _ = &ipc;
    let t0 = std::time::Instant::now();
    daemon.signal(Signal::SIGTERM);
    let status = daemon.wait_timeout(20 * S).expect("npidd did not exit");
    let took = t0.elapsed();
    assert_eq!(status.code(), Some(0));
    assert!(took < 5 * S, "SIGTERM waited {took:?} for the pre-centring");
    assert_eq!(sim.safe_registers(6), (0, 0, 0));
    let _ = arm.join();
}
