//! Instructions: one file per instruction with its parameter layout; [`Instruction`] ties them
//! together for encoding (master side) and decoding (device side).

pub mod action;
pub mod backup;
pub mod bulk_read;
pub mod bulk_write;
pub mod clear;
pub mod factory_reset;
pub mod fast_bulk_read;
pub mod fast_sync_read;
pub mod ping;
pub mod read;
pub mod reboot;
pub mod reg_write;
pub mod sync_read;
pub mod sync_write;
pub mod write;

pub use backup::Backup;
pub use bulk_read::{BulkRead, BulkReadEntry};
pub use bulk_write::{BulkWrite, BulkWriteEntry};
pub use clear::Clear;
pub use factory_reset::FactoryReset;
pub use ping::PingReply;
pub use read::Read;
pub use sync_read::SyncRead;
pub use sync_write::SyncWrite;
pub use write::Write;

use crate::packet::PacketWriter;

/// Instruction codes (the e-Manual's table).
pub mod code {
    pub const PING: u8 = 0x01;
    pub const READ: u8 = 0x02;
    pub const WRITE: u8 = 0x03;
    pub const REG_WRITE: u8 = 0x04;
    pub const ACTION: u8 = 0x05;
    pub const FACTORY_RESET: u8 = 0x06;
    pub const REBOOT: u8 = 0x08;
    pub const CLEAR: u8 = 0x10;
    pub const CONTROL_TABLE_BACKUP: u8 = 0x20;
    pub const STATUS: u8 = 0x55;
    pub const SYNC_READ: u8 = 0x82;
    pub const SYNC_WRITE: u8 = 0x83;
    pub const FAST_SYNC_READ: u8 = 0x8A;
    pub const BULK_READ: u8 = 0x92;
    pub const BULK_WRITE: u8 = 0x93;
    pub const FAST_BULK_READ: u8 = 0x9A;
}

/// True for the instruction codes of Protocol 2.0 other than Status.
pub fn is_defined(c: u8) -> bool {
    use code::*;
    matches!(
        c,
        PING | READ
            | WRITE
            | REG_WRITE
            | ACTION
            | FACTORY_RESET
            | REBOOT
            | CLEAR
            | CONTROL_TABLE_BACKUP
            | SYNC_READ
            | SYNC_WRITE
            | FAST_SYNC_READ
            | BULK_READ
            | BULK_WRITE
            | FAST_BULK_READ
    )
}

/// The parameters do not form a valid instruction of that code.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("{instruction}: {problem}")]
pub struct ParamError {
    pub instruction: &'static str,
    pub problem: String,
}

impl ParamError {
    pub(crate) fn new(instruction: &'static str, problem: impl Into<String>) -> Self {
        ParamError { instruction, problem: problem.into() }
    }
    pub(crate) fn length(instruction: &'static str, expected: &str, got: usize) -> Self {
        Self::new(instruction, format!("expected {expected} parameter bytes, got {got}"))
    }
}

/// One instruction with its parameters; slices borrow from the decoded frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Instruction<'a> {
    Ping,
    Read(Read),
    Write(Write<'a>),
    RegWrite(Write<'a>),
    Action,
    FactoryReset(FactoryReset),
    Reboot,
    Clear(Clear),
    ControlTableBackup(Backup),
    SyncRead(SyncRead<'a>),
    SyncWrite(SyncWrite<'a>),
    FastSyncRead(SyncRead<'a>),
    BulkRead(BulkRead<'a>),
    BulkWrite(BulkWrite<'a>),
    FastBulkRead(BulkRead<'a>),
}

impl<'a> Instruction<'a> {
    pub fn code(&self) -> u8 {
        use code::*;
        match self {
            Instruction::Ping => PING,
            Instruction::Read(_) => READ,
            Instruction::Write(_) => WRITE,
            Instruction::RegWrite(_) => REG_WRITE,
            Instruction::Action => ACTION,
            Instruction::FactoryReset(_) => FACTORY_RESET,
            Instruction::Reboot => REBOOT,
            Instruction::Clear(_) => CLEAR,
            Instruction::ControlTableBackup(_) => CONTROL_TABLE_BACKUP,
            Instruction::SyncRead(_) => SYNC_READ,
            Instruction::SyncWrite(_) => SYNC_WRITE,
            Instruction::FastSyncRead(_) => FAST_SYNC_READ,
            Instruction::BulkRead(_) => BULK_READ,
            Instruction::BulkWrite(_) => BULK_WRITE,
            Instruction::FastBulkRead(_) => FAST_BULK_READ,
        }
    }

    /// The e-Manual's name of the instruction.
    pub fn name(&self) -> &'static str {
        name_of(self.code())
    }

    /// Parses the unstuffed parameters of an instruction packet.
    pub fn decode(instruction: u8, params: &'a [u8]) -> Result<Self, ParamError> {
        use code::*;
        let no_params = |i: Instruction<'a>| {
            if params.is_empty() {
                Ok(i)
            } else {
                Err(ParamError::length(name_of(instruction), "0", params.len()))
            }
        };
        match instruction {
            PING => no_params(Instruction::Ping),
            READ => Read::decode(params).map(Instruction::Read),
            WRITE => Write::decode("Write", params).map(Instruction::Write),
            REG_WRITE => Write::decode("Reg Write", params).map(Instruction::RegWrite),
            ACTION => no_params(Instruction::Action),
            FACTORY_RESET => FactoryReset::decode(params).map(Instruction::FactoryReset),
            REBOOT => no_params(Instruction::Reboot),
            CLEAR => Clear::decode(params).map(Instruction::Clear),
            CONTROL_TABLE_BACKUP => Backup::decode(params).map(Instruction::ControlTableBackup),
            SYNC_READ => SyncRead::decode("Sync Read", params).map(Instruction::SyncRead),
            SYNC_WRITE => SyncWrite::decode(params).map(Instruction::SyncWrite),
            FAST_SYNC_READ => {
                SyncRead::decode("Fast Sync Read", params).map(Instruction::FastSyncRead)
            }
            BULK_READ => BulkRead::decode("Bulk Read", params).map(Instruction::BulkRead),
            BULK_WRITE => BulkWrite::decode(params).map(Instruction::BulkWrite),
            FAST_BULK_READ => {
                BulkRead::decode("Fast Bulk Read", params).map(Instruction::FastBulkRead)
            }
            other => {
                Err(ParamError::new("instruction", format!("undefined instruction {other:#04x}")))
            }
        }
    }

    /// Writes the parameters into a packet under construction.
    pub fn write_params(&self, w: &mut PacketWriter<'_>) {
        match self {
            Instruction::Ping | Instruction::Action | Instruction::Reboot => {}
            Instruction::Read(r) => r.write_params(w),
            Instruction::Write(x) | Instruction::RegWrite(x) => x.write_params(w),
            Instruction::FactoryReset(f) => f.write_params(w),
            Instruction::Clear(c) => c.write_params(w),
            Instruction::ControlTableBackup(b) => b.write_params(w),
            Instruction::SyncRead(s) | Instruction::FastSyncRead(s) => s.write_params(w),
            Instruction::SyncWrite(s) => s.write_params(w),
            Instruction::BulkRead(b) | Instruction::FastBulkRead(b) => b.write_params(w),
            Instruction::BulkWrite(b) => b.write_params(w),
        }
    }

    /// Appends the whole instruction packet for `id` to `out`; returns its wire length.
    pub fn encode(&self, id: u8, out: &mut Vec<u8>) -> usize {
        let mut w = PacketWriter::instruction(id, self.code(), out);
        self.write_params(&mut w);
        w.finish()
    }

    /// True for instructions that are only valid with the broadcast ID.
    pub fn is_broadcast_only(&self) -> bool {
        matches!(
            self,
            Instruction::SyncRead(_)
                | Instruction::SyncWrite(_)
                | Instruction::FastSyncRead(_)
                | Instruction::BulkRead(_)
                | Instruction::BulkWrite(_)
                | Instruction::FastBulkRead(_)
        )
    }
}

pub fn name_of(c: u8) -> &'static str {
    use code::*;
    match c {
        PING => "Ping",
        READ => "Read",
        WRITE => "Write",
        REG_WRITE => "Reg Write",
        ACTION => "Action",
        FACTORY_RESET => "Factory Reset",
        REBOOT => "Reboot",
        CLEAR => "Clear",
        CONTROL_TABLE_BACKUP => "Control Table Backup",
        STATUS => "Status",
        SYNC_READ => "Sync Read",
        SYNC_WRITE => "Sync Write",
        FAST_SYNC_READ => "Fast Sync Read",
        BULK_READ => "Bulk Read",
        BULK_WRITE => "Bulk Write",
        FAST_BULK_READ => "Fast Bulk Read",
        _ => "undefined",
    }
}

pub(crate) fn u16_at(p: &[u8], i: usize) -> u16 {
    u16::from_le_bytes([p[i], p[i + 1]])
}
