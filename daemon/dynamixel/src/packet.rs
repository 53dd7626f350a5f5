//! Packet framing: header, ID, LEN, instruction, (stuffed) parameters, CRC.
//!
//! Instruction: `FF FF FD 00 | ID | LEN_L LEN_H | INST | P1..Pn | CRC_L CRC_H`, LEN = n + 3.
//! Status:      `FF FF FD 00 | ID | LEN_L LEN_H | 55 | ERR | P1..Pn | CRC_L CRC_H`, LEN = n + 4.
//! LEN counts the stuffed bytes.

use crate::bytestuff;
use crate::crc::crc16;
use crate::error::ErrorByte;

pub const HEADER: [u8; 4] = [0xFF, 0xFF, 0xFD, 0x00];
/// Header + ID + LEN.
pub const PREFIX_LEN: usize = 7;
pub const BROADCAST_ID: u8 = 0xFE;
/// Highest device ID (253 and 255 are not used).
pub const MAX_DEVICE_ID: u8 = 252;
/// Instruction code of a status packet.
pub const STATUS: u8 = 0x55;

/// True for the IDs a packet may carry: devices 0..=252 and broadcast.
pub fn is_valid_id(id: u8) -> bool {
    id <= MAX_DEVICE_ID || id == BROADCAST_ID
}

/// Bytes on the wire for a packet with `stuffed_body` bytes from the instruction byte through
/// the last parameter.
pub const fn wire_len(stuffed_body: usize) -> usize {
    PREFIX_LEN + stuffed_body + 2
}

/// Builds one packet in place in an output buffer: prefix, stuffed body, LEN and CRC. It never
/// allocates beyond the buffer's growth, so a reused buffer makes encoding allocation-free.
pub struct PacketWriter<'o> {
    out: &'o mut Vec<u8>,
    start: usize,
    /// Last three body bytes (original stream) for the stuffing window.
    window: u32,
    stuffed: bool,
}

impl<'o> PacketWriter<'o> {
    fn begin(id: u8, first: u8, stuffed: bool, out: &'o mut Vec<u8>) -> Self {
        let start = out.len();
        out.extend_from_slice(&HEADER);
        out.push(id);
        out.extend_from_slice(&[0, 0]);
        let mut w = PacketWriter { out, start, window: 0, stuffed };
        w.byte(first);
        w
    }

    /// An instruction packet; the body is stuffed.
    pub fn instruction(id: u8, instruction: u8, out: &'o mut Vec<u8>) -> Self {
        Self::begin(id, instruction, true, out)
    }

    /// A status packet with its Error byte; the body is stuffed.
    pub fn status(id: u8, error: ErrorByte, out: &'o mut Vec<u8>) -> Self {
        let mut w = Self::begin(id, STATUS, true, out);
        w.byte(error.0);
        w
    }

    /// The combined status of a Fast Sync/Bulk Read (ID 0xFE), which is not stuffed.
    pub fn fast_status(out: &'o mut Vec<u8>) -> Self {
        Self::begin(BROADCAST_ID, STATUS, false, out)
    }

    #[inline]
    pub fn byte(&mut self, b: u8) -> &mut Self {
        self.out.push(b);
        if self.stuffed {
            self.window = ((self.window << 8) | b as u32) & 0x00FF_FFFF;
            if self.window == 0x00FF_FFFD {
                self.out.push(0xFD);
                // The inserted FD is not part of the original stream; the window keeps the
                // original bytes, and a match cannot overlap the previous one.
            }
        }
        self
    }

    pub fn bytes(&mut self, bytes: &[u8]) -> &mut Self {
        for &b in bytes {
            self.byte(b);
        }
        self
    }

    pub fn u16(&mut self, v: u16) -> &mut Self {
        self.bytes(&v.to_le_bytes())
    }

    /// The CRC of everything written so far (for the running CRC words of Fast replies).
    pub fn running_crc(&mut self) -> u16 {
        self.patch_len(2);
        crc16(&self.out[self.start..])
    }

    fn patch_len(&mut self, extra: usize) {
        let len = (self.out.len() - self.start - PREFIX_LEN + extra) as u16;
        self.out[self.start + 5..self.start + 7].copy_from_slice(&len.to_le_bytes());
    }

    /// Patches LEN and appends the CRC. Returns the packet's length on the wire.
    pub fn finish(mut self) -> usize {
        self.patch_len(2);
        let crc = crc16(&self.out[self.start..]);
        self.out.extend_from_slice(&crc.to_le_bytes());
        self.out.len() - self.start
    }
}

/// Appends an instruction packet to `out` (stuffing the instruction byte and parameters).
pub fn encode_instruction(id: u8, instruction: u8, params: &[u8], out: &mut Vec<u8>) {
    let mut w = PacketWriter::instruction(id, instruction, out);
    w.bytes(params);
    w.finish();
}

/// Appends a status packet (stuffed) to `out`.
pub fn encode_status(id: u8, error: ErrorByte, params: &[u8], out: &mut Vec<u8>) {
    let mut w = PacketWriter::status(id, error, out);
    w.bytes(params);
    w.finish();
}

/// A decoded packet, borrowed from the decoder: parameters are unstuffed.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Frame<'a> {
    pub id: u8,
    pub instruction: u8,
    /// Unstuffed parameters (for a status packet, the Error byte first).
    pub params: &'a [u8],
}

/// A status packet's content.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Status<'a> {
    pub id: u8,
    pub error: ErrorByte,
    pub params: &'a [u8],
}

impl<'a> Frame<'a> {
    pub fn is_status(&self) -> bool {
        self.instruction == STATUS
    }
    /// The status view of this frame; `None` when it is not a status packet or has no Error byte.
    pub fn status(&self) -> Option<Status<'a>> {
        if !self.is_status() || self.params.is_empty() {
            return None;
        }
        Some(Status { id: self.id, error: ErrorByte(self.params[0]), params: &self.params[1..] })
    }
}

/// Appends the stuffed wire form of a whole packet given its unstuffed fields; convenience for
/// tests and tools.
pub fn encode_frame(frame: &Frame<'_>, out: &mut Vec<u8>) {
    encode_instruction(frame.id, frame.instruction, frame.params, out)
}

/// The stuffed length of a body (instruction byte + params), for timing estimates.
pub fn stuffed_body_len(instruction: u8, params: &[u8]) -> usize {
    // The window can span the instruction byte and the first parameters; the instruction byte
    // itself is never FF or FD, so it only adds one byte.
    debug_assert!(instruction < 0xFD);
    1 + bytestuff::stuffed_len(params)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ping_instruction() {
        let mut v = Vec::new();
        encode_instruction(1, 0x01, &[], &mut v);
        assert_eq!(v, [0xFF, 0xFF, 0xFD, 0x00, 0x01, 0x03, 0x00, 0x01, 0x19, 0x4E]);
    }

    #[test]
    fn len_counts_stuffed_bytes() {
        let mut v = Vec::new();
        encode_instruction(1, 0x03, &[0x00, 0x00, 0xFF, 0xFF, 0xFD], &mut v);
        // INST + 5 params + 1 stuffing + CRC = 9
        assert_eq!(u16::from_le_bytes([v[5], v[6]]), 9);
        assert_eq!(&v[8..14], &[0x00, 0x00, 0xFF, 0xFF, 0xFD, 0xFD]);
    }
}
