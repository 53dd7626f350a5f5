//! The IPC thread (normal priority): owns every iceoryx2 port. It drains the RT thread's rings
//! into the services, serves control requests (validating and building run plans here, where
//! allocation and error text are fine), forwards setpoints, publishes timing statistics once a
//! second, beats the heartbeat and the systemd watchdog while the cycle advances, and persists
//! trips. A slow, dead or misbehaving client can only delay this thread, never the cycle.

use std::sync::atomic::Ordering;
use std::sync::Arc;
use std::time::{Duration, Instant};

use ipc::{
    ControlKind, ControlResponse, Event, EventKind, ParamKey, RefusalReason, RunState, Services,
    Timing,
};
use npid::config::Config;

use crate::messages::{RtCommand, SetpointMsg, StateMsg};
use crate::notify::Notifier;
use crate::plan::{self, RunPlan};
use crate::rt::clock::MonoTime;
use crate::rt::ring;
use crate::rt::stats::StatsReader;
use crate::rt_loop::Health;
use crate::trip_file::{PersistedTrip, TripFile};

type ActiveRequest = ipc::iceoryx2::active_request::ActiveRequest<
    ipc::Ipc,
    ipc::ControlRequest,
    (),
    ControlResponse,
    (),
>;

pub struct IpcPorts {
    pub state_rx: ring::Consumer<StateMsg>,
    pub event_rx: ring::Consumer<Event>,
    pub reply_rx: ring::Consumer<ControlResponse>,
    pub setpoint_tx: ring::Producer<SetpointMsg>,
    pub cmd_tx: rtrb::Producer<RtCommand>,
    pub garbage_rx: rtrb::Consumer<Box<RunPlan>>,
    pub stats: StatsReader,
    pub health: Arc<Health>,
}

pub struct IpcSetup {
    pub prefix: String,
    pub joints: Vec<String>,
    pub configs: Vec<Config>,
    pub files: Vec<String>,
    pub trip_file: TripFile,
    pub notifier: Notifier,
}

/// How long a client waits before being told the outcome is unknown (pre-centring several joints
/// with retries takes tens of seconds). A queued command is never withdrawn.
const COMMAND_TIMEOUT: Duration = Duration::from_secs(300);

/// Opens the services; the error text says why (e.g. another daemon on the prefix).
pub fn open(setup: &IpcSetup) -> Result<ipc::Daemon, String> {
    let services =
        Services::new(&setup.prefix).map_err(|e| format!("ipc prefix `{}`: {e}", setup.prefix))?;
    let node = ipc::node::<ipc::Ipc>("npidd").map_err(|e| format!("iceoryx2 node: {e}"))?;
    let names: Vec<&str> = setup.joints.iter().map(String::as_str).collect();
    ipc::Daemon::open(&services, node, &names)
        .map_err(|e| format!("iceoryx2 services under `{}`: {e}", setup.prefix))
}

pub fn run(daemon: ipc::Daemon, mut setup: IpcSetup, mut p: IpcPorts) {
    // (internal id, the client's request id, since, the request to answer).
    let mut pending: Vec<(u64, u64, Instant, ActiveRequest)> = Vec::new();
    let mut next_internal_id: u64 = 1 << 63;
    let mut last_timing = Instant::now();
    let mut last_beat = Instant::now();
    let mut last_cycles = 0u64;
    let mut timing_seq = 0u64;
    let mut seen_trip = p.health.trip_seq.load(Ordering::Acquire);
    let mut seen_clear = p.health.clear_seq.load(Ordering::Acquire);
    let watchdog = Notifier::watchdog_interval().map(|d| d / 2);
    let mut last_watchdog = Instant::now();
    loop {
        let rt_done = p.health.done.load(Ordering::Relaxed);
        // States: everything the RT thread produced.
        while let Some(m) = p.state_rx.pop() {
            if let Some(j) = daemon.joints.get(m.joint as usize) {
                let _ = j.state.send_copy(m.state);
            }
        }
        while let Some(e) = p.event_rx.pop() {
            // Causes go to stderr (the journal) too, not only to subscribers.
            match e.kind() {
                Ok(
                    k @ (EventKind::GuardTrip
                    | EventKind::BusLost
                    | EventKind::BusFault
                    | EventKind::ForeignWrite
                    | EventKind::UnexpectedMotion
                    | EventKind::ForeignOpener
                    | EventKind::SafeStateUnverified),
                ) => tracing::warn!(value = e.value, "{k}: {}", e.detail()),
                Ok(
                    k @ (EventKind::BusRecovered
                    | EventKind::SafeStateVerified
                    | EventKind::TripCleared),
                ) => {
                    tracing::info!("{k}: {}", e.detail())
                }
                _ => {}
            }
            if e.is_lifecycle() {
                let _ = daemon.lifecycle.send_copy(e);
            }
            let _ = daemon.events.send_copy(e);
        }
        // Trips are persisted from the RT thread's atomics, which cannot be lost like events.
        let trip_seq = p.health.trip_seq.load(Ordering::Acquire);
        if trip_seq != seen_trip {
            seen_trip = trip_seq;
            let h = &p.health;
            let joint = h.trip_joint.load(Ordering::Relaxed);
            let value = f64::from_bits(h.trip_value_bits.load(Ordering::Relaxed));
            let t = PersistedTrip {
                joint: setup.joints.get(joint as usize).cloned().unwrap_or_else(|| "all".into()),
                reason: ipc::TripReason::try_from(h.trip_reason.load(Ordering::Relaxed))
                    .map_or("unknown".into(), |r| r.name().to_string()),
                value: value.is_finite().then_some(value),
                limit: None,
                run_id: h.trip_run_id.load(Ordering::Relaxed),
                at_unix_s: std::time::SystemTime::now()
                    .duration_since(std::time::UNIX_EPOCH)
                    .map_or(0.0, |d| d.as_secs_f64()),
            };
            if let Err(err) = setup.trip_file.store(&t) {
                tracing::error!("cannot persist the trip to {:?}: {err}", setup.trip_file.path());
            }
        }
        let clear_seq = p.health.clear_seq.load(Ordering::Acquire);
        if clear_seq != seen_clear {
            seen_clear = clear_seq;
            if let Err(err) = setup.trip_file.clear() {
                tracing::error!("cannot remove the trip file {:?}: {err}", setup.trip_file.path());
            }
        }
        // Replies from the RT thread answer pending requests.
        while let Some(r) = p.reply_rx.pop() {
            if let Some(i) = pending.iter().position(|(id, _, _, _)| *id == r.request_id) {
                let (_, client_id, _, active) = pending.swap_remove(i);
                let _ = active.send_copy(ControlResponse { request_id: client_id, ..r });
            }
        }
        let now = Instant::now();
        let state_now = RunState::try_from(p.health.run_state.load(Ordering::Relaxed))
            .unwrap_or(RunState::Idle);
        pending.retain(|(_, client_id, since, active)| {
            if now.duration_since(*since) > COMMAND_TIMEOUT {
                let _ = active.send_copy(ControlResponse::refused(*client_id, RefusalReason::Busy, state_now, "no answer yet: the outcome is unknown, the command may still run; check the status"));
                false
            } else {
                true
            }
        });
        // New requests, from every client role's control service (the general one first; a
        // foreign client flooding it cannot starve the others: each is drained to empty).
        for (_, server) in &daemon.controls {
            while let Ok(Some(active)) = server.receive() {
                let req = *active.payload();
                let state = RunState::try_from(p.health.run_state.load(Ordering::Relaxed))
                    .unwrap_or(RunState::Idle);
                // The client's request_id is echoed; internally a unique id matches replies.
                let id = next_internal_id;
                next_internal_id += 1;
                let refuse = |reason: RefusalReason, detail: &str| {
                    ControlResponse::refused(req.request_id, reason, state, detail)
                };
                if rt_done {
                    let _ =
                        active.send_copy(refuse(RefusalReason::BusDown, "the daemon is stopping"));
                    continue;
                }
                let cmd = match req.kind() {
                    Err(k) => {
                        let _ = active.send_copy(refuse(
                            RefusalReason::BadRequest,
                            &format!("control kind {k} is undefined"),
                        ));
                        continue;
                    }
                    Ok(ControlKind::Status) => RtCommand::Status { request_id: id },
                    Ok(ControlKind::Arm) => RtCommand::Arm { request_id: id },
                    Ok(ControlKind::Disarm) => RtCommand::Disarm { request_id: id },
                    Ok(ControlKind::Stop) => RtCommand::Stop { request_id: id },
                    Ok(ControlKind::ClearTrip) => RtCommand::ClearTrip { request_id: id },
                    Ok(ControlKind::SetParams) => {
                        let r = set_params(&mut setup, &req);
                        let resp = match r {
                            Ok(()) => {
                                let mut ok = ControlResponse::accepted(req.request_id, state, 0);
                                ipc::write_text(
                                    &mut ok.detail,
                                    "accepted: applies from the next run",
                                );
                                let mut ev = Event::new(EventKind::ParamsChanged, req.joint, 0);
                                ev.t_mono_ns = MonoTime::now().as_nanos();
                                ev.value = req.param_count as f64;
                                let _ = daemon.events.send_copy(ev);
                                ok
                            }
                            Err(e) => refuse(e.reason, &e.detail),
                        };
                        let _ = active.send_copy(resp);
                        continue;
                    }
                    Ok(ControlKind::StartRun) => {
                        match plan::plan_for(&setup.configs, &setup.files, &req) {
                            Ok(plan) => RtCommand::Start { request_id: id, plan: Box::new(plan) },
                            Err(e) => {
                                let _ = active.send_copy(refuse(e.reason, &e.detail));
                                continue;
                            }
                        }
                    }
                };
                match p.cmd_tx.push(cmd) {
                    Ok(()) => pending.push((id, req.request_id, Instant::now(), active)),
                    Err(_) => {
                        let _ = active
                            .send_copy(refuse(RefusalReason::Busy, "too many commands in flight"));
                    }
                }
            }
        }
        // Setpoints.
        for (k, j) in daemon.joints.iter().enumerate() {
            for sub in &j.setpoints {
                while let Ok(Some(s)) = sub.receive() {
                    p.setpoint_tx.push(SetpointMsg { joint: k as u8, setpoint: *s.payload() });
                }
            }
        }
        while let Ok(old) = p.garbage_rx.pop() {
            drop(old);
        }
        // Once a second: timing statistics.
        if now.duration_since(last_timing) >= Duration::from_secs(1) {
            let window = now.duration_since(last_timing).as_secs_f64();
            last_timing = now;
            if let Some(s) = p.stats.recv() {
                timing_seq += 1;
                let total = p.stats.total();
                let t = Timing {
                    seq: timing_seq,
                    t_mono_ns: MonoTime::now().as_nanos(),
                    window_s: window,
                    lateness_p50_ns: s.lateness.p50_ns as i64,
                    lateness_p99_ns: s.lateness.p99_ns as i64,
                    lateness_p999_ns: s.lateness.p999_ns as i64,
                    lateness_max_ns: s.lateness.max_ns as i64,
                    cycle_p50_ns: s.cycle.p50_ns,
                    cycle_p99_ns: s.cycle.p99_ns,
                    cycle_max_ns: s.cycle.max_ns,
                    bus_p50_ns: s.bus.p50_ns,
                    bus_p99_ns: s.bus.p99_ns,
                    bus_max_ns: s.bus.max_ns,
                    overruns: total.overruns,
                    cycles: total.cycles,
                };
                let _ = daemon.timing.send_copy(t);
            }
        }
        // Heartbeat and systemd watchdog only while the cycle advances.
        let cycles = p.health.cycles.load(Ordering::Relaxed);
        if now.duration_since(last_beat) >= Duration::from_millis(100) {
            last_beat = now;
            // Advancing cycles, or a bus sequence blocking them on purpose (pre-centring,
            // reconnecting): the daemon works as designed.
            let advancing = cycles != last_cycles || p.health.busy.load(Ordering::Relaxed);
            last_cycles = cycles;
            if advancing {
                let _ = daemon.beat();
                if let Some(w) = watchdog {
                    if now.duration_since(last_watchdog) >= w {
                        setup.notifier.send("WATCHDOG=1");
                        last_watchdog = now;
                    }
                }
            }
            let _ = daemon.update_connections();
        }
        if rt_done && p.state_rx.is_empty() && p.event_rx.is_empty() {
            break;
        }
        std::thread::sleep(Duration::from_millis(1));
    }
}

fn set_params(setup: &mut IpcSetup, req: &ipc::ControlRequest) -> Result<(), plan::Refusal> {
    let mut params = Vec::new();
    for p in req.params() {
        let k = ParamKey::try_from(p.key).map_err(|k| {
            plan::Refusal::new(RefusalReason::UnknownKey, format!("parameter key {k} is undefined"))
        })?;
        params.push((k, p.value));
    }
    if params.is_empty() {
        return Err(plan::Refusal::new(RefusalReason::BadRequest, "no parameters given"));
    }
    let joints: Vec<usize> = if req.joint == ipc::ALL_JOINTS {
        (0..setup.configs.len()).collect()
    } else if (req.joint as usize) < setup.configs.len() {
        vec![req.joint as usize]
    } else {
        return Err(plan::Refusal::new(
            RefusalReason::UnknownJoint,
            format!("joint index {} (the daemon has {})", req.joint, setup.configs.len()),
        ));
    };
    // All or nothing.
    let mut updated = Vec::new();
    for &k in &joints {
        updated.push((k, plan::apply_params(&setup.configs[k], &params, &setup.files[k])?));
    }
    for (k, c) in updated {
        setup.configs[k] = c;
    }
    Ok(())
}
