//! Stable-toolchain fuzzing of the streaming decoder inside the test suite, bounded in time
//! (issue 8); the cargo-fuzz target (fuzz/fuzz_targets/decoder.rs) needs nightly and is not run
//! by `cargo test`. stuffing_props.rs covers framing on streams whose garbage holds no header;
//! here the garbage is arbitrary (false headers with any LEN included), packets include the
//! unstuffed Fast replies from 0xFE, and the line goes quiet (on_gap) between packets as it does
//! between transactions.
//!
//! Properties:
//! - the decoder never yields a packet that was not sent: every frame's wire image (stuffed, or
//!   raw for a Fast reply) occurs byte for byte in the stream, and when no garbage could hide a
//!   CRC-valid packet, every frame is one of the packets sent;
//! - with a gap after each packet, every packet sent comes out, in order, unless the garbage
//!   itself held a CRC-valid packet (which the protocol cannot tell from a real one);
//! - a packet with one flipped bit never comes out (CRC-16 detects every 1-bit error);
//! - it terminates: each next_frame call consumes input or returns None.
//!
//! Budget: `FUZZ_SECONDS` (default 2 s per property) or `PROPTEST_CASES` (default 5000),
//! whichever first, at least 64 cases; `FUZZ_SEED` replays a failure.

use std::fmt::Debug;
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

use dynamixel::crc::crc16;
use dynamixel::packet::{encode_instruction, BROADCAST_ID, STATUS};
use dynamixel::{DecodeError, Decoder};
use proptest::prelude::*;
use proptest::test_runner::{RngAlgorithm, TestCaseError, TestRng, TestRunner};

fn env_num<T: std::str::FromStr>(key: &str) -> Option<T> {
    let v = std::env::var(key).ok()?;
    Some(v.trim().parse().unwrap_or_else(|_| panic!("{key}={v}: not a number")))
}

/// proptest batches with fresh seeds until the case count or the time budget is used up (the
/// same runner as daemon/plant/tests/device_fuzz.rs; two crates, so two copies).
fn fuzz<S>(name: &str, strategy: S, test: impl Fn(S::Value) -> Result<(), TestCaseError>)
where
    S: Strategy,
    S::Value: Debug,
{
    const MIN_CASES: u64 = 64;
    const BATCH: u64 = 32;
    let max_cases: u64 = env_num::<u64>("PROPTEST_CASES").unwrap_or(5000).max(MIN_CASES);
    let budget = Duration::from_secs_f64(env_num("FUZZ_SECONDS").unwrap_or(2.0));
    let seed: u64 = env_num("FUZZ_SEED").unwrap_or_else(|| {
        SystemTime::now().duration_since(UNIX_EPOCH).map_or(1, |d| d.as_nanos() as u64)
    });
    let start = Instant::now();
    let (mut done, mut batch) = (0u64, 0u64);
    while done < max_cases && (done < MIN_CASES || start.elapsed() < budget) {
        let n = BATCH.min(max_cases - done);
        let mut cfg = ProptestConfig::with_cases(n as u32);
        cfg.failure_persistence = None;
        let mut key = [0u8; 32];
        key[..8].copy_from_slice(&seed.to_le_bytes());
        key[8..16].copy_from_slice(&batch.to_le_bytes());
        let mut runner =
            TestRunner::new_with_rng(cfg, TestRng::from_seed(RngAlgorithm::ChaCha, &key));
        if let Err(e) = runner.run(&strategy, &test) {
            panic!("{name}: {e}\nreplay with FUZZ_SEED={seed} (failed in batch {batch})");
        }
        done += n;
        batch += 1;
    }
    eprintln!("{name}: {done} cases in {:.2} s (seed {seed})", start.elapsed().as_secs_f64());
}

/// A packet as the decoder reports it: (id, instruction, unstuffed params; Error byte first for
/// a status).
type Pkt = (u8, u8, Vec<u8>);

/// The bytes a frame must have had on the wire: stuffing is canonical (unstuff accepts only the
/// images of stuff), so this is exact; Fast replies (status from 0xFE) are not stuffed.
fn wire_of(p: &Pkt) -> Vec<u8> {
    let (id, inst, params) = p;
    let mut v = Vec::new();
    if *id == BROADCAST_ID && *inst == STATUS {
        v.extend_from_slice(&[0xFF, 0xFF, 0xFD, 0x00, *id]);
        v.extend_from_slice(&((params.len() + 3) as u16).to_le_bytes());
        v.push(*inst);
        v.extend_from_slice(params);
        let c = crc16(&v);
        v.extend_from_slice(&c.to_le_bytes());
    } else {
        encode_instruction(*id, *inst, params, &mut v);
    }
    v
}

fn nasty_byte() -> impl Strategy<Value = u8> {
    prop_oneof![3 => Just(0xFFu8), 2 => Just(0xFDu8), 2 => Just(0x00u8), 3 => any::<u8>()]
}

fn nasty_bytes(max: usize) -> impl Strategy<Value = Vec<u8>> {
    prop::collection::vec(nasty_byte(), 0..max)
}

/// Instructions, status packets and Fast replies, parameters biased towards FF/FD/00.
fn packet() -> impl Strategy<Value = Pkt> {
    let inst = prop::sample::select(vec![
        0x01u8, 0x02, 0x03, 0x04, 0x05, 0x06, 0x08, 0x10, 0x20, 0x82, 0x83, 0x8A, 0x92, 0x93, 0x9A,
    ]);
    prop_oneof![
        (0u8..=252, inst.clone(), nasty_bytes(40)).prop_map(|(id, i, p)| (id, i, p)),
        (prop_oneof![0u8..=252, Just(BROADCAST_ID)], inst, nasty_bytes(40))
            .prop_map(|(id, i, p)| (id, i, p)),
        (0u8..=252, any::<u8>(), nasty_bytes(40)).prop_map(|(id, e, mut p)| {
            p.insert(0, e);
            (id, STATUS, p)
        }),
        (any::<u8>(), nasty_bytes(60)).prop_map(|(e, mut p)| {
            p.insert(0, e);
            (BROADCAST_ID, STATUS, p)
        }),
    ]
}

/// A false header with a LEN anywhere from too short to far too long, or plain junk.
fn garbage() -> impl Strategy<Value = Vec<u8>> {
    prop_oneof![
        3 => nasty_bytes(16),
        1 => (any::<u8>(), any::<u16>(), nasty_bytes(12)).prop_map(|(id, len, tail)| {
            let mut v = vec![0xFF, 0xFF, 0xFD, 0x00, id];
            v.extend_from_slice(&len.to_le_bytes());
            v.extend(tail);
            v
        }),
    ]
}

fn contains(hay: &[u8], needle: &[u8]) -> bool {
    needle.is_empty() || hay.windows(needle.len()).any(|w| w == needle)
}

/// Outcome of decoding a stream fed in `chunks`, with on_gap after the chunks marked.
struct Decoded {
    frames: Vec<Pkt>,
    /// A CRC-valid frame that is not one sent, or an error only a CRC-valid frame gives.
    crc_valid_surprise: bool,
}

fn decode(chunks: &[(Vec<u8>, bool)], sent: &[Pkt]) -> Result<Decoded, TestCaseError> {
    let mut d = Decoder::default();
    let mut out = Decoded { frames: Vec::new(), crc_valid_surprise: false };
    let drain = |d: &mut Decoder, out: &mut Decoded| -> Result<(), TestCaseError> {
        let mut guard = 0;
        loop {
            let before = d.pending();
            let Some(r) = d.next_frame() else { return Ok(()) };
            guard += 1;
            prop_assert!(guard < 100_000, "next_frame does not terminate");
            match r {
                Ok(f) => {
                    let p = (f.id, f.instruction, f.params.to_vec());
                    if !sent.contains(&p) {
                        out.crc_valid_surprise = true;
                    }
                    out.frames.push(p);
                }
                Err(
                    DecodeError::BadInstruction { .. }
                    | DecodeError::BadStuffing { .. }
                    | DecodeError::BadLength { min: 4, .. },
                ) => out.crc_valid_surprise = true,
                Err(_) => {}
            }
            prop_assert!(d.pending() < before, "next_frame returned without consuming input");
        }
    };
    for (bytes, gap) in chunks {
        d.push(bytes);
        drain(&mut d, &mut out)?;
        if *gap {
            // As plant::Bus::on_gap and the master do when the line goes quiet.
            while d.pending() > 0 {
                let before = d.pending();
                d.on_gap();
                drain(&mut d, &mut out)?;
                if d.pending() >= before {
                    d.clear();
                }
            }
        }
    }
    Ok(out)
}

#[test]
fn fuzz_decoder_never_invents_and_recovers_after_gaps() {
    let case = (
        prop::collection::vec((garbage(), packet(), any::<bool>()), 1..8),
        prop::collection::vec(1usize..24, 1..16),
    );
    fuzz("decoder: garbage with false headers, gaps", case, |(items, cuts)| {
        // The stream: garbage, packet, and (when asked) a quiet line after the packet.
        let mut chunks: Vec<(Vec<u8>, bool)> = Vec::new();
        let mut stream = Vec::new();
        let mut k = 0;
        for (g, p, gap) in &items {
            let mut bytes = g.clone();
            bytes.extend(wire_of(p));
            stream.extend_from_slice(&bytes);
            // Cut the bytes anywhere; the gap, if any, comes after the last piece.
            let mut at = 0;
            while at < bytes.len() {
                let n = cuts[k % cuts.len()].min(bytes.len() - at);
                k += 1;
                at += n;
                chunks.push((bytes[at - n..at].to_vec(), *gap && at == bytes.len()));
            }
        }
        let sent: Vec<Pkt> = items.iter().map(|(_, p, _)| p.clone()).collect();
        let out = decode(&chunks, &sent)?;
        for f in &out.frames {
            prop_assert!(
                contains(&stream, &wire_of(f)),
                "yielded {:?}, which is not in the stream",
                f
            );
        }
        if items.iter().all(|(_, _, gap)| *gap) && !out.crc_valid_surprise {
            prop_assert_eq!(&out.frames, &sent, "not every packet came out");
        }
        Ok(())
    });
}

#[test]
fn fuzz_decoder_arbitrary_streams_only_yield_bytes_that_were_there() {
    let case = prop::collection::vec((nasty_bytes(200), any::<bool>()), 0..10);
    fuzz("decoder: arbitrary streams", case, |chunks| {
        let stream: Vec<u8> = chunks.iter().flat_map(|(b, _)| b.clone()).collect();
        let out = decode(&chunks, &[])?;
        for f in &out.frames {
            prop_assert!(
                contains(&stream, &wire_of(f)),
                "yielded {:?}, which is not in the stream",
                f
            );
        }
        Ok(())
    });
}

#[test]
fn fuzz_decoder_one_flipped_bit_never_comes_out() {
    let case = (packet(), any::<prop::sample::Index>(), 0u8..8, packet());
    fuzz("decoder: one flipped bit", case, |(p, at, bit, q)| {
        let mut bad = wire_of(&p);
        let i = at.index(bad.len());
        bad[i] ^= 1 << bit;
        // The damaged packet, the line quiet, then an intact one.
        let chunks = vec![(bad.clone(), true), (wire_of(&q), true)];
        let out = decode(&chunks, std::slice::from_ref(&q))?;
        // Whatever came out besides q must be bytes of the damaged packet that form a valid
        // packet of their own (a header flipped into a body), never p itself or p altered.
        for f in &out.frames {
            if *f != q {
                prop_assert!(*f != p, "the damaged packet came out intact?");
                prop_assert!(contains(&bad, &wire_of(f)), "yielded {:?} from nowhere", f);
                prop_assert!(wire_of(f).len() < bad.len(), "a 1-bit error passed the CRC: {:?}", f);
            }
        }
        prop_assert_eq!(out.frames.last(), Some(&q), "the intact packet after it was lost");
        Ok(())
    });
}
