//! Virtual DYNAMIXEL: the physical joint model behind the Protocol 2.0 device served by `dxl-sim`.
//!
//! * [`params`]: the joint's physical parameters ([`params::JointParams`]), SI units at the
//!   output shaft, XM430-W350 @ 12 V defaults, TOML loading with errors naming file, key and range.
//! * [`model`]: the joint ([`model::Joint`]) in current-control mode: inertia, Coulomb + viscous
//!   friction with a Stribeck rise and stick-slip at rest, current-loop lag and dead band, the
//!   supply-rail (back-EMF) bound, gravity load, backlash, and the Present Position / Velocity /
//!   Current values with their register quantisation and seeded noise.
//!
//! The device (control table, bus semantics) drives the model: it clamps Goal Current to the
//! Current Limit, passes the result to [`model::Joint::set_current_command`], turns the output off
//! on torque-off or watchdog expiry ([`model::Joint::set_output_enabled`]), steps it with
//! [`model::Joint::advance`] and reads the present values back.

pub mod model;
pub mod params;
