//! Byte stuffing: inside the stuffed region (instruction byte through the last parameter) every
//! occurrence of `FF FF FD` in the *original* bytes is followed by an extra `FD`, so that no
//! header `FF FF FD 00` can appear inside a packet.
//!
//! Both directions run a sliding window over the original byte stream. Overlapping prefixes
//! (`FF FF FF FD`) therefore come out right, and [`unstuff`] is the exact inverse of [`stuff`]:
//! a stream in which a `FF FF FD` is not followed by the stuffing `FD` is not the image of any
//! original stream and is refused.

/// The three-byte pattern that triggers stuffing.
const PATTERN: [u8; 3] = [0xFF, 0xFF, 0xFD];
/// The byte inserted after the pattern.
const STUFFING: u8 = 0xFD;

/// Tracks the last three original bytes.
#[derive(Clone, Copy, Default)]
struct Window(u32);

impl Window {
    /// Pushes an original byte; true when the window now ends in `FF FF FD`.
    #[inline]
    fn push(&mut self, b: u8) -> bool {
        self.0 = ((self.0 << 8) | b as u32) & 0x00FF_FFFF;
        self.0 == 0x00FF_FFFD
    }
}

/// Appends the stuffed form of `original` to `out`; returns the number of bytes appended.
pub fn stuff(original: &[u8], out: &mut Vec<u8>) -> usize {
    let start = out.len();
    let mut window = Window::default();
    for &b in original {
        out.push(b);
        if window.push(b) {
            out.push(STUFFING);
        }
    }
    out.len() - start
}

/// Length of the stuffed form of `original`, without producing it.
pub fn stuffed_len(original: &[u8]) -> usize {
    let mut window = Window::default();
    original.len() + original.iter().filter(|&&b| window.push(b)).count()
}

/// The stuffed stream was not produced by [`stuff`]: after an original `FF FF FD` the byte at
/// `offset` (in the stuffed input) is not the stuffing `FD`, or the input ends before it.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
#[error("invalid byte stuffing at offset {offset}: FF FF FD not followed by FD")]
pub struct InvalidStuffing {
    pub offset: usize,
}

/// Appends the original bytes of the stuffed run `stuffed` to `out`.
pub fn unstuff(stuffed: &[u8], out: &mut Vec<u8>) -> Result<usize, InvalidStuffing> {
    let start = out.len();
    let mut window = Window::default();
    let mut expect_stuffing = false;
    for (offset, &b) in stuffed.iter().enumerate() {
        if expect_stuffing {
            if b != STUFFING {
                out.truncate(start);
                return Err(InvalidStuffing { offset });
            }
            expect_stuffing = false;
            continue;
        }
        out.push(b);
        expect_stuffing = window.push(b);
    }
    if expect_stuffing {
        out.truncate(start);
        return Err(InvalidStuffing { offset: stuffed.len() });
    }
    Ok(out.len() - start)
}

/// True when `bytes` contain the pattern that the official Python SDK (which never stuffs on
/// transmit) would send unstuffed; used by tests that drive it.
pub fn needs_stuffing(bytes: &[u8]) -> bool {
    bytes.windows(3).any(|w| w == PATTERN)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn s(x: &[u8]) -> Vec<u8> {
        let mut v = Vec::new();
        stuff(x, &mut v);
        v
    }
    fn u(x: &[u8]) -> Result<Vec<u8>, InvalidStuffing> {
        let mut v = Vec::new();
        unstuff(x, &mut v).map(|_| v)
    }

    #[test]
    fn plain_pattern() {
        assert_eq!(s(&[0xFF, 0xFF, 0xFD]), [0xFF, 0xFF, 0xFD, 0xFD]);
    }

    #[test]
    fn overlapping_prefix_ff_ff_ff_fd() {
        // The case some stacks miss: the window must slide over the leading FF.
        assert_eq!(s(&[0xFF, 0xFF, 0xFF, 0xFD]), [0xFF, 0xFF, 0xFF, 0xFD, 0xFD]);
        assert_eq!(u(&[0xFF, 0xFF, 0xFF, 0xFD, 0xFD]).unwrap(), [0xFF, 0xFF, 0xFF, 0xFD]);
    }

    #[test]
    fn input_the_python_sdk_unstuffs_lossily() {
        let orig = [0xFF, 0xFF, 0xFD, 0xFF, 0xFD, 0xFD];
        let st = s(&orig);
        assert_eq!(st, [0xFF, 0xFF, 0xFD, 0xFD, 0xFF, 0xFD, 0xFD]);
        assert_eq!(u(&st).unwrap(), orig);
    }

    #[test]
    fn original_fd_after_pattern_is_kept() {
        let orig = [0xFF, 0xFF, 0xFD, 0xFD];
        assert_eq!(s(&orig), [0xFF, 0xFF, 0xFD, 0xFD, 0xFD]);
        assert_eq!(u(&s(&orig)).unwrap(), orig);
    }

    #[test]
    fn refuses_unstuffed_pattern() {
        assert_eq!(u(&[0xFF, 0xFF, 0xFD, 0x00]), Err(InvalidStuffing { offset: 3 }));
        assert_eq!(u(&[0x01, 0xFF, 0xFF, 0xFD]), Err(InvalidStuffing { offset: 4 }));
    }

    #[test]
    fn stuffed_len_matches() {
        for x in [&[][..], &[0xFF, 0xFF, 0xFD, 0xFF, 0xFF, 0xFD], &[0xFF; 9]] {
            assert_eq!(stuffed_len(x), s(x).len());
        }
    }
}
