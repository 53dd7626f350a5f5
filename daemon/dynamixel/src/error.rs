//! The status packet's Error byte, and the error types of the codec and the master.
//!
//! Bit 7 of the Error byte is the Alert flag (a hardware error is latched; the instruction was
//! still executed), bits 6..0 are an error *number*, not a bitfield.

use std::fmt;
use std::time::Duration;

/// Error numbers of the status packet (bits 6..0 of the Error byte).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum ErrorNumber {
    /// 1: the device failed to process the instruction.
    ResultFail,
    /// 2: undefined instruction, or Action without Reg Write.
    InstructionError,
    /// 3: the packet's CRC does not match.
    CrcError,
    /// 4: the value is out of range (also every goal write after a Bus Watchdog expiry).
    DataRangeError,
    /// 5: data shorter than the item's length.
    DataLengthError,
    /// 6: the value is outside a limit.
    DataLimitError,
    /// 7: write to a read-only item, read of a write-only item, or EEPROM write with torque on.
    AccessError,
    /// Any other number (8..127), kept rather than refused.
    Other(u8),
}

impl ErrorNumber {
    pub fn from_code(code: u8) -> Option<ErrorNumber> {
        Some(match code & 0x7F {
            0 => return None,
            1 => ErrorNumber::ResultFail,
            2 => ErrorNumber::InstructionError,
            3 => ErrorNumber::CrcError,
            4 => ErrorNumber::DataRangeError,
            5 => ErrorNumber::DataLengthError,
            6 => ErrorNumber::DataLimitError,
            7 => ErrorNumber::AccessError,
            n => ErrorNumber::Other(n),
        })
    }

    pub fn code(self) -> u8 {
        match self {
            ErrorNumber::ResultFail => 1,
            ErrorNumber::InstructionError => 2,
            ErrorNumber::CrcError => 3,
            ErrorNumber::DataRangeError => 4,
            ErrorNumber::DataLengthError => 5,
            ErrorNumber::DataLimitError => 6,
            ErrorNumber::AccessError => 7,
            ErrorNumber::Other(n) => n & 0x7F,
        }
    }

    /// The e-Manual's name.
    pub fn name(self) -> &'static str {
        match self {
            ErrorNumber::ResultFail => "Result Fail",
            ErrorNumber::InstructionError => "Instruction Error",
            ErrorNumber::CrcError => "CRC Error",
            ErrorNumber::DataRangeError => "Data Range Error",
            ErrorNumber::DataLengthError => "Data Length Error",
            ErrorNumber::DataLimitError => "Data Limit Error",
            ErrorNumber::AccessError => "Access Error",
            ErrorNumber::Other(_) => "undefined error",
        }
    }
}

impl fmt::Display for ErrorNumber {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{} ({})", self.name(), self.code())
    }
}

/// The Error byte of a status packet: an optional error number plus the Alert flag.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default)]
pub struct ErrorByte(pub u8);

impl ErrorByte {
    pub const OK: ErrorByte = ErrorByte(0);
    pub const ALERT_BIT: u8 = 0x80;

    pub fn new(number: Option<ErrorNumber>, alert: bool) -> ErrorByte {
        ErrorByte(number.map_or(0, ErrorNumber::code) | if alert { Self::ALERT_BIT } else { 0 })
    }
    pub fn number(self) -> Option<ErrorNumber> {
        ErrorNumber::from_code(self.0)
    }
    /// A hardware error is latched in the device: read Hardware Error Status (70).
    pub fn alert(self) -> bool {
        self.0 & Self::ALERT_BIT != 0
    }
}

/// What was wrong with a byte run on the wire. The decoder skips the offending bytes and goes on.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum DecodeError {
    #[error(
        "packet from ID {id}: CRC mismatch (received {received:#06x}, computed {computed:#06x})"
    )]
    BadCrc { id: u8, received: u16, computed: u16 },
    #[error("packet from ID {id}: LEN {length} outside {min}..={max}")]
    BadLength { id: u8, length: u16, min: u16, max: u16 },
    #[error("packet from ID {id}: undefined instruction {instruction:#04x}")]
    BadInstruction { id: u8, instruction: u8 },
    #[error("packet with invalid ID {id:#04x} (devices are 0..=252, broadcast 0xFE)")]
    BadId { id: u8 },
    #[error("packet from ID {id}: {source}")]
    BadStuffing { id: u8, source: crate::bytestuff::InvalidStuffing },
}

/// Coarse classes of [`DecodeError`] and [`Error`], for callers that count or react by class.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum ErrorKind {
    /// A frame with bad CRC, length, ID, instruction or stuffing.
    Corrupt,
    /// No (complete) reply before the deadline.
    Timeout,
    /// A well-formed reply that is not the one asked for (other ID, wrong length, not a status).
    Unexpected,
    /// The device answered with an error number.
    Device,
    /// The request itself is not valid (too long, broadcast where not allowed, ...).
    InvalidRequest,
    /// The transport failed (port closed, I/O error).
    Io,
}

impl DecodeError {
    pub fn kind(&self) -> ErrorKind {
        ErrorKind::Corrupt
    }
}

/// Errors of a master transaction. The master stays usable after every one of them.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    #[error("transport: {0}")]
    Io(#[from] std::io::Error),
    #[error("transport closed")]
    Closed,
    #[error("no reply from ID {id} within {waited:?}")]
    Timeout { id: u8, waited: Duration },
    #[error("corrupt reply: {0}")]
    Decode(#[from] DecodeError),
    #[error("expected a reply from ID {expected}, got one from ID {received}")]
    UnexpectedId { expected: u8, received: u8 },
    #[error("reply from ID {id} is not a status packet (instruction {instruction:#04x})")]
    NotStatus { id: u8, instruction: u8 },
    #[error("reply from ID {id} has {received} parameter bytes, expected {expected}")]
    ReplyLength { id: u8, expected: usize, received: usize },
    #[error("ID {id} reported {number}{}", if *.alert { " with the Alert flag set" } else { "" })]
    Device { id: u8, number: ErrorNumber, alert: bool },
    #[error("invalid request: {0}")]
    InvalidRequest(String),
    /// A bus sequence could not reach its goal (a joint did not settle, or would move too far).
    #[error("{0}")]
    NotSettled(String),
    /// A read-back shows the device is not in the state a sequence wrote (e.g. the safe state).
    #[error("ID {id} is not in the intended state: {what}")]
    Unverified { id: u8, what: String },
}

impl Error {
    pub fn kind(&self) -> ErrorKind {
        match self {
            Error::Io(_) | Error::Closed => ErrorKind::Io,
            Error::Timeout { .. } => ErrorKind::Timeout,
            Error::Decode(e) => e.kind(),
            Error::UnexpectedId { .. } | Error::NotStatus { .. } | Error::ReplyLength { .. } => {
                ErrorKind::Unexpected
            }
            Error::Device { .. } | Error::Unverified { .. } => ErrorKind::Device,
            Error::InvalidRequest(_) | Error::NotSettled(_) => ErrorKind::InvalidRequest,
        }
    }
    /// The device's error number, if the device answered with one.
    pub fn device_error(&self) -> Option<ErrorNumber> {
        match self {
            Error::Device { number, .. } => Some(*number),
            _ => None,
        }
    }
}

pub type Result<T, E = Error> = std::result::Result<T, E>;

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn error_byte_is_a_number_plus_alert() {
        let b = ErrorByte(0x84);
        assert!(b.alert());
        assert_eq!(b.number(), Some(ErrorNumber::DataRangeError));
        assert_eq!(ErrorByte(0x80).number(), None);
        assert_eq!(ErrorByte::new(Some(ErrorNumber::AccessError), true), ErrorByte(0x87));
        // 0x03 is CRC Error, not "Result Fail | Instruction Error".
        assert_eq!(ErrorByte(0x03).number(), Some(ErrorNumber::CrcError));
    }
}
