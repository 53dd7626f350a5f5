//! The RT thread: owns the bus, runs the cycle at absolute deadlines, and the run lifecycle
//! (idle -> armed -> running -> stopped | tripped). It talks to the rest of the process only
//! through lock-free rings and atomics.
//!
//! Steady-state cycles allocate nothing (tests/daemon_alloc.rs); commands (arm, start, clear) are
//! handled between cycles and may block on the bus for the pre-centring, after which the
//! schedule is re-based so the pause is not counted as an overrun.
//!
//! Safety under faults (issue 8): the safe state is a verified postcondition (written, read
//! back, retried until it holds, also while the bus is away); while not driving, every cycle
//! reads the [`WATCH_BLOCK`](dynamixel::control_table::WATCH_BLOCK) so a foreign write or an
//! unexpected motion is an event and is made safe; a bus outage closes the port, reopens it
//! with backoff, re-identifies every joint and re-verifies the safe state, and runs are accepted
//! again only on an explicit command (a run that was cut off trips and needs a clear).

mod commands;
mod outage;
mod safety;
mod stream;

use std::fmt::Write as _;
use std::sync::atomic::{AtomicBool, AtomicU64, AtomicU8, Ordering};
use std::sync::Arc;
use std::time::Duration;

use tokio::io::{AsyncRead, AsyncWrite};

use dynamixel::control_table::addr;
use dynamixel::sequence::{self, CurrentMode, Precentre, SafeState, SleepUnless};
use dynamixel::{ErrorKind, Master};
use ipc::{
    ControlResponse, Event, EventKind, LinkState, RefusalReason, RunState, SafeCheck, TextWriter,
    TripReason,
};
use npid::guard::TripReason as GuardReason;
use npid::reference::Reference;

use crate::config::{DaemonConfig, ForeignOpen};
use crate::cycle::{Cycle, Fault, JointSlot, SafeStatus};
use crate::link::LinkPort;
use crate::messages::{RtCommand, SetpointMsg, StateMsg};
use crate::plan::RunPlan;
use crate::rt::clock::{MonoTime, Period};
use crate::rt::ring;
use crate::rt::stats::{CycleSample, StatsRecorder};

/// Tries of the bus sequences (arm, safe state) before giving up.
pub const ATTEMPTS: usize = 3;

/// The lowest firmware with a Bus Watchdog (XM430/XH430 e-Manual: v38). A servo without one
/// would not stop by itself if npidd died: refused when `bus.bus_watchdog` is set.
pub const MIN_FIRMWARE_WITH_WATCHDOG: u8 = 38;

/// Present Velocity above this (LSB, 0.229 rpm each) while a joint sits torque-off in its safe
/// state is reported as unexpected motion.
const MOTION_LSB: i32 = 4;

/// Opens the bus port (a new descriptor each call): injected so the loop knows nothing of how
/// (a serial device with flock + TIOCEXCL in npidd; anything in tests).
pub type Opener<T> = Box<dyn FnMut() -> Result<T, String>>;

/// Why the loop ended badly enough to say so on stderr.
#[derive(Debug, Clone, PartialEq)]
pub struct Exit {
    pub code: u8,
    pub message: Option<String>,
}

/// Shared with the other threads: atomics only.
#[derive(Default)]
pub struct Health {
    /// Completed cycles (the systemd watchdog and the heartbeat follow it).
    pub cycles: AtomicU64,
    pub run_state: AtomicU8,
    /// Set by a signal or the main thread: leave the loop, make safe, exit.
    pub stop: AtomicBool,
    /// Set by the RT thread when it has left its loop.
    pub done: AtomicBool,
    /// The latest trip, for the IPC thread to persist (not through the lossy event ring):
    /// fields first, then `trip_seq` is incremented (Release).
    pub trip_seq: AtomicU64,
    pub trip_reason: AtomicU8,
    pub trip_joint: AtomicU8,
    pub trip_value_bits: AtomicU64,
    pub trip_run_id: AtomicU64,
    /// Incremented when a trip is cleared.
    pub clear_seq: AtomicU64,
    /// A bus sequence is blocking the cycle on purpose (pre-centring, reconnecting): the daemon
    /// works as designed, so the IPC thread keeps feeding the systemd watchdog.
    pub busy: AtomicBool,
    /// [`LinkState`] as u8 (the IPC thread reports changes as systemd STATUS=).
    pub link: AtomicU8,
}

/// The RT thread's ends of the rings.
pub struct RtPorts {
    pub state_tx: ring::Producer<StateMsg>,
    pub event_tx: ring::Producer<Event>,
    pub reply_tx: ring::Producer<ControlResponse>,
    pub setpoint_rx: ring::Consumer<SetpointMsg>,
    pub cmd_rx: rtrb::Consumer<RtCommand>,
    pub garbage_tx: rtrb::Producer<Box<RunPlan>>,
    pub stats: StatsRecorder,
    pub health: Arc<Health>,
}

/// A trip found at startup (persisted) or raised by the loop.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ActiveTrip {
    pub joint: u8,
    pub reason: TripReason,
    pub value: f64,
}

pub fn trip_reason(f: &Fault) -> (TripReason, f64) {
    match f {
        Fault::Guard(t) => (
            match t.reason {
                GuardReason::Position => TripReason::PositionGuard,
                GuardReason::Velocity => TripReason::VelocityGuard,
                GuardReason::Current => TripReason::CurrentGuard,
                GuardReason::Zeta => TripReason::ZetaGuard,
            },
            t.value,
        ),
        Fault::BusErrors { consecutive } => (TripReason::BusErrors, *consecutive as f64),
        Fault::DeviceAlert { hardware_error_status } => {
            (TripReason::DeviceAlert, *hardware_error_status as f64)
        }
        Fault::Temperature { celsius } => (TripReason::TemperatureGuard, *celsius),
        Fault::Voltage { volts } => (TripReason::VoltageGuard, *volts),
        Fault::Watchdog => (TripReason::Watchdog, -1.0),
        Fault::NotFinite => (TripReason::NotFinite, f64::NAN),
    }
}

/// A bus outage in progress.
#[derive(Debug, Clone, Copy)]
struct Outage {
    since: MonoTime,
    /// Period index of the next reconnect attempt.
    next_try_k: u64,
    /// Current backoff, in periods (doubles up to about 2 s).
    backoff: u64,
    attempts: u32,
    /// Failed cycles when the outage began.
    failed_cycles: u32,
}

pub struct Runner<T> {
    pub cfg: DaemonConfig,
    pub cycle: Cycle<LinkPort<T>>,
    open_port: Opener<T>,
    /// `Some` while the bus is down.
    outage: Option<Outage>,
    /// Model and firmware each joint answered with (checked again after an outage).
    identities: Vec<Option<sequence::Identity>>,
    /// Period index of the next retry of an unverified safe state.
    next_safe_retry_k: u64,
    /// Per joint: period index before which no further foreign-write / motion event is sent.
    quiet_until_k: Vec<u64>,
    /// Per joint: a SafeStateUnverified event was sent and not yet followed by SafeStateVerified.
    unverified_reported: Vec<bool>,
    /// Per joint: Goal Position of a `hold` safe state, as read back.
    held_position: Vec<i32>,
    /// Idle watch every this many periods (about 50 Hz; every cycle at low rates).
    watch_every: u64,
    /// Other processes that had the bus device open at the last (re)open attempt.
    foreign_pids: Vec<u32>,
    /// A fatal condition found by the loop (a wrong device after an outage).
    fatal: Option<Exit>,
    pub ports: RtPorts,
    pub state: RunState,
    pub trip: Option<ActiveTrip>,
    pub run_id: u64,
    /// The period index at which the current run started (set by its first tick).
    run_k0: Option<u64>,
    duration_s: f64,
    external: bool,
    plan: Option<Box<RunPlan>>,
    seq: Vec<u64>,
    event_seq: u64,
    period: Period,
    /// The period index at or after which the timing statistics are next handed over (once a
    /// second on the schedule; `>=` so a wake that skips periods cannot miss it).
    next_stats_k: u64,
    /// Period index of the next health slot.
    next_health_k: u64,
    /// The period index of the current tick (skipped periods included).
    run_k: u64,
    /// Consecutive failed cycles after which the bus counts as down (an outage).
    bus_lost_cycles: u32,
    /// Joint names for event texts (leaked once at startup so formatting borrows nothing).
    names: Vec<&'static str>,
}

impl<T: AsyncRead + AsyncWrite + Unpin> Runner<T> {
    /// A runner with the bus not yet open: [`Runner::connect`] (or the loop, with backoff)
    /// opens it with `open_port`.
    pub fn new(
        cfg: DaemonConfig,
        open_port: Opener<T>,
        ports: RtPorts,
        trip: Option<ActiveTrip>,
    ) -> Self {
        let mut master = Master::new(LinkPort::closed(), cfg.bus.baud);
        master.set_margin(Duration::from_secs_f64(cfg.bus.reply_margin_ms / 1000.0));
        let joints: Vec<JointSlot> = cfg
            .joints
            .iter()
            .map(|j| JointSlot::new(j.id, npid::Joint::new(j.controller.to_params())))
            .collect();
        let n = joints.len();
        let mut cycle =
            Cycle::new(master, joints, cfg.bus.fast_sync_read, cfg.bus.max_consecutive_errors);
        cycle.ack_writes = cfg.bus.goal_write == crate::config::GoalWrite::Ack;
        let period =
            Period::new(Duration::from_secs_f64(1.0 / cfg.rate_hz)).expect("a validated rate");
        // As many failed cycles as trip a running joint: then the bus counts as down (an I/O
        // error on the port counts at once).
        let bus_lost_cycles = cfg.bus.max_consecutive_errors;
        let watch_every = (cfg.rate_hz / 50.0).ceil().max(1.0) as u64;
        Runner {
            open_port,
            outage: Some(Outage {
                since: MonoTime::now(),
                next_try_k: 0,
                backoff: 1,
                attempts: 0,
                failed_cycles: 0,
            }),
            identities: vec![None; n],
            next_safe_retry_k: 0,
            quiet_until_k: vec![0; n],
            unverified_reported: vec![false; n],
            held_position: vec![0; n],
            watch_every,
            foreign_pids: Vec::new(),
            fatal: None,
            state: if trip.is_some() { RunState::Tripped } else { RunState::Idle },
            trip,
            cfg,
            cycle,
            ports,
            run_id: 0,
            run_k0: None,
            duration_s: 0.0,
            external: false,
            plan: None,
            seq: vec![0; n],
            event_seq: 0,
            period,
            next_stats_k: 0,
            next_health_k: 0,
            run_k: 0,
            bus_lost_cycles,
            names: Vec::new(),
        }
        .with_names()
    }

    pub(super) fn with_names(mut self) -> Self {
        self.names =
            self.cfg.joints.iter().map(|j| &*Box::leak(j.name.clone().into_boxed_str())).collect();
        // The bus is not open yet: what systemd's STATUS= and the state stream say until the
        // first connect succeeds.
        self.ports.health.link.store(LinkState::Down as u8, Ordering::Relaxed);
        self
    }

    pub(super) fn set_state(&mut self, s: RunState) {
        self.state = s;
        self.ports.health.run_state.store(s as u8, Ordering::Relaxed);
    }

    pub(super) fn event(
        &mut self,
        kind: EventKind,
        joint: u8,
        reason: u8,
        value: f64,
        detail: std::fmt::Arguments<'_>,
    ) {
        self.event_seq += 1;
        let mut e = Event::new(kind, joint, self.run_id);
        e.seq = self.event_seq;
        e.t_mono_ns = MonoTime::now().as_nanos();
        e.value = value;
        e.reason = reason;
        let _ = TextWriter::new(&mut e.detail).write_fmt(detail);
        self.ports.event_tx.push(e);
    }

    pub(super) fn reply(
        &mut self,
        request_id: u64,
        refusal: Option<(RefusalReason, std::fmt::Arguments<'_>)>,
    ) {
        let mut r = ControlResponse::accepted(request_id, self.state, self.run_id);
        if let Some(t) = self.trip {
            r.trip_reason = t.reason as u8;
        }
        if let Some((reason, detail)) = refusal {
            r.ok = 0;
            r.refusal = reason as u8;
            let _ = TextWriter::new(&mut r.detail).write_fmt(detail);
        }
        self.ports.reply_tx.push(r);
    }

    pub(super) fn rebase(&mut self) {
        self.period = Period::new(self.period.period()).expect("same period");
        self.next_stats_k = 0;
        self.next_health_k = 0;
    }

    /// Seconds since the run started, on the schedule (skipped periods included).
    pub(super) fn t_run(&self) -> f64 {
        self.run_k.saturating_sub(self.run_k0.unwrap_or(self.run_k)) as f64 / self.cfg.rate_hz
    }

    /// The loop: until a stop is requested (signal) or a fatal condition. Returns the exit
    /// code and, for a bad ending, what to print.
    pub async fn run(&mut self, run_on_start: Option<Box<RunPlan>>) -> Exit {
        if let Some(plan) = run_on_start {
            self.start(0, plan).await;
        }
        self.rebase();
        let n = self.cycle.joints.len();
        loop {
            if self.ports.health.stop.load(Ordering::Relaxed) || self.fatal.is_some() {
                break;
            }
            let tick = self.period.wait_next();
            self.run_k = tick.k;
            if self.outage.is_some() {
                self.outage_cycle(&tick).await;
                continue;
            }
            let running = self.state == RunState::Running;
            let armed = self.state == RunState::Armed;
            if running && self.run_k0.is_none() {
                self.run_k0 = Some(tick.k);
            }
            // Not driving: read what the device reports of torque and goals (the idle watch),
            // at about 50 Hz; otherwise the present block only.
            let watching = !running && !armed && tick.k.is_multiple_of(self.watch_every);
            let report =
                if watching { self.cycle.read_watch().await } else { self.cycle.read().await };
            let t = self.t_run();
            if running && report.bus_ok {
                self.cycle.step(t);
            }
            // A second failed read in a row: stop driving on stale measurements (the requests
            // still feed the servo's watchdog, so it would not stop the motor by itself).
            let stale = running && !report.bus_ok && report.consecutive_errors >= 2;
            if stale {
                for j in self.cycle.joints.iter_mut().filter(|j| j.running) {
                    j.goal_register = 0;
                }
            }
            // Bus time is both transactions: the read (timed by the cycle) and the write.
            let mut bus_ns = report.bus_time.as_nanos() as u64;
            let write_ok = if running && (report.bus_ok || stale) {
                let w0 = MonoTime::now();
                let ok = self.cycle.write().await.is_ok();
                bus_ns += MonoTime::now().saturating_sub(w0);
                ok
            } else {
                true
            };
            // A goal write refused because the watchdog expired is a Watchdog fault of that
            // joint (set by the write), not a bus error.
            let refused_by_watchdog =
                !write_ok && self.cycle.joints.iter().any(|j| j.fault == Some(Fault::Watchdog));
            let consecutive =
                self.cycle.end_cycle(report.bus_ok && (write_ok || refused_by_watchdog));
            // The low-rate health slot, about once a second, after this cycle's write (a wake
            // that skips periods does not skip the slot).
            if tick.k >= self.next_health_k && report.bus_ok {
                self.next_health_k = tick.k + (self.cfg.rate_hz.ceil() as u64).max(1);
                if self.cycle.read_health().await.is_ok() {
                    self.check_health(armed);
                }
            }
            let cycle_ns = MonoTime::now().saturating_sub(tick.woke);

            // An armed joint holds torque: its Alert and health faults trip too.
            if armed {
                if let Some(k) = self.cycle.joints.iter().position(|j| j.alert) {
                    let status = self.cycle.joints[k].health.hardware_error_status;
                    self.cycle.joints[k].fault =
                        Some(Fault::DeviceAlert { hardware_error_status: status });
                }
                if let Some((k, f)) =
                    self.cycle.joints.iter().enumerate().find_map(|(k, j)| j.fault.map(|f| (k, f)))
                {
                    let (reason, value) = trip_reason(&f);
                    self.trip_now(k as u8, reason, value).await;
                }
            }
            // Trips: a joint's fault, the overrun guard, the run's end.
            if running {
                if let Some((k, f)) =
                    self.cycle.joints.iter().enumerate().find_map(|(k, j)| j.fault.map(|f| (k, f)))
                {
                    let (reason, value) = trip_reason(&f);
                    self.trip_now(k as u8, reason, value).await;
                } else if self.period.overrun_tripped(self.cfg.loop_.max_consecutive_overruns) {
                    let v = tick.consecutive_overruns as f64;
                    self.trip_now(ipc::ALL_JOINTS, TripReason::Overrun, v).await;
                } else if t >= self.duration_s {
                    self.end_run(EventKind::RunEnded).await;
                }
            }
            if watching && report.bus_ok && self.state != RunState::Running {
                for k in 0..n {
                    self.check_idle(k).await;
                }
            }
            if tick.skipped > 0 && tick.consecutive_overruns == 1 {
                self.event(
                    EventKind::OverrunBurst,
                    ipc::ALL_JOINTS,
                    0,
                    tick.skipped as f64,
                    format_args!("{} periods skipped", tick.skipped),
                );
            }
            if consecutive == 1 {
                let (kind, number, id) =
                    self.cycle.last_error.unwrap_or((ErrorKind::Io, None, 0xFF));
                self.event(
                    EventKind::BusFault,
                    ipc::ALL_JOINTS,
                    0,
                    1.0,
                    format_args!("bus transaction failed: {kind:?} {number:?} (ID {id})"),
                );
            }
            // Unverified safe states are retried about 4 times a second while the bus answers.
            if self.state != RunState::Running
                && self.state != RunState::Armed
                && tick.k >= self.next_safe_retry_k
                && self.cycle.joints.iter().any(|j| j.safe == SafeStatus::Unverified)
            {
                self.next_safe_retry_k = tick.k + (self.cfg.rate_hz / 4.0).ceil().max(1.0) as u64;
                for k in 0..n {
                    if self.cycle.joints[k].safe == SafeStatus::Unverified {
                        let _ = self.safe_joint(k, 1).await;
                    }
                }
                self.rebase();
            }
            if consecutive >= self.bus_lost_cycles || (consecutive > 0 && self.last_error_was_io())
            {
                self.begin_outage(consecutive);
            }

            for k in 0..n {
                self.publish(k, &tick, cycle_ns, bus_ns, t);
            }
            self.ports.stats.record(CycleSample::from_tick(&tick, cycle_ns, bus_ns));
            if tick.k >= self.next_stats_k {
                self.ports.stats.publish();
                self.next_stats_k = tick.k + (self.cfg.rate_hz.ceil() as u64).max(1);
            }
            self.ports.health.cycles.fetch_add(1, Ordering::Relaxed);

            // Setpoints (newest wins) and at most one command per cycle.
            while let Some(sp) = self.ports.setpoint_rx.pop() {
                self.setpoint(sp);
            }
            if let Ok(c) = self.ports.cmd_rx.pop() {
                self.command(c).await;
            }
        }
        self.shutdown().await
    }

    /// Health guards: temperature and input voltage against the joint's limits.
    pub(super) fn check_health(&mut self, armed: bool) {
        for (k, j) in self.cycle.joints.iter_mut().enumerate() {
            let (h, c) = (j.health, &self.cfg.joints[k]);
            if !h.valid || !(j.running || armed) || j.fault.is_some() {
                continue;
            }
            if h.watchdog_expired {
                j.fault = Some(Fault::Watchdog);
            } else if h.temperature_c > c.temperature_max_c {
                j.fault = Some(Fault::Temperature { celsius: h.temperature_c });
            } else if h.input_voltage_v < c.voltage_min_v || h.input_voltage_v > c.voltage_max_v {
                j.fault = Some(Fault::Voltage { volts: h.input_voltage_v });
            }
        }
    }
}
