//! Ping (0x01): no parameters. Every device answers, whatever its Status Return Level; with the
//! broadcast ID every device on the bus answers in turn.

use crate::instruction::ParamError;

/// The parameters of a Ping reply.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct PingReply {
    pub model_number: u16,
    pub firmware_version: u8,
}

impl PingReply {
    pub fn decode(params: &[u8]) -> Result<Self, ParamError> {
        match params {
            [l, h, fw] => {
                Ok(PingReply { model_number: u16::from_le_bytes([*l, *h]), firmware_version: *fw })
            }
            _ => Err(ParamError::length("Ping reply", "3", params.len())),
        }
    }
    pub fn params(&self) -> [u8; 3] {
        let m = self.model_number.to_le_bytes();
        [m[0], m[1], self.firmware_version]
    }
}
