//! A Protocol 2.0 device over an X430 control table, with the e-Manual's semantics:
//! access rules (EEPROM locked while torque is on), range and limit checks, Operating Mode side
//! effects, the Bus Watchdog, Shutdown / Hardware Error Status / Alert, Reboot, Reg Write and
//! Action, Factory Reset, Clear, Control Table Backup, and present values from the plant.
//!
//! The device is stepped in time by [`Device::advance`]; it knows nothing of wall clocks, so the
//! same code serves the PTY in real time and the in-memory bus in virtual time.

use dynamixel::control_table::{addr, hardware_error, operating_mode, Access, Area, Item, Range};
use dynamixel::instruction::{Backup, Clear, FactoryReset, PingReply};
use dynamixel::units::{
    BUS_WATCHDOG_S_PER_LSB, CURRENT_A_PER_LSB, RAD_PER_TICK, VELOCITY_RAD_S_PER_LSB,
};
use dynamixel::{ErrorByte, ErrorNumber, Model};

use crate::actuator::Actuator;

const TABLE_LEN: usize = addr::END as usize;
const NO_ITEM: u16 = u16::MAX;

/// What the bus should do after an instruction.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum After {
    Nothing,
    /// Reboot once the reply is out.
    Reboot,
}

pub struct Device<A> {
    model: Model,
    /// The table's items, and for every address the index of the item covering it (the
    /// device's 1 kHz control step looks items up often; a linear search would dominate a
    /// virtual-time run).
    items: Vec<Item>,
    covering: Box<[u16; TABLE_LEN]>,
    mem: [u8; TABLE_LEN],
    eeprom_backup: Option<[u8; 64]>,
    registered: Option<(u16, Vec<u8>)>,
    actuator: A,
    /// Device time (s), advanced by the caller.
    time_s: f64,
    /// Time of the last instruction packet that reached this device.
    last_instruction_s: f64,
    watchdog_expired: bool,
    /// Present Position = plant ticks + offset (Homing Offset and multi-turn resets).
    turn_offset_ticks: i64,
    /// Position-mode loop state.
    velocity_integral: f64,
    firmware_version: u8,
}

impl<A: Actuator> Device<A> {
    pub fn new(id: u8, model: Model, actuator: A) -> Self {
        let table = model.table();
        let items: Vec<Item> = table.items().collect();
        let mut covering = Box::new([NO_ITEM; TABLE_LEN]);
        for (k, it) in items.iter().enumerate() {
            for a in it.address..it.end() {
                covering[a as usize] = k as u16;
            }
        }
        let mut d = Device {
            model,
            items,
            covering,
            mem: [0; TABLE_LEN],
            eeprom_backup: None,
            registered: None,
            actuator,
            time_s: 0.0,
            last_instruction_s: 0.0,
            watchdog_expired: false,
            turn_offset_ticks: 0,
            velocity_integral: 0.0,
            firmware_version: 48,
        };
        d.load_defaults(true);
        d.mem[addr::ID as usize] = id;
        d.actuator.set_output_enabled(false);
        d.refresh_present();
        d
    }

    /// Sets the Baud Rate register (the line's baud is the server's business).
    pub fn set_baud_code(&mut self, code: u8) {
        self.mem[addr::BAUD_RATE as usize] = code;
    }

    pub fn id(&self) -> u8 {
        self.mem[addr::ID as usize]
    }
    pub fn model(&self) -> Model {
        self.model
    }
    pub fn actuator(&self) -> &A {
        &self.actuator
    }
    pub fn actuator_mut(&mut self) -> &mut A {
        &mut self.actuator
    }
    pub fn time_s(&self) -> f64 {
        self.time_s
    }

    /// The raw control table (what a `get` on the control socket returns).
    pub fn peek(&self, address: u16, length: u16) -> Option<&[u8]> {
        let (a, l) = (address as usize, length as usize);
        self.mem.get(a..a.checked_add(l)?)
    }

    /// The item covering `address`.
    fn item_covering(&self, address: u16) -> Option<Item> {
        match self.covering.get(address as usize) {
            Some(&k) if k != NO_ITEM => Some(self.items[k as usize]),
            _ => None,
        }
    }

    /// The item starting at `address`.
    fn item_at(&self, address: u16) -> Option<Item> {
        self.item_covering(address).filter(|it| it.address == address)
    }

    pub fn value(&self, address: u16) -> i64 {
        match self.item_at(address) {
            Some(it) => it.decode(&self.mem[it.address as usize..it.end() as usize]),
            None => 0,
        }
    }

    fn set_value(&mut self, address: u16, v: i64) {
        if let Some(it) = self.item_at(address) {
            let b = v.to_le_bytes();
            self.mem[address as usize..it.end() as usize].copy_from_slice(&b[..it.size as usize]);
        }
    }

    fn torque_on(&self) -> bool {
        self.mem[addr::TORQUE_ENABLE as usize] == 1
    }

    fn mode(&self) -> u8 {
        self.mem[addr::OPERATING_MODE as usize]
    }

    pub fn status_return_level(&self) -> u8 {
        self.mem[addr::STATUS_RETURN_LEVEL as usize]
    }

    /// Return Delay Time in seconds.
    pub fn return_delay_s(&self) -> f64 {
        self.mem[addr::RETURN_DELAY_TIME as usize] as f64 * 2e-6
    }

    pub fn hardware_error_status(&self) -> u8 {
        self.mem[addr::HARDWARE_ERROR_STATUS as usize]
    }

    /// The Error byte of a reply: the number plus the Alert flag while a hardware error is latched.
    pub fn error_byte(&self, number: Option<ErrorNumber>) -> ErrorByte {
        ErrorByte::new(number, self.hardware_error_status() != 0)
    }

    pub fn ping_reply(&self) -> PingReply {
        PingReply {
            model_number: self.model.model_number(),
            firmware_version: self.firmware_version,
        }
    }

    /// Fills RAM (and EEPROM when asked) with the model's defaults.
    fn load_defaults(&mut self, eeprom: bool) {
        for k in 0..self.items.len() {
            let it = self.items[k];
            if it.area() == Area::Eeprom && !eeprom {
                continue;
            }
            let b = it.default.to_le_bytes();
            self.mem[it.address as usize..it.end() as usize]
                .copy_from_slice(&b[..it.size as usize]);
        }
        self.mem[addr::FIRMWARE_VERSION as usize] = self.firmware_version;
    }

    /// An instruction packet for this device (unicast, broadcast or in a group) arrived: feeds
    /// the Bus Watchdog.
    pub fn heard(&mut self) {
        self.last_instruction_s = self.time_s;
    }

    /// Latches hardware error bits (fault injection or a plant condition). Bits enabled in
    /// Shutdown (63) turn the torque off; only Reboot clears them.
    pub fn raise_hardware_error(&mut self, bits: u8) {
        self.mem[addr::HARDWARE_ERROR_STATUS as usize] |= bits;
        if bits & self.mem[addr::SHUTDOWN as usize] != 0 {
            self.mem[addr::TORQUE_ENABLE as usize] = 0;
            self.apply_output();
            // The output went off now: so do the present values (current, PWM), not at the
            // next unrelated write.
            self.refresh_present();
        }
    }

    // ----- time -----

    /// Advances device and plant by `dt_s`, splitting at a Bus Watchdog expiry so the motor
    /// stops at the right instant.
    pub fn advance(&mut self, dt_s: f64) {
        let mut left = dt_s.max(0.0);
        // Position-mode loop and present values are updated at 1 kHz, like the device's own
        // control period.
        const CONTROL_PERIOD: f64 = 1e-3;
        while left > 0.0 {
            let mut step = left.min(CONTROL_PERIOD);
            if let Some(expiry) = self.watchdog_expiry() {
                let until = expiry - self.time_s;
                if until <= 0.0 {
                    self.expire_watchdog();
                } else if until < step {
                    step = until;
                }
            }
            self.control_step(step);
            self.actuator.advance(step);
            self.time_s += step;
            left -= step;
        }
        if let Some(expiry) = self.watchdog_expiry() {
            if expiry <= self.time_s {
                self.expire_watchdog();
            }
        }
        self.refresh_present();
    }

    fn watchdog_expiry(&self) -> Option<f64> {
        let wd = self.mem[addr::BUS_WATCHDOG as usize] as i8;
        if wd <= 0 || self.watchdog_expired || !self.torque_on() {
            return None;
        }
        Some(self.last_instruction_s + wd as f64 * BUS_WATCHDOG_S_PER_LSB)
    }

    fn expire_watchdog(&mut self) {
        self.watchdog_expired = true;
        self.mem[addr::BUS_WATCHDOG as usize] = 0xFF; // reads -1
        self.set_value(addr::PROFILE_ACCELERATION, 0);
        self.set_value(addr::PROFILE_VELOCITY, 0);
        self.apply_output();
    }

    pub fn watchdog_expired(&self) -> bool {
        self.watchdog_expired
    }

    /// Whether the motor produces torque now.
    pub fn output_enabled(&self) -> bool {
        self.torque_on() && !self.watchdog_expired
    }

    fn apply_output(&mut self) {
        let on = self.output_enabled();
        self.actuator.set_output_enabled(on);
        if !on {
            self.actuator.set_current_command(0.0);
            self.velocity_integral = 0.0;
        }
    }

    /// The device's own control law for the current mode, run every control period.
    fn control_step(&mut self, dt: f64) {
        if !self.output_enabled() {
            return;
        }
        let limit_a = self.value(addr::CURRENT_LIMIT) as f64 * CURRENT_A_PER_LSB;
        let amps = match self.mode() {
            operating_mode::CURRENT => self.value(addr::GOAL_CURRENT) as f64 * CURRENT_A_PER_LSB,
            operating_mode::VELOCITY => {
                let goal = self.value(addr::GOAL_VELOCITY) as f64 * VELOCITY_RAD_S_PER_LSB;
                self.velocity_loop(goal, dt, limit_a)
            }
            operating_mode::POSITION
            | operating_mode::EXTENDED_POSITION
            | operating_mode::CURRENT_BASED_POSITION => {
                let goal_rad = self.value(addr::GOAL_POSITION) as f64 * RAD_PER_TICK;
                let present_rad = self.present_position_ticks() as f64 * RAD_PER_TICK;
                let kp = self.value(addr::POSITION_P_GAIN) as f64 / 128.0;
                let mut vmax = self.value(addr::PROFILE_VELOCITY) as f64 * VELOCITY_RAD_S_PER_LSB;
                if vmax <= 0.0 {
                    vmax = self.value(addr::VELOCITY_LIMIT) as f64 * VELOCITY_RAD_S_PER_LSB;
                }
                let v_ref = (kp * (goal_rad - present_rad)).clamp(-vmax, vmax);
                let lim = if self.mode() == operating_mode::CURRENT_BASED_POSITION {
                    (self.value(addr::GOAL_CURRENT).abs() as f64 * CURRENT_A_PER_LSB).min(limit_a)
                } else {
                    limit_a
                };
                self.velocity_loop(v_ref, dt, lim)
            }
            // PWM: Goal PWM as a fraction of full scale drives the stall current.
            operating_mode::PWM => {
                let pwm = self.value(addr::GOAL_PWM) as f64 / 885.0;
                pwm * self.model.spec().stall_current_a
            }
            _ => 0.0,
        };
        self.actuator.set_current_command(amps.clamp(-limit_a, limit_a));
    }

    /// Velocity PI to current, with the Velocity P/I gains (KvP = val/128, KvI = val/65536 per
    /// control period) in amperes per rad/s.
    fn velocity_loop(&mut self, v_ref: f64, dt: f64, limit_a: f64) -> f64 {
        let kvp = self.value(addr::VELOCITY_P_GAIN) as f64 / 128.0;
        let kvi = self.value(addr::VELOCITY_I_GAIN) as f64 / 65536.0 / 1e-3;
        let err = v_ref - self.actuator.true_velocity_rad_s();
        self.velocity_integral = (self.velocity_integral + err * dt)
            .clamp(-limit_a / kvi.max(1e-9), limit_a / kvi.max(1e-9));
        kvp * err + kvi * self.velocity_integral
    }

    fn present_position_ticks(&mut self) -> i64 {
        self.actuator.position_ticks() as i64
            + self.turn_offset_ticks
            + self.value(addr::HOMING_OFFSET)
    }

    /// Copies the plant's present values into the table.
    fn refresh_present(&mut self) {
        let pos = self.present_position_ticks();
        let vel = self.actuator.velocity_lsb() as i64;
        let cur = (self.actuator.present_current_a() / CURRENT_A_PER_LSB).round() as i64;
        self.set_value(addr::PRESENT_POSITION, pos.clamp(i32::MIN as i64, i32::MAX as i64));
        self.set_value(addr::PRESENT_VELOCITY, vel);
        self.set_value(addr::PRESENT_CURRENT, cur.clamp(i16::MIN as i64, i16::MAX as i64));
        let pwm = (cur as f64 / (self.model.spec().stall_current_a / CURRENT_A_PER_LSB) * 885.0)
            .round() as i64;
        self.set_value(addr::PRESENT_PWM, pwm.clamp(-885, 885));
        self.set_value(addr::REALTIME_TICK, ((self.time_s * 1000.0) as i64) % 32768);
        let moving = vel.abs() > self.value(addr::MOVING_THRESHOLD);
        self.mem[addr::MOVING as usize] = moving as u8;
        self.set_value(addr::PRESENT_INPUT_VOLTAGE, 120);
        self.set_value(addr::PRESENT_TEMPERATURE, 35);
        self.set_value(addr::VELOCITY_TRAJECTORY, 0);
        self.set_value(
            addr::POSITION_TRAJECTORY,
            if self.mode() == operating_mode::CURRENT {
                0
            } else {
                self.value(addr::GOAL_POSITION)
            },
        );
    }

    // ----- reads and writes -----

    /// Reads `length` bytes at `address`. Reserved bytes inside the table read 0 as on the
    /// device; a range that starts in no item or leaves the table is refused.
    pub fn read(&self, address: u16, length: u16) -> Result<&[u8], ErrorNumber> {
        let end = address as usize + length as usize;
        if length == 0 || end > TABLE_LEN {
            return Err(ErrorNumber::DataLengthError);
        }
        if self.item_covering(address).is_none() {
            return Err(ErrorNumber::AccessError);
        }
        Ok(&self.mem[address as usize..end])
    }

    /// Writes `data` at `address`, all or nothing: every byte must belong to a writable item,
    /// items must be written whole, values must be in range.
    pub fn write(&mut self, address: u16, data: &[u8]) -> Result<(), ErrorNumber> {
        let end = address as usize + data.len();
        if data.is_empty() || end > TABLE_LEN {
            return Err(ErrorNumber::DataLengthError);
        }
        // Collect the items covered, checking coverage and access first.
        let mut at = address;
        let mut items: [Option<Item>; 64] = [None; 64];
        let mut n = 0;
        while (at as usize) < end {
            let Some(it) = self.item_covering(at) else {
                return Err(ErrorNumber::AccessError);
            };
            if it.address != at {
                return Err(ErrorNumber::AccessError);
            }
            if it.end() as usize > end {
                return Err(ErrorNumber::DataLengthError);
            }
            if it.access == Access::R {
                return Err(ErrorNumber::AccessError);
            }
            if it.area() == Area::Eeprom && self.torque_on() {
                return Err(ErrorNumber::AccessError);
            }
            if n == items.len() {
                return Err(ErrorNumber::DataLengthError);
            }
            items[n] = Some(it);
            n += 1;
            at = it.end();
        }
        // Then values, against the limits in force after this write (a write of Current Limit
        // and Goal Current together checks the goal against the new limit).
        let mut staged = self.mem;
        staged[address as usize..end].copy_from_slice(data);
        let value_in = |mem: &[u8; TABLE_LEN], a: u16| -> i64 {
            let it = self.item_at(a).expect("limit items exist");
            it.decode(&mem[a as usize..it.end() as usize])
        };
        for it in items[..n].iter().flatten() {
            let v = it.decode(&staged[it.address as usize..it.end() as usize]);
            let is_goal = matches!(
                it.address,
                addr::GOAL_PWM | addr::GOAL_CURRENT | addr::GOAL_VELOCITY | addr::GOAL_POSITION
            );
            if is_goal && self.watchdog_expired {
                return Err(ErrorNumber::DataRangeError);
            }
            match it.range {
                Range::Any => {}
                Range::Span(lo, hi) => {
                    if v < lo || v > hi {
                        return Err(ErrorNumber::DataRangeError);
                    }
                }
                Range::OneOf(vals) => {
                    if !vals.contains(&v) {
                        return Err(ErrorNumber::DataRangeError);
                    }
                }
                Range::SymmetricBy(limit) => {
                    let l = value_in(&staged, limit);
                    if v.abs() > l {
                        return Err(ErrorNumber::DataLimitError);
                    }
                }
                Range::Between(lo, hi) => {
                    // The position limits apply in Position mode only.
                    if self.mode() == operating_mode::POSITION
                        && (v < value_in(&staged, lo) || v > value_in(&staged, hi))
                    {
                        return Err(ErrorNumber::DataLimitError);
                    }
                }
                Range::Watchdog => {
                    // Only 0 clears an expiry (e-Manual). A non-zero value while expired would
                    // make the register show an armed watchdog on a device that still refuses
                    // its goals; the e-Manual does not say what the firmware does, so the sim
                    // refuses it and the register keeps reading -1 until 0 is written.
                    if !(0..=127).contains(&v) || (self.watchdog_expired && v != 0) {
                        return Err(ErrorNumber::DataRangeError);
                    }
                }
            }
            if it.address == addr::TORQUE_ENABLE
                && v == 1
                && self.hardware_error_status() & self.mem[addr::SHUTDOWN as usize] != 0
            {
                // A shutdown error keeps the torque off until Reboot.
                return Err(ErrorNumber::ResultFail);
            }
        }
        // Commit, then side effects in address order.
        let old_mode = self.mode();
        let old_torque = self.torque_on();
        self.mem = staged;
        for it in items[..n].iter().flatten() {
            match it.address {
                addr::OPERATING_MODE => {
                    // Every mode write resets Goal PWM and Goal Current to their limits and
                    // the profiles to 0 (the e-Manual's warning: write Goal Current 0 before
                    // torque-on in current mode).
                    self.set_value(addr::GOAL_PWM, self.value(addr::PWM_LIMIT));
                    self.set_value(addr::GOAL_CURRENT, self.value(addr::CURRENT_LIMIT));
                    self.set_value(addr::PROFILE_ACCELERATION, 0);
                    self.set_value(addr::PROFILE_VELOCITY, 0);
                    if self.mode() == operating_mode::POSITION && self.mode() != old_mode {
                        self.one_turn_position();
                    }
                }
                // At torque-on the watchdog counts from now, not from an old instruction.
                addr::TORQUE_ENABLE if self.torque_on() && !old_torque => {
                    self.last_instruction_s = self.time_s;
                    if self.mode() == operating_mode::POSITION {
                        self.one_turn_position();
                    }
                }
                addr::BUS_WATCHDOG => {
                    if self.mem[addr::BUS_WATCHDOG as usize] == 0 {
                        self.watchdog_expired = false;
                    }
                    self.last_instruction_s = self.time_s;
                }
                _ => {}
            }
        }
        self.apply_output();
        self.refresh_present();
        Ok(())
    }

    /// Present Position is reset to its one-turn value (0..4095) when entering Position mode,
    /// at torque-on in Position mode, and at reboot.
    fn one_turn_position(&mut self) {
        let raw = self.actuator.position_ticks() as i64 + self.value(addr::HOMING_OFFSET);
        let wrapped = raw.rem_euclid(4096);
        self.turn_offset_ticks = wrapped - raw;
        self.refresh_present();
    }

    // ----- other instructions -----

    pub fn reg_write(&mut self, address: u16, data: &[u8]) -> Result<(), ErrorNumber> {
        // Checked at Action time against the state then; only the addresses are checked now.
        if address as usize + data.len() > TABLE_LEN {
            return Err(ErrorNumber::DataLengthError);
        }
        self.registered = Some((address, data.to_vec()));
        self.mem[addr::REGISTERED_INSTRUCTION as usize] = 1;
        Ok(())
    }

    pub fn action(&mut self) -> Result<(), ErrorNumber> {
        let Some((address, data)) = self.registered.take() else {
            return Err(ErrorNumber::InstructionError);
        };
        self.mem[addr::REGISTERED_INSTRUCTION as usize] = 0;
        self.write(address, &data)
    }

    pub fn factory_reset(&mut self, mode: FactoryReset) -> Result<(), ErrorNumber> {
        if self.torque_on() {
            return Err(ErrorNumber::AccessError);
        }
        let id = self.id();
        let baud = self.mem[addr::BAUD_RATE as usize];
        self.load_defaults(true);
        match mode {
            FactoryReset::All => {}
            FactoryReset::ExceptId => self.mem[addr::ID as usize] = id,
            FactoryReset::ExceptIdAndBaud => {
                self.mem[addr::ID as usize] = id;
                self.mem[addr::BAUD_RATE as usize] = baud;
            }
        }
        // The reset put Bus Watchdog 0 and Registered Instruction 0 in the table: the states
        // they stand for go with them, and the present values are the plant's, not defaults.
        self.watchdog_expired = false;
        self.registered = None;
        self.apply_output();
        self.refresh_present();
        Ok(())
    }

    /// Restarts: RAM to defaults, latched errors cleared, torque off, one-turn position.
    pub fn reboot(&mut self) {
        self.load_defaults(false);
        self.mem[addr::HARDWARE_ERROR_STATUS as usize] = 0;
        self.watchdog_expired = false;
        self.registered = None;
        self.apply_output();
        self.one_turn_position();
    }

    pub fn clear(&mut self, what: Clear) -> Result<(), ErrorNumber> {
        match what {
            Clear::MultiTurn => {
                if self.mem[addr::MOVING as usize] != 0 {
                    return Err(ErrorNumber::ResultFail);
                }
                self.one_turn_position();
                Ok(())
            }
        }
    }

    pub fn backup(&mut self, op: Backup) -> Result<(), ErrorNumber> {
        if self.torque_on() {
            return Err(ErrorNumber::AccessError);
        }
        match op {
            Backup::Store => {
                let mut b = [0u8; 64];
                b.copy_from_slice(&self.mem[..64]);
                self.eeprom_backup = Some(b);
                self.mem[addr::BACKUP_READY as usize] = 1;
                Ok(())
            }
            Backup::Restore => {
                let Some(b) = self.eeprom_backup else {
                    return Err(ErrorNumber::ResultFail);
                };
                self.mem[..64].copy_from_slice(&b);
                Ok(())
            }
        }
    }

    /// Names of the latched hardware error bits.
    pub fn hardware_error_names(&self) -> Vec<&'static str> {
        let s = self.hardware_error_status();
        hardware_error::NAMES.iter().filter(|(_, b)| s & b != 0).map(|(n, _)| *n).collect()
    }
}
