//! One control cycle over the bus for every joint: one read transaction (Sync Read, or Fast
//! Sync Read with a fall back to Sync Read), the controller step of each running joint, one write
//! transaction (Write for one joint, Sync Write for several). Bus errors are counted; N
//! consecutive failed cycles trip. No allocation after construction (buffers are sized once).
//!
//! Generic over the transport, so the same code runs on a serial port, a PTY and the in-memory
//! bus of the virtual actuator.

use std::time::{Duration, Instant};

use tokio::io::{AsyncRead, AsyncWrite};

use dynamixel::control_table::{addr, PRESENT_BLOCK, WATCH_BLOCK};
use dynamixel::units::{PresentBlock, WatchBlock};
use dynamixel::{Error as BusError, Master};
use npid::guard::Trip;
use npid::{Joint as Controller, Measurement, Sample, StepError};

/// Why a joint stopped being driven.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Fault {
    /// A controller guard (position, velocity, current, zeta).
    Guard(Trip),
    /// N consecutive bus failures.
    BusErrors { consecutive: u32 },
    /// The device latched a hardware error (Alert).
    DeviceAlert { hardware_error_status: u8 },
    /// Present Temperature above the limit.
    Temperature { celsius: f64 },
    /// Present Input Voltage outside the limits.
    Voltage { volts: f64 },
    /// The servo's Bus Watchdog expired (reads -1): goal writes are refused.
    Watchdog,
    /// A measurement or setpoint was not finite.
    NotFinite,
}

/// Per-joint state the cycle keeps.
pub struct JointSlot {
    pub id: u8,
    pub controller: Controller,
    /// Driven by the controller this cycle.
    pub running: bool,
    pub present: PresentBlock,
    pub alert: bool,
    /// The last step's output (valid while running).
    pub sample: Sample,
    /// The register value written this cycle.
    pub goal_register: i16,
    pub fault: Option<Fault>,
    /// Read in the low-rate health slot.
    pub health: Health,
    /// What the device last reported of torque, goals and watchdog (idle watch, safe state).
    pub device: WatchBlock,
    /// Whether the safe state was read back as intended.
    pub safe: SafeStatus,
}

/// The safe state of a joint as last verified on the device.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum SafeStatus {
    /// Armed or running: not meant to be in the safe state.
    #[default]
    NotApplicable,
    /// Read back as intended at period index `since_k`.
    Verified { since_k: u64 },
    /// Not confirmed (the device did not answer, or disagreed): retried.
    Unverified,
}

impl JointSlot {
    /// A joint at rest, not driven, with this controller.
    pub fn new(id: u8, controller: Controller) -> Self {
        JointSlot {
            id,
            controller,
            running: false,
            present: Default::default(),
            alert: false,
            sample: Default::default(),
            goal_register: 0,
            fault: None,
            health: Default::default(),
            device: Default::default(),
            safe: SafeStatus::Unverified,
        }
    }
}

/// Temperature, input voltage and Hardware Error Status, read about once a second.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Health {
    pub temperature_c: f64,
    pub input_voltage_v: f64,
    pub hardware_error_status: u8,
    pub watchdog_expired: bool,
    pub valid: bool,
}

/// What a cycle did, for the state stream and the timing histograms.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct CycleReport {
    pub bus_ok: bool,
    pub bus_time: Duration,
    pub used_fast_read: bool,
    pub consecutive_errors: u32,
    pub bus_errors_total: u64,
}

pub struct Cycle<T> {
    pub master: Master<T>,
    pub joints: Vec<JointSlot>,
    ids: Vec<u8>,
    read_buf: Vec<u8>,
    watch_buf: Vec<u8>,
    write_buf: Vec<u8>,
    fast_read: bool,
    /// Wait for the Goal Current write's status (one joint) or not (Sync Write, no reply).
    pub ack_writes: bool,
    max_consecutive_errors: u32,
    consecutive_errors: u32,
    bus_errors_total: u64,
    /// What the last failed transaction was (kept without formatting, which allocates).
    pub last_error: Option<(dynamixel::ErrorKind, Option<dynamixel::ErrorNumber>, u8)>,
}

impl<T: AsyncRead + AsyncWrite + Unpin> Cycle<T> {
    pub fn new(
        master: Master<T>,
        joints: Vec<JointSlot>,
        fast_read: bool,
        max_consecutive_errors: u32,
    ) -> Self {
        let ids: Vec<u8> = joints.iter().map(|j| j.id).collect();
        let n = ids.len();
        Cycle {
            master,
            joints,
            ids,
            read_buf: vec![0; n * PRESENT_BLOCK.1 as usize],
            watch_buf: vec![0; n * WATCH_BLOCK.1 as usize],
            write_buf: vec![0; n * 2],
            fast_read,
            ack_writes: true,
            max_consecutive_errors,
            consecutive_errors: 0,
            bus_errors_total: 0,
            last_error: None,
        }
    }

    pub fn bus_errors_total(&self) -> u64 {
        self.bus_errors_total
    }

    /// Reads the present block of every joint. On failure the previous values stay and the
    /// error is counted; after `max_consecutive_errors` failures every running joint faults.
    pub async fn read(&mut self) -> CycleReport {
        let started = Instant::now();
        let mut used_fast = false;
        let result = if self.fast_read && self.ids.len() > 1 {
            used_fast = true;
            let r = self
                .master
                .fast_sync_read(PRESENT_BLOCK.0, PRESENT_BLOCK.1, &self.ids, &mut self.read_buf)
                .await;
            if r.is_err() {
                // A missing or slow device spoils the combined reply: fall back this cycle.
                used_fast = false;
                self.master
                    .sync_read(PRESENT_BLOCK.0, PRESENT_BLOCK.1, &self.ids, &mut self.read_buf)
                    .await
            } else {
                r
            }
        } else {
            self.master
                .sync_read(PRESENT_BLOCK.0, PRESENT_BLOCK.1, &self.ids, &mut self.read_buf)
                .await
        };
        if let Ok(alerts) = &result {
            for (i, j) in self.joints.iter_mut().enumerate() {
                let block: &[u8; 10] =
                    self.read_buf[i * 10..i * 10 + 10].try_into().expect("10-byte chunks");
                j.present = PresentBlock::decode(block);
                j.alert = alerts.get(i);
            }
        }
        self.report(result.as_ref().err(), started, used_fast)
    }

    /// The idle watch: one Sync Read of the [`WATCH_BLOCK`] of every joint (Torque Enable,
    /// Hardware Error Status, Bus Watchdog, Goal Current, Goal Position and the present block),
    /// so that a foreign write or motion while npidd does not drive is seen within a cycle.
    pub async fn read_watch(&mut self) -> CycleReport {
        let started = Instant::now();
        let result = self
            .master
            .sync_read(WATCH_BLOCK.0, WATCH_BLOCK.1, &self.ids, &mut self.watch_buf)
            .await;
        if let Ok(alerts) = &result {
            const L: usize = WatchBlock::LEN;
            for (i, j) in self.joints.iter_mut().enumerate() {
                let block: &[u8; L] =
                    self.watch_buf[i * L..i * L + L].try_into().expect("72-byte chunks");
                j.device = WatchBlock::decode(block);
                j.present = j.device.present;
                j.alert = alerts.get(i);
            }
        }
        self.report(result.as_ref().err(), started, false)
    }

    /// The report of a read transaction (the error is kept without formatting, which
    /// allocates; the caller counts cycles).
    fn report(&mut self, error: Option<&BusError>, started: Instant, fast: bool) -> CycleReport {
        let ok = error.is_none();
        if let Some(e) = error {
            self.last_error = Some(describe(e));
        }
        CycleReport {
            bus_ok: ok,
            bus_time: started.elapsed(),
            used_fast_read: fast,
            consecutive_errors: self.consecutive_errors + (!ok) as u32,
            bus_errors_total: self.bus_errors_total + (!ok) as u64,
        }
    }

    /// Ends a cycle: `ok` when both transactions succeeded. N consecutive failed cycles fault
    /// every running joint. Returns the consecutive failure count.
    pub fn end_cycle(&mut self, ok: bool) -> u32 {
        self.account(ok);
        self.consecutive_errors
    }

    fn account(&mut self, ok: bool) {
        if ok {
            self.consecutive_errors = 0;
        } else {
            self.consecutive_errors += 1;
            self.bus_errors_total += 1;
            if self.consecutive_errors >= self.max_consecutive_errors {
                let consecutive = self.consecutive_errors;
                for j in self.joints.iter_mut().filter(|j| j.running) {
                    j.fault.get_or_insert(Fault::BusErrors { consecutive });
                }
            }
        }
    }

    /// Steps every running joint's controller at run time `t` (s). A guard trip or a device
    /// alert marks the joint faulted; the caller then makes it safe.
    pub fn step(&mut self, t: f64) {
        for j in self.joints.iter_mut().filter(|j| j.running && j.fault.is_none()) {
            if j.alert {
                j.fault = Some(Fault::DeviceAlert {
                    hardware_error_status: j.health.hardware_error_status,
                });
                continue;
            }
            let m = Measurement {
                t,
                q: j.present.position_rad(),
                qd_raw: j.present.velocity_rad_s(),
                present_current_raw: Some(j.present.current as f64),
            };
            match j.controller.step(&m) {
                Ok(s) => {
                    j.sample = s;
                    match s.trip {
                        Some(trip) => j.fault = Some(Fault::Guard(trip)),
                        None => {
                            j.goal_register =
                                s.current.register().clamp(i16::MIN as i32, i16::MAX as i32) as i16
                        }
                    }
                }
                Err(StepError::Tripped(trip)) => j.fault = Some(Fault::Guard(trip)),
                Err(_) => j.fault = Some(Fault::NotFinite),
            }
        }
    }

    /// The health slot: Present Input Voltage and Temperature of every joint in one Sync Read,
    /// and Hardware Error Status of the joints whose replies carry the Alert flag.
    pub async fn read_health(&mut self) -> Result<(), BusError> {
        let n = self.ids.len();
        let mut buf = [0u8; 3 * 16];
        let len = 3 * n.min(16);
        self.master
            .sync_read(addr::PRESENT_INPUT_VOLTAGE, 3, &self.ids[..n.min(16)], &mut buf[..len])
            .await?;
        for (k, j) in self.joints.iter_mut().enumerate().take(16) {
            j.health.input_voltage_v = u16::from_le_bytes([buf[3 * k], buf[3 * k + 1]]) as f64
                * dynamixel::units::VOLTAGE_V_PER_LSB;
            j.health.temperature_c = buf[3 * k + 2] as f64;
            j.health.valid = true;
        }
        // Unacknowledged goal writes (no_reply, or a Sync Write to several joints) cannot report
        // a refused write: check the watchdog here.
        if !self.ack_writes || n > 1 {
            let mut wd = [0u8; 16];
            self.master
                .sync_read(addr::BUS_WATCHDOG, 1, &self.ids[..n.min(16)], &mut wd[..n.min(16)])
                .await?;
            for (k, j) in self.joints.iter_mut().enumerate().take(16) {
                j.health.watchdog_expired = wd[k] == 0xFF;
            }
        }
        for k in 0..self.joints.len() {
            if self.joints[k].alert {
                let id = self.joints[k].id;
                self.joints[k].health.hardware_error_status =
                    self.master.read_u8(id, addr::HARDWARE_ERROR_STATUS).await?.data;
            }
        }
        Ok(())
    }

    /// Writes Goal Current of every running, unfaulted joint (0 for the others that are in
    /// current mode is written by the safe-state sequence, not here).
    pub async fn write(&mut self) -> Result<(), BusError> {
        let mut n = 0;
        for j in self.joints.iter().filter(|j| j.running && j.fault.is_none()) {
            self.write_buf[2 * n..2 * n + 2].copy_from_slice(&j.goal_register.to_le_bytes());
            self.ids[n] = j.id;
            n += 1;
        }
        let r = match n {
            0 => Ok(()),
            1 if self.ack_writes => self
                .master
                .write(self.ids[0], addr::GOAL_CURRENT, &self.write_buf[..2])
                .await
                .map(|_| ()),
            _ => {
                self.master
                    .sync_write(addr::GOAL_CURRENT, 2, &self.ids[..n], &self.write_buf[..2 * n])
                    .await
            }
        };
        if let Err(e) = &r {
            self.last_error = Some(describe(e));
            // A goal write with a legal value refused with Data Range Error: the servo's Bus
            // Watchdog expired (the master was silent too long, e.g. SIGSTOP), not a bus fault.
            if let BusError::Device { id, number: dynamixel::ErrorNumber::DataRangeError, .. } = e {
                if let Some(j) = self.joints.iter_mut().find(|j| j.id == *id) {
                    j.fault.get_or_insert(Fault::Watchdog);
                }
            }
        }
        // Restore the read ID list.
        for (k, j) in self.joints.iter().enumerate() {
            self.ids[k] = j.id;
        }
        r
    }
}

/// Kind, device error number and ID of a bus error, without allocating.
fn describe(e: &BusError) -> (dynamixel::ErrorKind, Option<dynamixel::ErrorNumber>, u8) {
    let id = match e {
        BusError::Timeout { id, .. }
        | BusError::Device { id, .. }
        | BusError::ReplyLength { id, .. }
        | BusError::NotStatus { id, .. } => *id,
        BusError::UnexpectedId { received, .. } => *received,
        _ => 0xFF,
    };
    (e.kind(), e.device_error(), id)
}
