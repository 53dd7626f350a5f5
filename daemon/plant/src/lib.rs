//! The virtual actuator: a physical model of the output joint behind a Protocol 2.0 device.
//!
//! - [`params`]: the joint's physical parameters ([`params::JointParams`]), SI units at the
//!   output shaft, XM430-W350 @ 12 V defaults, TOML loading with errors naming file, key, range;
//! - [`model`]: the joint ([`model::Joint`]) in current-control mode: inertia, Coulomb + viscous
//!   friction with a Stribeck rise and stick-slip at rest, current-loop lag and dead band, the
//!   supply-rail (back-EMF) bound, gravity load, backlash, and the Present Position / Velocity /
//!   Current values with their register quantisation and seeded noise;
//! - [`actuator`]: the seam between device and physics ([`model::Joint`] implements it);
//! - [`device`]: one X430 device over its control table, stepped in time;
//! - [`bus`]: several devices on one bus, with fault injection;
//! - [`virtual_time`]: an in-memory transport for the async master, for virtual-time runs;
//! - [`pty`]: the real-time server behind `dxl-sim`.

pub mod actuator;
pub mod bus;
pub mod device;
pub mod fit;
pub mod model;
pub mod params;
pub mod pty;
pub mod virtual_time;

pub use actuator::Actuator;
pub use bus::{Bus, Faults, Reply};
pub use device::Device;
pub use model::Joint;
pub use params::JointParams;

impl Actuator for model::Joint {
    fn set_current_command(&mut self, amps: f64) {
        model::Joint::set_current_command(self, amps)
    }
    fn set_output_enabled(&mut self, on: bool) {
        model::Joint::set_output_enabled(self, on)
    }
    fn advance(&mut self, dt_s: f64) {
        model::Joint::advance(self, dt_s)
    }
    fn position_ticks(&mut self) -> i32 {
        model::Joint::position_ticks(self)
    }
    fn velocity_lsb(&mut self) -> i32 {
        model::Joint::velocity_lsb(self)
    }
    fn present_current_a(&self) -> f64 {
        model::Joint::present_current_a(self)
    }
    fn true_position_rad(&self) -> f64 {
        model::Joint::true_position_rad(self)
    }
    fn true_velocity_rad_s(&self) -> f64 {
        model::Joint::true_velocity_rad_s(self)
    }
}
