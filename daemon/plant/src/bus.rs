//! One Protocol 2.0 bus with one or more virtual devices: frames in, status packets out, with
//! per-device fault injection. Time-agnostic: the caller advances it and paces the replies.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use dynamixel::instruction::{Instruction, ParamError};
use dynamixel::packet::{encode_status, BROADCAST_ID, STATUS};
use dynamixel::status::{FastPart, FastReply};
use dynamixel::{DecodeError, Decoder, ErrorByte, ErrorNumber};

use crate::actuator::Actuator;
use crate::device::Device;

/// Fault injection for one device, settable at run time.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Faults {
    /// Probability that a reply is not sent.
    pub drop_rate: f64,
    /// Probability, per reply byte, of a flipped bit.
    pub corrupt_rate: f64,
    /// Extra delay before each reply (s).
    pub delay_s: f64,
    /// Unplugged: hears nothing, answers nothing (its Bus Watchdog runs out).
    pub silent: bool,
}

/// One status packet to send after `delay_s` (Return Delay Time plus injected delay), measured
/// from the end of the previous one.
#[derive(Debug, Clone, PartialEq)]
pub struct Reply {
    pub delay_s: f64,
    pub bytes: Vec<u8>,
}

#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct BusStats {
    pub frames: u64,
    pub corrupt_frames: u64,
    pub replies: u64,
    pub dropped_replies: u64,
    pub corrupted_replies: u64,
}

pub struct Slot<A> {
    pub device: Device<A>,
    pub faults: Faults,
}

pub struct Bus<A> {
    slots: Vec<Slot<A>>,
    decoder: Decoder,
    rng: ChaCha8Rng,
    stats: BusStats,
}

impl<A: Actuator> Bus<A> {
    pub fn new(devices: Vec<Device<A>>, seed: u64) -> Self {
        Bus {
            slots: devices
                .into_iter()
                .map(|device| Slot { device, faults: Faults::default() })
                .collect(),
            decoder: Decoder::default(),
            rng: ChaCha8Rng::seed_from_u64(seed ^ 0xB05),
            stats: BusStats::default(),
        }
    }

    pub fn stats(&self) -> BusStats {
        self.stats
    }

    pub fn slots(&self) -> &[Slot<A>] {
        &self.slots
    }

    pub fn slot_mut(&mut self, id: u8) -> Option<&mut Slot<A>> {
        self.slots.iter_mut().find(|s| s.device.id() == id)
    }

    pub fn device(&self, id: u8) -> Option<&Device<A>> {
        self.slots.iter().find(|s| s.device.id() == id).map(|s| &s.device)
    }

    pub fn device_mut(&mut self, id: u8) -> Option<&mut Device<A>> {
        self.slot_mut(id).map(|s| &mut s.device)
    }

    /// Advances every device and its plant.
    pub fn advance(&mut self, dt_s: f64) {
        for s in &mut self.slots {
            s.device.advance(dt_s);
        }
    }

    /// The line was quiet longer than the inter-byte timeout: a partial packet is dropped.
    /// Whatever complete packets the remaining bytes still hold are served into `out`.
    pub fn on_gap(&mut self, out: &mut Vec<Reply>) {
        while self.decoder.pending() > 0 {
            let before = self.decoder.pending();
            self.decoder.on_gap();
            self.drain_frames(out);
            if self.decoder.pending() >= before {
                // No header at the front: nothing can complete.
                self.decoder.clear();
            }
        }
    }

    /// True while a packet is partly received.
    pub fn has_partial(&self) -> bool {
        self.decoder.pending() > 0
    }

    /// Bytes from the master; replies are appended to `out` in the order they go on the wire.
    pub fn receive(&mut self, bytes: &[u8], out: &mut Vec<Reply>) {
        self.decoder.push(bytes);
        self.drain_frames(out);
    }

    fn drain_frames(&mut self, out: &mut Vec<Reply>) {
        // Frames borrow the decoder; copy each out before dispatching.
        let mut params = Vec::new();
        loop {
            let (id, inst) = match self.decoder.next_frame() {
                None => return,
                Some(Ok(f)) => {
                    params.clear();
                    params.extend_from_slice(f.params);
                    (f.id, f.instruction)
                }
                Some(Err(e)) => {
                    self.stats.corrupt_frames += 1;
                    self.answer_corrupt(&e, out);
                    continue;
                }
            };
            self.stats.frames += 1;
            if inst == STATUS {
                continue; // another device's reply
            }
            self.dispatch(id, inst, &params, out);
        }
    }

    /// A device whose ID survived answers a bad CRC or an undefined instruction (with Status
    /// Return Level 2), as the devices do.
    fn answer_corrupt(&mut self, e: &DecodeError, out: &mut Vec<Reply>) {
        let (id, number) = match *e {
            DecodeError::BadCrc { id, .. } => (id, ErrorNumber::CrcError),
            DecodeError::BadInstruction { id, .. } => (id, ErrorNumber::InstructionError),
            _ => return,
        };
        if id == BROADCAST_ID {
            return;
        }
        if let Some(i) = self.index_of(id) {
            if self.slots[i].device.status_return_level() >= 2 {
                self.reply(i, Some(number), &[], out);
            }
        }
    }

    fn index_of(&self, id: u8) -> Option<usize> {
        self.slots.iter().position(|s| s.device.id() == id && !s.faults.silent)
    }

    /// Appends one device's status packet, subject to its faults.
    fn reply(
        &mut self,
        i: usize,
        number: Option<ErrorNumber>,
        params: &[u8],
        out: &mut Vec<Reply>,
    ) {
        let slot = &self.slots[i];
        let mut bytes = Vec::with_capacity(16 + params.len());
        encode_status(slot.device.id(), slot.device.error_byte(number), params, &mut bytes);
        let delay = slot.device.return_delay_s() + slot.faults.delay_s;
        self.push_reply(i, delay, bytes, out);
    }

    fn push_reply(&mut self, i: usize, delay_s: f64, mut bytes: Vec<u8>, out: &mut Vec<Reply>) {
        let f = self.slots[i].faults;
        if f.drop_rate > 0.0 && self.rng.random::<f64>() < f.drop_rate {
            self.stats.dropped_replies += 1;
            return;
        }
        if f.corrupt_rate > 0.0 {
            let mut hit = false;
            for b in bytes.iter_mut() {
                if self.rng.random::<f64>() < f.corrupt_rate {
                    *b ^= 1 << self.rng.random_range(0..8);
                    hit = true;
                }
            }
            self.stats.corrupted_replies += hit as u64;
        }
        self.stats.replies += 1;
        out.push(Reply { delay_s, bytes });
    }

    fn dispatch(&mut self, id: u8, inst: u8, params: &[u8], out: &mut Vec<Reply>) {
        let broadcast = id == BROADCAST_ID;
        let target = if broadcast { None } else { self.index_of(id) };
        if !broadcast && target.is_none() {
            return; // not ours (or unplugged)
        }
        let instruction = match Instruction::decode(inst, params) {
            Ok(i) => i,
            Err(e) => {
                if let Some(i) = target {
                    self.slots[i].device.heard();
                    if self.slots[i].device.status_return_level() >= 2 {
                        self.reply(i, Some(param_error_number(inst, &e)), &[], out);
                    }
                }
                return;
            }
        };
        match target {
            Some(i) => self.unicast(i, &instruction, out),
            None => self.broadcast(&instruction, out),
        }
    }

    fn unicast(&mut self, i: usize, instruction: &Instruction<'_>, out: &mut Vec<Reply>) {
        let srl = self.slots[i].device.status_return_level();
        self.slots[i].device.heard();
        let d = &mut self.slots[i].device;
        let result: Result<(), ErrorNumber> = match *instruction {
            Instruction::Ping => {
                let p = d.ping_reply().params();
                self.reply(i, None, &p, out);
                return;
            }
            Instruction::Read(r) => {
                if srl < 1 {
                    return;
                }
                match d.read(r.address, r.length) {
                    Ok(data) => {
                        let data = data.to_vec();
                        self.reply(i, None, &data, out);
                    }
                    Err(n) => self.reply(i, Some(n), &[], out),
                }
                return;
            }
            Instruction::Write(w) => d.write(w.address, w.data),
            Instruction::RegWrite(w) => d.reg_write(w.address, w.data),
            Instruction::Action => d.action(),
            Instruction::FactoryReset(m) => d.factory_reset(m),
            Instruction::Reboot => {
                // Answer first, then restart.
                if srl >= 2 {
                    self.reply(i, None, &[], out);
                }
                self.slots[i].device.reboot();
                return;
            }
            Instruction::Clear(c) => d.clear(c),
            Instruction::ControlTableBackup(b) => d.backup(b),
            // Group instructions to a unicast ID are undefined.
            _ => Err(ErrorNumber::InstructionError),
        };
        if srl >= 2 {
            self.reply(i, result.err(), &[], out);
        }
    }

    fn broadcast(&mut self, instruction: &Instruction<'_>, out: &mut Vec<Reply>) {
        let live: Vec<usize> =
            (0..self.slots.len()).filter(|&i| !self.slots[i].faults.silent).collect();
        match *instruction {
            Instruction::Ping => {
                let mut order = live.clone();
                order.sort_by_key(|&i| self.slots[i].device.id());
                for i in order {
                    self.slots[i].device.heard();
                    let p = self.slots[i].device.ping_reply().params();
                    self.reply(i, None, &p, out);
                }
            }
            // A broadcast Read is never answered; a broadcast Write and the others act silently.
            Instruction::Read(_) => {}
            Instruction::Write(w) => self.each(&live, |d| d.write(w.address, w.data)),
            Instruction::RegWrite(w) => self.each(&live, |d| d.reg_write(w.address, w.data)),
            Instruction::Action => self.each(&live, |d| d.action()),
            Instruction::FactoryReset(m) => self.each(&live, |d| d.factory_reset(m)),
            Instruction::Reboot => self.each(&live, |d| {
                d.reboot();
                Ok(())
            }),
            Instruction::Clear(c) => self.each(&live, |d| d.clear(c)),
            Instruction::ControlTableBackup(b) => self.each(&live, |d| d.backup(b)),
            Instruction::SyncRead(s) => {
                for &id in s.ids {
                    let Some(i) = self.index_of(id) else { continue };
                    self.group_read(i, s.address, s.length, out);
                }
            }
            Instruction::FastSyncRead(s) => {
                let entries: Vec<(u8, u16, u16)> =
                    s.ids.iter().map(|&id| (id, s.address, s.length)).collect();
                self.fast_read(&entries, out);
            }
            Instruction::SyncWrite(s) => {
                for (id, data) in s.entries() {
                    if let Some(i) = self.index_of(id) {
                        self.slots[i].device.heard();
                        let _ = self.slots[i].device.write(s.address, data);
                    }
                }
            }
            Instruction::BulkRead(b) => {
                for e in b.entries() {
                    let Some(i) = self.index_of(e.id) else { continue };
                    self.group_read(i, e.address, e.length, out);
                }
            }
            Instruction::FastBulkRead(b) => {
                let entries: Vec<(u8, u16, u16)> =
                    b.entries().map(|e| (e.id, e.address, e.length)).collect();
                self.fast_read(&entries, out);
            }
            Instruction::BulkWrite(b) => {
                for e in b.entries() {
                    if let Some(i) = self.index_of(e.id) {
                        self.slots[i].device.heard();
                        let _ = self.slots[i].device.write(e.address, e.data);
                    }
                }
            }
        }
    }

    fn each(
        &mut self,
        live: &[usize],
        mut f: impl FnMut(&mut Device<A>) -> Result<(), ErrorNumber>,
    ) {
        for &i in live {
            self.slots[i].device.heard();
            let _ = f(&mut self.slots[i].device);
        }
    }

    fn group_read(&mut self, i: usize, address: u16, length: u16, out: &mut Vec<Reply>) {
        let d = &mut self.slots[i].device;
        d.heard();
        if d.status_return_level() < 1 {
            return;
        }
        match d.read(address, length) {
            Ok(data) => {
                let data = data.to_vec();
                self.reply(i, None, &data, out);
            }
            Err(n) => self.reply(i, Some(n), &[], out),
        }
    }

    /// The combined reply of the Fast reads. Devices answer in a chain; a missing or silent one
    /// breaks it, so the packet carries only the parts before it (the master sees a wrong
    /// length and falls back to Sync Read).
    fn fast_read(&mut self, entries: &[(u8, u16, u16)], out: &mut Vec<Reply>) {
        let mut parts_data: Vec<(ErrorByte, u8, Vec<u8>)> = Vec::new();
        let mut first: Option<usize> = None;
        // LEN of the combined packet so far: INST + CRC, plus per part ERR + ID + data and the
        // running CRC word between parts.
        let mut len = 3usize;
        for &(id, address, length) in entries {
            let Some(i) = self.index_of(id) else { break };
            let d = &mut self.slots[i].device;
            d.heard();
            if d.status_return_level() < 1 {
                break;
            }
            // A part that would make the packet longer than any LEN a master accepts (and, for
            // lengths near 64 KiB, wrap the u16 LEN into a corrupt packet) breaks the chain
            // like a silent device: the reply holds only the parts before it.
            len += 2 + length as usize + if parts_data.is_empty() { 0 } else { 2 };
            if len > dynamixel::decoder::DEFAULT_MAX_LEN as usize {
                break;
            }
            first.get_or_insert(i);
            match d.read(address, length) {
                Ok(data) => parts_data.push((d.error_byte(None), id, data.to_vec())),
                // An erroring device still sends its slot, zero-filled, with its error number.
                Err(n) => parts_data.push((d.error_byte(Some(n)), id, vec![0; length as usize])),
            }
        }
        let Some(first) = first else { return };
        let parts: Vec<FastPart> =
            parts_data.iter().map(|(e, id, d)| FastPart { error: *e, id: *id, data: d }).collect();
        let mut bytes = Vec::new();
        FastReply::encode(&parts, &mut bytes);
        let delay = self.slots[first].device.return_delay_s() + self.slots[first].faults.delay_s;
        self.push_reply(first, delay, bytes, out);
    }
}

/// The device's answer to parameters that do not fit the instruction.
fn param_error_number(inst: u8, _e: &ParamError) -> ErrorNumber {
    use dynamixel::instruction::code::*;
    match inst {
        READ | WRITE | REG_WRITE => ErrorNumber::DataLengthError,
        _ => ErrorNumber::InstructionError,
    }
}
