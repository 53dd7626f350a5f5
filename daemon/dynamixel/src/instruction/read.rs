//! Read (0x02): `ADDR_L ADDR_H LEN_L LEN_H`; the reply carries LEN data bytes.

use super::{u16_at, ParamError};
use crate::packet::PacketWriter;

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Read {
    pub address: u16,
    pub length: u16,
}

impl Read {
    pub fn decode(p: &[u8]) -> Result<Self, ParamError> {
        if p.len() != 4 {
            return Err(ParamError::length("Read", "4", p.len()));
        }
        Ok(Read { address: u16_at(p, 0), length: u16_at(p, 2) })
    }
    pub fn write_params(&self, w: &mut PacketWriter<'_>) {
        w.u16(self.address).u16(self.length);
    }
}
