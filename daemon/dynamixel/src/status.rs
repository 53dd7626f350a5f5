//! Status packets, and the combined reply of Fast Sync Read / Fast Bulk Read.
//!
//! A Fast reply is one status packet from ID 0xFE, not byte-stuffed:
//! `... 55 | ERR1 ID1 DATA1 CRC1 | ERR2 ID2 DATA2 CRC2 | ... | ERRn IDn DATAn CRC`.
//! Each intermediate CRC word is the running CRC of every byte from the packet start up to it;
//! the last two bytes are the packet CRC.

use crate::crc::crc16;
use crate::error::ErrorByte;
use crate::packet::{BROADCAST_ID, HEADER, PREFIX_LEN, STATUS};

pub use crate::packet::{encode_status, Status};

/// One device's part of a Fast reply.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct FastPart<'a> {
    pub error: ErrorByte,
    pub id: u8,
    pub data: &'a [u8],
}

pub struct FastReply;

impl FastReply {
    /// Appends the combined reply for `parts` (in request order) to `out`; returns its length.
    pub fn encode(parts: &[FastPart<'_>], out: &mut Vec<u8>) -> usize {
        let start = out.len();
        let body: usize = parts.iter().map(|p| 2 + p.data.len()).sum::<usize>()
            + 2 * parts.len().saturating_sub(1);
        let len = (1 + body + 2) as u16;
        out.extend_from_slice(&HEADER);
        out.push(BROADCAST_ID);
        out.extend_from_slice(&len.to_le_bytes());
        out.push(STATUS);
        for p in parts {
            out.push(p.error.0);
            out.push(p.id);
            out.extend_from_slice(p.data);
            // The running CRC, which for the last part is the packet CRC.
            let crc = crc16(&out[start..]);
            out.extend_from_slice(&crc.to_le_bytes());
        }
        if parts.is_empty() {
            let crc = crc16(&out[start..]);
            out.extend_from_slice(&crc.to_le_bytes());
        }
        out.len() - start
    }

    /// Splits the parameters of a decoded Fast reply (the frame's params: `ERR1 ID1 ...`, the
    /// final packet CRC already checked and removed) into parts, given each device's data
    /// length in request order. Returns `None` when the lengths do not add up.
    pub fn parts<'a>(
        params: &'a [u8],
        lengths: &[usize],
        out: &mut dyn FnMut(usize, FastPart<'a>),
    ) -> Option<()> {
        let expected: usize =
            lengths.iter().map(|l| 2 + l).sum::<usize>() + 2 * lengths.len().saturating_sub(1);
        if params.len() != expected || lengths.is_empty() {
            return None;
        }
        let mut at = 0;
        for (i, &l) in lengths.iter().enumerate() {
            let part = FastPart {
                error: ErrorByte(params[at]),
                id: params[at + 1],
                data: &params[at + 2..at + 2 + l],
            };
            out(i, part);
            at += 2 + l + if i + 1 < lengths.len() { 2 } else { 0 };
        }
        Some(())
    }

    /// Checks the intermediate running CRC words of a complete Fast reply on the wire.
    pub fn check_running_crcs(packet: &[u8], lengths: &[usize]) -> bool {
        let mut at = PREFIX_LEN + 1;
        for (i, &l) in lengths.iter().enumerate() {
            at += 2 + l;
            if at + 2 > packet.len() {
                return false;
            }
            if i + 1 < lengths.len() {
                let crc = crc16(&packet[..at]);
                if packet[at..at + 2] != crc.to_le_bytes() {
                    return false;
                }
                at += 2;
            }
        }
        true
    }
}
