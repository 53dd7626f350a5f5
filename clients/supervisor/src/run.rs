//! The supervisor's loop: poll every port each tick (non-blocking), feed the pure monitors and
//! the liveness verdict, and act.

use std::io::Write;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use ::ipc::iceoryx2::node::NodeView;
use ::ipc::iceoryx2::pending_response::PendingResponse;
use ::ipc::iceoryx2::prelude::*;
use ::ipc::iceoryx2::service::port_factory::PortFactory;
use ::ipc::{
    heartbeat_id, ControlClient, ControlKind, ControlRequest, ControlResponse, EventKind,
    EventSubscriber, HeartbeatService, Ipc, RunState, Services, StateSubscriber, TimingSubscriber,
    TripReason,
};

use crate::bus;
use crate::limits::Settings;
use crate::liveness::{DeathCause, Liveness, NodeSeen, Status, Transition};
use crate::metrics::Metrics;
use crate::monitor::{Breach, BreachKind, JointMonitor};

/// Set by SIGTERM/SIGINT.
pub static STOP: AtomicBool = AtomicBool::new(false);

extern "C" fn on_signal(_: libc::c_int) {
    STOP.store(true, Ordering::Relaxed);
}

pub fn install_signal_handlers() {
    // SAFETY: the handler only stores to an atomic.
    unsafe {
        libc::signal(libc::SIGTERM, on_signal as extern "C" fn(libc::c_int) as libc::sighandler_t);
        libc::signal(libc::SIGINT, on_signal as extern "C" fn(libc::c_int) as libc::sighandler_t);
    }
}

#[derive(Debug, Clone, Default)]
pub struct Options {
    /// Do not open the bus when the daemon is dead (report only).
    pub no_takeover: bool,
    /// Exit after the first take-over attempt (0 safe, 3 a joint failed, 4 port locked / open error).
    pub exit_after_takeover: bool,
    /// Publish supervisor findings on the events service (GuardTrip, reason Supervisor, seq 0).
    pub publish_events: bool,
}

type Pending = PendingResponse<Ipc, ControlRequest, (), ControlResponse, ()>;

struct Ports {
    states: Vec<Option<StateSubscriber>>,
    control: Option<ControlClient>,
    heartbeat_svc: Option<HeartbeatService>,
    heartbeat: Option<::ipc::iceoryx2::port::listener::Listener<Ipc>>,
    events: Option<EventSubscriber>,
    timing: Option<TimingSubscriber>,
    event_pub: Option<::ipc::EventPublisher>,
    _events_svc: Option<::ipc::EventsService>,
}

/// Prints one report line on stdout (flushed).
pub fn report(line: std::fmt::Arguments) {
    let mut o = std::io::stdout().lock();
    let _ = writeln!(o, "{line}");
    let _ = o.flush();
}

pub struct Supervisor {
    pub settings: Settings,
    pub opts: Options,
    pub metrics: Arc<Mutex<Metrics>>,
    client: ::ipc::Client,
    ports: Ports,
    monitors: Vec<JointMonitor>,
    live: Liveness,
    t0: Instant,
    last_open_try: Option<f64>,
    last_cleanup: f64,
    pending: Option<(Pending, u64, f64, String)>,
    next_request: u64,
    /// Run id already stopped (one Stop per run).
    stopped_run: Option<u64>,
    /// The take-over is still due for the current death (retries while the lock is held).
    takeover_due: Option<(u32, f64)>,
    exit_code: Option<i32>,
    own_node: String,
}

impl Supervisor {
    pub fn new(
        settings: Settings,
        opts: Options,
        metrics: Arc<Mutex<Metrics>>,
    ) -> Result<Self, String> {
        let services = Services::new(&settings.prefix).map_err(|e| e.to_string())?;
        let node = ::ipc::node::<Ipc>("npid-supervisor").map_err(|e| e.to_string())?;
        let own_node = format!("{:?}", node.id());
        let client = ::ipc::Client::new(&services, node);
        let monitors = settings
            .joints
            .iter()
            .enumerate()
            .map(|(k, j)| JointMonitor::new(k, j.clone()))
            .collect();
        let th = &settings.thresholds;
        let live = Liveness::new(
            th.heartbeat_deadline.as_secs_f64(),
            th.stale_periods as f64 * th.period_s,
        );
        {
            let mut m = metrics.lock().unwrap();
            for j in &settings.joints {
                m.joints.entry(j.name.clone()).or_default();
            }
        }
        let n = settings.joints.len();
        Ok(Supervisor {
            settings,
            opts,
            metrics,
            client,
            ports: Ports {
                states: (0..n).map(|_| None).collect(),
                control: None,
                heartbeat_svc: None,
                heartbeat: None,
                events: None,
                timing: None,
                event_pub: None,
                _events_svc: None,
            },
            monitors,
            live,
            t0: Instant::now(),
            last_open_try: None,
            last_cleanup: 0.0,
            pending: None,
            next_request: 1,
            stopped_run: None,
            takeover_due: None,
            exit_code: None,
            own_node,
        })
    }

    fn now(&self) -> f64 {
        self.t0.elapsed().as_secs_f64()
    }

    fn all_open(&self) -> bool {
        let p = &self.ports;
        p.states.iter().all(Option::is_some)
            && p.control.is_some()
            && p.heartbeat.is_some()
            && p.events.is_some()
            && p.timing.is_some()
    }

    /// Opens what is still missing (clients use Mode::Open: they fail while no daemon created
    /// the service); retried every 250 ms.
    fn open_ports(&mut self, now: f64) {
        if self.all_open() || self.last_open_try.is_some_and(|t| now - t < 0.25) {
            return;
        }
        self.last_open_try = Some(now);
        let c = &self.client;
        for (k, j) in self.settings.joints.iter().enumerate() {
            if self.ports.states[k].is_none() {
                self.ports.states[k] = c.state_subscriber(&j.name).ok();
            }
        }
        if self.ports.control.is_none() {
            self.ports.control = c.control_client_as(::ipc::ClientRole::Supervisor).ok();
        }
        if self.ports.heartbeat.is_none() {
            if let Ok(svc) = c.services.heartbeat(&c.node, ::ipc::Mode::Open) {
                self.ports.heartbeat = svc.listener_builder().create().ok();
                self.ports.heartbeat_svc = Some(svc);
            }
        }
        if self.ports.events.is_none() {
            self.ports.events = c.events_subscriber().ok();
        }
        if self.ports.timing.is_none() {
            self.ports.timing = c.timing_subscriber().ok();
        }
        if self.opts.publish_events && self.ports.event_pub.is_none() {
            if let Ok(svc) = c.services.events(&c.node, ::ipc::Mode::Open) {
                self.ports.event_pub = svc
                    .publisher_builder()
                    .max_loaned_samples(::ipc::PUBLISHER_MAX_LOANED)
                    .backpressure_strategy(BackpressureStrategy::DiscardData)
                    .create()
                    .ok();
                self.ports._events_svc = Some(svc);
            }
        }
    }

    /// The daemon's node among the heartbeat service's nodes (by name, excluding ourselves).
    fn daemon_node(&self) -> NodeSeen {
        let Some(svc) = &self.ports.heartbeat_svc else { return NodeSeen::Absent };
        let names = &self.settings.daemon_nodes;
        let own = &self.own_node;
        let mut seen = NodeSeen::Absent;
        let is_daemon = |v: &dyn Fn() -> (String, Option<String>)| {
            let (id, name) = v();
            &id != own && name.is_some_and(|n| names.contains(&n))
        };
        let _ = svc.nodes(|state| {
            match &state {
                NodeState::Alive(v)
                    if is_daemon(&|| {
                        (
                            format!("{:?}", v.id()),
                            v.details().as_ref().map(|d| d.name().as_str().to_owned()),
                        )
                    }) =>
                {
                    seen = NodeSeen::Alive;
                }
                NodeState::Dead(v)
                    if seen != NodeSeen::Alive
                        && is_daemon(&|| {
                            (
                                format!("{:?}", v.id()),
                                v.details().as_ref().map(|d| d.name().as_str().to_owned()),
                            )
                        }) =>
                {
                    seen = NodeSeen::Dead;
                }
                _ => {}
            }
            CallbackProgression::Continue
        });
        seen
    }

    fn newest_sample(&self) -> Option<f64> {
        self.monitors
            .iter()
            .filter_map(|m| m.last_sample_s())
            .fold(None, |a: Option<f64>, t| Some(a.map_or(t, |a| a.max(t))))
    }

    /// Runs until SIGTERM/SIGINT (or after the take-over with `exit_after_takeover`).
    pub fn run(&mut self) -> i32 {
        let joints: Vec<&str> = self.settings.joints.iter().map(|j| j.name.as_str()).collect();
        report(format_args!(
            "ready prefix={} joints={} pid={}",
            self.settings.prefix,
            joints.join(","),
            std::process::id()
        ));
        let poll = self.settings.thresholds.poll;
        while !STOP.load(Ordering::Relaxed) {
            self.tick();
            if let Some(code) = self.exit_code {
                return code;
            }
            std::thread::sleep(poll);
        }
        report(format_args!("exiting signal=1"));
        0
    }

    /// One pass over every port and rule.
    pub fn tick(&mut self) {
        let now = self.now();
        self.open_ports(now);

        // Heartbeat: BEAT and DEGRADED are signs of life; iceoryx2's own ids are not.
        if let Some(l) = &self.ports.heartbeat {
            let (mut beats, mut degraded) = (0u64, 0u64);
            let _ = l.try_wait(|a| match a.id.as_value() {
                heartbeat_id::BEAT => beats += a.count,
                heartbeat_id::DEGRADED => degraded += a.count,
                _ => {}
            });
            if beats + degraded > 0 {
                self.live.beat(now);
                let mut m = self.metrics.lock().unwrap();
                m.heartbeats += beats + degraded;
                m.degraded_beats += degraded;
            }
        }

        // State streams.
        let th = self.settings.thresholds.clone();
        let mut breaches: Vec<Breach> = Vec::new();
        for k in 0..self.monitors.len() {
            let Some(sub) = &self.ports.states[k] else { continue };
            loop {
                let s = match sub.receive() {
                    Ok(Some(s)) => *s.payload(),
                    _ => break,
                };
                let mon = &mut self.monitors[k];
                let prev_state = mon.last_run_state();
                breaches.extend(mon.on_sample(&s, now, &th));
                let mut m = self.metrics.lock().unwrap();
                let name = mon.limits.name.clone();
                let jm = m.joints.entry(name).or_default();
                jm.lateness.observe(s.wake_lateness_ns as f64 * 1e-9);
                jm.samples = mon.stats.samples;
                jm.lost = mon.stats.lost;
                jm.overruns = mon.stats.overruns;
                jm.bus_errors = s.bus_errors as u64;
                jm.run_state = s.run_state().ok();
                jm.trip_reason = s.trip_reason().ok();
                if jm.run_state == Some(RunState::Tripped)
                    && prev_state.is_some()
                    && prev_state != Some(RunState::Tripped)
                {
                    let r = s.trip_reason().map(TripReason::name).unwrap_or("unknown");
                    Metrics::count(&mut m.daemon_trips, r);
                    drop(m);
                    report(format_args!(
                        "daemon_trip joint={} reason={} run_id={}",
                        mon.limits.name, r, s.run_id
                    ));
                }
            }
        }
        for mon in &mut self.monitors {
            if let Some(b) = mon.check_stale(now, &th) {
                breaches.push(b);
            }
        }

        // Events and timing (for reports and metrics).
        if let Some(sub) = &self.ports.events {
            while let Ok(Some(e)) = sub.receive() {
                let e = *e.payload();
                if e.seq == 0 {
                    continue; // ours (or another supervisor's)
                }
                if matches!(
                    e.kind(),
                    Ok(EventKind::GuardTrip
                        | EventKind::BusFault
                        | EventKind::RunEnded
                        | EventKind::ClientCommand)
                ) {
                    report(format_args!(
                        "event kind={} reason={} joint={} value={} detail={:?}",
                        e.kind().map(|k| k.name()).unwrap_or("?"),
                        e.reason_name().unwrap_or("-"),
                        e.joint,
                        e.value,
                        e.detail()
                    ));
                }
            }
        }
        if let Some(sub) = &self.ports.timing {
            while let Ok(Some(t)) = sub.receive() {
                self.metrics.lock().unwrap().timing_overruns = t.payload().overruns;
            }
        }

        for b in breaches {
            self.on_breach(b, now);
        }

        self.poll_pending(now);

        // Liveness.
        let node = self.daemon_node();
        let newest = self.newest_sample();
        let tr = self.live.evaluate(now, node, newest);
        self.on_transition(tr, now);

        if let Some((attempt, at)) = self.takeover_due {
            if now >= at {
                self.takeover(attempt, now);
            }
        }

        if now - self.last_cleanup > 2.0 {
            self.cleanup(now);
        }
    }

    fn cleanup(&mut self, now: f64) {
        self.last_cleanup = now;
        if let Ok(r) = ::ipc::cleanup_dead_nodes(self.client.node.config()) {
            if !r.cleaned.is_empty() {
                self.metrics.lock().unwrap().dead_nodes_cleaned += r.cleaned.len() as u64;
                let names: Vec<String> =
                    r.cleaned.iter().map(|(n, p)| format!("{n}:{p}")).collect();
                report(format_args!("cleanup dead_nodes={}", names.join(",")));
            }
        }
    }

    fn action(&self, a: &str) {
        Metrics::count(&mut self.metrics.lock().unwrap().actions, a);
    }

    fn on_breach(&mut self, b: Breach, now: f64) {
        let joint = self.settings.joints[b.joint].name.clone();
        Metrics::count(&mut self.metrics.lock().unwrap().breaches, b.kind.name());
        let running = b.run_state == Some(RunState::Running);
        let act = running
            && self.live.status == Status::Alive
            && self.stopped_run != Some(b.run_id)
            && self.pending.is_none();
        report(format_args!(
            "breach joint={joint} kind={} value={:.4} limit={:.4} run_id={} run_state={} action={} detail={:?}",
            b.kind.name(),
            b.value,
            b.limit,
            b.run_id,
            b.run_state.map(|s| s.name()).unwrap_or("?"),
            if act {
                "stop"
            } else if self.live.status != Status::Alive {
                "none(daemon not alive)"
            } else if running {
                "none(stop already sent)"
            } else {
                "none(not running)"
            },
            b.detail
        ));
        if self.opts.publish_events {
            if let Some(p) = &self.ports.event_pub {
                let mut e = ::ipc::Event::new(EventKind::GuardTrip, b.joint as u8, b.run_id);
                e.seq = 0;
                e.reason = TripReason::Supervisor as u8;
                e.value = b.value;
                ::ipc::write_text(
                    &mut e.detail,
                    &format!("supervisor {}: {}", b.kind.name(), b.detail),
                );
                let _ = p.send_copy(e);
            }
        }
        if act {
            self.send_stop(b.run_id, format!("{joint} {}", b.kind.name()), now);
        }
    }

    fn send_stop(&mut self, run_id: u64, reason: String, now: f64) {
        let Some(c) = &self.ports.control else {
            report(format_args!("stop failed reason={reason:?} error=\"no control service\""));
            return;
        };
        let id = self.next_request;
        self.next_request += 1;
        let req = ControlRequest::new(ControlKind::Stop, id);
        match c.send_copy(req) {
            Ok(p) => {
                self.action("stop_sent");
                self.stopped_run = Some(run_id);
                report(format_args!("stop sent request_id={id} run_id={run_id} reason={reason:?}"));
                self.pending = Some((p, id, now, reason));
            }
            Err(e) => {
                self.action("stop_send_failed");
                report(format_args!("stop failed request_id={id} reason={reason:?} error={e:?}"));
            }
        }
    }

    fn poll_pending(&mut self, now: f64) {
        let Some((p, id, sent, _)) = &self.pending else { return };
        let (id, sent) = (*id, *sent);
        match p.receive() {
            Ok(Some(r)) => {
                let r = *r.payload();
                let ok = r.ok == 1;
                // A refusal (e.g. NotRunning: the daemon already tripped) is still an answer.
                self.action(if ok { "stop_acked" } else { "stop_refused" });
                report(format_args!(
                    "stop answered request_id={id} ok={} refusal={} run_state={} latency_ms={:.1} detail={:?}",
                    r.ok,
                    r.refusal().map(|x| x.name()).unwrap_or("?"),
                    r.run_state().map(|x| x.name()).unwrap_or("?"),
                    (now - sent) * 1e3,
                    r.detail()
                ));
                self.pending = None;
            }
            _ => {
                if now - sent > self.settings.thresholds.stop_timeout.as_secs_f64() {
                    self.action("stop_timeout");
                    report(format_args!("stop unanswered request_id={id} after_ms={:.0}: treating the daemon as dead", (now - sent) * 1e3));
                    self.pending = None;
                    let tr = self.live.declare_dead(DeathCause::StopUnanswered, now);
                    self.on_transition(tr, now);
                }
            }
        }
    }

    fn on_transition(&mut self, tr: Option<Transition>, now: f64) {
        match tr {
            None => {}
            Some(Transition::Up) => {
                self.metrics.lock().unwrap().daemon_alive = true;
                self.takeover_due = None;
                self.stopped_run = None;
                report(format_args!("daemon alive"));
            }
            Some(Transition::Down(cause)) => {
                let last_life = [self.live.last_beat_s(), self.newest_sample()]
                    .into_iter()
                    .flatten()
                    .fold(f64::NAN, f64::max);
                let silent = if last_life.is_finite() { now - last_life } else { f64::NAN };
                {
                    let mut m = self.metrics.lock().unwrap();
                    m.daemon_alive = false;
                    Metrics::count(&mut m.daemon_deaths, cause.name());
                    m.last_detection_s = if silent.is_finite() { silent } else { 0.0 };
                }
                report(format_args!(
                    "daemon dead cause={} silent_ms={:.1}",
                    cause.name(),
                    silent * 1e3
                ));
                self.cleanup(now);
                if self.settings.bus.is_some() && !self.opts.no_takeover {
                    self.takeover_due = Some((0, now));
                } else {
                    report(format_args!(
                        "takeover skipped reason={}",
                        if self.opts.no_takeover { "--no-takeover" } else { "no bus configured" }
                    ));
                    if self.opts.exit_after_takeover {
                        self.exit_code = Some(4);
                    }
                }
            }
        }
    }

    fn takeover(&mut self, attempt: u32, now: f64) {
        let Some(b) = self.settings.bus.clone() else { return };
        let joints: Vec<(String, u8, dynamixel::sequence::SafeState)> =
            self.settings.joints.iter().map(|j| (j.name.clone(), j.id, j.safe)).collect();
        let t = Instant::now();
        // A daemon (restarted, or reconnecting) holds the prefix: the bus is its, not ours.
        let prefix_holder = npidd::prefix_lock::holder(&b.lock_dir, &self.settings.prefix);
        let r = match prefix_holder {
            Ok(Some(pid)) => Err(bus::TakeoverError::PrefixHeld(pid)),
            _ => bus::make_bus_safe(&b.port, b.baud, b.margin, &joints, 3),
        };
        match r {
            Ok(outcomes) => {
                let all_ok = outcomes.iter().all(|o| o.result.is_ok());
                for o in &outcomes {
                    report(format_args!(
                        "safe joint={} id={} result={}",
                        o.name,
                        o.id,
                        match &o.result {
                            Ok(()) => "ok".to_string(),
                            Err(e) => format!("error({e})"),
                        }
                    ));
                }
                self.action(if all_ok { "takeover_ok" } else { "takeover_failed" });
                report(format_args!(
                    "takeover port={} result={} took_ms={:.1}",
                    b.port.display(),
                    if all_ok { "ok" } else { "failed" },
                    t.elapsed().as_secs_f64() * 1e3
                ));
                self.takeover_due = None;
                if self.opts.exit_after_takeover {
                    self.exit_code = Some(if all_ok { 0 } else { 3 });
                }
            }
            Err(e) => {
                let locked =
                    matches!(e, bus::TakeoverError::Locked | bus::TakeoverError::PrefixHeld(_));
                self.action(if locked { "takeover_port_locked" } else { "takeover_open_failed" });
                report(format_args!(
                    "takeover port={} result={} attempt={} error={:?}",
                    b.port.display(),
                    if locked { "locked" } else { "open_failed" },
                    attempt + 1,
                    e.to_string()
                ));
                // The lock of a dying process is released at its exit; retry for a few seconds.
                if attempt + 1 < 10 {
                    self.takeover_due = Some((attempt + 1, now + 0.5));
                } else {
                    self.takeover_due = None;
                    if self.opts.exit_after_takeover {
                        self.exit_code = Some(4);
                    }
                }
            }
        }
    }
}

#[allow(dead_code)]
fn _assert_kinds() -> [BreachKind; 8] {
    BreachKind::ALL
}

pub fn default_poll() -> Duration {
    Duration::from_millis(5)
}
