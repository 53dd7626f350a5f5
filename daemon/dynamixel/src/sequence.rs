//! Bus sequences of a current-mode joint, shared by the daemon and the virtual-time runner:
//! identify, pre-centre in position mode, enter current mode, and the safe state.
//!
//! Waiting is abstracted ([`Pause`]) so the same sequence runs against hardware in real time and
//! against the in-process plant in virtual time.

use std::future::Future;
use std::time::Duration;

use tokio::io::{AsyncRead, AsyncWrite};

use crate::control_table::{addr, operating_mode, Model, WATCH_BLOCK};
use crate::error::{Error, Result};
use crate::master::Master;
use crate::units::{WatchBlock, RAD_PER_TICK};

/// How a sequence waits: real time (`tokio::time::sleep`) or virtual time (advance the plant).
/// `false` asks the sequence to abandon (a stop was requested): it makes the joint safe and
/// returns an error.
pub trait Pause {
    fn pause(&mut self, d: Duration) -> impl Future<Output = bool>;
}

/// Real time.
pub struct Sleep;

impl Pause for Sleep {
    async fn pause(&mut self, d: Duration) -> bool {
        tokio::time::sleep(d).await;
        true
    }
}

/// Real time, abandoned as soon as `stop` is set (a signal during a pre-centring).
pub struct SleepUnless<'a>(pub &'a std::sync::atomic::AtomicBool);

impl Pause for SleepUnless<'_> {
    async fn pause(&mut self, d: Duration) -> bool {
        tokio::time::sleep(d).await;
        !self.0.load(std::sync::atomic::Ordering::Relaxed)
    }
}

/// What a joint's startup found.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Identity {
    pub model: Model,
    pub model_number: u16,
    pub firmware_version: u8,
    /// A hardware error is latched: runs must wait for an explicit reboot.
    pub alert: bool,
    pub hardware_error_status: u8,
}

/// Pings `id`, reads its model and refuses one that is not `expected`.
pub async fn identify<T: AsyncRead + AsyncWrite + Unpin>(
    m: &mut Master<T>,
    id: u8,
    expected: Option<Model>,
) -> Result<Identity> {
    let ping = m.ping(id).await?;
    let model = Model::from_model_number(ping.data.model_number).ok_or_else(|| {
        Error::InvalidRequest(format!(
            "ID {id} reports model number {}, which this stack does not know",
            ping.data.model_number
        ))
    })?;
    if let Some(e) = expected {
        if e != model {
            return Err(Error::InvalidRequest(format!(
                "ID {id} is a {model} (model number {}), the configuration says {e}",
                ping.data.model_number
            )));
        }
    }
    let hw = m.read_u8(id, addr::HARDWARE_ERROR_STATUS).await?;
    Ok(Identity {
        model,
        model_number: ping.data.model_number,
        firmware_version: ping.data.firmware_version,
        alert: ping.alert || hw.alert,
        hardware_error_status: hw.data,
    })
}

/// Current-mode setup values.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CurrentMode {
    /// Return Delay Time register (2 us units); 0 for a fast loop.
    pub return_delay: u8,
    /// Bus Watchdog register (20 ms units); 0 disables it.
    pub bus_watchdog: u8,
}

/// Torque off, Return Delay Time, Operating Mode 0, Goal Current 0 (the mode write reset it to
/// Current Limit), Bus Watchdog armed, torque on. The watchdog is cleared first: after a crash
/// an expired watchdog refuses goal writes.
pub async fn enter_current_mode<T: AsyncRead + AsyncWrite + Unpin>(
    m: &mut Master<T>,
    id: u8,
    c: CurrentMode,
) -> Result<()> {
    m.write_u8(id, addr::BUS_WATCHDOG, 0).await?;
    m.write_u8(id, addr::TORQUE_ENABLE, 0).await?;
    m.write_u8(id, addr::RETURN_DELAY_TIME, c.return_delay).await?;
    m.set_return_delay(c.return_delay);
    m.write_u8(id, addr::OPERATING_MODE, operating_mode::CURRENT).await?;
    m.write_i16(id, addr::GOAL_CURRENT, 0).await?;
    if c.bus_watchdog > 0 {
        m.write_u8(id, addr::BUS_WATCHDOG, c.bus_watchdog).await?;
    }
    m.write_u8(id, addr::TORQUE_ENABLE, 1).await?;
    Ok(())
}

/// Pre-centring in position mode before a current-mode run (the paper's start_center_*).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Precentre {
    pub target_rad: f64,
    pub tolerance_rad: f64,
    /// Give up after this long.
    pub wait: Duration,
    /// The joint must stay within tolerance this long.
    pub hold: Duration,
    /// Refuse to move further than this.
    pub max_travel_rad: f64,
    /// Bus Watchdog (20 ms units) armed while the joint holds torque in position mode, so a
    /// master that dies mid-move stops the motor; 0 leaves it off.
    pub bus_watchdog: u8,
}

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PrecentreResult {
    pub start_rad: f64,
    pub final_rad: f64,
    pub elapsed: Duration,
}

/// Moves the joint to `p.target_rad` in position mode and waits until it holds there. Leaves the
/// torque off and the mode at Position; [`enter_current_mode`] follows.
pub async fn precentre<T: AsyncRead + AsyncWrite + Unpin, P: Pause>(
    m: &mut Master<T>,
    id: u8,
    p: &Precentre,
    pause: &mut P,
) -> Result<PrecentreResult> {
    m.write_u8(id, addr::BUS_WATCHDOG, 0).await?;
    m.write_u8(id, addr::TORQUE_ENABLE, 0).await?;
    m.write_u8(id, addr::OPERATING_MODE, operating_mode::POSITION).await?;
    // Position mode reports the one-turn position; the target is taken modulo one turn too.
    let start = m.read_i32(id, addr::PRESENT_POSITION).await?.data as f64 * RAD_PER_TICK;
    let target = p.target_rad.rem_euclid(std::f64::consts::TAU);
    if (target - start).abs() > p.max_travel_rad {
        return Err(Error::NotSettled(format!(
            "pre-centring would move {:.1} deg (from {:.1} to {:.1} deg), more than the {:.1} deg allowed",
            (target - start).abs().to_degrees(),
            start.to_degrees(),
            target.to_degrees(),
            p.max_travel_rad.to_degrees()
        )));
    }
    m.write_i32(id, addr::GOAL_POSITION, (target / RAD_PER_TICK).round() as i32).await?;
    m.write_u8(id, addr::TORQUE_ENABLE, 1).await?;
    if p.bus_watchdog > 0 {
        // The polling below (every 20 ms) feeds it.
        m.write_u8(id, addr::BUS_WATCHDOG, p.bus_watchdog).await?;
    }
    let step = Duration::from_millis(20);
    let mut elapsed = Duration::ZERO;
    let mut held = Duration::ZERO;
    let mut q = start;
    while elapsed < p.wait {
        if !pause.pause(step).await {
            make_safe(m, id).await?;
            return Err(Error::NotSettled("pre-centring abandoned: a stop was requested".into()));
        }
        elapsed += step;
        q = m.read_i32(id, addr::PRESENT_POSITION).await?.data as f64 * RAD_PER_TICK;
        if (q - target).abs() <= p.tolerance_rad {
            held += step;
            if held >= p.hold {
                make_safe(m, id).await?;
                return Ok(PrecentreResult { start_rad: start, final_rad: q, elapsed });
            }
        } else {
            held = Duration::ZERO;
        }
    }
    make_safe(m, id).await?;
    Err(Error::NotSettled(format!(
        "pre-centring to {:.2} deg did not settle within {:.1} s (at {:.2} deg, tolerance {:.2} deg)",
        target.to_degrees(),
        p.wait.as_secs_f64(),
        q.to_degrees(),
        p.tolerance_rad.to_degrees()
    )))
}

/// What a joint is left in when it is not driven (DECISIONS.md: torque off by default; `Hold`
/// for gravity-loaded joints). npidd and the supervisor's take-over both use [`make_safe_as`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum SafeState {
    /// Goal Current 0, torque off, Bus Watchdog 0.
    #[default]
    TorqueOff,
    /// As `TorqueOff`, then this Operating Mode written back (torque is off, so the EEPROM write
    /// is allowed) and Goal Current 0 again (a mode write resets it to Current Limit).
    RestoreMode(u8),
    /// Position mode holding the position the joint is at, torque on, Goal Current 0, Bus
    /// Watchdog 0 (it holds without a master).
    Hold,
}

impl SafeState {
    /// Checks a read-back against this safe state; the text names the first register that is
    /// not as intended. `operating_mode` is checked when given.
    pub fn check(
        self,
        w: &WatchBlock,
        operating_mode: Option<u8>,
    ) -> std::result::Result<(), String> {
        let want_torque = matches!(self, SafeState::Hold) as u8;
        if w.torque_enable != want_torque {
            return Err(format!("Torque Enable reads {} (want {want_torque})", w.torque_enable));
        }
        if w.goal_current != 0 {
            return Err(format!("Goal Current reads {} (want 0)", w.goal_current));
        }
        if w.bus_watchdog != 0 {
            return Err(format!("Bus Watchdog reads {:#04x} (want 0)", w.bus_watchdog));
        }
        let want_mode = match self {
            SafeState::TorqueOff => None,
            SafeState::RestoreMode(m) => Some(m),
            SafeState::Hold => Some(operating_mode::POSITION),
        };
        // The mode is checked when it was read (the idle watch's block does not hold it).
        if let (Some(want), Some(_)) = (want_mode, operating_mode) {
            if operating_mode != Some(want) {
                return Err(format!("Operating Mode reads {operating_mode:?} (want {want})"));
            }
        }
        Ok(())
    }
}

/// What the device reported after a safe-state sequence, read back in one transaction.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct SafeReport {
    pub block: WatchBlock,
    /// Operating Mode, read when the safe state names one.
    pub operating_mode: Option<u8>,
    /// The status packets carried the Alert flag (a hardware error is latched).
    pub alert: bool,
}

/// Reads the [`WATCH_BLOCK`] of one joint.
pub async fn read_watch<T: AsyncRead + AsyncWrite + Unpin>(
    m: &mut Master<T>,
    id: u8,
) -> Result<(WatchBlock, bool)> {
    let mut b = [0u8; WatchBlock::LEN];
    let r = m.read(id, WATCH_BLOCK.0, &mut b).await?;
    Ok((WatchBlock::decode(&b), r.alert))
}

/// The safe state as a verified postcondition, one attempt: torque off first (what matters;
/// allowed even after a watchdog expiry), then the Bus Watchdog cleared - only once the torque-off
/// write was acknowledged, so that a lost torque-off still leaves an armed watchdog to stop the
/// motor - then Goal Current 0 (accepted now that an expired watchdog is cleared), then the mode
/// of `state`; finally every register is read back and checked. Every write is attempted even
/// when an earlier one failed (except the watchdog clear). `Err` unless the read-back shows the
/// safe state: [`Error::Unverified`] names the register that disagrees.
pub async fn make_safe_as<T: AsyncRead + AsyncWrite + Unpin>(
    m: &mut Master<T>,
    id: u8,
    state: SafeState,
) -> Result<SafeReport> {
    let torque_off = m.write_u8(id, addr::TORQUE_ENABLE, 0).await;
    let mut first: Option<Error> = None;
    let note = |r: Result<()>, first: &mut Option<Error>| {
        if let Err(e) = r {
            first.get_or_insert(e);
        }
    };
    let acknowledged = torque_off.is_ok();
    note(torque_off.map(|_| ()), &mut first);
    if acknowledged {
        note(m.write_u8(id, addr::BUS_WATCHDOG, 0).await.map(|_| ()), &mut first);
    }
    note(m.write_i16(id, addr::GOAL_CURRENT, 0).await.map(|_| ()), &mut first);
    let mode = match state {
        SafeState::TorqueOff => None,
        SafeState::RestoreMode(mode) => Some(mode),
        SafeState::Hold => Some(operating_mode::POSITION),
    };
    if let Some(mode) = mode {
        note(m.write_u8(id, addr::OPERATING_MODE, mode).await.map(|_| ()), &mut first);
        note(m.write_i16(id, addr::GOAL_CURRENT, 0).await.map(|_| ()), &mut first);
    }
    if state == SafeState::Hold && first.is_none() {
        // Position mode reports the one-turn position: read it after the switch.
        let pos = m.read_i32(id, addr::PRESENT_POSITION).await?.data;
        m.write_i32(id, addr::GOAL_POSITION, pos).await?;
        m.write_u8(id, addr::TORQUE_ENABLE, 1).await?;
    }
    if let Some(e) = first {
        return Err(e);
    }
    let (block, alert) = read_watch(m, id).await?;
    let operating_mode =
        if mode.is_some() { Some(m.read_u8(id, addr::OPERATING_MODE).await?.data) } else { None };
    state.check(&block, operating_mode).map_err(|what| Error::Unverified { id, what })?;
    Ok(SafeReport { block, operating_mode, alert })
}

/// [`make_safe_as`] tried up to `attempts` times (a lost or corrupted reply, a refused write, or a
/// read-back that disagrees all try again; every step is idempotent). Returns the last error.
pub async fn make_safe_retrying<T: AsyncRead + AsyncWrite + Unpin>(
    m: &mut Master<T>,
    id: u8,
    state: SafeState,
    attempts: usize,
) -> Result<SafeReport> {
    let mut last = make_safe_as(m, id, state).await;
    for _ in 1..attempts.max(1) {
        if last.is_ok() {
            break;
        }
        last = make_safe_as(m, id, state).await;
    }
    last
}

/// The default safe state ([`SafeState::TorqueOff`]), verified: Goal Current 0, torque off,
/// watchdog cleared, read back.
pub async fn make_safe<T: AsyncRead + AsyncWrite + Unpin>(m: &mut Master<T>, id: u8) -> Result<()> {
    make_safe_as(m, id, SafeState::TorqueOff).await.map(|_| ())
}
