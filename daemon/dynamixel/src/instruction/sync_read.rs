//! Sync Read (0x82): `ADDR_L ADDR_H LEN_L LEN_H ID1 ID2 ...` to the broadcast ID; each device
//! answers with its own status packet, in the order of the IDs.

use super::{u16_at, ParamError};
use crate::packet::{PacketWriter, MAX_DEVICE_ID};

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct SyncRead<'a> {
    pub address: u16,
    pub length: u16,
    pub ids: &'a [u8],
}

impl<'a> SyncRead<'a> {
    pub fn decode(name: &'static str, p: &'a [u8]) -> Result<Self, ParamError> {
        if p.len() < 5 {
            return Err(ParamError::length(name, "at least 5", p.len()));
        }
        let ids = &p[4..];
        if let Some(bad) = ids.iter().find(|&&id| id > MAX_DEVICE_ID) {
            return Err(ParamError::new(name, format!("invalid device ID {bad}")));
        }
        Ok(SyncRead { address: u16_at(p, 0), length: u16_at(p, 2), ids })
    }
    pub fn write_params(&self, w: &mut PacketWriter<'_>) {
        w.u16(self.address).u16(self.length).bytes(self.ids);
    }
}
