//! The RT thread: owns the bus, runs the cycle at absolute deadlines, and the run lifecycle
//! (idle -> armed -> running -> stopped | tripped). It talks to the rest of the process only
//! through lock-free rings and atomics.
//!
//! Steady-state cycles allocate nothing (tests/daemon_alloc.rs); commands (arm, start, clear) are
//! handled between cycles and may block on the bus for the pre-centring, after which the
//! schedule is re-based so the pause is not counted as an overrun.

use std::fmt::Write as _;
use std::sync::atomic::{AtomicBool, AtomicU64, AtomicU8, Ordering};
use std::sync::Arc;
use std::time::Duration;

use tokio::io::{AsyncRead, AsyncWrite};

use dynamixel::control_table::addr;
use dynamixel::sequence::{self, CurrentMode, Precentre, SleepUnless};
use dynamixel::Master;
use ipc::{ControlResponse, Event, EventKind, RefusalReason, RunState, TextWriter, TripReason};
use npid::guard::TripReason as GuardReason;
use npid::reference::Reference;

use crate::config::{DaemonConfig, SafeState};
use crate::cycle::{Cycle, Fault, JointSlot};
use crate::messages::{RtCommand, SetpointMsg, StateMsg};
use crate::plan::RunPlan;
use crate::rt::clock::{MonoTime, Period};
use crate::rt::ring;
use crate::rt::stats::{CycleSample, StatsRecorder};

/// Tries of the bus sequences (arm, safe state) before giving up.
pub const ATTEMPTS: usize = 3;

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

pub struct Runner<T> {
    pub cfg: DaemonConfig,
    pub cycle: Cycle<T>,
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
    /// Consecutive failed cycles after which the bus counts as lost (exit BUS_LOST).
    bus_lost_cycles: u32,
    /// Joint names for event texts (leaked once at startup so formatting borrows nothing).
    names: Vec<&'static str>,
}

impl<T: AsyncRead + AsyncWrite + Unpin> Runner<T> {
    pub fn new(
        cfg: DaemonConfig,
        master: Master<T>,
        ports: RtPorts,
        trip: Option<ActiveTrip>,
    ) -> Self {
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
        // 10 s without one good cycle: the bus is gone.
        let bus_lost_cycles = (10.0 * cfg.rate_hz).ceil() as u32;
        Runner {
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

    /// Startup: every joint in the safe state (watchdog cleared first: an expired one refuses
    /// goal writes).
    pub async fn safe_all(&mut self) -> Result<(), dynamixel::Error> {
        let mut first = Ok(());
        for k in 0..self.cycle.joints.len() {
            // A lost reply must not leave a joint powered: try again.
            let mut r = self.safe_joint(k).await;
            for _ in 1..ATTEMPTS {
                if r.is_ok() {
                    break;
                }
                r = self.safe_joint(k).await;
            }
            if first.is_ok() {
                first = r;
            }
        }
        first
    }

    async fn safe_joint(&mut self, k: usize) -> Result<(), dynamixel::Error> {
        let id = self.cycle.joints[k].id;
        self.cycle.joints[k].running = false;
        self.cycle.joints[k].goal_register = 0;
        let r = sequence::make_safe(&mut self.cycle.master, id).await;
        let st = &self.cfg.joints[k].controller.startup;
        if st.restore_mode && self.cfg.joints[k].safe_state == SafeState::TorqueOff {
            // The paper's --restore-mode: back to the configured default mode (torque is off,
            // so the EEPROM write is allowed).
            let mode = st.default_mode;
            self.cycle.master.write_u8(id, addr::OPERATING_MODE, mode).await?;
            // The mode write reset Goal Current to Current Limit: back to 0.
            self.cycle.master.write_i16(id, addr::GOAL_CURRENT, 0).await?;
        }
        if self.cfg.joints[k].safe_state == SafeState::Hold {
            // Hold the present position in position mode (gravity-loaded joints).
            let m = &mut self.cycle.master;
            // Position mode reports the one-turn position: read it after the switch.
            m.write_u8(
                id,
                addr::OPERATING_MODE,
                dynamixel::control_table::operating_mode::POSITION,
            )
            .await?;
            m.write_i16(id, addr::GOAL_CURRENT, 0).await?;
            let pos = m.read_i32(id, addr::PRESENT_POSITION).await?.data;
            m.write_i32(id, addr::GOAL_POSITION, pos).await?;
            m.write_u8(id, addr::TORQUE_ENABLE, 1).await?;
        }
        r
    }

    /// Arms every joint: first every pre-centring (each with its own watchdog armed while it
    /// holds torque), then current mode for all joints back to back, so no joint sits armed in
    /// current mode while another is still moving. A lost or corrupted reply reruns the whole
    /// sequence (every step is idempotent), up to [`ATTEMPTS`] times; a joint that does not
    /// settle is not retried.
    async fn arm(&mut self) -> Result<(), String> {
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
        }
        Ok(())
    }

    fn rebase(&mut self) {
        self.period = Period::new(self.period.period()).expect("same period");
        self.next_stats_k = 0;
        self.next_health_k = 0;
    }

    /// One command between cycles.
    async fn command(&mut self, c: RtCommand) {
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
        let _ = self.safe_all().await;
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

    /// The loop. Returns the process exit code.
    pub async fn run(&mut self, run_on_start: Option<Box<RunPlan>>) -> u8 {
        if let Some(plan) = run_on_start {
            self.start(0, plan).await;
        }
        self.rebase();
        let n = self.cycle.joints.len();
        loop {
            if self.ports.health.stop.load(Ordering::Relaxed) {
                break;
            }
            let tick = self.period.wait_next();
            let running = self.state == RunState::Running;
            let armed = self.state == RunState::Armed;
            self.run_k = tick.k;
            if running && self.run_k0.is_none() {
                self.run_k0 = Some(tick.k);
            }
            let report = self.cycle.read().await;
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
            let consecutive = self.cycle.end_cycle(report.bus_ok && write_ok);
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
                    self.cycle.last_error.unwrap_or((dynamixel::ErrorKind::Io, None, 0xFF));
                self.event(
                    EventKind::BusFault,
                    ipc::ALL_JOINTS,
                    0,
                    1.0,
                    format_args!("bus transaction failed: {kind:?} {number:?} (ID {id})"),
                );
            }
            if consecutive >= self.bus_lost_cycles {
                self.event(
                    EventKind::BusFault,
                    ipc::ALL_JOINTS,
                    0,
                    consecutive as f64,
                    format_args!("bus lost: {consecutive} failed cycles"),
                );
                let _ = self.safe_all().await;
                self.ports.health.done.store(true, Ordering::Relaxed);
                return crate::exit::BUS_LOST;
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
        self.event(EventKind::DaemonStopping, ipc::ALL_JOINTS, 0, 0.0, format_args!("stopping"));
        let r = self.safe_all().await;
        self.set_state(if self.trip.is_some() { RunState::Tripped } else { RunState::Stopped });
        self.ports.health.done.store(true, Ordering::Relaxed);
        match r {
            Ok(()) => crate::exit::OK,
            Err(_) => crate::exit::BUS_LOST,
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
        let refuse = |r: &mut Self, why: std::fmt::Arguments<'_>| {
            r.event(
                EventKind::SetpointRefused,
                sp.joint,
                RefusalReason::OutOfEnvelope as u8,
                q,
                why,
            )
        };
        if k >= self.cycle.joints.len() {
            return refuse(self, format_args!("joint index {k} does not exist"));
        }
        if self.state != RunState::Running || !self.external {
            return refuse(self, format_args!("no run with an external reference"));
        }
        if !(q.is_finite() && qd.is_finite()) {
            return refuse(self, format_args!("setpoint is not finite"));
        }
        let Some(centre) = self.cycle.joints[k].controller.centre() else {
            return refuse(self, format_args!("no centre yet"));
        };
        let g = &self.cfg.joints[k].controller.guard;
        let Some(guard_deg) = g.q_abs_guard_deg else {
            return refuse(
                self,
                format_args!("no q_abs_guard_deg configured: external setpoints need an envelope"),
            );
        };
        if (q - centre).abs() > guard_deg.to_radians() {
            return refuse(
                self,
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
