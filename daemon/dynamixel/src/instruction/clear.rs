//! Clear (0x10): `01 44 58 4C 22` resets the multi-turn revolution count of Present Position;
//! the device accepts it only while the joint is stopped (Result Fail otherwise).

use super::ParamError;
use crate::packet::PacketWriter;

/// The fixed key after the option byte: ASCII `DXL"`.
pub const KEY: [u8; 4] = [0x44, 0x58, 0x4C, 0x22];

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Clear {
    /// Option 0x01: reset the multi-turn information.
    MultiTurn,
}

impl Clear {
    pub fn decode(p: &[u8]) -> Result<Self, ParamError> {
        match p {
            [0x01, k @ ..] if k == KEY => Ok(Clear::MultiTurn),
            [_, k @ ..] if k.len() == 4 && k != KEY => {
                Err(ParamError::new("Clear", "wrong key (expected 44 58 4C 22)"))
            }
            [o, _, _, _, _] => Err(ParamError::new("Clear", format!("undefined option {o:#04x}"))),
            _ => Err(ParamError::length("Clear", "5", p.len())),
        }
    }
    pub fn write_params(&self, w: &mut PacketWriter<'_>) {
        w.byte(0x01).bytes(&KEY);
    }
}
