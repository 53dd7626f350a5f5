//! Stable-toolchain fuzzing of the virtual device's packet handler (`plant::Bus`, which frames
//! bytes with the dynamixel decoder and dispatches them to `plant::Device`), inside the test
//! suite and bounded in time (issue 8). It complements the cargo-fuzz target of the decoder
//! (daemon/dynamixel/fuzz), which needs nightly and is not run by `cargo test`.
//!
//! Three input families, each run against a bus of virtual X430s:
//! - (a) arbitrary byte streams (biased towards FF/FD/00, spliced with pieces of valid
//!   packets), cut anywhere, with line gaps and plant time in between;
//! - (b) structurally valid packets (right header, CRC valid for the LEN they claim) with
//!   arbitrary ID, instruction, parameters and LEN, mostly shaped like the real instructions so
//!   that writes hit real items with values near their limits;
//! - (c) the e-Manual's worked packets (shared/reference/dynamixel/emanual-vectors.json),
//!   mutated (bit flips, insertions, deletions, truncation; ID, parameter and LEN changes with the
//!   CRC fixed up so the mutation reaches the device).
//!
//! What is checked, beyond "no panic":
//! - every reply decodes as exactly one valid status packet (a fresh decoder, no bytes skipped
//!   or left over), from an ID that the request addressed (0xFE only for a Fast read), with the
//!   Alert bit set exactly when a hardware error is latched;
//! - for a single packet the replies are exactly the protocol's: one from the addressed device
//!   (subject to Status Return Level), none to a broadcast except Ping (every device, by ID),
//!   Sync/Bulk Read (the listed devices, in order) and the Fast reads (one combined packet);
//!   a Read reply carries exactly the requested length;
//! - a device that is not addressed, or a packet that is a read, a status or corrupt, changes no
//!   byte of any control table;
//! - EEPROM never changes while Torque Enable is 1; read-only items never change by a write;
//!   a write is all or nothing and is accepted exactly when an independent model of the
//!   e-Manual's rules (items whole, RW, EEPROM locked while torque on, ranges and limits, goals
//!   refused after a Bus Watchdog expiry, torque-on refused while a Shutdown error is latched)
//!   says so, and the unicast reply's error agrees; an Action is checked as the registered
//!   write it performs, against the state at Action time (the harness follows Reg Write);
//! - a Bus Watchdog-expired device keeps its goals and reads Bus Watchdog = -1 (0xFF) for as
//!   long as it is expired, and only then.
//!
//! Budget: each property runs until `FUZZ_SECONDS` (default 2 s per property) or
//! `PROPTEST_CASES` cases (default 5000), whichever comes first, but at least 64 cases. A
//! failure prints the minimal (shrunk) input and the seed; `FUZZ_SEED=<seed>` replays it.
//! Run longer by hand: `FUZZ_SECONDS=300 PROPTEST_CASES=10000000 cargo test -p plant --test
//! device_fuzz --release -- --nocapture`.

use std::collections::BTreeSet;
use std::fmt::Debug;
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

use dynamixel::control_table::{addr, operating_mode, Access, Item, Range};
use dynamixel::crc::crc16;
use dynamixel::instruction::{code, Instruction};
use dynamixel::packet::{encode_instruction, BROADCAST_ID, STATUS};
use dynamixel::{DecodeError, Decoder, ErrorByte, Model};
use plant::{Bus, Device, Joint, JointParams, Reply};
use proptest::prelude::*;
use proptest::test_runner::{RngAlgorithm, TestCaseError, TestRng, TestRunner};

// ----- the bounded runner -----

fn env_num<T: std::str::FromStr>(key: &str) -> Option<T> {
    let v = std::env::var(key).ok()?;
    Some(v.trim().parse().unwrap_or_else(|_| panic!("{key}={v}: not a number")))
}

/// Runs `test` on values of `strategy` in batches of fresh seeds until the case count or the
/// time budget is used up. proptest's own runner knows only a case count; the batches give the
/// time bound, and each failure is shrunk by proptest as usual.
fn fuzz<S>(name: &str, strategy: S, test: impl Fn(S::Value) -> Result<(), TestCaseError>)
where
    S: Strategy,
    S::Value: Debug,
{
    const MIN_CASES: u64 = 64;
    const BATCH: u64 = 32;
    let max_cases: u64 = env_num("PROPTEST_CASES").unwrap_or(5000);
    let budget = Duration::from_secs_f64(env_num("FUZZ_SECONDS").unwrap_or(2.0));
    let seed: u64 = env_num("FUZZ_SEED").unwrap_or_else(|| {
        SystemTime::now().duration_since(UNIX_EPOCH).map_or(1, |d| d.as_nanos() as u64)
    });
    let start = Instant::now();
    let mut done = 0u64;
    let mut batch = 0u64;
    while done < max_cases.max(MIN_CASES) && (done < MIN_CASES || start.elapsed() < budget) {
        let n = BATCH.min(max_cases.max(MIN_CASES) - done);
        let mut cfg = ProptestConfig::with_cases(n as u32);
        cfg.failure_persistence = None; // the seed printed below is the record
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

// ----- the bus under test and a mirror of its framing -----

const TABLE_LEN: usize = addr::END as usize;
const MODEL: Model = Model::Xm430W350;

fn quiet_joint(id: u8) -> Joint {
    // No measurement noise, so that present values are a function of the plant state alone and
    // a packet processed without plant time passing changes them only through the table.
    let p = JointParams {
        position_noise_ticks: 0.0,
        velocity_noise_lsb: 0.0,
        ..JointParams::default()
    };
    Joint::new(p, id as u64, 140f64.to_radians())
}

/// Where a case starts: the states in which the rules differ.
#[derive(Debug, Clone, Copy)]
enum Setup {
    /// Defaults: torque off, Position mode, Return Delay 250 (500 us).
    Fresh,
    /// Current mode, Goal Current 0, Bus Watchdog armed (20 ms), torque on.
    Armed,
    /// Armed, then silent past the watchdog: expired.
    Expired,
    /// Armed with a latched Overload error (in Shutdown by default: torque went off).
    ShutdownError,
}

fn setup() -> impl Strategy<Value = Setup> {
    prop_oneof![
        Just(Setup::Fresh),
        Just(Setup::Armed),
        Just(Setup::Expired),
        Just(Setup::ShutdownError)
    ]
}

fn make_bus(ids: &[u8], s: Setup) -> Bus<Joint> {
    let devices = ids
        .iter()
        .map(|&id| {
            let mut d = Device::new(id, MODEL, quiet_joint(id));
            if !matches!(s, Setup::Fresh) {
                d.write(addr::OPERATING_MODE, &[operating_mode::CURRENT]).unwrap();
                d.write(addr::GOAL_CURRENT, &0i16.to_le_bytes()).unwrap();
                d.write(addr::BUS_WATCHDOG, &[1]).unwrap();
                d.write(addr::TORQUE_ENABLE, &[1]).unwrap();
            }
            match s {
                Setup::Expired => {
                    d.advance(0.1);
                    assert!(d.watchdog_expired());
                }
                Setup::ShutdownError => d.raise_hardware_error(0x20),
                _ => {}
            }
            d
        })
        .collect();
    Bus::new(devices, 11)
}

/// What the bus's decoder produced from the bytes of one step.
#[derive(Debug, Clone)]
enum Seen {
    Frame { id: u8, inst: u8, params: Vec<u8> },
    Corrupt(DecodeError),
}

/// A decoder fed exactly like the bus's own (Bus::receive, Bus::on_gap), so the test knows
/// which frames the device handler was given.
struct Mirror(Decoder);

impl Mirror {
    fn drain(&mut self, seen: &mut Vec<Seen>) {
        while let Some(r) = self.0.next_frame() {
            seen.push(match r {
                Ok(f) => Seen::Frame { id: f.id, inst: f.instruction, params: f.params.to_vec() },
                Err(e) => Seen::Corrupt(e),
            });
        }
    }
    fn push(&mut self, bytes: &[u8], seen: &mut Vec<Seen>) {
        self.0.push(bytes);
        self.drain(seen);
    }
    fn gap(&mut self, seen: &mut Vec<Seen>) {
        while self.0.pending() > 0 {
            let before = self.0.pending();
            self.0.on_gap();
            self.drain(seen);
            if self.0.pending() >= before {
                self.0.clear();
            }
        }
    }
}

/// Everything observable of one device.
#[derive(Debug, Clone, PartialEq)]
struct Snap {
    id: u8,
    mem: Vec<u8>,
    expired: bool,
}

fn snaps(bus: &Bus<Joint>) -> Vec<Snap> {
    bus.slots()
        .iter()
        .map(|s| Snap {
            id: s.device.id(),
            mem: s.device.peek(0, TABLE_LEN as u16).unwrap().to_vec(),
            expired: s.device.watchdog_expired(),
        })
        .collect()
}

/// One step of a case.
#[derive(Debug, Clone)]
enum Op {
    /// Bytes from the master.
    Bytes(Vec<u8>),
    /// The line went quiet (inter-byte timeout).
    Gap,
    /// Plant and device time passes (ms).
    Advance(u16),
}

/// At most 48 bytes of a packet, for messages (a Fast reply can be kilobytes).
fn hex(b: &[u8]) -> String {
    let head: Vec<String> = b.iter().take(48).map(|x| format!("{x:02X}")).collect();
    format!("[{}{}] ({} bytes)", head.join(" "), if b.len() > 48 { " ..." } else { "" }, b.len())
}

/// Replies must decode on their own; returns (id, error byte, data).
fn decode_reply(r: &Reply) -> Result<(u8, ErrorByte, Vec<u8>), TestCaseError> {
    prop_assert!(r.delay_s.is_finite() && r.delay_s >= 0.0, "reply delay {}", r.delay_s);
    let mut d = Decoder::default();
    d.push(&r.bytes);
    let f = match d.next_frame() {
        Some(Ok(f)) => (f.id, f.instruction, f.params.to_vec()),
        other => {
            return Err(TestCaseError::fail(format!(
                "reply {} does not decode: {other:?}",
                hex(&r.bytes)
            )))
        }
    };
    prop_assert!(d.next_frame().is_none(), "reply holds more than one packet: {}", hex(&r.bytes));
    prop_assert_eq!(d.pending(), 0, "reply has trailing bytes");
    prop_assert_eq!(d.skipped_bytes(), 0, "reply has leading garbage");
    let (id, inst, params) = f;
    prop_assert_eq!(inst, STATUS, "reply is not a status packet");
    prop_assert!(!params.is_empty(), "status without an Error byte");
    Ok((id, ErrorByte(params[0]), params[1..].to_vec()))
}

// ----- an independent model of the e-Manual's write rules -----

fn items() -> Vec<Item> {
    MODEL.table().items().collect()
}

fn item_at(items: &[Item], a: usize) -> Option<&Item> {
    items.iter().find(|i| i.address as usize == a)
}

fn covered(items: &[Item], a: usize) -> bool {
    items.iter().any(|i| (i.address as usize) <= a && a < i.end() as usize)
}

fn value(items: &[Item], mem: &[u8], a: u16) -> i64 {
    let it = item_at(items, a as usize).expect("limit item");
    it.decode(&mem[it.address as usize..it.end() as usize])
}

const GOALS: [u16; 4] =
    [addr::GOAL_PWM, addr::GOAL_CURRENT, addr::GOAL_VELOCITY, addr::GOAL_POSITION];

/// Would the device accept this Write? `before` is its table, `expired` its watchdog state.
fn write_accepted(items: &[Item], before: &Snap, address: u16, data: &[u8]) -> bool {
    let (a, end) = (address as usize, address as usize + data.len());
    if data.is_empty() || end > TABLE_LEN {
        return false;
    }
    let mem = &before.mem;
    let torque_on = mem[addr::TORQUE_ENABLE as usize] == 1;
    let mut staged = mem.clone();
    staged[a..end].copy_from_slice(data);
    // Items must be written whole, from their first byte, and be writable.
    let mut at = a;
    let mut written = Vec::new();
    while at < end {
        let Some(it) = item_at(items, at) else { return false };
        if it.end() as usize > end || it.access == Access::R {
            return false;
        }
        if it.address < 64 && torque_on {
            return false; // EEPROM is locked while torque is on
        }
        written.push(*it);
        at = it.end() as usize;
    }
    for it in written {
        let v = it.decode(&staged[it.address as usize..it.end() as usize]);
        if before.expired && GOALS.contains(&it.address) {
            return false;
        }
        let ok = match it.range {
            Range::Any => true,
            Range::Span(lo, hi) => (lo..=hi).contains(&v),
            Range::OneOf(vals) => vals.contains(&v),
            Range::SymmetricBy(limit) => v.abs() <= value(items, &staged, limit),
            Range::Between(lo, hi) => {
                mem[addr::OPERATING_MODE as usize] != operating_mode::POSITION
                    || (value(items, &staged, lo)..=value(items, &staged, hi)).contains(&v)
            }
            // 0 clears an expiry; while expired only 0 may be written (the register reads -1
            // until then, see device.rs).
            Range::Watchdog => (0..=127).contains(&v) && (!before.expired || v == 0),
        };
        if !ok {
            return false;
        }
        let shutdown_latched =
            mem[addr::HARDWARE_ERROR_STATUS as usize] & mem[addr::SHUTDOWN as usize] != 0;
        if it.address == addr::TORQUE_ENABLE && v == 1 && shutdown_latched {
            return false;
        }
    }
    true
}

/// Addresses a write may change besides its own bytes: the Operating Mode side effects and the
/// values derived from the plant and the goal (Present Position, Position Trajectory).
fn side_effect_bytes(address: u16, len: usize) -> BTreeSet<usize> {
    let mut s = BTreeSet::new();
    let span = |s: &mut BTreeSet<usize>, a: u16, n: usize| s.extend(a as usize..a as usize + n);
    span(&mut s, addr::PRESENT_POSITION, 4);
    span(&mut s, addr::POSITION_TRAJECTORY, 4);
    let mode = addr::OPERATING_MODE as usize;
    if (address as usize..address as usize + len).contains(&mode) {
        span(&mut s, addr::GOAL_PWM, 2);
        span(&mut s, addr::GOAL_CURRENT, 2);
        span(&mut s, addr::PROFILE_ACCELERATION, 4);
        span(&mut s, addr::PROFILE_VELOCITY, 4);
    }
    s
}

fn changed(a: &[u8], b: &[u8]) -> Vec<usize> {
    (0..a.len()).filter(|&i| a[i] != b[i]).collect()
}

fn read_only_bytes(items: &[Item]) -> Vec<usize> {
    items
        .iter()
        .filter(|i| i.access == Access::R)
        .flat_map(|i| i.address as usize..i.end() as usize)
        .collect()
}

// ----- the checks of one step -----

/// The replies a single frame must produce, from the state before it.
enum Expect {
    /// Exactly these, in order: (id, error expected?, data length when no error).
    Exactly(Vec<(u8, Option<bool>, Option<usize>)>),
    /// The Fast reads: none, or one combined packet from 0xFE.
    Fast,
}

/// The first device with this ID answers (as Bus::index_of).
fn target(before: &[Snap], id: u8) -> Option<usize> {
    before.iter().position(|s| s.id == id)
}

fn srl(s: &Snap) -> u8 {
    s.mem[addr::STATUS_RETURN_LEVEL as usize]
}

fn read_ok(items: &[Item], address: u16, length: u16) -> bool {
    length > 0
        && address as usize + length as usize <= TABLE_LEN
        && covered(items, address as usize)
}

fn expect_for(items: &[Item], before: &[Snap], seen: &Seen) -> Expect {
    let none = Expect::Exactly(vec![]);
    let (id, inst, params) = match seen {
        Seen::Corrupt(DecodeError::BadCrc { id, .. } | DecodeError::BadInstruction { id, .. }) => {
            return match target(before, *id) {
                Some(i) if *id != BROADCAST_ID && srl(&before[i]) >= 2 => {
                    Expect::Exactly(vec![(*id, Some(true), None)])
                }
                _ => none,
            }
        }
        Seen::Corrupt(_) => return none,
        Seen::Frame { id, inst, params } => (*id, *inst, params.as_slice()),
    };
    if inst == STATUS {
        return none;
    }
    let decoded = Instruction::decode(inst, params);
    if id != BROADCAST_ID {
        let Some(i) = target(before, id) else { return none };
        let level = srl(&before[i]);
        let ack = |err: Option<bool>| {
            if level >= 2 {
                Expect::Exactly(vec![(id, err, None)])
            } else {
                Expect::Exactly(vec![])
            }
        };
        return match decoded {
            Err(_) => ack(Some(true)),
            Ok(Instruction::Ping) => Expect::Exactly(vec![(id, Some(false), Some(3))]),
            Ok(Instruction::Read(r)) => {
                if level < 1 {
                    return none;
                }
                let ok = read_ok(items, r.address, r.length);
                Expect::Exactly(vec![(id, Some(!ok), ok.then_some(r.length as usize))])
            }
            Ok(Instruction::Write(w)) => {
                ack(Some(!write_accepted(items, &before[i], w.address, w.data)))
            }
            Ok(
                Instruction::SyncRead(_)
                | Instruction::SyncWrite(_)
                | Instruction::FastSyncRead(_)
                | Instruction::BulkRead(_)
                | Instruction::BulkWrite(_)
                | Instruction::FastBulkRead(_),
            ) => ack(Some(true)),
            Ok(_) => ack(None),
        };
    }
    let group = |list: &mut dyn Iterator<Item = (u8, u16, u16)>| {
        let mut v = Vec::new();
        for (id, a, l) in list {
            if let Some(i) = target(before, id) {
                if srl(&before[i]) >= 1 {
                    let ok = read_ok(items, a, l);
                    v.push((id, Some(!ok), ok.then_some(l as usize)));
                }
            }
        }
        Expect::Exactly(v)
    };
    match decoded {
        Ok(Instruction::Ping) => {
            let mut ids: Vec<u8> = before.iter().map(|s| s.id).collect();
            ids.sort();
            Expect::Exactly(ids.into_iter().map(|id| (id, Some(false), Some(3))).collect())
        }
        Ok(Instruction::SyncRead(s)) => {
            group(&mut s.ids.iter().map(|&id| (id, s.address, s.length)))
        }
        Ok(Instruction::BulkRead(b)) => {
            group(&mut b.entries().map(|e| (e.id, e.address, e.length)))
        }
        Ok(Instruction::FastSyncRead(_) | Instruction::FastBulkRead(_)) => Expect::Fast,
        // A broadcast Read, every broadcast write-like instruction and a broadcast with bad
        // parameters get no reply.
        _ => none,
    }
}

/// Which devices may a frame change, and which changes are legitimate? Returns, per device,
/// `None` = must not change at all, or `Some(kind)` = may change under these rules.
#[derive(Debug, Clone, PartialEq)]
enum Touch {
    Untouched,
    /// A Write of exactly this range (unicast, broadcast, or the device's one Sync/Bulk entry).
    Write(u16, Vec<u8>),
    /// Several write entries for this device in one Sync/Bulk Write.
    Writes,
    /// Reg Write, Action, Reboot, Factory Reset, Clear, Backup.
    Other(u8),
}

fn touches(before: &[Snap], seen: &Seen) -> Vec<Touch> {
    let mut t = vec![Touch::Untouched; before.len()];
    let Seen::Frame { id, inst, params } = seen else { return t };
    if *inst == STATUS {
        return t;
    }
    let Ok(ins) = Instruction::decode(*inst, params) else { return t };
    let mut add = |i: usize, w: Touch| {
        t[i] = match (&t[i], w) {
            (Touch::Untouched, w) => w,
            (Touch::Write(..) | Touch::Writes, Touch::Write(..)) => Touch::Writes,
            (_, w) => w,
        }
    };
    let who: Vec<usize> = if *id == BROADCAST_ID {
        (0..before.len()).collect()
    } else {
        target(before, *id).into_iter().collect()
    };
    match ins {
        Instruction::Ping
        | Instruction::Read(_)
        | Instruction::SyncRead(_)
        | Instruction::BulkRead(_)
        | Instruction::FastSyncRead(_)
        | Instruction::FastBulkRead(_) => {}
        Instruction::Write(w) => {
            for i in who {
                add(i, Touch::Write(w.address, w.data.to_vec()));
            }
        }
        Instruction::SyncWrite(s) if *id == BROADCAST_ID => {
            for (eid, data) in s.entries() {
                if let Some(i) = target(before, eid) {
                    add(i, Touch::Write(s.address, data.to_vec()));
                }
            }
        }
        Instruction::BulkWrite(b) if *id == BROADCAST_ID => {
            for e in b.entries() {
                if let Some(i) = target(before, e.id) {
                    add(i, Touch::Write(e.address, e.data.to_vec()));
                }
            }
        }
        // Group instructions sent to one ID are refused.
        Instruction::SyncWrite(_) | Instruction::BulkWrite(_) => {}
        other => {
            for i in who {
                add(i, Touch::Other(other.code()));
            }
        }
    }
    t
}

/// The checks that hold after every step, whatever the frames were.
fn invariants(after: &[Snap]) -> Result<(), TestCaseError> {
    for s in after {
        let wd = s.mem[addr::BUS_WATCHDOG as usize];
        prop_assert_eq!(
            s.expired,
            wd == 0xFF,
            "ID {}: watchdog expired = {} but Bus Watchdog reads {:#04X}",
            s.id,
            s.expired,
            wd
        );
        let torque = s.mem[addr::TORQUE_ENABLE as usize];
        prop_assert!(torque <= 1, "Torque Enable {}", torque);
        let latched = s.mem[addr::HARDWARE_ERROR_STATUS as usize] & s.mem[addr::SHUTDOWN as usize];
        prop_assert!(
            !(torque == 1 && latched != 0),
            "ID {}: torque on with a shutdown error latched",
            s.id
        );
    }
    Ok(())
}

/// What the harness knows of a device's registered instruction, so that an Action is checked
/// as the write it performs.
#[derive(Debug, Clone, PartialEq)]
enum Registered {
    Nothing,
    Write(u16, Vec<u8>),
    /// Several frames in one step touched it: not followed until the next Action or Reboot.
    Unknown,
}

/// Runs one step and checks it. `seen` are the frames the bus was given.
fn step(
    bus: &mut Bus<Joint>,
    mirror: &mut Mirror,
    items: &[Item],
    ro: &[usize],
    reg: &mut [Registered],
    op: &Op,
) -> Result<(), TestCaseError> {
    let before = snaps(bus);
    let mut seen = Vec::new();
    let mut out = Vec::new();
    match op {
        Op::Bytes(b) => {
            bus.receive(b, &mut out);
            mirror.push(b, &mut seen);
        }
        Op::Gap => {
            bus.on_gap(&mut out);
            mirror.gap(&mut seen);
        }
        Op::Advance(ms) => {
            bus.advance(*ms as f64 * 1e-3);
            let after = snaps(bus);
            for (b, a) in before.iter().zip(&after) {
                // Time alone moves present values, never configuration or goals.
                for &g in &GOALS {
                    let r = g as usize..g as usize + 2;
                    prop_assert_eq!(&b.mem[r.clone()], &a.mem[r], "time changed a goal");
                }
                prop_assert_eq!(&b.mem[..64], &a.mem[..64], "time changed the EEPROM");
            }
            return invariants(&after);
        }
    }
    let after = snaps(bus);
    invariants(&after)?;
    let replies: Vec<(u8, ErrorByte, Vec<u8>)> =
        out.iter().map(decode_reply).collect::<Result<_, _>>()?;
    let fast_asked = seen.iter().any(|s| {
        matches!(
            s,
            Seen::Frame { id: BROADCAST_ID, inst: code::FAST_SYNC_READ | code::FAST_BULK_READ, .. }
        )
    });

    if seen.len() == 1 {
        // One frame: the protocol's replies exactly, and the state rules.
        let f = &seen[0];
        match expect_for(items, &before, f) {
            Expect::Exactly(want) => {
                let got: Vec<u8> = replies.iter().map(|r| r.0).collect();
                // A write of the ID item is answered from the new ID (the sim's choice; the
                // e-Manual does not say), so the device's ID after the step is also right.
                let want_ids: Vec<u8> = want
                    .iter()
                    .zip(&got)
                    .map(|(w, &g)| match target(&before, w.0) {
                        Some(i) if after[i].id == g => g,
                        _ => w.0,
                    })
                    .chain(want.iter().skip(got.len()).map(|w| w.0))
                    .collect();
                prop_assert_eq!(&got, &want_ids, "reply IDs for {:?}", f);
                for ((id, eb, data), (_, err, len)) in replies.iter().zip(&want) {
                    if let Some(e) = err {
                        prop_assert_eq!(
                            eb.number().is_some(),
                            *e,
                            "ID {} error {:?} for {:?}",
                            id,
                            eb,
                            f
                        );
                    }
                    if eb.number().is_none() {
                        if let Some(l) = len {
                            prop_assert_eq!(data.len(), *l, "reply data length for {:?}", f);
                        }
                    }
                    // The Alert bit is the replying device's latched error (checked when the
                    // ID names one device only).
                    let same: Vec<usize> =
                        (0..after.len()).filter(|&i| after[i].id == *id).collect();
                    if let [i] = same[..] {
                        // A Reboot is answered before it restarts; everything else after.
                        let rebooted = matches!(f, Seen::Frame { inst: code::REBOOT, .. });
                        let at = if rebooted { &before[i] } else { &after[i] };
                        let alert = at.mem[addr::HARDWARE_ERROR_STATUS as usize] != 0;
                        prop_assert_eq!(eb.alert(), alert, "Alert bit of ID {}", id);
                    }
                }
            }
            Expect::Fast => {
                prop_assert!(replies.len() <= 1, "{} replies to a Fast read", replies.len());
                if let Some(r) = replies.first() {
                    prop_assert_eq!(r.0, BROADCAST_ID, "a Fast reply comes from 0xFE");
                }
            }
        }
        let addressed = touches(&before, f);
        let mut t = addressed.clone();
        for k in 0..t.len() {
            if t[k] == Touch::Other(code::ACTION) {
                // An Action is the registered write, checked against the state now.
                let (effective, want_error) = match &reg[k] {
                    Registered::Write(a0, d) => {
                        (Touch::Write(*a0, d.clone()), !write_accepted(items, &before[k], *a0, d))
                    }
                    Registered::Nothing => (Touch::Untouched, true), // Instruction Error
                    Registered::Unknown => continue,
                };
                if let (Seen::Frame { id, .. }, [(rid, eb, _)]) = (f, &replies[..]) {
                    if *id != BROADCAST_ID && target(&before, *id) == Some(k) {
                        prop_assert_eq!(
                            eb.number().is_some(),
                            want_error,
                            "Action reply of ID {}",
                            rid
                        );
                    }
                }
                t[k] = effective;
            }
        }
        // What is registered after this frame.
        if let Seen::Frame { inst, params, .. } = f {
            let ins = Instruction::decode(*inst, params);
            for k in 0..t.len() {
                if addressed[k] == Touch::Untouched {
                    continue;
                }
                match (&ins, *inst) {
                    (Ok(Instruction::RegWrite(w)), _)
                        if w.address as usize + w.data.len() <= TABLE_LEN =>
                    {
                        reg[k] = Registered::Write(w.address, w.data.to_vec());
                    }
                    (Ok(_), code::ACTION | code::REBOOT) => reg[k] = Registered::Nothing,
                    (Ok(_), code::FACTORY_RESET)
                        if before[k].mem[addr::TORQUE_ENABLE as usize] == 0 =>
                    {
                        reg[k] = Registered::Nothing
                    }
                    _ => {}
                }
            }
        }
        for (k, (b, a)) in before.iter().zip(&after).enumerate() {
            let diff = changed(&b.mem, &a.mem);
            let torque_on = b.mem[addr::TORQUE_ENABLE as usize] == 1;
            match &t[k] {
                Touch::Untouched => {
                    prop_assert!(
                        diff.is_empty(),
                        "ID {}: untouched by {:?} but bytes {:?} changed",
                        b.id,
                        f,
                        diff
                    );
                    prop_assert_eq!(b.expired, a.expired);
                }
                Touch::Write(address, data) => {
                    let ok = write_accepted(items, b, *address, data);
                    let r = *address as usize..*address as usize + data.len();
                    // An Action also clears Registered Instruction, accepted or not.
                    let action = addressed[k] == Touch::Other(code::ACTION);
                    let reg_byte = addr::REGISTERED_INSTRUCTION as usize;
                    if action {
                        prop_assert_eq!(a.mem[reg_byte], 0, "Registered Instruction after Action");
                    }
                    let diff: Vec<usize> =
                        diff.iter().copied().filter(|&i| !(action && i == reg_byte)).collect();
                    if ok {
                        prop_assert_eq!(&a.mem[r.clone()], &data[..], "accepted write not stored");
                        let allowed = side_effect_bytes(*address, data.len());
                        for i in &diff {
                            prop_assert!(
                                r.contains(i) || allowed.contains(i),
                                "write of {:?} at {} changed byte {} too",
                                data,
                                address,
                                i
                            );
                        }
                    } else {
                        prop_assert!(diff.is_empty(),
                            "ID {}: refused write of {:?} at {} changed bytes {:?} (all or nothing)",
                            b.id, data, address, diff);
                    }
                }
                Touch::Writes | Touch::Other(_) => {}
            }
            // EEPROM never changes while torque is on. Several write entries for one device
            // in one packet may turn the torque off first, as separate writes would.
            if torque_on && t[k] != Touch::Writes {
                prop_assert_eq!(
                    &b.mem[..64],
                    &a.mem[..64],
                    "ID {}: EEPROM changed with torque on by {:?}",
                    b.id,
                    f
                );
            }
            // Read-only items never change by a write (the derived present values aside).
            if matches!(t[k], Touch::Write(..) | Touch::Writes) {
                let mut derived = side_effect_bytes(0, 0);
                if addressed[k] == Touch::Other(code::ACTION) {
                    derived.insert(addr::REGISTERED_INSTRUCTION as usize);
                }
                for &i in ro {
                    if !derived.contains(&i) {
                        prop_assert_eq!(
                            b.mem[i],
                            a.mem[i],
                            "ID {}: read-only byte {} changed by {:?}",
                            b.id,
                            i,
                            f
                        );
                    }
                }
            }
            // An expired device keeps its goals until the expiry is cleared (Reboot, Bus
            // Watchdog 0); a mode change or Factory Reset resets them, as documented.
            let resets = match &t[k] {
                Touch::Write(a0, d) => (*a0 as usize..*a0 as usize + d.len())
                    .contains(&(addr::OPERATING_MODE as usize)),
                Touch::Writes => true,
                Touch::Other(c) => [code::REBOOT, code::FACTORY_RESET, code::ACTION].contains(c),
                Touch::Untouched => false,
            };
            if b.expired && !resets {
                for &g in &GOALS {
                    let r = g as usize
                        ..g as usize
                            + if g == addr::GOAL_PWM || g == addr::GOAL_CURRENT { 2 } else { 4 };
                    prop_assert_eq!(
                        &b.mem[r.clone()],
                        &a.mem[r],
                        "ID {}: goal at {} changed while expired by {:?}",
                        b.id,
                        g,
                        f
                    );
                }
            }
        }
    } else {
        // Several frames (or none): bounds. Replies only from devices some frame addressed.
        let registering = seen.iter().any(|s| {
            matches!(s, Seen::Frame { inst, .. } if [code::REG_WRITE, code::ACTION, code::REBOOT, code::FACTORY_RESET].contains(inst))
        });
        if registering {
            reg.iter_mut().for_each(|r| *r = Registered::Unknown);
        }
        let mut allowed: BTreeSet<u8> = BTreeSet::new();
        for s in &seen {
            match s {
                Seen::Frame { inst: STATUS, .. } => {}
                Seen::Frame { id: BROADCAST_ID, inst, params } => {
                    match Instruction::decode(*inst, params) {
                        Ok(Instruction::Ping) => {
                            allowed.extend(before.iter().chain(&after).map(|s| s.id))
                        }
                        Ok(Instruction::SyncRead(r)) => allowed.extend(r.ids.iter().copied()),
                        Ok(Instruction::BulkRead(b)) => allowed.extend(b.entries().map(|e| e.id)),
                        Ok(Instruction::FastSyncRead(_) | Instruction::FastBulkRead(_)) => {
                            allowed.insert(BROADCAST_ID);
                        }
                        _ => {}
                    }
                }
                Seen::Frame { id, .. } => {
                    allowed.insert(*id);
                    // A write of the ID item or a Factory Reset (All: ID 1) is answered from
                    // the device's new ID, as in the single-frame check.
                    for (b, a) in before.iter().zip(&after) {
                        if b.id == *id {
                            allowed.insert(a.id);
                        }
                    }
                }
                Seen::Corrupt(
                    DecodeError::BadCrc { id, .. } | DecodeError::BadInstruction { id, .. },
                ) => {
                    if *id != BROADCAST_ID {
                        allowed.insert(*id);
                    }
                }
                Seen::Corrupt(_) => {}
            }
        }
        for (id, ..) in &replies {
            prop_assert!(
                allowed.contains(id),
                "reply from ID {} that no frame addressed ({:?})",
                id,
                seen
            );
            if *id == BROADCAST_ID {
                prop_assert!(fast_asked, "a reply from 0xFE without a Fast read");
            }
        }
        if seen.is_empty() {
            prop_assert!(replies.is_empty(), "replies without a frame");
            for (b, a) in before.iter().zip(&after) {
                prop_assert_eq!(&b.mem, &a.mem, "table changed without a frame");
            }
        }
    }
    Ok(())
}

fn run_case(ids: &[u8], s: Setup, ops: &[Op]) -> Result<(), TestCaseError> {
    let items = items();
    let ro = read_only_bytes(&items);
    let mut bus = make_bus(ids, s);
    let mut mirror = Mirror(Decoder::default());
    let mut reg = vec![Registered::Nothing; ids.len()];
    for op in ops {
        step(&mut bus, &mut mirror, &items, &ro, &mut reg, op)?;
    }
    // End with a quiet line: whatever was partial is resolved, and checked too.
    step(&mut bus, &mut mirror, &items, &ro, &mut reg, &Op::Gap)
}

// ----- packet builders -----

fn nasty_byte() -> impl Strategy<Value = u8> {
    prop_oneof![3 => Just(0xFFu8), 2 => Just(0xFDu8), 2 => Just(0x00u8), 3 => any::<u8>()]
}

fn nasty_bytes(max: usize) -> impl Strategy<Value = Vec<u8>> {
    prop::collection::vec(nasty_byte(), 0..max)
}

/// A packet on the wire with a LEN that may disagree with its content: `body` (instruction
/// and parameters, taken as already stuffed) and a CRC valid for the LEN it claims, so the
/// decoder's length and stuffing checks are what meets it.
fn raw_packet(id: u8, body: &[u8], len_delta: i8) -> Vec<u8> {
    let len = (body.len() as i32 + 2 + len_delta as i32).clamp(0, 0xFFFF) as u16;
    let mut v = vec![0xFF, 0xFF, 0xFD, 0x00, id];
    v.extend_from_slice(&len.to_le_bytes());
    v.extend_from_slice(body);
    // The CRC goes where LEN says the packet ends; shorter claims cut the body.
    let total = 7 + len as usize;
    if total >= 2 + 7 && total <= v.len() + 2 {
        v.truncate(total - 2);
        let c = crc16(&v);
        v.extend_from_slice(&c.to_le_bytes());
    } else {
        let c = crc16(&v);
        v.extend_from_slice(&c.to_le_bytes());
    }
    v
}

/// Addresses worth hitting: every item start, the bytes around the table's end and gaps.
fn address() -> impl Strategy<Value = u16> {
    // The 112 Indirect items would otherwise drown the 50 that carry the rules.
    let (main, indirect): (Vec<u16>, Vec<u16>) =
        items().iter().map(|i| i.address).partition(|&a| a < addr::INDIRECT_ADDRESS_1);
    // The items the safety rules are about, often enough that every rule is met in a short
    // run (checked by breaking the device's EEPROM lock for Operating Mode: found in < 5 s).
    let hot = vec![
        addr::ID,
        addr::OPERATING_MODE,
        addr::HOMING_OFFSET,
        addr::CURRENT_LIMIT,
        addr::SHUTDOWN,
        addr::TORQUE_ENABLE,
        addr::STATUS_RETURN_LEVEL,
        addr::HARDWARE_ERROR_STATUS,
        addr::BUS_WATCHDOG,
        addr::GOAL_PWM,
        addr::GOAL_CURRENT,
        addr::GOAL_VELOCITY,
        addr::GOAL_POSITION,
        addr::PRESENT_POSITION,
    ];
    prop_oneof![
        4 => prop::sample::select(hot),
        4 => prop::sample::select(main),
        1 => prop::sample::select(indirect),
        1 => prop::sample::select(vec![14u16, 21, 61, 66, 99, 150, 660, 661, 662, 663, 0xFFFF]),
        1 => any::<u16>(),
    ]
}

/// Data for a write at `address`: one to three consecutive items with values at, inside and
/// just outside their ranges, or arbitrary bytes.
fn write_data(address: u16) -> BoxedStrategy<Vec<u8>> {
    let all = items();
    let mut run = Vec::new();
    let mut at = address as usize;
    while let Some(it) = item_at(&all, at) {
        run.push(*it);
        at = it.end() as usize;
        if run.len() == 3 {
            break;
        }
    }
    if run.is_empty() {
        return nasty_bytes(8).boxed();
    }
    let n_items = 1..=run.len();
    (n_items, prop::collection::vec((0u8..8, any::<i32>()), 3), nasty_bytes(6), 0u8..10)
        .prop_map(move |(n, picks, junk, how)| {
            if how == 0 {
                return junk; // arbitrary length and content
            }
            let mut v = Vec::new();
            for (it, (pick, r)) in run[..n].iter().zip(picks) {
                let (lo, hi) = match it.range {
                    Range::Span(lo, hi) => (lo, hi),
                    Range::OneOf(vals) => (vals[0], *vals.last().unwrap()),
                    Range::SymmetricBy(_) => (-1193, 1193),
                    Range::Between(_, _) => (0, 4095),
                    Range::Watchdog => (0, 127),
                    Range::Any => (0, 255),
                };
                let x: i64 = match pick {
                    0 => lo,
                    1 => hi,
                    2 => lo - 1,
                    3 => hi + 1,
                    4 => 0,
                    5 => 1,
                    6 => lo + (r as i64).rem_euclid(hi - lo + 1),
                    _ => r as i64,
                };
                v.extend_from_slice(&x.to_le_bytes()[..it.size as usize]);
            }
            v
        })
        .boxed()
}

fn u16le(v: u16) -> [u8; 2] {
    v.to_le_bytes()
}

/// Instruction-shaped parameters for `inst`, with `ids` as the likely group members.
fn params_for(inst: u8, ids: Vec<u8>) -> BoxedStrategy<Vec<u8>> {
    let id = prop_oneof![4 => prop::sample::select(ids), 1 => any::<u8>()];
    let len = prop_oneof![3 => 1u16..=10, 1 => Just(0u16), 1 => any::<u16>()];
    match inst {
        code::READ => (address(), len).prop_map(|(a, l)| [u16le(a), u16le(l)].concat()).boxed(),
        code::WRITE | code::REG_WRITE => address()
            .prop_flat_map(|a| write_data(a).prop_map(move |d| [&u16le(a)[..], &d].concat()))
            .boxed(),
        code::FACTORY_RESET => {
            prop_oneof![Just(vec![0x01]), Just(vec![0x02]), Just(vec![0xFF]), nasty_bytes(3)]
                .boxed()
        }
        code::CLEAR => {
            prop_oneof![Just(vec![0x01, 0x44, 0x58, 0x4C, 0x22]), nasty_bytes(6)].boxed()
        }
        code::CONTROL_TABLE_BACKUP => prop_oneof![
            Just(vec![0x01, 0x43, 0x54, 0x52, 0x4C]),
            Just(vec![0x02, 0x43, 0x54, 0x52, 0x4C]),
            nasty_bytes(6)
        ]
        .boxed(),
        code::SYNC_READ | code::FAST_SYNC_READ => (address(), len, prop::collection::vec(id, 0..4))
            .prop_map(|(a, l, ids)| [&u16le(a)[..], &u16le(l), &ids].concat())
            .boxed(),
        code::SYNC_WRITE => {
            (address(), 1u16..=4, prop::collection::vec((id, nasty_bytes(5)), 0..4))
                .prop_flat_map(|(a, l, recs)| {
                    write_data(a).prop_map(move |d| {
                        let mut v = [u16le(a), u16le(l)].concat();
                        for (id, junk) in &recs {
                            v.push(*id);
                            // Each record is `l` bytes: from a well-formed value when it fits.
                            let src = if d.len() == l as usize { &d } else { junk };
                            v.extend((0..l as usize).map(|k| src.get(k).copied().unwrap_or(0)));
                        }
                        v
                    })
                })
                .boxed()
        }
        code::BULK_READ | code::FAST_BULK_READ => prop::collection::vec((id, address(), len), 0..4)
            .prop_map(|e| {
                e.iter()
                    .flat_map(|(id, a, l)| [&[*id][..], &u16le(*a), &u16le(*l)].concat())
                    .collect()
            })
            .boxed(),
        code::BULK_WRITE => prop::collection::vec((id, address()), 0..4)
            .prop_flat_map(|e| {
                let datas: Vec<BoxedStrategy<Vec<u8>>> =
                    e.iter().map(|(_, a)| write_data(*a)).collect();
                datas.prop_map(move |ds| {
                    let mut v = Vec::new();
                    for ((id, a), d) in e.iter().zip(ds) {
                        v.push(*id);
                        v.extend_from_slice(&u16le(*a));
                        v.extend_from_slice(&u16le(d.len() as u16));
                        v.extend_from_slice(&d);
                    }
                    v
                })
            })
            .boxed(),
        _ => prop_oneof![3 => Just(vec![]), 1 => nasty_bytes(6)].boxed(),
    }
}

const INSTRUCTIONS: [u8; 15] = [
    code::PING,
    code::READ,
    code::WRITE,
    code::REG_WRITE,
    code::ACTION,
    code::FACTORY_RESET,
    code::REBOOT,
    code::CLEAR,
    code::CONTROL_TABLE_BACKUP,
    code::SYNC_READ,
    code::SYNC_WRITE,
    code::FAST_SYNC_READ,
    code::BULK_READ,
    code::BULK_WRITE,
    code::FAST_BULK_READ,
];

/// (b): one valid-CRC packet. Mostly encoded properly (stuffed, LEN right); sometimes with a
/// LEN that disagrees and unstuffed parameters.
fn structured_packet(ids: Vec<u8>) -> impl Strategy<Value = Vec<u8>> {
    let mut to = ids.clone();
    to.push(BROADCAST_ID);
    let id = prop_oneof![8 => prop::sample::select(to), 1 => any::<u8>()];
    // Writes carry most rules: weighted up beside the uniform pick of every instruction.
    let inst = prop_oneof![
        4 => Just(code::WRITE),
        2 => prop::sample::select(vec![code::REG_WRITE, code::ACTION, code::SYNC_WRITE, code::BULK_WRITE]),
        8 => prop::sample::select(INSTRUCTIONS.to_vec()),
        1 => Just(STATUS),
        1 => any::<u8>()
    ];
    (id, inst, 0u8..10, -3i8..=3).prop_flat_map(move |(id, inst, how, delta)| {
        let shaped = params_for(inst, ids.clone());
        let params = prop_oneof![6 => shaped, 1 => nasty_bytes(12)];
        params.prop_map(move |p| {
            if how == 0 {
                let mut body = vec![inst];
                body.extend_from_slice(&p);
                raw_packet(id, &body, delta)
            } else {
                let mut v = Vec::new();
                encode_instruction(id, inst, &p, &mut v);
                v
            }
        })
    })
}

fn op_of(packet: Vec<u8>) -> Vec<Op> {
    // One packet, then the line goes quiet: the frames of a step are that packet's.
    vec![Op::Bytes(packet), Op::Gap]
}

fn ops_structured(ids: Vec<u8>) -> impl Strategy<Value = Vec<Op>> {
    let step = prop_oneof![
        10 => structured_packet(ids).prop_map(op_of),
        1 => (1u16..200).prop_map(|ms| vec![Op::Advance(ms)]),
    ];
    prop::collection::vec(step, 1..24).prop_map(|v| v.into_iter().flatten().collect())
}

// ----- (a) arbitrary streams -----

fn ops_arbitrary(ids: Vec<u8>) -> impl Strategy<Value = Vec<Op>> {
    let chunk = prop_oneof![
        4 => nasty_bytes(48).prop_map(Op::Bytes),
        // Pieces of real packets, so frames do get through between the garbage.
        3 => (structured_packet(ids), any::<prop::sample::Index>(), any::<bool>()).prop_map(|(p, cut, head)| {
            let k = cut.index(p.len() + 1);
            Op::Bytes(if head { p } else { p[k..].to_vec() })
        }),
        1 => Just(Op::Gap),
        1 => (1u16..100).prop_map(Op::Advance),
    ];
    prop::collection::vec(chunk, 1..24)
}

// ----- (c) mutated e-Manual vectors -----

fn emanual_vectors() -> Vec<(String, Vec<u8>)> {
    let path = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../../../shared/reference/dynamixel/emanual-vectors.json"
    );
    let text = std::fs::read_to_string(path).unwrap_or_else(|e| panic!("{path}: {e}"));
    let json: serde_json::Value = serde_json::from_str(&text).unwrap();
    json["vectors"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| {
            let bytes = v["hex"]
                .as_str()
                .unwrap()
                .split_whitespace()
                .map(|h| u8::from_str_radix(h, 16).unwrap())
                .collect();
            (v["name"].as_str().unwrap().to_string(), bytes)
        })
        .collect()
}

#[derive(Debug, Clone)]
enum Mutation {
    FlipBit(prop::sample::Index, u8),
    SetByte(prop::sample::Index, u8),
    Insert(prop::sample::Index, u8),
    Delete(prop::sample::Index),
    Truncate(prop::sample::Index),
    /// Change the ID, the parameter byte at an index or LEN, and fix the CRC.
    Id(u8),
    Param(prop::sample::Index, u8),
    Len(i8),
}

fn mutation() -> impl Strategy<Value = Mutation> {
    prop_oneof![
        (any::<prop::sample::Index>(), 0u8..8).prop_map(|(i, b)| Mutation::FlipBit(i, b)),
        (any::<prop::sample::Index>(), nasty_byte()).prop_map(|(i, b)| Mutation::SetByte(i, b)),
        (any::<prop::sample::Index>(), nasty_byte()).prop_map(|(i, b)| Mutation::Insert(i, b)),
        any::<prop::sample::Index>().prop_map(Mutation::Delete),
        any::<prop::sample::Index>().prop_map(Mutation::Truncate),
        prop::sample::select(vec![1u8, 2, 3, 7, 0xFE, 0xFD, 0xFF, 0]).prop_map(Mutation::Id),
        (any::<prop::sample::Index>(), any::<u8>()).prop_map(|(i, b)| Mutation::Param(i, b)),
        (-3i8..=3).prop_map(Mutation::Len),
    ]
}

fn fix_crc(v: &mut [u8]) {
    if v.len() >= 9 {
        let n = v.len();
        let c = crc16(&v[..n - 2]);
        v[n - 2..].copy_from_slice(&c.to_le_bytes());
    }
}

fn mutate(mut v: Vec<u8>, m: &Mutation) -> Vec<u8> {
    match m {
        Mutation::FlipBit(i, b) if !v.is_empty() => {
            let k = i.index(v.len());
            v[k] ^= 1 << b;
        }
        Mutation::SetByte(i, b) if !v.is_empty() => {
            let k = i.index(v.len());
            v[k] = *b;
        }
        Mutation::Insert(i, b) => {
            let k = i.index(v.len() + 1);
            v.insert(k, *b);
        }
        Mutation::Delete(i) if !v.is_empty() => {
            let k = i.index(v.len());
            v.remove(k);
        }
        Mutation::Truncate(i) => {
            let k = i.index(v.len() + 1);
            v.truncate(k);
        }
        Mutation::Id(id) if v.len() > 4 => {
            v[4] = *id;
            fix_crc(&mut v);
        }
        Mutation::Param(i, b) if v.len() > 10 => {
            let k = 8 + i.index(v.len() - 10);
            v[k] = *b;
            fix_crc(&mut v);
        }
        Mutation::Len(d) if v.len() > 9 => {
            let len = u16::from_le_bytes([v[5], v[6]]) as i32 + *d as i32;
            let len = len.clamp(0, 0xFFFF) as u16;
            v[5..7].copy_from_slice(&len.to_le_bytes());
            // Make the packet as long as it now claims, CRC at the claimed end.
            let total = 7 + len as usize;
            if total >= 9 {
                v.resize(total, 0);
                fix_crc(&mut v);
            }
        }
        _ => {}
    }
    v
}

fn ops_emanual() -> impl Strategy<Value = Vec<Op>> {
    let vectors = emanual_vectors();
    assert!(vectors.len() >= 28, "only {} e-Manual vectors", vectors.len());
    let one = (prop::sample::select(vectors), prop::collection::vec(mutation(), 0..4))
        .prop_map(|((_, bytes), ms)| op_of(ms.iter().fold(bytes, mutate)));
    let step = prop_oneof![8 => one, 1 => (1u16..200).prop_map(|ms| vec![Op::Advance(ms)])];
    prop::collection::vec(step, 1..16).prop_map(|v| v.into_iter().flatten().collect())
}

// ----- the properties -----

/// The IDs of the e-Manual's examples, so its packets reach devices.
const EMANUAL_IDS: [u8; 4] = [1, 2, 3, 7];
const IDS: [u8; 2] = [1, 6];

#[test]
fn fuzz_arbitrary_byte_streams() {
    fuzz("arbitrary byte streams", (setup(), ops_arbitrary(IDS.to_vec())), |(s, ops)| {
        run_case(&IDS, s, &ops)
    });
}

#[test]
fn fuzz_structured_packets() {
    fuzz("structured packets", (setup(), ops_structured(IDS.to_vec())), |(s, ops)| {
        run_case(&IDS, s, &ops)
    });
}

#[test]
fn fuzz_mutated_emanual_vectors() {
    fuzz("mutated e-Manual vectors", (setup(), ops_emanual()), |(s, ops)| {
        run_case(&EMANUAL_IDS, s, &ops)
    });
}

// ----- sanity of the harness itself: the model and the checks do see the rules -----

/// Without this, a model that refused everything (or a bus that answered nothing) would pass.
#[test]
fn harness_sees_accepted_and_refused_writes_and_replies() {
    let items = items();
    let bus = make_bus(&IDS, Setup::Fresh);
    let fresh = &snaps(&bus)[0];
    assert!(write_accepted(&items, fresh, addr::OPERATING_MODE, &[0]));
    assert!(!write_accepted(&items, fresh, addr::OPERATING_MODE, &[2]));
    assert!(!write_accepted(&items, fresh, addr::PRESENT_POSITION, &[0; 4]));
    assert!(!write_accepted(&items, fresh, addr::GOAL_CURRENT, &[0])); // half an item
    let armed = &snaps(&make_bus(&IDS, Setup::Armed))[0];
    assert!(!write_accepted(&items, armed, addr::OPERATING_MODE, &[0]), "EEPROM locked");
    assert!(write_accepted(&items, armed, addr::GOAL_CURRENT, &10i16.to_le_bytes()));
    let expired = &snaps(&make_bus(&IDS, Setup::Expired))[0];
    assert!(!write_accepted(&items, expired, addr::GOAL_CURRENT, &0i16.to_le_bytes()));
    assert!(write_accepted(&items, expired, addr::BUS_WATCHDOG, &[0]));
    // And a step with a ping gets its reply checked.
    let mut v = Vec::new();
    encode_instruction(6, code::PING, &[], &mut v);
    run_case(&IDS, Setup::Fresh, &op_of(v)).unwrap();
    // Reg Write + Action are followed as the write they make: accepted in RAM with torque on,
    // refused in EEPROM (both checked by the same steps the fuzzers run).
    for (reg_params, accepted) in [(vec![102u8, 0, 5, 0], true), (vec![11u8, 0, 1], false)] {
        let mut bus = make_bus(&IDS, Setup::Armed);
        let mut p = Vec::new();
        encode_instruction(6, code::REG_WRITE, &reg_params, &mut p);
        let mut a = Vec::new();
        encode_instruction(6, code::ACTION, &[], &mut a);
        let ops = [op_of(p.clone()), op_of(a.clone())].concat();
        run_case(&IDS, Setup::Armed, &ops).unwrap();
        let mut out = Vec::new();
        bus.receive(&p, &mut out);
        bus.receive(&a, &mut out);
        let (_, e, _) = decode_reply(&out[1]).unwrap();
        assert_eq!(e.number().is_none(), accepted, "{reg_params:?}");
    }
}

// ----- regressions: the bugs this harness found, as fixed cases -----

fn packet(id: u8, inst: u8, params: &[u8]) -> Vec<u8> {
    let mut v = Vec::new();
    encode_instruction(id, inst, params, &mut v);
    v
}

fn send(bus: &mut Bus<Joint>, p: &[u8]) -> Vec<Reply> {
    let mut out = Vec::new();
    bus.receive(p, &mut out);
    bus.on_gap(&mut out);
    out
}

/// Found by `fuzz_structured_packets`: a Fast Sync Read of a length past the table got
/// zero-filled slots of that length, so the combined reply grew past any LEN a master accepts
/// (BadLength 4097) and, near 64 KiB, wrapped its u16 LEN. Parts that do not fit now break the
/// chain like a silent device.
#[test]
fn regression_fast_read_reply_always_fits_a_packet() {
    for (length, parts) in [(2000u16, 2usize), (60000, 0), (10, 3)] {
        let mut bus = make_bus(&IDS, Setup::Fresh);
        let mut p = [&0u16.to_le_bytes()[..], &length.to_le_bytes()].concat();
        p.extend_from_slice(&[1, 6, 1]);
        let out = send(&mut bus, &packet(BROADCAST_ID, code::FAST_SYNC_READ, &p));
        if parts == 0 {
            assert!(out.is_empty(), "length {length}: {} replies", out.len());
            continue;
        }
        assert_eq!(out.len(), 1);
        let (id, _, data) = decode_reply(&out[0]).unwrap();
        assert_eq!(id, BROADCAST_ID);
        // ERR ID DATA per part, CRC words between parts.
        assert_eq!(
            data.len() + 1,
            parts * (2 + length as usize) + 2 * (parts - 1),
            "length {length}"
        );
    }
}

/// Found by `fuzz_mutated_emanual_vectors` (Factory Reset, then a write): the reset left the
/// present values at the table's defaults (Present Temperature 30, Present Position 0) until
/// the next write, and left an expired watchdog and a registered instruction alive behind
/// registers reading 0.
#[test]
fn regression_factory_reset_keeps_flags_and_present_values_consistent() {
    let mut d = Device::new(1, MODEL, quiet_joint(1));
    d.write(addr::OPERATING_MODE, &[operating_mode::CURRENT]).unwrap();
    d.write(addr::GOAL_CURRENT, &0i16.to_le_bytes()).unwrap();
    d.write(addr::BUS_WATCHDOG, &[1]).unwrap();
    d.write(addr::TORQUE_ENABLE, &[1]).unwrap();
    d.advance(0.1);
    assert!(d.watchdog_expired());
    d.write(addr::TORQUE_ENABLE, &[0]).unwrap();
    d.reg_write(addr::LED, &[1]).unwrap();
    let present = d.peek(addr::PRESENT_POSITION, 4).unwrap().to_vec();
    let temp = d.peek(addr::PRESENT_TEMPERATURE, 1).unwrap()[0];
    d.factory_reset(dynamixel::instruction::FactoryReset::ExceptId).unwrap();
    assert_eq!(d.peek(addr::PRESENT_POSITION, 4).unwrap(), &present[..]);
    assert_eq!(d.peek(addr::PRESENT_TEMPERATURE, 1).unwrap()[0], temp);
    assert_eq!(d.peek(addr::BUS_WATCHDOG, 1).unwrap()[0], 0);
    assert!(!d.watchdog_expired(), "register 0, so not expired");
    d.write(addr::GOAL_CURRENT, &0i16.to_le_bytes()).expect("goals writable again");
    assert_eq!(d.action(), Err(dynamixel::ErrorNumber::InstructionError), "registration reset");
}

/// Found by `fuzz_structured_packets` (broadcast Reg Write Bus Watchdog 1, Action): an expired
/// device took a non-zero Bus Watchdog, so the register read 1 (armed) while the device still
/// refused its goals. Only 0 clears an expiry; anything else is refused.
#[test]
fn regression_expired_watchdog_reads_minus_one_until_cleared_with_zero() {
    let mut bus = make_bus(&IDS, Setup::Expired);
    let out = send(&mut bus, &packet(6, code::WRITE, &[98, 0, 5]));
    let (_, e, _) = decode_reply(&out[0]).unwrap();
    assert_eq!(e.number(), Some(dynamixel::ErrorNumber::DataRangeError));
    let d = bus.device(6).unwrap();
    assert!(d.watchdog_expired());
    assert_eq!(d.peek(addr::BUS_WATCHDOG, 1).unwrap()[0], 0xFF);
    for (p, want) in [(vec![98, 0, 0], None), (vec![98, 0, 5], None), (vec![102, 0, 0, 0], None)] {
        let out = send(&mut bus, &packet(6, code::WRITE, &p));
        assert_eq!(decode_reply(&out[0]).unwrap().1.number(), want, "{p:?}");
    }
    assert_eq!(bus.device(6).unwrap().peek(addr::BUS_WATCHDOG, 1).unwrap()[0], 5);
}

/// Found by `fuzz_structured_packets` (a shutdown error latched while torque was on, then any
/// write): raising a hardware error turned the output off without refreshing the present
/// values, so they changed on the next, unrelated write instead of at the error.
#[test]
fn regression_hardware_error_refreshes_present_values() {
    let mut d = Device::new(1, MODEL, quiet_joint(1));
    d.write(addr::OPERATING_MODE, &[operating_mode::CURRENT]).unwrap();
    d.write(addr::GOAL_CURRENT, &200i16.to_le_bytes()).unwrap();
    d.write(addr::TORQUE_ENABLE, &[1]).unwrap();
    d.advance(0.05); // current flows
    assert_ne!(d.peek(addr::PRESENT_CURRENT, 2).unwrap(), &[0, 0]);
    d.raise_hardware_error(hardware_error_overload());
    let at_error = d.peek(0, addr::END).unwrap().to_vec();
    d.write(addr::LED, &[1]).unwrap();
    let after = d.peek(0, addr::END).unwrap().to_vec();
    let diff = changed(&at_error, &after);
    assert_eq!(diff, vec![addr::LED as usize], "only the LED byte may change");
}

fn hardware_error_overload() -> u8 {
    dynamixel::control_table::hardware_error::OVERLOAD
}
