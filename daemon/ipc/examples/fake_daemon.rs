//! A stand-in for npidd's IPC side, for interop tests of clients (Python mirror, tools):
//! publishes one `State` per joint at `--rate` Hz (default 100) with a synthetic sine, events
//! (DaemonStarted, RunStarted, and RunEnded at exit), 1 Hz timing, heartbeats, and answers every
//! control request with an `ok` Status.
//!
//! `fake_daemon --prefix P [--joint NAME]... [--rate HZ] [--duration S]
//!              [--idle S] [--run-length S] [--runs N] [--skip-seq N]...
//!              [--stall-after S] [--breach-after S]`
//! Prints `ready prefix=P joints=a,b` on stdout once every service exists; exits 0 on SIGTERM,
//! SIGINT or after `--duration`.
//!
//! Without the run options it runs one run (run_id 1, Running) from start to exit, as before.
//! For loggers: `--idle S` publishes Idle samples (run_id 0) for S s before each run;
//! `--run-length S` ends each run after S s (a Stopped sample, then RunEnded); `--runs N` runs
//! N runs with run_id 1..=N (then Stopped samples until exit); `--skip-seq N` (repeatable)
//! consumes seq N of every joint without publishing it, a gap a subscriber must report.
//!
//! For supervisor tests: `--stall-after S` stops publishing state and heartbeats after S seconds
//! (the process stays alive and keeps answering control requests); `--breach-after S` publishes
//! q 60 deg from the 140 deg centre after S seconds while running. A Stop request is logged as
//! `control Stop request_id=N` on stdout, answered ok, and ends the run (Stopped).

use std::io::Write;
use std::time::{Duration, Instant};

use ::ipc::iceoryx2::prelude::{NodeBuilder, NodeName, SignalHandlingMode};
use ::ipc::*;

fn usage() -> ! {
    eprintln!("usage: fake_daemon --prefix P [--joint NAME]... [--rate HZ] [--duration S] [--idle S] [--run-length S] [--runs N] [--skip-seq N]... [--stall-after S] [--breach-after S]");
    std::process::exit(2)
}

fn main() {
    let mut prefix = None;
    let mut joints: Vec<String> = Vec::new();
    let mut rate = 100.0f64;
    let mut duration = f64::INFINITY;
    let mut stall_after = f64::INFINITY;
    let mut breach_after = f64::INFINITY;
    let mut idle = 0.0f64;
    let mut run_length = f64::INFINITY;
    let mut runs = 1u64;
    let mut skip: Vec<u64> = Vec::new();
    let mut args = std::env::args().skip(1);
    while let Some(a) = args.next() {
        let mut val = || args.next().unwrap_or_else(|| usage());
        match a.as_str() {
            "--prefix" => prefix = Some(val()),
            "--joint" => joints.push(val()),
            "--rate" => rate = val().parse().unwrap_or_else(|_| usage()),
            "--duration" => duration = val().parse().unwrap_or_else(|_| usage()),
            "--stall-after" => stall_after = val().parse().unwrap_or_else(|_| usage()),
            "--breach-after" => breach_after = val().parse().unwrap_or_else(|_| usage()),
            "--idle" => idle = val().parse().unwrap_or_else(|_| usage()),
            "--run-length" => run_length = val().parse().unwrap_or_else(|_| usage()),
            "--runs" => runs = val().parse().unwrap_or_else(|_| usage()),
            "--skip-seq" => skip.push(val().parse().unwrap_or_else(|_| usage())),
            _ => usage(),
        }
    }
    let Some(prefix) = prefix else { usage() };
    if joints.is_empty() {
        joints.push("wrist".into());
    }
    // Written so that NaN fails every check.
    let valid = (rate > 0.0 && rate <= 10_000.0) && idle >= 0.0 && run_length > 0.0 && runs > 0;
    if !valid {
        usage()
    }
    let services = Services::new(&prefix).unwrap_or_else(|e| {
        eprintln!("{e}");
        std::process::exit(2)
    });

    // iceoryx2 handles SIGTERM/SIGINT here so that `node.wait` returns and every port is
    // dropped cleanly (npidd itself uses `ipc::node`, which leaves signals to the process).
    let node = NodeBuilder::new()
        .name(&NodeName::new("npid-ipc-fake").unwrap())
        .signal_handling_mode(SignalHandlingMode::HandleTerminationRequests)
        .create::<Ipc>()
        .expect("create node");
    let jrefs: Vec<&str> = joints.iter().map(String::as_str).collect();
    let d = Daemon::open(&services, node, &jrefs).unwrap_or_else(|e| {
        eprintln!("fake_daemon: {e}");
        std::process::exit(1)
    });

    let t0 = Instant::now();
    let mono = |t: Instant| t.duration_since(t0).as_nanos() as u64 + 1_000_000_000;
    let mut event_seq = 0u64;
    let send_event = |d: &Daemon, seq: &mut u64, mut ev: Event| {
        *seq += 1;
        ev.seq = *seq;
        ev.t_mono_ns = mono(Instant::now());
        let _ = d.events.send_copy(ev);
    };
    let mut ev = Event::new(EventKind::DaemonStarted, ALL_JOINTS, 0);
    write_text(&mut ev.detail, "fake_daemon");
    send_event(&d, &mut event_seq, ev);
    // The run schedule: run k (1-based) starts at k * idle + (k - 1) * run_length.
    let mut run_id = 0u64;
    let mut running = false;
    let mut run_t0 = 0.0f64;
    let mut stopped_pending = false;

    if idle == 0.0 {
        // As before the run options existed: run 1 starts before `ready`.
        run_id = 1;
        running = true;
        let mut ev = Event::new(EventKind::RunStarted, 0, run_id);
        write_text(&mut ev.detail, "sine 10 deg 0.5 Hz");
        send_event(&d, &mut event_seq, ev);
    }
    println!("ready prefix={} joints={}", prefix, joints.join(","));
    let _ = std::io::stdout().flush();

    let period = Duration::from_secs_f64(1.0 / rate);
    let mut seq = vec![0u64; joints.len()];
    let mut k: u64 = 0;
    let mut last_beat = Instant::now();
    let mut last_timing = Instant::now();
    let mut timing_seq = 0u64;
    let center = 140f64.to_radians();
    loop {
        let now = Instant::now();
        let t = now.duration_since(t0).as_secs_f64();
        if t >= duration {
            break;
        }
        let stalled = t >= stall_after;
        if running && t - run_t0 >= run_length {
            running = false;
            stopped_pending = true;
        }
        let next_start = if run_id == 0 {
            idle
        } else {
            run_id as f64 * run_length + (run_id + 1) as f64 * idle
        };
        if !running && !stopped_pending && run_id < runs && t >= next_start {
            run_id += 1;
            running = true;
            run_t0 = t;
            let mut ev = Event::new(EventKind::RunStarted, 0, run_id);
            write_text(&mut ev.detail, "sine 10 deg 0.5 Hz");
            send_event(&d, &mut event_seq, ev);
        }
        let run_state = match (running, run_id) {
            (true, _) => RunState::Running,
            (false, 0) => RunState::Idle,
            (false, _) => RunState::Stopped,
        };
        let t_run = if running || stopped_pending { t - run_t0 } else { f64::NAN };
        for (i, j) in d.joints.iter().enumerate() {
            if stalled {
                break;
            }
            seq[i] += 1;
            while skip.contains(&seq[i]) {
                seq[i] += 1;
            }
            let q_ref = center + 10f64.to_radians() * (std::f64::consts::TAU * 0.5 * t).sin();
            let q = if t >= breach_after && running {
                center + 60f64.to_radians()
            } else {
                q_ref - 0.001
            };
            // A current that follows the sine (for plots), about the fixed 2.125 offset.
            let goal = 2.125 + 20.0 * (std::f64::consts::TAU * 0.5 * t).cos();
            let s = State {
                seq: seq[i],
                run_id,
                t_mono_ns: mono(now),
                t_run_s: t_run,
                q_ref_rad: q_ref,
                qd_ref_rad_s: 0.0,
                q_rad: q,
                qd_raw_rad_s: 0.0,
                qd_f_rad_s: 0.0,
                e_rad: q_ref - q,
                e_dot_rad_s: 0.0,
                e_int: 0.0,
                psi: 0.1,
                psi_dot: f64::NAN, // a law that does not produce it: published as NaN
                kappa_delta: 0.5,
                nussbaum_n: 1.0,
                zeta: if t_run.is_finite() { 0.2 + 0.01 * t_run } else { 0.2 },
                zeta_dot: 0.0,
                psi_hat_norm: 0.3,
                u_raw: 0.01,
                u_cmd: 0.01,
                u_aux: 0.0,
                u_fric: 0.0,
                tail_activation: 0.0,
                current_from_u_raw: 2.1,
                goal_current_raw: goal,
                wake_lateness_ns: 1000,
                cycle_time_ns: 50_000,
                bus_time_ns: 40_000,
                present_velocity_raw: 0,
                present_position_raw: (q * 4096.0 / std::f64::consts::TAU) as i32,
                skipped_periods: 0,
                bus_errors: 0,
                goal_current_register: goal.round() as i16,
                present_current_raw: (goal * 0.9).round() as i16,
                saturated: 0,
                run_state: run_state as u8,
                trip_reason: TripReason::None as u8,
                alert: 0,
                ..State::default()
            };
            if let Err(e) = j.state.send_copy(s) {
                eprintln!("fake_daemon: publish: {e:?}");
            }
        }
        if stopped_pending {
            // The Stopped sample is out: now the event (a daemon publishes state, then events).
            stopped_pending = false;
            let mut ev = Event::new(EventKind::RunEnded, 0, run_id);
            ev.reason = TripReason::None as u8;
            send_event(&d, &mut event_seq, ev);
        }
        for (_, server) in &d.controls {
            while let Ok(Some(req)) = server.receive() {
                if req.payload().kind() == Ok(ControlKind::Stop) {
                    println!("control Stop request_id={}", req.payload().request_id);
                    let _ = std::io::stdout().flush();
                    if running {
                        running = false;
                        stopped_pending = true;
                        runs = run_id; // no further runs after a stop
                    }
                }
                let rs = match (running, run_id) {
                    (true, _) => RunState::Running,
                    (false, 0) => RunState::Idle,
                    (false, _) => RunState::Stopped,
                };
                let r = ControlResponse::accepted(req.payload().request_id, rs, run_id);
                let _ = req.send_copy(r);
            }
        }
        if !stalled && last_beat.elapsed() >= qos::HEARTBEAT_PERIOD {
            let _ = d.beat();
            let _ = d.update_connections();
            last_beat = Instant::now();
        }
        if last_timing.elapsed() >= Duration::from_secs(1) {
            timing_seq += 1;
            let tm = Timing {
                seq: timing_seq,
                t_mono_ns: mono(Instant::now()),
                window_s: last_timing.elapsed().as_secs_f64(),
                cycles: k,
                ..Timing::default()
            };
            let _ = d.timing.send_copy(tm);
            last_timing = Instant::now();
        }
        k += 1;
        let next = t0 + period.mul_f64(k as f64);
        let wait = next.saturating_duration_since(Instant::now());
        if d.node.wait(wait).is_err() {
            break;
        }
    }
    if running {
        let mut ev = Event::new(EventKind::RunEnded, 0, run_id);
        ev.reason = TripReason::None as u8;
        send_event(&d, &mut event_seq, ev);
    }
    send_event(&d, &mut event_seq, Event::new(EventKind::DaemonStopping, ALL_JOINTS, run_id));
}
