//! Exit codes of npidctl and the error type that carries one.

use core::fmt;

/// The process exit code. Scripts rely on these numbers: never renumber.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Exit {
    /// The command was carried out (or, for read-only commands, the daemon answered).
    Ok = 0,
    /// The daemon refused the command (the reason and detail are printed on stderr).
    Refused = 1,
    /// Bad command line, unknown parameter key, unreadable or invalid config file.
    Usage = 2,
    /// The daemon is not reachable: its services do not exist under the prefix, or it did not
    /// answer in time.
    Unreachable = 3,
}

impl Exit {
    pub fn code(self) -> u8 {
        self as u8
    }
}

/// A failure with its exit code and the message printed on stderr.
#[derive(Debug, Clone, PartialEq)]
pub struct Failure {
    pub exit: Exit,
    pub message: String,
}

impl Failure {
    pub fn usage(message: impl Into<String>) -> Self {
        Failure { exit: Exit::Usage, message: message.into() }
    }
    pub fn unreachable(message: impl Into<String>) -> Self {
        Failure { exit: Exit::Unreachable, message: message.into() }
    }
    pub fn refused(message: impl Into<String>) -> Self {
        Failure { exit: Exit::Refused, message: message.into() }
    }
}

impl fmt::Display for Failure {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(&self.message)
    }
}

impl std::error::Error for Failure {}
