//! Exit codes, one per fault class (documented in the README and the systemd unit).

/// Stopped on SIGTERM/SIGINT or a stop request; the actuator was left in the safe state.
pub const OK: u8 = 0;
/// Command-line or configuration error (nothing was touched).
pub const CONFIG: u8 = 2;
/// The bus could not be opened or locked, or the device did not answer at startup, or it is
/// not the configured model.
pub const BUS_STARTUP: u8 = 3;
/// The bus was lost during operation beyond the retry budget.
pub const BUS_LOST: u8 = 4;
/// The IPC services could not be created (another daemon on the same prefix?).
pub const IPC: u8 = 5;
/// The real-time thread could not be started.
pub const RT: u8 = 6;
/// A panic; the panic handler still attempted the safe state.
pub const PANIC: u8 = 70;
