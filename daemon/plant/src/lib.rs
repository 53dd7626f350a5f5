//! The virtual actuator: a physical model of the output joint behind a Protocol 2.0 device.
//!
//! - [`actuator`]: the seam between device and physics;
//! - [`device`]: one X430 device over its control table, stepped in time;
//! - [`bus`]: several devices on one bus, with fault injection;
//! - [`virtual_time`]: an in-memory transport for the async master, for virtual-time runs;
//! - [`pty`]: the real-time server behind `dxl-sim`.

pub mod actuator;
pub mod bus;
pub mod device;
pub mod virtual_time;

pub use actuator::Actuator;
pub use bus::{Bus, Faults, Reply};
pub use device::Device;
