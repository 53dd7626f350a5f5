//! Sync Write (0x83): `ADDR_L ADDR_H LEN_L LEN_H [ID DATA(LEN)]...` to the broadcast ID; no reply.

use super::{u16_at, ParamError};
use crate::packet::{PacketWriter, MAX_DEVICE_ID};

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct SyncWrite<'a> {
    pub address: u16,
    pub length: u16,
    /// Concatenated `ID DATA(length)` records.
    pub records: &'a [u8],
}

impl<'a> SyncWrite<'a> {
    pub fn decode(p: &'a [u8]) -> Result<Self, ParamError> {
        if p.len() < 4 {
            return Err(ParamError::length("Sync Write", "at least 4", p.len()));
        }
        let length = u16_at(p, 2);
        let records = &p[4..];
        let stride = 1 + length as usize;
        if length == 0 || records.is_empty() || !records.len().is_multiple_of(stride) {
            return Err(ParamError::new(
                "Sync Write",
                format!("{} record bytes are not a multiple of 1 + LEN ({stride})", records.len()),
            ));
        }
        let w = SyncWrite { address: u16_at(p, 0), length, records };
        if let Some((bad, _)) = w.entries().find(|(id, _)| *id > MAX_DEVICE_ID) {
            return Err(ParamError::new("Sync Write", format!("invalid device ID {bad}")));
        }
        Ok(w)
    }

    /// `(id, data)` per device.
    pub fn entries(&self) -> impl Iterator<Item = (u8, &'a [u8])> + 'a {
        self.records.chunks_exact(1 + self.length as usize).map(|c| (c[0], &c[1..]))
    }

    pub fn write_params(&self, w: &mut PacketWriter<'_>) {
        w.u16(self.address).u16(self.length).bytes(self.records);
    }
}
