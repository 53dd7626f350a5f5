//! Exit codes, one per fault class (documented in the README and the systemd unit, whose
//! RestartPreventExitStatus lists the ones a restart cannot heal: 2, 3, 8).
//!
//! npidd does not exit on bus loss or when the port is absent at start: it stays up in the safe
//! state and reconnects (DECISIONS.md).

/// Stopped on SIGTERM/SIGINT/SIGHUP/SIGQUIT; every joint's safe state was read back.
pub const OK: u8 = 0;
/// Command-line or configuration error (nothing was touched).
pub const CONFIG: u8 = 2;
/// A device answered as the wrong model, with firmware without a Bus Watchdog, or came back
/// from an outage as a different servo. Not healable by a restart.
pub const WRONG_DEVICE: u8 = 3;
/// Stopped, but the safe state could not be verified on every joint (the bus did not answer
/// within 2 s): the servos' Bus Watchdog is the remaining protection. A restart retries.
pub const UNSAFE_EXIT: u8 = 4;
/// The IPC services could not be created, or the IPC thread died.
pub const IPC: u8 = 5;
/// The real-time thread could not be started.
pub const RT: u8 = 6;
/// Another npidd holds the IPC prefix (the message names its pid).
pub const PREFIX_IN_USE: u8 = 8;
/// A panic; the safe state was still attempted, and the Bus Watchdog stops the servos regardless.
pub const PANIC: u8 = 70;
