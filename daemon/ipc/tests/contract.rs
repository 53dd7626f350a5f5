//! Contract tests: layouts, names, and the behaviour of the services between real iceoryx2 ports
//! (same process, and a child process that dies). Every test uses its own prefix.

use std::io::{BufRead, BufReader};
use std::mem::{align_of, offset_of, size_of};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use ::ipc::iceoryx2::prelude::{CallbackProgression, Node, NodeState, ZeroCopySend};
use ::ipc::*;

fn prefix(test: &str) -> String {
    let nanos =
        std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).unwrap().as_nanos();
    format!("npidtest-{}-{}-{}", std::process::id(), test, nanos % 1_000_000_000)
}

fn quiet() {
    ::ipc::iceoryx2::prelude::set_log_level(::ipc::iceoryx2::prelude::LogLevel::Error);
}

fn state(seq: u64) -> State {
    State { seq, run_id: 7, t_mono_ns: seq * 1000, q_rad: seq as f64, ..State::default() }
}

// ------------------------------------------------------------------------------------------------
// Layout and names
// ------------------------------------------------------------------------------------------------

#[test]
fn layouts_are_fixed() {
    assert_eq!((size_of::<State>(), align_of::<State>()), (264, 8));
    assert_eq!((size_of::<Setpoint>(), align_of::<Setpoint>()), (24, 8));
    assert_eq!((size_of::<Event>(), align_of::<Event>()), (280, 8));
    assert_eq!((size_of::<Timing>(), align_of::<Timing>()), (120, 8));
    assert_eq!(size_of::<ControlRequest>(), 592);
    assert_eq!(size_of::<ControlResponse>(), 264);
    // offsets the Python mirror relies on
    assert_eq!(offset_of!(State, seq), 0);
    assert_eq!(offset_of!(State, t_run_s), 24);
    assert_eq!(offset_of!(State, goal_current_raw), 200);
    assert_eq!(offset_of!(State, wake_lateness_ns), 208);
    assert_eq!(offset_of!(State, present_velocity_raw), 232);
    assert_eq!(offset_of!(State, bus_errors), 244);
    assert_eq!(offset_of!(State, goal_current_register), 248);
    assert_eq!(offset_of!(State, saturated), 252);
    assert_eq!(offset_of!(State, alert), 255);
    assert_eq!(offset_of!(State, device_goal_current), 256);
    assert_eq!(offset_of!(State, device_torque_enable), 258);
    assert_eq!(offset_of!(State, link), 260);
    assert_eq!(offset_of!(State, safe), 261);
    assert_eq!(offset_of!(Event, kind), 32);
    assert_eq!(offset_of!(Event, detail), 40);
    assert_eq!(offset_of!(ControlRequest, kind), 584);
}

#[test]
fn type_names_are_versioned() {
    let names = unsafe {
        [
            <State as ZeroCopySend>::type_name(),
            <Setpoint as ZeroCopySend>::type_name(),
            <Event as ZeroCopySend>::type_name(),
            <Timing as ZeroCopySend>::type_name(),
            <ControlRequest as ZeroCopySend>::type_name(),
            <ControlResponse as ZeroCopySend>::type_name(),
        ]
    };
    assert_eq!(
        names,
        [
            "npid::State.v2",
            "npid::Setpoint.v1",
            "npid::Event.v2",
            "npid::Timing.v1",
            "npid::ControlRequest.v1",
            "npid::ControlResponse.v2"
        ]
    );
}

#[test]
fn enums_round_trip() {
    for &v in RunState::ALL {
        assert_eq!(RunState::try_from(v as u8), Ok(v));
        assert_eq!(RunState::from_name(v.name()), Some(v));
    }
    for &v in TripReason::ALL {
        assert_eq!(TripReason::try_from(v.raw()), Ok(v));
    }
    for &v in EventKind::ALL {
        assert_eq!(EventKind::from_name(v.name()), Some(v));
    }
    assert_eq!(RunState::try_from(200), Err(200));
    assert_eq!(ParamKey::from_key("gamma_link"), Some(ParamKey::GammaLink));
    assert_eq!(ParamKey::from_key("nope"), None);
    for &k in ParamKey::ALL {
        assert_eq!(ParamKey::from_key(k.key()), Some(k));
        assert_ne!(k.raw(), 0);
    }
    assert_eq!(State::default().run_state(), Ok(RunState::Idle));
    assert!(State::default().psi.is_nan());
}

#[test]
fn fixed_text_truncates_on_char_boundary() {
    let mut buf = [0u8; DETAIL_LEN];
    write_text(&mut buf, "k_delta=NaN is not finite");
    assert_eq!(read_text(&buf), "k_delta=NaN is not finite");
    let long = "é".repeat(DETAIL_LEN); // twice the buffer
    write_text(&mut buf, &long);
    assert_eq!(read_text(&buf), "é".repeat(DETAIL_LEN / 2));
    use std::fmt::Write;
    let mut w = TextWriter::new(&mut buf);
    write!(w, "q={:.2} limit={}", 1.23456, 3).unwrap();
    assert_eq!(read_text(&buf), "q=1.23 limit=3");
}

#[test]
fn control_request_params() {
    let mut r = ControlRequest::new(ControlKind::SetParams, 5);
    r.push_param(ParamKey::KDelta, 0.5).unwrap();
    r.push_param(ParamKey::MaxCurrentRaw, 300.0).unwrap();
    assert_eq!(r.params().len(), 2);
    assert_eq!(r.params()[1].key, ParamKey::MaxCurrentRaw as u16);
    for _ in 2..MAX_PARAMS {
        r.push_param(ParamKey::Alpha, 1.0).unwrap();
    }
    assert!(r.push_param(ParamKey::Alpha, 1.0).is_err());
    r.param_count = 200; // a hostile count never reads past the array
    assert_eq!(r.params().len(), MAX_PARAMS);
}

#[test]
fn service_names_and_prefix_validation() {
    let s = Services::new("lab/npid").unwrap();
    assert_eq!(s.state_name("wrist").unwrap().as_str(), "lab/npid/joint/wrist/state");
    assert_eq!(s.setpoint_name("wrist").unwrap().as_str(), "lab/npid/joint/wrist/setpoint");
    assert_eq!(s.control_name().unwrap().as_str(), "lab/npid/control");
    assert_eq!(s.events_name().unwrap().as_str(), "lab/npid/events");
    assert_eq!(s.timing_name().unwrap().as_str(), "lab/npid/timing");
    assert_eq!(s.heartbeat_name().unwrap().as_str(), "lab/npid/heartbeat");
    for bad in ["", "/x", "x/", "a//b", "sp ace", "ü"] {
        assert!(Services::new(bad).is_err(), "{bad:?}");
    }
    assert!(s.state_name("a/b").is_err());
    assert!(s.state_name("").is_err());
}

// ------------------------------------------------------------------------------------------------
// Behaviour
// ------------------------------------------------------------------------------------------------

#[test]
fn state_round_trip_with_seq() {
    quiet();
    let services = Services::new(&prefix("rt")).unwrap();
    let daemon = Daemon::open(&services, node::<Ipc>("test-daemon").unwrap(), &["wrist"]).unwrap();
    let client = Client::new(&services, node::<Ipc>("test-client").unwrap());
    assert_eq!(client.joints().unwrap(), vec!["wrist".to_string()]);
    let sub = client.state_subscriber("wrist").unwrap();
    for seq in 1..=100 {
        daemon.joints[0].state.send_copy(state(seq)).unwrap();
    }
    let mut got = Vec::new();
    while let Some(s) = sub.receive().unwrap() {
        got.push(*s.payload());
    }
    assert_eq!(got.len(), 100);
    for (i, s) in got.iter().enumerate() {
        assert_eq!(s.seq, i as u64 + 1);
        assert_eq!(s.q_rad, s.seq as f64);
        assert_eq!(s.run_id, 7);
        assert!(s.psi.is_nan());
    }
}

#[test]
fn subscriber_that_never_reads_does_not_block_the_publisher() {
    quiet();
    let services = Services::new(&prefix("stall")).unwrap();
    let daemon = Daemon::open(&services, node::<Ipc>("test-daemon").unwrap(), &["wrist"]).unwrap();
    let client = Client::new(&services, node::<Ipc>("test-client").unwrap());
    let stalled = client.state_subscriber("wrist").unwrap();
    let start = Instant::now();
    let mut worst = Duration::ZERO;
    for seq in 1..=10_000u64 {
        let t = Instant::now();
        let delivered = daemon.joints[0].state.send_copy(state(seq)).unwrap();
        assert_eq!(delivered, 1);
        worst = worst.max(t.elapsed());
    }
    // Generous bounds: this asserts "does not block", not timing.
    assert!(start.elapsed() < Duration::from_secs(20), "10k sends took {:?}", start.elapsed());
    assert!(worst < Duration::from_secs(2), "one send took {worst:?}");
    // The stalled subscriber holds the newest `qos::STATE_BUFFER` samples, in order.
    let mut got = Vec::new();
    while let Some(s) = stalled.receive().unwrap() {
        got.push(s.seq);
    }
    assert_eq!(got.len(), qos::STATE_BUFFER);
    assert_eq!(*got.last().unwrap(), 10_000);
    assert!(got.windows(2).all(|w| w[1] == w[0] + 1));
}

#[test]
fn late_subscriber_sees_a_gapless_stream_from_where_it_joined() {
    quiet();
    let services = Services::new(&prefix("late")).unwrap();
    let daemon = Daemon::open(&services, node::<Ipc>("test-daemon").unwrap(), &["wrist"]).unwrap();
    for seq in 1..=50 {
        daemon.joints[0].state.send_copy(state(seq)).unwrap();
    }
    let client = Client::new(&services, node::<Ipc>("test-client").unwrap());
    let sub = client.state_subscriber("wrist").unwrap();
    for seq in 51..=80 {
        daemon.joints[0].state.send_copy(state(seq)).unwrap();
    }
    let mut got = Vec::new();
    while let Some(s) = sub.receive().unwrap() {
        got.push(s.seq);
    }
    assert_eq!(got, (51..=80).collect::<Vec<_>>(), "state has no history");
    drop(sub); // a subscriber detaching is also harmless
    for seq in 81..=100 {
        daemon.joints[0].state.send_copy(state(seq)).unwrap();
    }
}

#[test]
fn events_have_history_for_late_subscribers() {
    quiet();
    let services = Services::new(&prefix("events")).unwrap();
    let daemon = Daemon::open(&services, node::<Ipc>("test-daemon").unwrap(), &["wrist"]).unwrap();
    for seq in 1..=40u64 {
        let mut ev = Event::new(EventKind::GuardTrip, 0, 3);
        ev.seq = seq;
        ev.reason = TripReason::PositionGuard as u8;
        ev.value = 61.5;
        write_text(&mut ev.detail, "|q - centre| = 61.5 deg > 60");
        daemon.events.send_copy(ev).unwrap();
    }
    let client = Client::new(&services, node::<Ipc>("test-client").unwrap());
    let sub = client.events_subscriber().unwrap();
    // History is delivered when the publisher next updates its connections: explicitly, or
    // implicitly on its next send.
    daemon.update_connections().unwrap();
    let mut got = Vec::new();
    while let Some(e) = sub.receive().unwrap() {
        got.push(e.seq);
    }
    assert_eq!(got, (41 - qos::EVENTS_HISTORY as u64..=40).collect::<Vec<_>>());
    let mut ev = Event::new(EventKind::RunEnded, 0, 3);
    ev.seq = 41;
    daemon.events.send_copy(ev).unwrap();
    let mut got = Vec::new();
    while let Some(e) = sub.receive().unwrap() {
        got.push(*e.payload());
    }
    assert_eq!(got.len(), 1);
    assert_eq!(got[0].seq, 41);
    let sub2 = client.events_subscriber().unwrap();
    daemon.update_connections().unwrap();
    let trip = *sub2.receive().unwrap().unwrap().payload();
    assert_eq!(trip.kind(), Ok(EventKind::GuardTrip));
    assert_eq!(trip.reason_name(), Some("PositionGuard"));
    assert_eq!(trip.detail(), "|q - centre| = 61.5 deg > 60");
}

#[test]
fn control_request_response_round_trip() {
    quiet();
    let services = Services::new(&prefix("ctl")).unwrap();
    let daemon = Daemon::open(&services, node::<Ipc>("test-daemon").unwrap(), &["wrist"]).unwrap();
    let client = Client::new(&services, node::<Ipc>("test-client").unwrap());
    let ctl = client.control_client().unwrap();

    let mut req = ControlRequest::new(ControlKind::SetParams, 42);
    req.joint = 0;
    req.push_param(ParamKey::KDelta, f64::NAN).unwrap();
    let pending = ctl.send_copy(req).unwrap();

    // Server side (the daemon's IPC thread): poll, validate, answer.
    let deadline = Instant::now() + Duration::from_secs(5);
    let active = loop {
        if let Some(a) = daemon.controls[0].1.receive().unwrap() {
            break a;
        }
        assert!(Instant::now() < deadline, "request never arrived");
        std::thread::sleep(Duration::from_millis(1));
    };
    let r = *active.payload();
    assert_eq!(r.kind(), Ok(ControlKind::SetParams));
    assert_eq!(r.params().len(), 1);
    let key = ParamKey::try_from(r.params()[0].key).unwrap();
    assert!(r.params()[0].value.is_nan());
    let detail = format!("{}=NaN is not finite", key.key());
    active
        .send_copy(ControlResponse::refused(
            r.request_id,
            RefusalReason::NotFinite,
            RunState::Idle,
            &detail,
        ))
        .unwrap();
    drop(active);

    let resp = loop {
        if let Some(resp) = pending.receive().unwrap() {
            break *resp.payload();
        }
        assert!(Instant::now() < deadline, "response never arrived");
        std::thread::sleep(Duration::from_millis(1));
    };
    assert_eq!(resp.request_id, 42);
    assert_eq!(resp.ok, 0);
    assert_eq!(resp.refusal(), Ok(RefusalReason::NotFinite));
    assert_eq!(resp.run_state(), Ok(RunState::Idle));
    assert_eq!(resp.detail(), "k_delta=NaN is not finite");
}

#[test]
fn heartbeat_reaches_a_listener() {
    quiet();
    let services = Services::new(&prefix("hb")).unwrap();
    let daemon = Daemon::open(&services, node::<Ipc>("test-daemon").unwrap(), &["wrist"]).unwrap();
    let client = Client::new(&services, node::<Ipc>("test-client").unwrap());
    let listener = client.heartbeat_listener().unwrap();
    assert_eq!(listener.deadline(), Some(qos::HEARTBEAT_DEADLINE));
    daemon.beat().unwrap();
    let mut ids = Vec::new();
    listener.timed_wait(|a| ids.push(a.id.as_value()), Duration::from_secs(2)).unwrap();
    assert!(ids.contains(&heartbeat_id::BEAT), "{ids:?}");
}

#[test]
fn client_open_fails_while_no_daemon() {
    quiet();
    let services = Services::new(&prefix("absent")).unwrap();
    let client = Client::new(&services, node::<Ipc>("test-client").unwrap());
    let e = client.state_subscriber("wrist").expect_err("must fail");
    assert!(e.to_string().contains("DoesNotExist"), "{e}");
    assert!(client.control_client().is_err());
    assert!(client.joints().unwrap().is_empty());
}

/// Child half of `dead_subscriber_does_not_block_and_is_cleaned_up` (run by that test as a
/// separate process; ignored on its own).
#[test]
#[ignore]
fn child_subscriber_that_dies() {
    let Ok(p) = std::env::var("NPID_IPC_CHILD_PREFIX") else { return };
    quiet();
    let services = Services::new(&p).unwrap();
    let client = Client::new(&services, node::<Ipc>("test-child").unwrap());
    let _sub = client.state_subscriber("wrist").unwrap();
    println!("SUBSCRIBED");
    std::thread::sleep(Duration::from_secs(60));
}

#[test]
fn dead_subscriber_does_not_block_and_is_cleaned_up() {
    quiet();
    let p = prefix("dead");
    let services = Services::new(&p).unwrap();
    let daemon = Daemon::open(&services, node::<Ipc>("test-daemon").unwrap(), &["wrist"]).unwrap();

    let mut child = Command::new(std::env::current_exe().unwrap())
        .args([
            "--exact",
            "child_subscriber_that_dies",
            "--ignored",
            "--nocapture",
            "--test-threads=1",
        ])
        .env("NPID_IPC_CHILD_PREFIX", &p)
        .stdout(Stdio::piped())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    let mut out = BufReader::new(child.stdout.take().unwrap());
    let mut line = String::new();
    loop {
        line.clear();
        assert!(out.read_line(&mut line).unwrap() > 0, "child exited before subscribing");
        if line.contains("SUBSCRIBED") {
            break;
        }
    }
    let child_pid = child.id();
    assert_eq!(daemon.joints[0].state.send_copy(state(1)).unwrap(), 1);
    child.kill().unwrap(); // SIGKILL: no cleanup in the child
    child.wait().unwrap();

    // The dead subscriber's queue fills and overflows; the publisher never blocks.
    let start = Instant::now();
    for seq in 2..=10_000u64 {
        daemon.joints[0].state.send_copy(state(seq)).unwrap();
    }
    assert!(start.elapsed() < Duration::from_secs(20));

    // The supervisor's cleanup removes the dead node and its port. (iceoryx2 also cleans dead
    // nodes whenever any node is created or dropped, so a parallel test may have done it first.)
    let report = cleanup_dead_nodes(daemon.node.config()).unwrap();
    assert!(report.failed.iter().all(|(_, pid)| *pid != child_pid), "{report:?}");
    let mut dead_left = 0;
    Node::<Ipc>::list(daemon.node.config(), |s| {
        if let NodeState::Dead(v) = s {
            if ::ipc::iceoryx2::node::NodeView::details(&v)
                .as_ref()
                .map(|d| d.process_id().value() as u32)
                == Some(child_pid)
            {
                dead_left += 1;
            }
        }
        CallbackProgression::Continue
    })
    .unwrap();
    assert_eq!(dead_left, 0);
    // After cleanup the publisher has no receiver left and keeps working.
    assert_eq!(daemon.joints[0].state.send_copy(state(10_001)).unwrap(), 0);
}

#[test]
fn a_silent_daemon_is_detected_by_the_heartbeat_deadline() {
    use ::ipc::iceoryx2::prelude::{WaitSetAttachmentId, WaitSetBuilder};
    quiet();
    let services = Services::new(&prefix("hbdl")).unwrap();
    let daemon = Daemon::open(&services, node::<Ipc>("test-daemon").unwrap(), &["wrist"]).unwrap();
    let client = Client::new(&services, node::<Ipc>("test-supervisor").unwrap());
    let listener = client.heartbeat_listener().unwrap();
    let waitset = WaitSetBuilder::new().create::<Ipc>().unwrap();
    let guard = waitset.attach_deadline(&listener, Duration::from_millis(200)).unwrap();

    let step = |beat: bool| -> (usize, usize) {
        if beat {
            daemon.beat().unwrap();
        }
        let (mut b, mut m) = (0, 0);
        waitset
            .wait_and_process_once_with_timeout(
                |id: WaitSetAttachmentId<Ipc>| {
                    if id.has_event_from(&guard) {
                        listener.try_wait(|_| b += 1).unwrap();
                    } else if id.has_missed_deadline(&guard) {
                        m += 1;
                    }
                    CallbackProgression::Continue
                },
                Duration::from_secs(5),
            )
            .unwrap();
        (b, m)
    };
    let (beats, missed) = step(true);
    assert!(beats >= 1 && missed == 0, "beats {beats} missed {missed}");
    let t = Instant::now();
    let (beats, missed) = step(false); // the daemon goes silent
    assert!(missed >= 1, "beats {beats} missed {missed}");
    assert!(t.elapsed() < Duration::from_secs(4), "woken by the deadline, not the timeout");
}
