//! What the device needs of a physical model: the seam between the Protocol 2.0 device and the
//! plant, so the device can be tested against a trivial model and the model without a bus.

/// An output joint driven by motor current.
pub trait Actuator {
    /// The current the device's current loop asks for (A, signed).
    fn set_current_command(&mut self, amps: f64);
    /// Torque off or a stopped motor: no torque at all, the joint is free.
    fn set_output_enabled(&mut self, on: bool);
    /// Advances the physics by `dt_s` seconds.
    fn advance(&mut self, dt_s: f64);
    /// Present Position, ticks (multi-turn, q = ticks * 2*pi/4096), with measurement noise.
    fn position_ticks(&mut self) -> i32;
    /// Present Velocity, 0.229 rpm units, with measurement noise.
    fn velocity_lsb(&mut self) -> i32;
    /// The motor's actual current (A).
    fn present_current_a(&self) -> f64;
    /// Noise-free output angle (rad) and velocity (rad/s), for tests and logs.
    fn true_position_rad(&self) -> f64;
    fn true_velocity_rad_s(&self) -> f64;
}
