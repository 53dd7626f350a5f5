//! Streaming decoder: bytes in, frames out.
//!
//! It finds `FF FF FD 00` (a stuffed `FF FF FD FD` inside data is not a header), waits for LEN
//! bytes, checks the CRC, and unstuffs. Garbage before a header is skipped and counted; a frame
//! with a bad ID, LEN, CRC, instruction or stuffing yields a typed error and the decoder
//! resynchronises one byte past the false header. Partial reads and several packets in one read
//! are both fine. It never panics and never allocates after construction.
//!
//! Fast Sync/Bulk Read replies (status from ID 0xFE) are not byte-stuffed: their parameters are
//! passed through unchanged.

use crate::bytestuff;
use crate::crc::crc16;
use crate::error::DecodeError;
use crate::instruction;
use crate::packet::{is_valid_id, Frame, BROADCAST_ID, HEADER, PREFIX_LEN, STATUS};

/// Largest LEN accepted by default: more than any X-series control table (662 bytes) plus the
/// framing of a Sync/Bulk transfer to many devices.
pub const DEFAULT_MAX_LEN: u16 = 4096;

pub struct Decoder {
    buf: Vec<u8>,
    /// Start of unconsumed bytes in `buf`.
    head: usize,
    /// Unstuffed parameters of the last frame.
    params: Vec<u8>,
    max_len: u16,
    skipped: u64,
}

impl Default for Decoder {
    fn default() -> Self {
        Decoder::new(DEFAULT_MAX_LEN)
    }
}

impl Decoder {
    pub fn new(max_len: u16) -> Decoder {
        let cap = wire_capacity(max_len);
        Decoder {
            buf: Vec::with_capacity(2 * cap),
            head: 0,
            params: Vec::with_capacity(cap),
            max_len,
            skipped: 0,
        }
    }

    /// Number of garbage bytes skipped while looking for headers, since construction.
    pub fn skipped_bytes(&self) -> u64 {
        self.skipped
    }

    /// Bytes buffered but not yet consumed.
    pub fn pending(&self) -> usize {
        self.buf.len() - self.head
    }

    /// Drops everything buffered (e.g. after an inter-byte gap, or before a new transaction).
    pub fn clear(&mut self) {
        self.buf.clear();
        self.head = 0;
    }

    /// The line went quiet with a frame incomplete (the protocol's inter-byte gap, or a reply
    /// deadline): the frame at the head cannot complete, so its header was false or the packet
    /// was cut. Skip past that header so the bytes after it are scanned again.
    pub fn on_gap(&mut self) {
        if self.pending() >= HEADER.len() && self.buf[self.head..self.head + 4] == HEADER {
            self.head += 1;
            self.skipped += 1;
        }
    }

    /// Appends received bytes. If the buffer would exceed its capacity, the oldest unconsumed
    /// bytes are dropped (counted as skipped): no frame can be that long.
    pub fn push(&mut self, mut bytes: &[u8]) {
        let cap = self.buf.capacity();
        if self.buf.len() + bytes.len() > cap {
            self.buf.drain(..self.head);
            self.head = 0;
        }
        if bytes.len() > cap {
            let drop = bytes.len() - cap;
            self.skipped += (self.buf.len() + drop) as u64;
            self.buf.clear();
            bytes = &bytes[drop..];
        }
        let over = (self.buf.len() + bytes.len()).saturating_sub(cap);
        if over > 0 {
            self.buf.drain(..over);
            self.skipped += over as u64;
        }
        self.buf.extend_from_slice(bytes);
    }

    /// The next complete frame, an error for a bad one, or `None` when more bytes are needed.
    pub fn next_frame(&mut self) -> Option<Result<Frame<'_>, DecodeError>> {
        match self.scan()? {
            Ok(range) => {
                let (id, instruction, body) = range;
                Some(Ok(Frame { id, instruction, params: &self.params[..body] }))
            }
            Err(e) => Some(Err(e)),
        }
    }

    /// Finds the next frame; on success its parameters are in `self.params[..n]`.
    fn scan(&mut self) -> Option<Result<(u8, u8, usize), DecodeError>> {
        let data = &self.buf[self.head..];
        // Look for a header; everything before it is garbage.
        let Some(pos) = find_header(data) else {
            // Keep a possible partial header at the end.
            let keep = partial_header_suffix(data);
            let drop = data.len() - keep;
            self.skipped += drop as u64;
            self.head += drop;
            self.compact();
            return None;
        };
        self.skipped += pos as u64;
        self.head += pos;
        let data = &self.buf[self.head..];
        if data.len() < PREFIX_LEN {
            self.compact();
            return None;
        }
        let id = data[4];
        let len = u16::from_le_bytes([data[5], data[6]]);
        if !is_valid_id(id) {
            self.head += 1;
            return Some(Err(DecodeError::BadId { id }));
        }
        // INST + CRC at least; a status additionally has its Error byte, checked below.
        if !(3..=self.max_len).contains(&len) {
            self.head += 1;
            return Some(Err(DecodeError::BadLength {
                id,
                length: len,
                min: 3,
                max: self.max_len,
            }));
        }
        let total = PREFIX_LEN + len as usize;
        if data.len() < total {
            self.compact();
            return None;
        }
        let packet = &data[..total];
        let computed = crc16(&packet[..total - 2]);
        let received = u16::from_le_bytes([packet[total - 2], packet[total - 1]]);
        if computed != received {
            self.head += 1;
            return Some(Err(DecodeError::BadCrc { id, received, computed }));
        }
        let inst = packet[PREFIX_LEN];
        let body = &packet[PREFIX_LEN + 1..total - 2];
        if !instruction::is_defined(inst) && inst != STATUS {
            self.head += total;
            return Some(Err(DecodeError::BadInstruction { id, instruction: inst }));
        }
        if inst == STATUS && len < 4 {
            self.head += total;
            return Some(Err(DecodeError::BadLength {
                id,
                length: len,
                min: 4,
                max: self.max_len,
            }));
        }
        self.params.clear();
        if inst == STATUS && id == BROADCAST_ID {
            // Fast Sync/Bulk Read reply: not stuffed.
            self.params.extend_from_slice(body);
        } else if let Err(source) = stuff_aware_unstuff(inst, body, &mut self.params) {
            self.head += total;
            return Some(Err(DecodeError::BadStuffing { id, source }));
        }
        self.head += total;
        let n = self.params.len();
        Some(Ok((id, inst, n)))
    }

    /// Moves unconsumed bytes to the front when that frees a useful amount of room.
    fn compact(&mut self) {
        if self.head > 0 && (self.head == self.buf.len() || self.head > self.buf.capacity() / 2) {
            self.buf.drain(..self.head);
            self.head = 0;
        }
    }
}

/// The stuffing window starts at the instruction byte; since no instruction byte is FF or FD it
/// cannot start a pattern, so unstuffing the parameters alone is equivalent.
fn stuff_aware_unstuff(
    inst: u8,
    body: &[u8],
    out: &mut Vec<u8>,
) -> Result<usize, bytestuff::InvalidStuffing> {
    debug_assert!(inst < 0xFD);
    bytestuff::unstuff(body, out).map_err(|e| bytestuff::InvalidStuffing { offset: e.offset + 1 })
}

fn wire_capacity(max_len: u16) -> usize {
    PREFIX_LEN + max_len as usize
}

fn find_header(data: &[u8]) -> Option<usize> {
    data.windows(4).position(|w| w == HEADER)
}

/// Length of the longest suffix of `data` that is a proper prefix of the header.
fn partial_header_suffix(data: &[u8]) -> usize {
    (1..HEADER.len())
        .rev()
        .find(|&k| data.len() >= k && data[data.len() - k..] == HEADER[..k])
        .unwrap_or(0)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::packet::encode_instruction;

    fn ping(id: u8) -> Vec<u8> {
        let mut v = Vec::new();
        encode_instruction(id, 0x01, &[], &mut v);
        v
    }

    #[test]
    fn garbage_split_and_back_to_back() {
        let mut d = Decoder::default();
        let mut stream = vec![0x00, 0xFF, 0xFF, 0x12];
        stream.extend(ping(1));
        stream.extend(ping(2));
        for chunk in stream.chunks(3) {
            d.push(chunk);
        }
        assert_eq!(d.next_frame().unwrap().unwrap().id, 1);
        assert_eq!(d.next_frame().unwrap().unwrap().id, 2);
        assert!(d.next_frame().is_none());
        assert_eq!(d.skipped_bytes(), 4);
    }

    #[test]
    fn bad_crc_then_resync() {
        let mut d = Decoder::default();
        let mut bad = ping(1);
        bad[8] ^= 1;
        d.push(&bad);
        d.push(&ping(3));
        assert!(matches!(d.next_frame(), Some(Err(DecodeError::BadCrc { id: 1, .. }))));
        assert_eq!(d.next_frame().unwrap().unwrap().id, 3);
    }

    #[test]
    fn bad_id_and_length() {
        let mut d = Decoder::default();
        d.push(&[0xFF, 0xFF, 0xFD, 0x00, 0xFD, 0x03, 0x00]);
        assert!(matches!(d.next_frame(), Some(Err(DecodeError::BadId { id: 0xFD }))));
        let mut d = Decoder::default();
        d.push(&[0xFF, 0xFF, 0xFD, 0x00, 0x01, 0x02, 0x00]);
        assert!(matches!(d.next_frame(), Some(Err(DecodeError::BadLength { length: 2, .. }))));
    }

    #[test]
    fn undefined_instruction() {
        let mut d = Decoder::default();
        let mut v = Vec::new();
        encode_instruction(1, 0x77, &[], &mut v);
        d.push(&v);
        assert!(matches!(
            d.next_frame(),
            Some(Err(DecodeError::BadInstruction { instruction: 0x77, .. }))
        ));
    }

    #[test]
    fn overflow_drops_oldest() {
        let mut d = Decoder::new(16);
        d.push(&[0x00; 1000]);
        d.push(&ping(9));
        assert_eq!(d.next_frame().unwrap().unwrap().id, 9);
    }
}
