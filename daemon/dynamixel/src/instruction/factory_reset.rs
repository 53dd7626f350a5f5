//! Factory Reset (0x06): one parameter, which items survive.

use super::ParamError;
use crate::packet::PacketWriter;

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum FactoryReset {
    /// 0xFF: reset everything, ID included.
    All,
    /// 0x01: everything but the ID.
    ExceptId,
    /// 0x02: everything but the ID and the Baud Rate.
    ExceptIdAndBaud,
}

impl FactoryReset {
    pub fn code(self) -> u8 {
        match self {
            FactoryReset::All => 0xFF,
            FactoryReset::ExceptId => 0x01,
            FactoryReset::ExceptIdAndBaud => 0x02,
        }
    }
    pub fn decode(p: &[u8]) -> Result<Self, ParamError> {
        match p {
            [0xFF] => Ok(FactoryReset::All),
            [0x01] => Ok(FactoryReset::ExceptId),
            [0x02] => Ok(FactoryReset::ExceptIdAndBaud),
            [x] => Err(ParamError::new("Factory Reset", format!("undefined option {x:#04x}"))),
            _ => Err(ParamError::length("Factory Reset", "1", p.len())),
        }
    }
    pub fn write_params(&self, w: &mut PacketWriter<'_>) {
        w.byte(self.code());
    }
}
