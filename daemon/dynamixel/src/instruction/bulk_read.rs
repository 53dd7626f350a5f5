//! Bulk Read (0x92): `[ID ADDR_L ADDR_H LEN_L LEN_H]...` to the broadcast ID; each device answers
//! with its own status packet, in request order. Fast Bulk Read (0x9A) shares the layout.

use super::{u16_at, ParamError};
use crate::packet::{PacketWriter, MAX_DEVICE_ID};

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct BulkReadEntry {
    pub id: u8,
    pub address: u16,
    pub length: u16,
}

impl BulkReadEntry {
    pub fn to_bytes(&self) -> [u8; 5] {
        let a = self.address.to_le_bytes();
        let l = self.length.to_le_bytes();
        [self.id, a[0], a[1], l[0], l[1]]
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct BulkRead<'a> {
    /// Concatenated 5-byte records.
    pub records: &'a [u8],
}

impl<'a> BulkRead<'a> {
    pub fn decode(name: &'static str, p: &'a [u8]) -> Result<Self, ParamError> {
        if p.is_empty() || !p.len().is_multiple_of(5) {
            return Err(ParamError::length(name, "a non-zero multiple of 5", p.len()));
        }
        let b = BulkRead { records: p };
        for e in b.entries() {
            if e.id > MAX_DEVICE_ID {
                return Err(ParamError::new(name, format!("invalid device ID {}", e.id)));
            }
            if b.entries().filter(|x| x.id == e.id).count() > 1 {
                return Err(ParamError::new(name, format!("ID {} listed twice", e.id)));
            }
        }
        Ok(b)
    }

    pub fn entries(&self) -> impl Iterator<Item = BulkReadEntry> + 'a {
        self.records.chunks_exact(5).map(|c| BulkReadEntry {
            id: c[0],
            address: u16_at(c, 1),
            length: u16_at(c, 3),
        })
    }

    pub fn write_params(&self, w: &mut PacketWriter<'_>) {
        w.bytes(self.records);
    }
}
