//! CRC-16 of Protocol 2.0 (polynomial 0x8005, init 0, no reflection, no final xor: CRC-16/UMTS).
//!
//! It covers every byte from the first `FF` of the header to the last parameter, in stuffed form,
//! and is appended low byte first.

use crc::{Crc, Digest, CRC_16_UMTS};

/// The one CRC engine; `crc` builds its table at compile time.
pub const DXL_CRC: Crc<u16> = Crc::<u16>::new(&CRC_16_UMTS);

/// CRC of a complete byte run.
pub fn crc16(bytes: &[u8]) -> u16 {
    DXL_CRC.checksum(bytes)
}

/// A running CRC, used for the intermediate CRC words of Fast Sync/Bulk Read replies, which are
/// the CRC of everything from the packet start up to that point.
pub fn running() -> Digest<'static, u16> {
    DXL_CRC.digest()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn check_value_of_the_algorithm() {
        // The catalogue check value of CRC-16/UMTS.
        assert_eq!(crc16(b"123456789"), 0xFEE8);
    }

    #[test]
    fn ping_example_from_the_emanual() {
        let body = [0xFF, 0xFF, 0xFD, 0x00, 0x01, 0x03, 0x00, 0x01];
        assert_eq!(crc16(&body).to_le_bytes(), [0x19, 0x4E]);
    }
}
