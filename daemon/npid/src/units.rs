//! Units at the edges. Inside the crate everything is radians, seconds and output N*m;
//! degrees and register LSBs appear only where a value enters or leaves.

use std::f64::consts::PI;

/// Present Position: 4096 ticks per turn, no offset (DECISIONS.md "Units and conventions").
pub const RAD_PER_TICK: f64 = 2.0 * PI / 4096.0;
/// Present Velocity: 1 LSB = 0.229 rpm.
pub const RAD_S_PER_VELOCITY_LSB: f64 = 0.229 * 2.0 * PI / 60.0;
/// Goal/Present Current of the XM430 family: 2.69 mA per raw unit (paper eq. 20).
pub const MA_PER_CURRENT_RAW: f64 = 2.69;

#[inline]
pub fn deg(rad: f64) -> f64 {
    rad.to_degrees()
}

#[inline]
pub fn rad(deg: f64) -> f64 {
    deg.to_radians()
}

/// The smoothstep 3x^2 - 2x^3 on x clamped to [0, 1]; used by tail damping (eq. 16-17) and by
/// smoothstep reference ramps, so both share one definition.
#[inline]
pub fn smoothstep(x: f64) -> f64 {
    let x = x.clamp(0.0, 1.0);
    x * x * (3.0 - 2.0 * x)
}

/// d/dx of [`smoothstep`] (zero outside [0, 1]).
#[inline]
pub fn smoothstep_slope(x: f64) -> f64 {
    if (0.0..=1.0).contains(&x) {
        6.0 * x * (1.0 - x)
    } else {
        0.0
    }
}
