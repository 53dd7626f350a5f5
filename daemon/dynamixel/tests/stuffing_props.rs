//! Property tests: byte stuffing round trip and framing on adversarial streams.

use dynamixel::bytestuff::{needs_stuffing, stuff, unstuff};
use dynamixel::packet::{encode_instruction, encode_status};
use dynamixel::{Decoder, ErrorByte};
use proptest::prelude::*;

/// Bytes biased towards the dangerous values FF and FD.
fn nasty_byte() -> impl Strategy<Value = u8> {
    prop_oneof![4 => Just(0xFFu8), 3 => Just(0xFDu8), 1 => Just(0x00u8), 2 => any::<u8>()]
}

fn nasty_bytes(max: usize) -> impl Strategy<Value = Vec<u8>> {
    prop::collection::vec(nasty_byte(), 0..max)
}

#[derive(Debug, Clone)]
struct Pkt {
    id: u8,
    status: bool,
    error: u8,
    inst: u8,
    params: Vec<u8>,
}

fn packet() -> impl Strategy<Value = Pkt> {
    (
        0u8..=252,
        any::<bool>(),
        any::<u8>(),
        prop::sample::select(vec![0x01u8, 0x02, 0x03, 0x04, 0x83, 0x92]),
        nasty_bytes(40),
    )
        .prop_map(|(id, status, error, inst, params)| Pkt { id, status, error, inst, params })
}

fn wire(p: &Pkt) -> Vec<u8> {
    let mut v = Vec::new();
    if p.status {
        encode_status(p.id, ErrorByte(p.error), &p.params, &mut v);
    } else {
        encode_instruction(p.id, p.inst, &p.params, &mut v);
    }
    v
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(1000))]

    #[test]
    fn unstuff_inverts_stuff(orig in nasty_bytes(64)) {
        let mut st = Vec::new();
        stuff(&orig, &mut st);
        prop_assert!(!needs_stuffing_unmarked(&st));
        let mut back = Vec::new();
        unstuff(&st, &mut back).unwrap();
        prop_assert_eq!(back, orig);
    }

    #[test]
    fn stuffed_stream_has_no_header(orig in nasty_bytes(64)) {
        let mut st = Vec::new();
        stuff(&orig, &mut st);
        prop_assert!(!st.windows(4).any(|w| w == [0xFF, 0xFF, 0xFD, 0x00]));
    }

    /// unstuff accepts exactly the images of stuff: whatever it accepts re-stuffs to itself.
    #[test]
    fn unstuff_accepts_only_images(st in nasty_bytes(64)) {
        let mut back = Vec::new();
        if unstuff(&st, &mut back).is_ok() {
            let mut again = Vec::new();
            stuff(&back, &mut again);
            prop_assert_eq!(again, st);
        } else {
            prop_assert!(back.is_empty());
        }
    }

    /// Garbage before headers, back-to-back packets, arbitrary split points: every packet comes
    /// out whole and in order.
    #[test]
    fn framing_on_adversarial_streams(
        pkts in prop::collection::vec((packet(), nasty_bytes(12)), 1..6),
        splits in prop::collection::vec(1usize..17, 1..40),
    ) {
        let mut stream = Vec::new();
        for (p, garbage) in &pkts {
            // Garbage must not itself contain a header, or a false frame could swallow the
            // packet (the protocol cannot tell those apart either).
            let g: Vec<u8> = garbage.iter().copied().filter(|&b| b != 0x00).collect();
            stream.extend_from_slice(&g);
            stream.extend(wire(p));
        }
        let mut d = Decoder::default();
        let mut got = Vec::new();
        let mut at = 0;
        let mut k = 0;
        while at < stream.len() {
            let n = splits[k % splits.len()].min(stream.len() - at);
            k += 1;
            d.push(&stream[at..at + n]);
            at += n;
            while let Some(f) = d.next_frame() {
                if let Ok(f) = f {
                    got.push((f.id, f.instruction, f.params.to_vec()));
                }
            }
        }
        let want: Vec<_> = pkts.iter().map(|(p, _)| if p.status {
            let mut params = vec![p.error];
            params.extend(&p.params);
            (p.id, 0x55u8, params)
        } else {
            (p.id, p.inst, p.params.clone())
        }).collect();
        prop_assert_eq!(got, want);
    }

    /// The decoder never panics and always makes progress on arbitrary input.
    #[test]
    fn decoder_survives_anything(chunks in prop::collection::vec(nasty_bytes(300), 0..8)) {
        let mut d = Decoder::new(256);
        for c in &chunks {
            d.push(c);
            let mut guard = 0;
            while let Some(_f) = d.next_frame() {
                guard += 1;
                prop_assert!(guard < 10_000);
            }
        }
    }

    /// A single corrupted byte never yields a wrong packet: it is dropped (CRC), or the stream
    /// resynchronises on the next packet.
    #[test]
    fn corruption_is_detected(p in packet(), q in packet(), pos in any::<prop::sample::Index>(), flip in 1u8..=255) {
        let mut a = wire(&p);
        let i = pos.index(a.len());
        a[i] ^= flip;
        a.extend(wire(&q));
        let mut d = Decoder::default();
        d.push(&a);
        let mut frames = Vec::new();
        // A corrupted LEN can make the decoder wait for bytes that never come; the line then
        // goes quiet, and after each gap the decoder rescans past the false header.
        for _ in 0..a.len() {
            while let Some(f) = d.next_frame() {
                if let Ok(f) = f { frames.push((f.id, f.instruction, f.params.to_vec())); }
            }
            if d.pending() == 0 { break; }
            d.on_gap();
        }
        let q_params = if q.status { let mut v = vec![q.error]; v.extend(&q.params); v } else { q.params.clone() };
        let q_inst = if q.status { 0x55 } else { q.inst };
        // The intact packet q always comes out, last.
        prop_assert_eq!(frames.last().cloned(), Some((q.id, q_inst, q_params)));
    }
}

/// A stuffed stream never contains FF FF FD followed by anything but FD (from the original).
fn needs_stuffing_unmarked(st: &[u8]) -> bool {
    // After stuffing, every FF FF FD of the stream is followed by FD.
    st.windows(4).any(|w| w[..3] == [0xFF, 0xFF, 0xFD] && w[3] != 0xFD) && needs_stuffing(st)
}
