//! Register units and their SI conversions, in one place.
//!
//! Joint angle q = Present Position ticks * 2*pi/4096 with no offset (as in the published logs;
//! the SDK's "2048 = 0 rad" mapping is not used).

use std::f64::consts::PI;

/// Goal/Present Current and Current Limit: 2.69 mA per LSB.
pub const CURRENT_A_PER_LSB: f64 = 2.69e-3;
/// Present Velocity: 0.229 rev/min per LSB.
pub const VELOCITY_RPM_PER_LSB: f64 = 0.229;
/// 0.229 rpm in rad/s (0.0239809...).
pub const VELOCITY_RAD_S_PER_LSB: f64 = VELOCITY_RPM_PER_LSB * 2.0 * PI / 60.0;
/// Encoder ticks per revolution.
pub const TICKS_PER_REV: f64 = 4096.0;
pub const RAD_PER_TICK: f64 = 2.0 * PI / TICKS_PER_REV;
/// Return Delay Time: 2 us per LSB.
pub const RETURN_DELAY_S_PER_LSB: f64 = 2e-6;
/// Bus Watchdog: 20 ms per LSB.
pub const BUS_WATCHDOG_S_PER_LSB: f64 = 20e-3;
pub const VOLTAGE_V_PER_LSB: f64 = 0.1;
pub const PWM_PERCENT_PER_LSB: f64 = 0.113;

pub fn current_a(raw: i16) -> f64 {
    raw as f64 * CURRENT_A_PER_LSB
}
pub fn velocity_rad_s(raw: i32) -> f64 {
    raw as f64 * VELOCITY_RAD_S_PER_LSB
}
pub fn position_rad(ticks: i32) -> f64 {
    ticks as f64 * RAD_PER_TICK
}
pub fn position_ticks(rad: f64) -> f64 {
    rad / RAD_PER_TICK
}

/// The three Present values of the 10-byte block at address 126.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct PresentBlock {
    /// Present Current, raw (i16, 2.69 mA).
    pub current: i16,
    /// Present Velocity, raw (i32, 0.229 rpm).
    pub velocity: i32,
    /// Present Position, ticks (i32).
    pub position: i32,
}

impl PresentBlock {
    pub fn decode(b: &[u8; 10]) -> Self {
        PresentBlock {
            current: i16::from_le_bytes([b[0], b[1]]),
            velocity: i32::from_le_bytes([b[2], b[3], b[4], b[5]]),
            position: i32::from_le_bytes([b[6], b[7], b[8], b[9]]),
        }
    }
    pub fn encode(&self) -> [u8; 10] {
        let mut b = [0u8; 10];
        b[0..2].copy_from_slice(&self.current.to_le_bytes());
        b[2..6].copy_from_slice(&self.velocity.to_le_bytes());
        b[6..10].copy_from_slice(&self.position.to_le_bytes());
        b
    }
    pub fn current_a(&self) -> f64 {
        current_a(self.current)
    }
    pub fn velocity_rad_s(&self) -> f64 {
        velocity_rad_s(self.velocity)
    }
    pub fn position_rad(&self) -> f64 {
        position_rad(self.position)
    }
}

/// Seconds on the wire for `bytes` at `baud` (8N1: 10 bits per byte).
pub fn wire_time_s(bytes: usize, baud: u32) -> f64 {
    bytes as f64 * 10.0 / baud as f64
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn velocity_lsb_matches_the_logs() {
        assert!((VELOCITY_RAD_S_PER_LSB - 0.0239809).abs() < 1e-7);
    }

    #[test]
    fn present_block_signed() {
        let p = PresentBlock { current: -5, velocity: -3, position: 1593 };
        let d = PresentBlock::decode(&p.encode());
        assert_eq!(d, p);
        assert!((d.position_rad() - 1593.0 * 2.0 * PI / 4096.0).abs() < 1e-12);
        assert!((d.current_a() + 0.01345).abs() < 1e-12);
    }
}

/// The 72-byte block at Torque Enable (64), [`crate::control_table::WATCH_BLOCK`]: what the
/// device reports about torque, goals and its watchdog, with the present values.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct WatchBlock {
    pub torque_enable: u8,
    pub hardware_error_status: u8,
    /// Raw register: 0 off, 1..=127 armed (20 ms units), 0xFF (-1) expired.
    pub bus_watchdog: u8,
    pub goal_current: i16,
    pub goal_position: i32,
    pub present: PresentBlock,
}

impl WatchBlock {
    pub const LEN: usize = 72;

    pub fn decode(b: &[u8; Self::LEN]) -> Self {
        // Offsets are addresses minus 64.
        let present: &[u8; 10] = b[62..72].try_into().expect("10 bytes");
        WatchBlock {
            torque_enable: b[0],
            hardware_error_status: b[6],
            bus_watchdog: b[34],
            goal_current: i16::from_le_bytes([b[38], b[39]]),
            goal_position: i32::from_le_bytes([b[52], b[53], b[54], b[55]]),
            present: PresentBlock::decode(present),
        }
    }

    /// The Bus Watchdog expired (reads -1): goal writes are refused until it is written 0.
    pub fn watchdog_expired(&self) -> bool {
        self.bus_watchdog == 0xFF
    }
}
