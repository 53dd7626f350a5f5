//! Control Table Backup (0x20): `01 43 54 52 4C` stores the control table, `02 ...` restores it
//! (the key is ASCII `CTRL`).

use super::ParamError;
use crate::packet::PacketWriter;

pub const KEY: [u8; 4] = *b"CTRL";

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Backup {
    Store,
    Restore,
}

impl Backup {
    pub fn decode(p: &[u8]) -> Result<Self, ParamError> {
        if p.len() != 5 {
            return Err(ParamError::length("Control Table Backup", "5", p.len()));
        }
        if p[1..] != KEY {
            return Err(ParamError::new(
                "Control Table Backup",
                "wrong key (expected 43 54 52 4C)",
            ));
        }
        match p[0] {
            0x01 => Ok(Backup::Store),
            0x02 => Ok(Backup::Restore),
            o => Err(ParamError::new("Control Table Backup", format!("undefined option {o:#04x}"))),
        }
    }
    pub fn write_params(&self, w: &mut PacketWriter<'_>) {
        w.byte(match self {
            Backup::Store => 0x01,
            Backup::Restore => 0x02,
        })
        .bytes(&KEY);
    }
}
