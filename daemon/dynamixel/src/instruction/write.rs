//! Write (0x03): `ADDR_L ADDR_H DATA...`; the data are written at once.

use super::{u16_at, ParamError};
use crate::packet::PacketWriter;

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Write<'a> {
    pub address: u16,
    pub data: &'a [u8],
}

impl<'a> Write<'a> {
    pub fn decode(name: &'static str, p: &'a [u8]) -> Result<Self, ParamError> {
        if p.len() < 3 {
            return Err(ParamError::length(name, "at least 3", p.len()));
        }
        Ok(Write { address: u16_at(p, 0), data: &p[2..] })
    }
    pub fn write_params(&self, w: &mut PacketWriter<'_>) {
        w.u16(self.address).bytes(self.data);
    }
}
