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

    fn with_names(mut self) -> Self {
        self.names =
            self.cfg.joints.iter().map(|j| &*Box::leak(j.name.clone().into_boxed_str())).collect();
        self
    }

    fn set_state(&mut self, s: RunState) {
        self.state = s;
        self.ports.health.run_state.store(s as u8, Ordering::Relaxed);
    }

    fn event(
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

    fn reply(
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

    /// Every joint in the safe state, verified on the device (written, read back, up to
    /// [`ATTEMPTS`] tries each). A joint that cannot be verified stays `Unverified` and the loop
    /// keeps retrying it; the first error is returned.
    pub async fn safe_all(&mut self) -> Result<(), dynamixel::Error> {
        self.safe_joints(ATTEMPTS).await
    }

    async fn safe_joints(&mut self, attempts: usize) -> Result<(), dynamixel::Error> {
        let mut first = Ok(());
        for k in 0..self.cycle.joints.len() {
            let r = self.safe_joint(k, attempts).await;
            if first.is_ok() {
                first = r;
            }
        }
        first
    }

    async fn safe_joint(&mut self, k: usize, attempts: usize) -> Result<(), dynamixel::Error> {
        let id = self.cycle.joints[k].id;
        let state = self.cfg.joints[k].safe();
        self.cycle.joints[k].running = false;
        self.cycle.joints[k].goal_register = 0;
        let r = if self.outage.is_some() {
            Err(dynamixel::Error::Closed)
        } else {
            sequence::make_safe_retrying(&mut self.cycle.master, id, state, attempts).await
        };
        let j = &mut self.cycle.joints[k];
        match r {
            Ok(report) => {
                j.device = report.block;
                j.present = report.block.present;
                j.safe = SafeStatus::Verified { since_k: self.run_k };
                self.held_position[k] = report.block.goal_position;
                if std::mem::take(&mut self.unverified_reported[k]) {
                    let name = self.names[k];
                    self.event(
                        EventKind::SafeStateVerified,
                        k as u8,
                        0,
                        0.0,
                        format_args!("joint {name} (ID {id}): safe state read back as intended"),
                    );
                }
                Ok(())
            }
            Err(e) => {
                j.safe = SafeStatus::Unverified;
                if !self.unverified_reported[k] {
                    self.unverified_reported[k] = true;
                    let name = self.names[k];
                    // Formatting the error allocates: this is a fault path, not the cycle.
                    let why = e.to_string();
                    self.event(
                        EventKind::SafeStateUnverified,
                        k as u8,
                        0,
                        f64::NAN,
                        format_args!(
                            "joint {name} (ID {id}): safe state not verified ({why}); retrying"
                        ),
                    );
                }
                Err(e)
            }
        }
    }

    /// Opens the port (when closed), identifies every joint (model; firmware with a watchdog;
    /// the same model and firmware as before an outage) and makes every joint safe, verified.
    /// `Err(None)`: not reachable yet (stay down, retry); `Err(Some(exit))`: a wrong device.
    pub async fn connect(&mut self) -> Result<String, Option<Exit>> {
        let port = self.cfg.bus.port.display().to_string();
        if !self.cycle.master.get_mut().is_open() {
            let others = crate::link::foreign_openers(&self.cfg.bus.port);
            let pids: Vec<u32> = others.iter().map(|o| o.pid).collect();
            let news = pids != self.foreign_pids;
            self.foreign_pids = pids;
            if !others.is_empty() && news {
                let list = others.iter().map(ToString::to_string).collect::<Vec<_>>().join(", ");
                let refuse = self.cfg.bus.foreign_open == ForeignOpen::Refuse;
                tracing::warn!(
                    "{port} is also open in {list}: it can read or write bytes meant for the servos{}",
                    if refuse { "; not using the port until it is closed (bus.foreign_open = \"refuse\")" } else { "" }
                );
                let pid = others[0].pid as f64;
                self.event(
                    EventKind::ForeignOpener,
                    ipc::ALL_JOINTS,
                    0,
                    pid,
                    format_args!("{port} is also open in {list}"),
                );
            }
            if !others.is_empty() && self.cfg.bus.foreign_open == ForeignOpen::Refuse {
                return Err(None);
            }
            match (self.open_port)() {
                Ok(t) => *self.cycle.master.get_mut() = LinkPort::open(t),
                Err(e) => {
                    tracing::debug!("{port}: {e}");
                    return Err(None);
                }
            }
        }
        self.ports.health.busy.store(true, Ordering::Relaxed);
        let r = self.identify_all().await;
        self.ports.health.busy.store(false, Ordering::Relaxed);
        let found = match r {
            Ok(f) => f,
            Err(e) => {
                if e.as_ref().is_none_or(|x| x.code != crate::exit::WRONG_DEVICE) {
                    // An I/O error means the descriptor is dead: close it so the device node
                    // can go and come back under the same name.
                    if self.last_error_was_io() {
                        self.cycle.master.get_mut().close();
                    }
                }
                return Err(e);
            }
        };
        self.outage = None;
        self.ports.health.link.store(LinkState::Up as u8, Ordering::Relaxed);
        let _ = self.safe_all().await;
        Ok(found)
    }

    fn last_error_was_io(&self) -> bool {
        matches!(self.cycle.last_error, Some((ErrorKind::Io, _, _)))
    }

    async fn identify_all(&mut self) -> Result<String, Option<Exit>> {
        let mut found = Vec::new();
        for k in 0..self.cfg.joints.len() {
            let (id, model) = (self.cfg.joints[k].id, self.cfg.joints[k].model);
            let name = self.names[k];
            let mut r = sequence::identify(&mut self.cycle.master, id, Some(model)).await;
            for _ in 1..ATTEMPTS {
                match &r {
                    Err(e) if matches!(e.kind(), ErrorKind::Timeout | ErrorKind::Corrupt) => {
                        r = sequence::identify(&mut self.cycle.master, id, Some(model)).await;
                    }
                    _ => break,
                }
            }
            let idn = match r {
                Ok(idn) => idn,
                Err(e @ dynamixel::Error::InvalidRequest(_)) => {
                    return Err(Some(Exit {
                        code: crate::exit::WRONG_DEVICE,
                        message: Some(format!("joint `{name}` (ID {id}): {e}")),
                    }))
                }
                Err(e) => {
                    // What decides whether the port is closed before the next attempt.
                    self.cycle.last_error = Some((e.kind(), e.device_error(), id));
                    tracing::debug!("joint `{name}` (ID {id}): {e}");
                    return Err(None);
                }
            };
            if self.cfg.bus.bus_watchdog > 0 && idn.firmware_version < MIN_FIRMWARE_WITH_WATCHDOG {
                return Err(Some(Exit {
                    code: crate::exit::WRONG_DEVICE,
                    message: Some(format!(
                        "joint `{name}` (ID {id}): firmware {} has no Bus Watchdog (needs >= {MIN_FIRMWARE_WITH_WATCHDOG}); update it, or set bus.bus_watchdog = 0 knowingly",
                        idn.firmware_version
                    )),
                }));
            }
            if let Some(before) = self.identities[k] {
                if before.model != idn.model || before.firmware_version != idn.firmware_version {
                    return Err(Some(Exit {
                        code: crate::exit::WRONG_DEVICE,
                        message: Some(format!(
                            "joint `{name}` (ID {id}) came back as a {} fw {}, it was a {} fw {}: a different servo; restart npidd to accept it",
                            idn.model, idn.firmware_version, before.model, before.firmware_version
                        )),
                    }));
                }
            }
            self.identities[k] = Some(idn);
            if idn.alert {
                tracing::warn!(joint = %name, "hardware error latched (status {:#04x}): runs are blocked until a clear (which reboots the servo)", idn.hardware_error_status);
                if self.trip.is_none() {
                    self.latch_trip(
                        k as u8,
                        TripReason::DeviceAlert,
                        idn.hardware_error_status as f64,
                    );
                }
            }
            found.push(format!("{name} = ID {id} {} fw {}", idn.model, idn.firmware_version));
        }
        Ok(found.join(", "))
    }

    /// Records a trip (state, atomics for the trip file, event) without bus traffic.
    fn latch_trip(&mut self, joint: u8, reason: TripReason, value: f64) {
        self.trip = Some(ActiveTrip { joint, reason, value });
        let h = &self.ports.health;
        h.trip_reason.store(reason as u8, Ordering::Relaxed);
        h.trip_joint.store(joint, Ordering::Relaxed);
        h.trip_value_bits.store(value.to_bits(), Ordering::Relaxed);
        h.trip_run_id.store(self.run_id, Ordering::Relaxed);
        h.trip_seq.fetch_add(1, Ordering::Release);
        self.set_state(RunState::Tripped);
        let name = self.names.get(joint as usize).copied().unwrap_or("all");
        self.event(
            EventKind::GuardTrip,
            joint,
            reason as u8,
            value,
            format_args!("{reason} on joint {name}: value {value:.6}"),
        );
    }

    /// The bus went away: every joint's safe state becomes unknown, the port is closed on an I/O
    /// error, and reconnecting starts after one period.
    fn begin_outage(&mut self, failed_cycles: u32) {
        if self.outage.is_some() {
            return;
        }
        let io = self.last_error_was_io();
        if io {
            self.cycle.master.get_mut().close();
        }
        for j in &mut self.cycle.joints {
            j.safe = SafeStatus::Unverified;
            j.running = false;
        }
        self.outage = Some(Outage {
            since: MonoTime::now(),
            next_try_k: self.run_k + 1,
            backoff: 1,
            attempts: 0,
            failed_cycles,
        });
        self.ports.health.link.store(LinkState::Down as u8, Ordering::Relaxed);
        let port = self.cfg.bus.port.display().to_string();
        let (kind, number, id) = self.cycle.last_error.unwrap_or((ErrorKind::Io, None, 0xFF));
        self.event(
            EventKind::BusLost,
            ipc::ALL_JOINTS,
            0,
            failed_cycles as f64,
            format_args!(
                "bus {port} lost after {failed_cycles} failed cycles ({kind:?} {number:?}, ID {id}){}; reconnecting",
                if io { ", port closed" } else { "" }
            ),
        );
    }

    /// One reconnect attempt when due; backoff doubles from one period to about 2 s.
    async fn try_reconnect(&mut self) {
        let Some(o) = self.outage else { return };
        if self.run_k < o.next_try_k {
            return;
        }
        let r = self.connect().await;
        self.rebase();
        match r {
            Ok(found) => {
                let down_s = MonoTime::now().saturating_sub(o.since) as f64 * 1e-9;
                self.event(
                    EventKind::BusRecovered,
                    ipc::ALL_JOINTS,
                    0,
                    down_s,
                    format_args!(
                        "bus back after {down_s:.1} s ({} attempts): {found}",
                        o.attempts + 1
                    ),
                );
            }
            Err(Some(exit)) => self.fatal = Some(exit),
            Err(None) => {
                let cap = (2.0 * self.cfg.rate_hz).ceil().max(1.0) as u64;
                let backoff = (o.backoff * 2).min(cap);
                self.outage = Some(Outage {
                    next_try_k: self.run_k + backoff,
                    backoff,
                    attempts: o.attempts + 1,
                    ..o
                });
            }
        }
    }

    /// The idle watch's checks: a joint verified safe whose registers changed was written by
    /// someone else; a torque-off joint that moves is reported. Both at most once a second.
    async fn check_idle(&mut self, k: usize) {
        let j = &self.cycle.joints[k];
        let SafeStatus::Verified { since_k } = j.safe else { return };
        if self.run_k < self.quiet_until_k[k] {
            return;
        }
        let state = self.cfg.joints[k].safe();
        let d = j.device;
        // Operating Mode is not in the block; the registers that move a joint are.
        let foreign = state.check(&d, None).is_err()
            || (state == SafeState::Hold && d.goal_position != self.held_position[k]);
        let name = self.names[k];
        let id = j.id;
        let second = self.cfg.rate_hz.ceil() as u64;
        if foreign {
            self.quiet_until_k[k] = self.run_k + second;
            self.event(
                EventKind::ForeignWrite,
                k as u8,
                0,
                d.torque_enable as f64,
                format_args!(
                    "joint {name} (ID {id}) changed while not driven: Torque Enable {}, Goal Current {}, Bus Watchdog {:#04x}; making it safe again",
                    d.torque_enable, d.goal_current, d.bus_watchdog
                ),
            );
            let _ = self.safe_joint(k, ATTEMPTS).await;
            self.rebase();
            return;
        }
        // Coasting right after a stop is not news: watch for motion a second after the check.
        let moving = d.present.velocity.abs() > MOTION_LSB;
        if state != SafeState::Hold && moving && self.run_k >= since_k + second {
            self.quiet_until_k[k] = self.run_k + second;
            let v = dynamixel::units::velocity_rad_s(d.present.velocity);
            self.event(
                EventKind::UnexpectedMotion,
                k as u8,
                0,
                v,
                format_args!(
                    "joint {name} (ID {id}) moves at {v:.3} rad/s while in its safe state (torque off): moved by hand, by gravity or by another master"
                ),
            );
        }
    }

    /// Arms every joint: first every pre-centring (each with its own watchdog armed while it
    /// holds torque), then current mode for all joints back to back, so no joint sits armed in
    /// current mode while another is still moving. A lost or corrupted reply reruns the whole
    /// sequence (every step is idempotent), up to [`ATTEMPTS`] times; a joint that does not
    /// settle is not retried.
    async fn arm(&mut self) -> Result<(), String> {
        self.ports.health.busy.store(true, Ordering::Relaxed);
        let r = self.arm_attempts().await;
        self.ports.health.busy.store(false, Ordering::Relaxed);
        r
    }

    async fn arm_attempts(&mut self) -> Result<(), String> {
        let mut last = Ok(());
        for _ in 0..ATTEMPTS {
            last = self.arm_once().await;
            match &last {
                Ok(()) => return Ok(()),
                Err((e, _))
                    if matches!(
                        e.kind(),
                        dynamixel::ErrorKind::Timeout | dynamixel::ErrorKind::Corrupt
                    ) =>
                {
                    continue
                }
                Err(_) => break,
            }
        }
        last.map_err(|(e, what)| format!("{what}: {e}"))
    }

    async fn arm_once(&mut self) -> Result<(), (dynamixel::Error, String)> {
        let wd = self.cfg.bus.bus_watchdog as u8;
        for k in 0..self.cfg.joints.len() {
            let j = &self.cfg.joints[k];
            let st = &j.controller.startup;
            if j.precentre && !st.no_set_current_mode {
                let p = Precentre {
                    target_rad: st.start_center_deg.to_radians(),
                    tolerance_rad: st.start_center_tol_deg.to_radians(),
                    wait: Duration::from_secs_f64(st.start_center_wait_sec),
                    hold: Duration::from_secs_f64(st.start_center_hold_sec),
                    max_travel_rad: st.start_center_max_travel_deg.to_radians(),
                    bus_watchdog: wd,
                };
                let id = j.id;
                sequence::precentre(
                    &mut self.cycle.master,
                    id,
                    &p,
                    &mut SleepUnless(&self.ports.health.stop),
                )
                .await
                .map_err(|e| (e, format!("joint {}: pre-centring", self.cfg.joints[k].name)))?;
            }
        }
        let cm = CurrentMode { return_delay: self.cfg.bus.return_delay as u8, bus_watchdog: wd };
        for k in 0..self.cfg.joints.len() {
            let id = self.cfg.joints[k].id;
            sequence::enter_current_mode(&mut self.cycle.master, id, cm)
                .await
                .map_err(|e| (e, format!("joint {}: current mode", self.cfg.joints[k].name)))?;
            // What the device now reports (torque on, goal 0, watchdog armed) for the state.
            if let Ok((block, _)) = sequence::read_watch(&mut self.cycle.master, id).await {
                self.cycle.joints[k].device = block;
            }
            self.cycle.joints[k].safe = SafeStatus::NotApplicable;
        }
        Ok(())
    }

    fn rebase(&mut self) {
        self.period = Period::new(self.period.period()).expect("same period");
        self.next_stats_k = 0;
        self.next_health_k = 0;
    }

    /// Refuses a command that needs the bus while it is down.
    fn refuse_if_down(&mut self, request_id: u64) -> bool {
        let Some(o) = self.outage else { return false };
        let down_s = MonoTime::now().saturating_sub(o.since) as f64 * 1e-9;
        let port = self.cfg.bus.port.display().to_string();
        self.reply(
            request_id,
            Some((
                RefusalReason::BusDown,
                format_args!("the bus {port} is down since {down_s:.1} s; npidd is reconnecting"),
            )),
        );
        true
    }

    /// One command between cycles.
    async fn command(&mut self, c: RtCommand) {
        match &c {
            RtCommand::Arm { request_id } | RtCommand::ClearTrip { request_id }
                if self.refuse_if_down(*request_id) =>
            {
                return
            }
            RtCommand::Start { request_id, .. } if self.outage.is_some() => {
                let id = *request_id;
                self.refuse_if_down(id);
                if let RtCommand::Start { plan, .. } = c {
                    let _ = self.ports.garbage_tx.push(plan);
                }
                return;
            }
            _ => {}
        }
        match c {
            RtCommand::Status { request_id } => self.reply(request_id, None),
            RtCommand::Arm { request_id } => match self.state {
                RunState::Tripped => self.reply(
                    request_id,
                    Some((RefusalReason::Tripped, format_args!("tripped: clear the trip first"))),
                ),
                RunState::Running => self.reply(
                    request_id,
                    Some((RefusalReason::Running, format_args!("a run is in progress"))),
                ),
                RunState::Armed => self.reply(request_id, None),
                _ => {
                    let r = self.arm().await;
                    self.rebase();
                    match r {
                        Ok(()) => {
                            self.set_state(RunState::Armed);
                            self.reply(request_id, None);
                        }
                        Err(e) => {
                            let _ = self.safe_all().await;
                            self.set_state(RunState::Idle);
                            self.reply(
                                request_id,
                                Some((RefusalReason::BusDown, format_args!("{e}"))),
                            );
                        }
                    }
                }
            },
            RtCommand::Disarm { request_id } => match self.state {
                RunState::Running => self.reply(
                    request_id,
                    Some((RefusalReason::Running, format_args!("stop the run first"))),
                ),
                RunState::Tripped => self.reply(
                    request_id,
                    Some((RefusalReason::Tripped, format_args!("tripped: clear the trip first"))),
                ),
                _ => {
                    let _ = self.safe_all().await;
                    self.set_state(RunState::Idle);
                    self.reply(request_id, None);
                }
            },
            RtCommand::Start { request_id, plan } => self.start(request_id, plan).await,
            RtCommand::Stop { request_id } => {
                if self.state == RunState::Running {
                    self.end_run(EventKind::RunEnded).await;
                    self.reply(request_id, None);
                } else if self.state == RunState::Armed {
                    // Armed holds torque: a stop makes it safe.
                    let _ = self.safe_all().await;
                    self.set_state(RunState::Idle);
                    self.reply(request_id, None);
                } else {
                    let st = self.state;
                    self.reply(
                        request_id,
                        Some((
                            RefusalReason::NotRunning,
                            format_args!("no run in progress (state {st})"),
                        )),
                    );
                }
            }
            RtCommand::ClearTrip { request_id } => {
                let Some(t) = self.trip else {
                    self.reply(request_id, None);
                    return;
                };
                if t.reason == TripReason::DeviceAlert {
                    // A latched hardware error needs a servo reboot: the clear is the explicit
                    // request for it. Reboot the tripped joint (all when unknown) and check.
                    let n = self.cycle.joints.len();
                    let which = if (t.joint as usize) < n {
                        t.joint as usize..t.joint as usize + 1
                    } else {
                        0..n
                    };
                    for k in which.clone() {
                        let id = self.cycle.joints[k].id;
                        let _ = self.cycle.master.reboot(id).await;
                    }
                    tokio::time::sleep(Duration::from_millis(100)).await;
                    self.rebase();
                    for k in which {
                        let id = self.cycle.joints[k].id;
                        match self.cycle.master.read_u8(id, addr::HARDWARE_ERROR_STATUS).await {
                            Ok(r) if r.data == 0 && !r.alert => {}
                            Ok(r) => return self.reply(request_id, Some((RefusalReason::HardwareError, format_args!("ID {id} still reports hardware error status {:#04x} after a reboot", r.data)))),
                            Err(_) => return self.reply(request_id, Some((RefusalReason::BusDown, format_args!("ID {id} did not answer after its reboot")))),
                        }
                    }
                }
                self.trip = None;
                self.ports.health.clear_seq.fetch_add(1, Ordering::Release);
                for j in &mut self.cycle.joints {
                    j.fault = None;
                    j.controller.clear_trip();
                }
                let _ = self.safe_all().await;
                self.set_state(RunState::Idle);
                self.event(
                    EventKind::TripCleared,
                    t.joint,
                    t.reason as u8,
                    t.value,
                    format_args!("trip {} cleared", t.reason),
                );
                self.reply(request_id, None);
            }
        }
    }

    async fn start(&mut self, request_id: u64, plan: Box<RunPlan>) {
        match self.state {
            RunState::Tripped => {
                return self.reply(
                    request_id,
                    Some((RefusalReason::Tripped, format_args!("tripped: clear the trip first"))),
                )
            }
            RunState::Running => {
                return self.reply(
                    request_id,
                    Some((RefusalReason::Running, format_args!("a run is in progress"))),
                )
            }
            RunState::Armed => {}
            _ => {
                let r = self.arm().await;
                self.rebase();
                if let Err(e) = r {
                    let _ = self.safe_all().await;
                    self.set_state(RunState::Idle);
                    let _ = self.ports.garbage_tx.push(plan);
                    return self
                        .reply(request_id, Some((RefusalReason::BusDown, format_args!("{e}"))));
                }
            }
        }
        let mut plan = plan;
        let RunPlan { controllers, retired, .. } = &mut *plan;
        for (j, params) in self.cycle.joints.iter_mut().zip(controllers.drain(..)) {
            retired.push(std::mem::replace(&mut j.controller, npid::Joint::new(params)));
            j.running = true;
            j.fault = None;
            j.goal_register = 0;
        }
        self.duration_s = plan.duration_s;
        self.external = plan.external;
        if let Some(old) = self.plan.replace(plan) {
            let _ = self.ports.garbage_tx.push(old);
        }
        self.run_id += 1;
        self.run_k0 = None;
        self.set_state(RunState::Running);
        let (id, d) = (self.run_id, self.duration_s);
        self.event(
            EventKind::RunStarted,
            ipc::ALL_JOINTS,
            0,
            d,
            format_args!("run {id} for {d} s"),
        );
        self.reply(request_id, None);
    }

    /// Seconds since the run started, on the schedule (skipped periods included).
    fn t_run(&self) -> f64 {
        self.run_k.saturating_sub(self.run_k0.unwrap_or(self.run_k)) as f64 / self.cfg.rate_hz
    }

    async fn end_run(&mut self, kind: EventKind) {
        let t = self.t_run();
        let _ = self.safe_all().await;
        self.set_state(RunState::Stopped);
        let id = self.run_id;
        self.event(kind, ipc::ALL_JOINTS, 0, t, format_args!("run {id} ended at t = {t:.3} s"));
    }

    async fn trip_now(&mut self, joint: u8, reason: TripReason, value: f64) {
        let mut value = value;
        if reason == TripReason::DeviceAlert && (joint as usize) < self.cycle.joints.len() {
            // The status packets only carry the Alert flag: the cause is in register 70.
            let id = self.cycle.joints[joint as usize].id;
            if let Ok(r) = self.cycle.master.read_u8(id, addr::HARDWARE_ERROR_STATUS).await {
                self.cycle.joints[joint as usize].health.hardware_error_status = r.data;
                value = r.data as f64;
            }
        }
        let _ = self.safe_all().await;
        self.latch_trip(joint, reason, value);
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

    /// A cycle while the bus is down: a reconnect attempt when due, the state published with
    /// `link = Down` (nothing fresh from the devices), commands answered.
    async fn outage_cycle(&mut self, tick: &crate::rt::clock::Tick) {
        if self.state == RunState::Running || self.state == RunState::Armed {
            // A run cannot go on without its bus: it ends in a trip that needs a clear.
            let consecutive = self.outage.map_or(0, |o| o.failed_cycles) as f64;
            self.latch_trip(ipc::ALL_JOINTS, TripReason::BusErrors, consecutive);
        }
        self.try_reconnect().await;
        let cycle_ns = MonoTime::now().saturating_sub(tick.woke);
        let t = self.t_run();
        for k in 0..self.cycle.joints.len() {
            self.publish(k, tick, cycle_ns, 0, t);
        }
        self.ports.stats.record(CycleSample::from_tick(tick, cycle_ns, 0));
        if tick.k >= self.next_stats_k {
            self.ports.stats.publish();
            self.next_stats_k = tick.k + (self.cfg.rate_hz.ceil() as u64).max(1);
        }
        // Reconnecting is the daemon working as designed: the heartbeat goes on.
        self.ports.health.cycles.fetch_add(1, Ordering::Relaxed);
        while let Some(sp) = self.ports.setpoint_rx.pop() {
            self.setpoint(sp);
        }
        if let Ok(c) = self.ports.cmd_rx.pop() {
            self.command(c).await;
        }
    }

    /// The way out: every joint made safe and verified, retried for up to 2 s (reconnecting if
    /// the bus is down). Exit 0 when every joint was verified, else 4 naming the joints.
    async fn shutdown(&mut self) -> Exit {
        self.event(EventKind::DaemonStopping, ipc::ALL_JOINTS, 0, 0.0, format_args!("stopping"));
        let end = MonoTime::now().as_nanos() + 2_000_000_000;
        loop {
            if self.outage.is_some() {
                if let Err(Some(exit)) = self.connect().await {
                    self.fatal.get_or_insert(exit);
                }
            } else {
                let _ = self.safe_all().await;
            }
            let all =
                self.cycle.joints.iter().all(|j| matches!(j.safe, SafeStatus::Verified { .. }));
            if all || MonoTime::now().as_nanos() >= end || self.fatal.is_some() {
                break;
            }
            tokio::time::sleep(Duration::from_millis(100)).await;
        }
        self.set_state(if self.trip.is_some() { RunState::Tripped } else { RunState::Stopped });
        self.ports.health.done.store(true, Ordering::Relaxed);
        if let Some(f) = self.fatal.take() {
            return f;
        }
        let unsafe_joints: Vec<String> = self
            .cycle
            .joints
            .iter()
            .enumerate()
            .filter(|(_, j)| !matches!(j.safe, SafeStatus::Verified { .. }))
            .map(|(k, j)| format!("`{}` (ID {})", self.cfg.joints[k].name, j.id))
            .collect();
        if unsafe_joints.is_empty() {
            Exit { code: crate::exit::OK, message: None }
        } else {
            Exit {
                code: crate::exit::UNSAFE_EXIT,
                message: Some(format!(
                    "stopped without a verified safe state on joint {} (the bus did not answer): the servo's Bus Watchdog is the remaining protection",
                    unsafe_joints.join(", ")
                )),
            }
        }
    }

    /// Health guards: temperature and input voltage against the joint's limits.
    fn check_health(&mut self, armed: bool) {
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

    fn setpoint(&mut self, sp: SetpointMsg) {
        let k = sp.joint as usize;
        let (q, qd) = (sp.setpoint.q_ref_rad, sp.setpoint.qd_ref_rad_s);
        // The event's reason is a RefusalReason (Event's contract for SetpointRefused).
        let refuse = |r: &mut Self, reason: RefusalReason, why: std::fmt::Arguments<'_>| {
            r.event(EventKind::SetpointRefused, sp.joint, reason as u8, q, why)
        };
        if k >= self.cycle.joints.len() {
            return refuse(
                self,
                RefusalReason::UnknownJoint,
                format_args!("joint index {k} does not exist"),
            );
        }
        if self.state != RunState::Running || !self.external {
            return refuse(
                self,
                RefusalReason::NotRunning,
                format_args!("no run with an external reference"),
            );
        }
        if !(q.is_finite() && qd.is_finite()) {
            return refuse(self, RefusalReason::NotFinite, format_args!("setpoint is not finite"));
        }
        let Some(centre) = self.cycle.joints[k].controller.centre() else {
            return refuse(self, RefusalReason::NotArmed, format_args!("no centre yet"));
        };
        let g = &self.cfg.joints[k].controller.guard;
        let Some(guard_deg) = g.q_abs_guard_deg else {
            return refuse(
                self,
                RefusalReason::OutOfEnvelope,
                format_args!("no q_abs_guard_deg configured: external setpoints need an envelope"),
            );
        };
        if (q - centre).abs() > guard_deg.to_radians() {
            return refuse(
                self,
                RefusalReason::OutOfEnvelope,
                format_args!(
                    "setpoint {:.3} deg is {:.3} deg from the centre, beyond the guard",
                    q.to_degrees(),
                    (q - centre).to_degrees()
                ),
            );
        }
        if let Some(vmax) = g.velocity_abs_max_rad_s {
            if qd.abs() > vmax {
                return refuse(
                    self,
                    RefusalReason::OutOfEnvelope,
                    format_args!(
                        "setpoint velocity {qd:.3} rad/s beyond the velocity guard {vmax} rad/s"
                    ),
                );
            }
        }
        if let Reference::External(x) = self.cycle.joints[k].controller.reference_mut() {
            let _ = x.set(q - centre, qd);
        }
    }

    fn publish(
        &mut self,
        k: usize,
        tick: &crate::rt::clock::Tick,
        cycle_ns: u64,
        bus_ns: u64,
        t: f64,
    ) {
        self.seq[k] += 1;
        let j = &self.cycle.joints[k];
        let mut s = ipc::State {
            seq: self.seq[k],
            run_id: self.run_id,
            t_mono_ns: tick.woke.as_nanos(),
            ..ipc::State::default()
        };
        s.q_rad = j.present.position_rad();
        s.qd_raw_rad_s = j.present.velocity_rad_s();
        s.present_current_raw = j.present.current;
        s.present_velocity_raw = j.present.velocity;
        s.present_position_raw = j.present.position;
        s.alert = j.alert as u8;
        if j.running || j.fault.is_some() {
            let x = &j.sample;
            s.t_run_s = t;
            s.q_ref_rad = x.reference.q_ref;
            s.qd_ref_rad_s = x.reference.qd_ref;
            s.qd_f_rad_s = x.errors.qd_f;
            s.e_rad = x.errors.e;
            s.e_dot_rad_s = x.errors.e_dot;
            s.e_int = x.errors.e_int;
            s.psi = x.errors.psi;
            s.psi_dot = x.errors.psi_dot;
            s.kappa_delta = x.law.kappa_delta;
            s.nussbaum_n = x.law.nussbaum_n;
            s.zeta = x.law.zeta;
            s.zeta_dot = x.law.zeta_dot;
            s.psi_hat_norm = x.law.psi_hat_norm;
            s.u_raw = x.law.u_raw;
            s.u_cmd = x.law.u_cmd;
            s.u_aux = x.law.u_aux;
            s.u_fric = x.law.u_fric;
            s.tail_activation = x.law.tail_activation;
            s.current_from_u_raw = x.current.current_from_u_raw;
            s.goal_current_raw = x.current.goal_current_raw;
            s.saturated = x.law.saturated as u8;
        }
        s.goal_current_register = j.goal_register;
        s.device_goal_current = j.device.goal_current;
        s.device_torque_enable = j.device.torque_enable;
        s.device_bus_watchdog = j.device.bus_watchdog;
        s.link = if self.outage.is_some() { LinkState::Down } else { LinkState::Up } as u8;
        s.safe = match j.safe {
            SafeStatus::NotApplicable => SafeCheck::NotApplicable,
            SafeStatus::Verified { .. } => SafeCheck::Verified,
            SafeStatus::Unverified => SafeCheck::Unverified,
        } as u8;
        s.run_state = self.state as u8;
        s.trip_reason = self.trip.map_or(TripReason::None, |t| t.reason) as u8;
        s.wake_lateness_ns = tick.lateness_ns as i64;
        s.cycle_time_ns = cycle_ns;
        s.bus_time_ns = bus_ns;
        s.skipped_periods = self.period.skipped_total() as u32;
        s.bus_errors = self.cycle.bus_errors_total() as u32;
        self.ports.state_tx.push(StateMsg { joint: k as u8, state: s });
    }
}
