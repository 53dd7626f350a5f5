//! Bus sequences of a current-mode joint, shared by the daemon and the virtual-time runner:
//! identify, pre-centre in position mode, enter current mode, and the safe state.
//!
//! Waiting is abstracted ([`Pause`]) so the same sequence runs against hardware in real time and
//! against the in-process plant in virtual time.

use std::future::Future;
use std::time::Duration;

use tokio::io::{AsyncRead, AsyncWrite};

use crate::control_table::{addr, operating_mode, Model};
use crate::error::{Error, Result};
use crate::master::Master;
use crate::units::RAD_PER_TICK;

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

/// The safe state: Goal Current 0, torque off, watchdog cleared. Every step is attempted even
/// when an earlier one fails, except that the watchdog is cleared only once the torque is off:
/// if the torque-off write was lost, the armed watchdog still stops the motor. The first error
/// is returned.
pub async fn make_safe<T: AsyncRead + AsyncWrite + Unpin>(m: &mut Master<T>, id: u8) -> Result<()> {
    let a = m.write_i16(id, addr::GOAL_CURRENT, 0).await.map(|_| ());
    let b = m.write_u8(id, addr::TORQUE_ENABLE, 0).await.map(|_| ());
    // A goal write after a watchdog expiry is refused (Data Range Error); torque off is what
    // matters, so that refusal alone is not a failure of the safe state.
    let a = match a {
        Err(Error::Device { number: crate::ErrorNumber::DataRangeError, .. }) => Ok(()),
        other => other,
    };
    let c =
        if b.is_ok() { m.write_u8(id, addr::BUS_WATCHDOG, 0).await.map(|_| ()) } else { Ok(()) };
    a.and(b).and(c)
}
