//! Pure threshold / breach / liveness logic: every breach kind is detected, a nominal stream
//! raises nothing, and the liveness verdict follows node, heartbeat and stream.

use ipc::{RunState, State};
use supervisor::limits::{JointLimits, Thresholds};
use supervisor::liveness::{DeathCause, Liveness, NodeSeen, Status, Transition};
use supervisor::monitor::{BreachKind, JointMonitor};

const RATE: f64 = 100.0;

fn limits() -> JointLimits {
    JointLimits {
        name: "wrist".into(),
        id: 6,
        centre_rad: 140f64.to_radians(),
        centre_slack_deg: 1.0,
        centre_from_run_start: true,
        q_abs_guard_deg: Some(35.0),
        velocity_abs_max_rad_s: Some(6.0),
        current_abs_max_raw: Some(600.0),
        zeta_abs_max: Some(50.0),
        safe: dynamixel::sequence::SafeState::TorqueOff,
    }
}

fn th() -> Thresholds {
    Thresholds::defaults(RATE, 5)
}

/// A nominal sample k of run 1: sine of 10 deg about 140 deg, small lateness.
fn nominal(k: u64) -> State {
    let t = k as f64 / RATE;
    let q = 140f64.to_radians() + 10f64.to_radians() * (std::f64::consts::TAU * 0.5 * t).sin();
    State {
        seq: k + 1,
        run_id: 1,
        t_run_s: t,
        q_ref_rad: q,
        q_rad: q - 0.001,
        qd_f_rad_s: 0.5,
        qd_raw_rad_s: 0.5,
        e_rad: 0.001,
        u_cmd: 0.01,
        zeta: 0.3,
        present_current_raw: 40,
        wake_lateness_ns: 50_000,
        run_state: RunState::Running as u8,
        ..State::default()
    }
}

fn feed(m: &mut JointMonitor, n: u64, mut edit: impl FnMut(u64, &mut State)) -> Vec<BreachKind> {
    let th = th();
    let mut out = Vec::new();
    for k in 0..n {
        let mut s = nominal(k);
        edit(k, &mut s);
        out.extend(m.on_sample(&s, k as f64 / RATE, &th).into_iter().map(|b| b.kind));
    }
    out
}

#[test]
fn a_nominal_stream_raises_nothing() {
    let mut m = JointMonitor::new(0, limits());
    let got = feed(&mut m, 2000, |_, _| {});
    assert!(got.is_empty(), "{got:?}");
    assert!(m.check_stale(1999.0 / RATE + 0.01, &th()).is_none());
    assert_eq!(m.stats.lost, 0);
    // Published NaN in fields a law does not produce (psi_dot, ...) is not a breach.
    let got = feed(&mut JointMonitor::new(0, limits()), 100, |_, s| s.psi_dot = f64::NAN);
    assert!(got.is_empty(), "{got:?}");
}

fn first_breach(edit: impl FnMut(u64, &mut State)) -> Vec<BreachKind> {
    feed(&mut JointMonitor::new(0, limits()), 300, edit)
}

#[test]
fn position_beyond_the_guard() {
    // Centre latched from the run start (t_run_s = 0 at 140 deg - 0.001 rad).
    let got = first_breach(|k, s| {
        if k == 200 {
            s.q_rad = 140f64.to_radians() + 36f64.to_radians();
        }
    });
    assert_eq!(got, vec![BreachKind::Position]);
    // Reported once per run, not every sample.
    let got = first_breach(|k, s| {
        if k >= 200 {
            s.q_rad = 140f64.to_radians() - 40f64.to_radians();
        }
    });
    assert_eq!(got, vec![BreachKind::Position]);
}

#[test]
fn position_uses_slack_when_the_run_start_was_not_seen() {
    let mut m = JointMonitor::new(0, limits());
    let th = th();
    let mut s = nominal(500); // joined mid-run: configured centre, +1 deg slack
    s.q_rad = 140f64.to_radians() + 35.5f64.to_radians();
    assert!(m.on_sample(&s, 0.0, &th).is_empty());
    s.seq += 1;
    s.q_rad = 140f64.to_radians() + 36.5f64.to_radians();
    assert_eq!(m.on_sample(&s, 0.01, &th)[0].kind, BreachKind::Position);
}

#[test]
fn velocity_current_zeta_and_not_finite() {
    assert_eq!(
        first_breach(|k, s| if k == 50 {
            s.qd_f_rad_s = -7.0
        }),
        vec![BreachKind::Velocity]
    );
    assert_eq!(
        first_breach(|k, s| if k == 50 {
            s.present_current_raw = -601
        }),
        vec![BreachKind::Current]
    );
    assert_eq!(
        first_breach(|k, s| if k == 50 {
            s.zeta = 51.0
        }),
        vec![BreachKind::Zeta]
    );
    assert_eq!(
        first_breach(|k, s| if k == 50 {
            s.q_rad = f64::NAN
        }),
        vec![BreachKind::NotFinite]
    );
    assert_eq!(
        first_breach(|k, s| if k == 50 {
            s.u_cmd = f64::INFINITY
        }),
        vec![BreachKind::NotFinite]
    );
    assert_eq!(
        first_breach(|k, s| if k == 50 {
            s.zeta = f64::NAN
        }),
        vec![BreachKind::NotFinite]
    );
}

#[test]
fn envelope_is_not_checked_outside_a_run() {
    let got = first_breach(|_, s| {
        s.run_state = RunState::Tripped as u8;
        s.q_rad = 0.0;
        s.zeta = 1e6;
    });
    assert!(got.is_empty(), "{got:?}");
}

#[test]
fn lateness_n_samples_over_x_ms_in_the_window() {
    let th = th(); // 100 Hz: late above 5 ms, 5 in a 100-sample window
    assert_eq!(th.lateness_count, 5);
    // 4 late samples: nothing.
    let got = first_breach(|k, s| {
        if k % 30 == 0 && k < 120 {
            s.wake_lateness_ns = 6_000_000
        }
    });
    assert!(got.is_empty(), "{got:?}");
    // 5 late samples within the window.
    let got = first_breach(|k, s| {
        if (100..105).contains(&k) {
            s.wake_lateness_ns = 6_000_000
        }
    });
    assert_eq!(got, vec![BreachKind::Lateness]);
    // Spread wider than the window: nothing.
    let got = first_breach(|k, s| {
        if k % 60 == 0 {
            s.wake_lateness_ns = 6_000_000
        }
    });
    assert!(got.is_empty(), "{got:?}");
}

#[test]
fn overruns_skipped_periods_increments() {
    // 4 skipped periods: nothing; a 5th within the window: breach.
    let got = first_breach(|k, s| s.skipped_periods = if k >= 100 { 4 } else { 0 });
    assert!(got.is_empty(), "{got:?}");
    let got = first_breach(|k, s| {
        s.skipped_periods = if k >= 150 {
            5
        } else if k >= 100 {
            4
        } else {
            0
        }
    });
    assert_eq!(got, vec![BreachKind::Overruns]);
    // A counter that was already high when we attached is not an increment.
    let got = first_breach(|_, s| s.skipped_periods = 1000);
    assert!(got.is_empty(), "{got:?}");
}

#[test]
fn stale_stream_during_a_run() {
    let th = th();
    let mut m = JointMonitor::new(0, limits());
    feed(&mut m, 10, |_, _| {});
    let last = 9.0 / RATE;
    assert!(m.check_stale(last + 0.02, &th).is_none());
    let b = m.check_stale(last + 0.05, &th).expect("stale");
    assert_eq!(b.kind, BreachKind::StaleStream);
    assert!(m.check_stale(last + 0.06, &th).is_none(), "reported once");
    // Not while idle (npidd pauses the stream while arming / pre-centring).
    let mut m = JointMonitor::new(0, limits());
    feed(&mut m, 10, |_, s| s.run_state = RunState::Idle as u8);
    assert!(m.check_stale(last + 5.0, &th).is_none());
}

#[test]
fn seq_gaps_and_restarts_are_counted() {
    let mut m = JointMonitor::new(0, limits());
    feed(&mut m, 100, |k, s| {
        if k >= 50 {
            s.seq += 7
        }
    });
    assert_eq!(m.stats.lost, 7);
    let mut s = nominal(0);
    s.seq = 1;
    m.on_sample(&s, 2.0, &th());
    assert_eq!(m.stats.resets, 1);
}

#[test]
fn liveness_node_dead_gone_silent_and_restart() {
    let mut l = Liveness::new(0.5, 0.03);
    assert_eq!(l.status, Status::Unknown);
    l.beat(0.0);
    assert_eq!(l.evaluate(0.01, NodeSeen::Alive, Some(0.005)), Some(Transition::Up));
    assert_eq!(l.evaluate(0.2, NodeSeen::Alive, Some(0.19)), None);
    // Stream stale but heartbeat fresh: alive (the stale run is a breach, not a death).
    assert_eq!(l.evaluate(0.3, NodeSeen::Alive, Some(0.19)), None);
    // SIGKILL: the node is dead at once.
    assert_eq!(
        l.evaluate(0.31, NodeSeen::Dead, Some(0.30)),
        Some(Transition::Down(DeathCause::NodeDead))
    );
    assert_eq!(l.evaluate(0.32, NodeSeen::Absent, None), None, "reported once");
    // A restarted daemon: node alive and a beat after the death.
    assert_eq!(l.evaluate(1.0, NodeSeen::Alive, Some(0.30)), None, "old evidence does not count");
    l.beat(1.1);
    assert_eq!(l.evaluate(1.1, NodeSeen::Alive, Some(0.30)), Some(Transition::Up));
    // Hung: node alive, no beat past the deadline and no sample.
    assert_eq!(l.evaluate(1.5, NodeSeen::Alive, Some(1.4)), None);
    assert_eq!(
        l.evaluate(1.7, NodeSeen::Alive, Some(1.4)),
        Some(Transition::Down(DeathCause::Silent))
    );
    // Orderly exit after a restart.
    l.beat(2.0);
    assert_eq!(l.evaluate(2.0, NodeSeen::Alive, None), Some(Transition::Up));
    assert_eq!(
        l.evaluate(2.1, NodeSeen::Absent, None),
        Some(Transition::Down(DeathCause::NodeGone))
    );
    // An unanswered Stop.
    l.beat(3.0);
    l.evaluate(3.0, NodeSeen::Alive, None);
    assert_eq!(
        l.declare_dead(DeathCause::StopUnanswered, 3.5),
        Some(Transition::Down(DeathCause::StopUnanswered))
    );
}

#[test]
fn settings_are_range_checked_naming_the_key() {
    let mut t = th();
    t.lateness_ms = -1.0;
    assert!(t.validate().unwrap_err().to_string().contains("lateness_ms"));
    let mut t = th();
    t.lateness_count = t.window + 1;
    assert!(t.validate().unwrap_err().to_string().contains("lateness_count"));
    let mut j = limits();
    j.q_abs_guard_deg = Some(200.0);
    assert!(j.validate().unwrap_err().to_string().contains("q_abs_guard_deg"));
    let mut j = limits();
    j.zeta_abs_max = Some(f64::NAN);
    assert!(j.validate().unwrap_err().to_string().contains("zeta_abs_max"));
}

#[test]
fn the_shipped_sim_config_gives_the_daemon_guards() {
    let path =
        std::path::Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/../../config/npidd-sim.toml"));
    let c = npidd::config::DaemonConfig::load(path).unwrap();
    let s = supervisor::limits::Settings::from_daemon_config(&c);
    s.validate().unwrap();
    assert_eq!(s.joints[0].id, 6);
    assert_eq!(s.joints[0].q_abs_guard_deg, Some(35.0));
    assert!((s.joints[0].centre_rad.to_degrees() - 140.0).abs() < 1e-9);
    assert!((s.thresholds.period_s - 1.0 / 24.0).abs() < 1e-12);
    assert_eq!(s.bus.unwrap().baud, 1_000_000);
}
