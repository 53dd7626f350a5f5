//! Bulk Write (0x93): `[ID ADDR_L ADDR_H LEN_L LEN_H DATA(LEN)]...` to the broadcast ID; no reply.

use super::{u16_at, ParamError};
use crate::packet::{PacketWriter, MAX_DEVICE_ID};

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct BulkWriteEntry<'a> {
    pub id: u8,
    pub address: u16,
    pub data: &'a [u8],
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct BulkWrite<'a> {
    pub records: &'a [u8],
}

impl<'a> BulkWrite<'a> {
    pub fn decode(p: &'a [u8]) -> Result<Self, ParamError> {
        if p.is_empty() {
            return Err(ParamError::length("Bulk Write", "at least 6", 0));
        }
        let mut rest = p;
        while !rest.is_empty() {
            if rest.len() < 5 {
                return Err(ParamError::new(
                    "Bulk Write",
                    format!("truncated record header ({} bytes)", rest.len()),
                ));
            }
            let len = u16_at(rest, 3) as usize;
            if len == 0 || rest.len() < 5 + len {
                return Err(ParamError::new(
                    "Bulk Write",
                    format!("record for ID {} declares {len} data bytes", rest[0]),
                ));
            }
            if rest[0] > MAX_DEVICE_ID {
                return Err(ParamError::new(
                    "Bulk Write",
                    format!("invalid device ID {}", rest[0]),
                ));
            }
            rest = &rest[5 + len..];
        }
        Ok(BulkWrite { records: p })
    }

    /// The records; only valid on a decoded (checked) value.
    pub fn entries(&self) -> impl Iterator<Item = BulkWriteEntry<'a>> + 'a {
        let mut rest = self.records;
        std::iter::from_fn(move || {
            if rest.len() < 5 {
                return None;
            }
            let len = (u16_at(rest, 3) as usize).min(rest.len() - 5);
            let e =
                BulkWriteEntry { id: rest[0], address: u16_at(rest, 1), data: &rest[5..5 + len] };
            rest = &rest[5 + len..];
            Some(e)
        })
    }

    pub fn write_params(&self, w: &mut PacketWriter<'_>) {
        w.bytes(self.records);
    }
}
