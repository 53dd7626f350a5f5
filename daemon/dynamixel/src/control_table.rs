//! Control tables of the X430 family (XM430-W350/W210, XH430-W350/W210), chosen from the Model
//! Number read at ping. The four share one address map; limits and physical figures differ.
//!
//! Source: ROBOTIS e-Manual (see shared/reference/dynamixel/xm430.md).

/// Addresses, with the e-Manual's names.
pub mod addr {
    pub const MODEL_NUMBER: u16 = 0;
    pub const MODEL_INFORMATION: u16 = 2;
    pub const FIRMWARE_VERSION: u16 = 6;
    pub const ID: u16 = 7;
    pub const BAUD_RATE: u16 = 8;
    pub const RETURN_DELAY_TIME: u16 = 9;
    pub const DRIVE_MODE: u16 = 10;
    pub const OPERATING_MODE: u16 = 11;
    pub const SECONDARY_ID: u16 = 12;
    pub const PROTOCOL_TYPE: u16 = 13;
    pub const HOMING_OFFSET: u16 = 20;
    pub const MOVING_THRESHOLD: u16 = 24;
    pub const TEMPERATURE_LIMIT: u16 = 31;
    pub const MAX_VOLTAGE_LIMIT: u16 = 32;
    pub const MIN_VOLTAGE_LIMIT: u16 = 34;
    pub const PWM_LIMIT: u16 = 36;
    pub const CURRENT_LIMIT: u16 = 38;
    pub const VELOCITY_LIMIT: u16 = 44;
    pub const MAX_POSITION_LIMIT: u16 = 48;
    pub const MIN_POSITION_LIMIT: u16 = 52;
    pub const STARTUP_CONFIGURATION: u16 = 60;
    pub const SHUTDOWN: u16 = 63;
    pub const TORQUE_ENABLE: u16 = 64;
    pub const LED: u16 = 65;
    pub const STATUS_RETURN_LEVEL: u16 = 68;
    pub const REGISTERED_INSTRUCTION: u16 = 69;
    pub const HARDWARE_ERROR_STATUS: u16 = 70;
    pub const VELOCITY_I_GAIN: u16 = 76;
    pub const VELOCITY_P_GAIN: u16 = 78;
    pub const POSITION_D_GAIN: u16 = 80;
    pub const POSITION_I_GAIN: u16 = 82;
    pub const POSITION_P_GAIN: u16 = 84;
    pub const FEEDFORWARD_2ND_GAIN: u16 = 88;
    pub const FEEDFORWARD_1ST_GAIN: u16 = 90;
    pub const BUS_WATCHDOG: u16 = 98;
    pub const GOAL_PWM: u16 = 100;
    pub const GOAL_CURRENT: u16 = 102;
    pub const GOAL_VELOCITY: u16 = 104;
    pub const PROFILE_ACCELERATION: u16 = 108;
    pub const PROFILE_VELOCITY: u16 = 112;
    pub const GOAL_POSITION: u16 = 116;
    pub const REALTIME_TICK: u16 = 120;
    pub const MOVING: u16 = 122;
    pub const MOVING_STATUS: u16 = 123;
    pub const PRESENT_PWM: u16 = 124;
    pub const PRESENT_CURRENT: u16 = 126;
    pub const PRESENT_VELOCITY: u16 = 128;
    pub const PRESENT_POSITION: u16 = 132;
    pub const VELOCITY_TRAJECTORY: u16 = 136;
    pub const POSITION_TRAJECTORY: u16 = 140;
    pub const PRESENT_INPUT_VOLTAGE: u16 = 144;
    pub const PRESENT_TEMPERATURE: u16 = 146;
    pub const BACKUP_READY: u16 = 147;
    pub const INDIRECT_ADDRESS_1: u16 = 168;
    pub const INDIRECT_DATA_1: u16 = 224;
    pub const INDIRECT_ADDRESS_29: u16 = 578;
    pub const INDIRECT_DATA_29: u16 = 634;
    /// One past the last address.
    pub const END: u16 = 662;
}

/// Present Current (i16) + Present Velocity (i32) + Present Position (i32): the block a
/// current-mode loop reads every cycle.
pub const PRESENT_BLOCK: (u16, u16) = (addr::PRESENT_CURRENT, 10);

/// Torque Enable (64) through Present Position (132..136): one read shows what the safe state and
/// the idle watch check (Torque Enable, Hardware Error Status, Bus Watchdog, Goal Current, Goal
/// Position) together with the present block. Reserved bytes inside it read as 0.
pub const WATCH_BLOCK: (u16, u16) = (addr::TORQUE_ENABLE, 72);

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Access {
    R,
    RW,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Area {
    /// Non-volatile; writable only while Torque Enable is 0.
    Eeprom,
    Ram,
}

/// Where an item's default and range come from.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Range {
    /// Read-only or unchecked.
    Any,
    Span(i64, i64),
    /// Operating Mode: only these values.
    OneOf(&'static [i64]),
    /// -limit..=limit where limit is the current value of the item at that address (Goal
    /// Current against Current Limit, ...).
    SymmetricBy(u16),
    /// min-item..=max-item (Goal Position in Position mode).
    Between(u16, u16),
    /// Bus Watchdog: 0..=127 (it reads -1 after expiry, which cannot be written).
    Watchdog,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Item {
    pub name: &'static str,
    pub address: u16,
    pub size: u8,
    pub access: Access,
    pub signed: bool,
    pub default: i64,
    pub range: Range,
}

impl Item {
    pub fn area(&self) -> Area {
        if self.address < 64 {
            Area::Eeprom
        } else {
            Area::Ram
        }
    }
    pub fn end(&self) -> u16 {
        self.address + self.size as u16
    }
    /// Decodes the item's value from little-endian bytes (sign-extended when signed).
    pub fn decode(&self, bytes: &[u8]) -> i64 {
        decode_le(bytes, self.signed)
    }
}

/// Little-endian integer of 1, 2 or 4 bytes, sign-extended when `signed`.
pub fn decode_le(bytes: &[u8], signed: bool) -> i64 {
    match (bytes.len(), signed) {
        (1, false) => bytes[0] as i64,
        (1, true) => bytes[0] as i8 as i64,
        (2, false) => u16::from_le_bytes([bytes[0], bytes[1]]) as i64,
        (2, true) => i16::from_le_bytes([bytes[0], bytes[1]]) as i64,
        (4, false) => u32::from_le_bytes([bytes[0], bytes[1], bytes[2], bytes[3]]) as i64,
        (4, true) => i32::from_le_bytes([bytes[0], bytes[1], bytes[2], bytes[3]]) as i64,
        _ => 0,
    }
}

/// The models this crate knows.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Model {
    Xm430W350,
    Xm430W210,
    Xh430W350,
    Xh430W210,
}

/// What differs between the models.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ModelSpec {
    pub model: Model,
    pub name: &'static str,
    pub model_number: u16,
    /// Current Limit (38): default and maximum, raw (2.69 mA).
    pub current_limit_max: i64,
    /// Velocity Limit (44) default, raw (0.229 rpm).
    pub velocity_limit_default: i64,
    pub position_p_gain_default: i64,
    /// Datasheet stall torque and current at 12 V.
    pub stall_torque_nm: f64,
    pub stall_current_a: f64,
    /// Datasheet no-load speed at 12 V.
    pub no_load_speed_rpm: f64,
    pub gear_ratio: f64,
}

impl ModelSpec {
    /// Output torque per ampere from the stall figures (a first approximation: the real
    /// torque-current curve is non-linear).
    pub fn torque_constant_nm_per_a(&self) -> f64 {
        self.stall_torque_nm / self.stall_current_a
    }
    /// Goal Current register units per output N*m (210 for the XM430-W350).
    pub fn current_raw_per_nm(&self) -> f64 {
        1.0 / (self.torque_constant_nm_per_a() * crate::units::CURRENT_A_PER_LSB)
    }
}

pub const MODELS: [ModelSpec; 4] = [
    ModelSpec {
        model: Model::Xm430W350,
        name: "XM430-W350",
        model_number: 1020,
        current_limit_max: 1193,
        velocity_limit_default: 200,
        position_p_gain_default: 800,
        stall_torque_nm: 4.1,
        stall_current_a: 2.3,
        no_load_speed_rpm: 46.0,
        gear_ratio: 353.5,
    },
    ModelSpec {
        model: Model::Xm430W210,
        name: "XM430-W210",
        model_number: 1030,
        current_limit_max: 1193,
        velocity_limit_default: 330,
        position_p_gain_default: 800,
        stall_torque_nm: 3.0,
        stall_current_a: 2.3,
        no_load_speed_rpm: 77.0,
        gear_ratio: 212.6,
    },
    ModelSpec {
        model: Model::Xh430W350,
        name: "XH430-W350",
        model_number: 1000,
        current_limit_max: 648,
        velocity_limit_default: 130,
        position_p_gain_default: 900,
        stall_torque_nm: 3.4,
        stall_current_a: 1.3,
        no_load_speed_rpm: 30.0,
        gear_ratio: 353.5,
    },
    ModelSpec {
        model: Model::Xh430W210,
        name: "XH430-W210",
        model_number: 1010,
        current_limit_max: 648,
        velocity_limit_default: 210,
        position_p_gain_default: 900,
        stall_torque_nm: 2.5,
        stall_current_a: 1.3,
        no_load_speed_rpm: 50.0,
        gear_ratio: 212.6,
    },
];

impl Model {
    pub fn from_model_number(n: u16) -> Option<Model> {
        MODELS.iter().find(|s| s.model_number == n).map(|s| s.model)
    }
    /// Parses "XM430-W350" (case-insensitive, '-' or '_' optional).
    pub fn from_name(name: &str) -> Option<Model> {
        let norm = |s: &str| {
            s.chars().filter(|c| c.is_ascii_alphanumeric()).collect::<String>().to_ascii_uppercase()
        };
        let n = norm(name);
        MODELS.iter().find(|s| norm(s.name) == n).map(|s| s.model)
    }
    pub fn spec(self) -> &'static ModelSpec {
        MODELS.iter().find(|s| s.model == self).expect("every model has a spec")
    }
    pub fn name(self) -> &'static str {
        self.spec().name
    }
    pub fn model_number(self) -> u16 {
        self.spec().model_number
    }
    /// The model's control table.
    pub fn table(self) -> ControlTable {
        ControlTable { spec: self.spec() }
    }
}

impl std::fmt::Display for Model {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

const OPERATING_MODES: &[i64] = &[0, 1, 3, 4, 5, 16];

macro_rules! item {
    ($name:literal, $addr:expr, $size:literal, $acc:ident, $signed:literal, $default:expr, $range:expr) => {
        Item {
            name: $name,
            address: $addr,
            size: $size,
            access: Access::$acc,
            signed: $signed,
            default: $default,
            range: $range,
        }
    };
}

/// The X430 items; model-dependent defaults and limits are patched in by [`ControlTable`].
const X430_ITEMS: &[Item] = {
    use addr::*;
    use Range::*;
    &[
        item!("Model Number", MODEL_NUMBER, 2, R, false, 0, Any),
        item!("Model Information", MODEL_INFORMATION, 4, R, false, 0, Any),
        item!("Firmware Version", FIRMWARE_VERSION, 1, R, false, 48, Any),
        item!("ID", ID, 1, RW, false, 1, Span(0, 252)),
        item!("Baud Rate", BAUD_RATE, 1, RW, false, 1, Span(0, 7)),
        item!("Return Delay Time", RETURN_DELAY_TIME, 1, RW, false, 250, Span(0, 254)),
        item!("Drive Mode", DRIVE_MODE, 1, RW, false, 0, Span(0, 13)),
        item!("Operating Mode", OPERATING_MODE, 1, RW, false, 3, OneOf(OPERATING_MODES)),
        item!("Secondary(Shadow) ID", SECONDARY_ID, 1, RW, false, 255, Span(0, 255)),
        item!("Protocol Type", PROTOCOL_TYPE, 1, RW, false, 2, Span(1, 2)),
        item!("Homing Offset", HOMING_OFFSET, 4, RW, true, 0, Span(-1_044_479, 1_044_479)),
        item!("Moving Threshold", MOVING_THRESHOLD, 4, RW, false, 10, Span(0, 1023)),
        item!("Temperature Limit", TEMPERATURE_LIMIT, 1, RW, false, 80, Span(0, 100)),
        item!("Max Voltage Limit", MAX_VOLTAGE_LIMIT, 2, RW, false, 160, Span(95, 160)),
        item!("Min Voltage Limit", MIN_VOLTAGE_LIMIT, 2, RW, false, 95, Span(95, 160)),
        item!("PWM Limit", PWM_LIMIT, 2, RW, false, 885, Span(0, 885)),
        item!("Current Limit", CURRENT_LIMIT, 2, RW, false, 0, Span(0, 0)),
        item!("Velocity Limit", VELOCITY_LIMIT, 4, RW, false, 0, Span(0, 1023)),
        item!("Max Position Limit", MAX_POSITION_LIMIT, 4, RW, false, 4095, Span(0, 4095)),
        item!("Min Position Limit", MIN_POSITION_LIMIT, 4, RW, false, 0, Span(0, 4095)),
        item!("Startup Configuration", STARTUP_CONFIGURATION, 1, RW, false, 0, Span(0, 3)),
        item!("Shutdown", SHUTDOWN, 1, RW, false, 52, Span(0, 255)),
        item!("Torque Enable", TORQUE_ENABLE, 1, RW, false, 0, Span(0, 1)),
        item!("LED", LED, 1, RW, false, 0, Span(0, 1)),
        item!("Status Return Level", STATUS_RETURN_LEVEL, 1, RW, false, 2, Span(0, 2)),
        item!("Registered Instruction", REGISTERED_INSTRUCTION, 1, R, false, 0, Any),
        item!("Hardware Error Status", HARDWARE_ERROR_STATUS, 1, R, false, 0, Any),
        item!("Velocity I Gain", VELOCITY_I_GAIN, 2, RW, false, 1920, Span(0, 16383)),
        item!("Velocity P Gain", VELOCITY_P_GAIN, 2, RW, false, 100, Span(0, 16383)),
        item!("Position D Gain", POSITION_D_GAIN, 2, RW, false, 0, Span(0, 16383)),
        item!("Position I Gain", POSITION_I_GAIN, 2, RW, false, 0, Span(0, 16383)),
        item!("Position P Gain", POSITION_P_GAIN, 2, RW, false, 0, Span(0, 16383)),
        item!("Feedforward 2nd Gain", FEEDFORWARD_2ND_GAIN, 2, RW, false, 0, Span(0, 16383)),
        item!("Feedforward 1st Gain", FEEDFORWARD_1ST_GAIN, 2, RW, false, 0, Span(0, 16383)),
        item!("Bus Watchdog", BUS_WATCHDOG, 1, RW, true, 0, Watchdog),
        item!("Goal PWM", GOAL_PWM, 2, RW, true, 885, SymmetricBy(PWM_LIMIT)),
        item!("Goal Current", GOAL_CURRENT, 2, RW, true, 0, SymmetricBy(CURRENT_LIMIT)),
        item!("Goal Velocity", GOAL_VELOCITY, 4, RW, true, 0, SymmetricBy(VELOCITY_LIMIT)),
        item!("Profile Acceleration", PROFILE_ACCELERATION, 4, RW, false, 0, Span(0, 32767)),
        item!("Profile Velocity", PROFILE_VELOCITY, 4, RW, false, 0, Span(0, 32767)),
        item!(
            "Goal Position",
            GOAL_POSITION,
            4,
            RW,
            true,
            0,
            Between(MIN_POSITION_LIMIT, MAX_POSITION_LIMIT)
        ),
        item!("Realtime Tick", REALTIME_TICK, 2, R, false, 0, Any),
        item!("Moving", MOVING, 1, R, false, 0, Any),
        item!("Moving Status", MOVING_STATUS, 1, R, false, 0, Any),
        item!("Present PWM", PRESENT_PWM, 2, R, true, 0, Any),
        item!("Present Current", PRESENT_CURRENT, 2, R, true, 0, Any),
        item!("Present Velocity", PRESENT_VELOCITY, 4, R, true, 0, Any),
        item!("Present Position", PRESENT_POSITION, 4, R, true, 0, Any),
        item!("Velocity Trajectory", VELOCITY_TRAJECTORY, 4, R, true, 0, Any),
        item!("Position Trajectory", POSITION_TRAJECTORY, 4, R, true, 0, Any),
        item!("Present Input Voltage", PRESENT_INPUT_VOLTAGE, 2, R, false, 120, Any),
        item!("Present Temperature", PRESENT_TEMPERATURE, 1, R, false, 30, Any),
        item!("Backup Ready", BACKUP_READY, 1, R, false, 0, Any),
    ]
};

/// A model's control table: the X430 items with that model's defaults and limits.
#[derive(Debug, Clone, Copy)]
pub struct ControlTable {
    pub spec: &'static ModelSpec,
}

impl ControlTable {
    /// Every item, with this model's defaults and limits.
    pub fn items(&self) -> impl Iterator<Item = Item> + '_ {
        X430_ITEMS.iter().map(move |it| self.patch(*it)).chain(indirect_items())
    }

    fn patch(&self, mut it: Item) -> Item {
        match it.address {
            addr::MODEL_NUMBER => it.default = self.spec.model_number as i64,
            addr::CURRENT_LIMIT => {
                it.default = self.spec.current_limit_max;
                it.range = Range::Span(0, self.spec.current_limit_max);
            }
            addr::GOAL_CURRENT => it.default = self.spec.current_limit_max,
            addr::VELOCITY_LIMIT => it.default = self.spec.velocity_limit_default,
            addr::POSITION_P_GAIN => it.default = self.spec.position_p_gain_default,
            _ => {}
        }
        it
    }

    /// The item that starts at `address`.
    pub fn item_at(&self, address: u16) -> Option<Item> {
        self.items().find(|i| i.address == address)
    }

    /// The item that covers `address`.
    pub fn item_covering(&self, address: u16) -> Option<Item> {
        self.items().find(|i| i.address <= address && address < i.end())
    }

    pub fn item(&self, name: &str) -> Option<Item> {
        self.items().find(|i| i.name.eq_ignore_ascii_case(name))
    }
}

/// Indirect Address 1..56 (2 bytes each) and Indirect Data 1..56 (1 byte each).
fn indirect_items() -> impl Iterator<Item = Item> {
    let block = |addr_base: u16, data_base: u16| {
        (0..28u16).flat_map(move |k| {
            [
                Item {
                    name: "Indirect Address",
                    address: addr_base + 2 * k,
                    size: 2,
                    access: Access::RW,
                    signed: false,
                    default: (data_base + k) as i64,
                    range: Range::Span(64, 661),
                },
                Item {
                    name: "Indirect Data",
                    address: data_base + k,
                    size: 1,
                    access: Access::RW,
                    signed: false,
                    default: 0,
                    range: Range::Any,
                },
            ]
        })
    };
    block(addr::INDIRECT_ADDRESS_1, addr::INDIRECT_DATA_1)
        .chain(block(addr::INDIRECT_ADDRESS_29, addr::INDIRECT_DATA_29))
}

/// Baud Rate (8) codes of the X430 family.
pub fn baud_from_code(code: u8) -> Option<u32> {
    Some(match code {
        0 => 9_600,
        1 => 57_600,
        2 => 115_200,
        3 => 1_000_000,
        4 => 2_000_000,
        5 => 3_000_000,
        6 => 4_000_000,
        7 => 4_500_000,
        _ => return None,
    })
}

pub fn code_from_baud(baud: u32) -> Option<u8> {
    (0..=7).find(|&c| baud_from_code(c) == Some(baud))
}

/// Hardware Error Status (70) / Shutdown (63) bits.
pub mod hardware_error {
    pub const INPUT_VOLTAGE: u8 = 0x01;
    pub const OVERHEATING: u8 = 0x04;
    pub const MOTOR_ENCODER: u8 = 0x08;
    pub const ELECTRICAL_SHOCK: u8 = 0x10;
    pub const OVERLOAD: u8 = 0x20;

    pub const NAMES: [(&str, u8); 5] = [
        ("input_voltage", INPUT_VOLTAGE),
        ("overheating", OVERHEATING),
        ("motor_encoder", MOTOR_ENCODER),
        ("electrical_shock", ELECTRICAL_SHOCK),
        ("overload", OVERLOAD),
    ];

    pub fn from_name(name: &str) -> Option<u8> {
        NAMES.iter().find(|(n, _)| n.eq_ignore_ascii_case(name)).map(|(_, b)| *b)
    }
}

/// Operating Mode (11) values.
pub mod operating_mode {
    pub const CURRENT: u8 = 0;
    pub const VELOCITY: u8 = 1;
    pub const POSITION: u8 = 3;
    pub const EXTENDED_POSITION: u8 = 4;
    pub const CURRENT_BASED_POSITION: u8 = 5;
    pub const PWM: u8 = 16;
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn models_by_number_and_name() {
        assert_eq!(Model::from_model_number(1020), Some(Model::Xm430W350));
        assert_eq!(Model::from_model_number(1010), Some(Model::Xh430W210));
        assert_eq!(Model::from_model_number(1), None);
        assert_eq!(Model::from_name("xm430_w350"), Some(Model::Xm430W350));
        assert_eq!(Model::from_name("XH430-W350"), Some(Model::Xh430W350));
    }

    #[test]
    fn xm430_w350_is_210_raw_per_nm() {
        let r = Model::Xm430W350.spec().current_raw_per_nm();
        // The paper rounds 1 / (1.78 N*m/A * 2.69 mA) = 208.8 to 210.
        assert!((r - 210.0).abs() < 2.0, "{r}");
    }

    #[test]
    fn items_do_not_overlap_and_limits_follow_the_model() {
        let t = Model::Xh430W350.table();
        let mut items: Vec<_> = t.items().collect();
        items.sort_by_key(|i| i.address);
        for w in items.windows(2) {
            assert!(w[0].end() <= w[1].address, "{} overlaps {}", w[0].name, w[1].name);
        }
        assert_eq!(t.item_at(addr::CURRENT_LIMIT).unwrap().range, Range::Span(0, 648));
        assert_eq!(Model::Xm430W350.table().item_at(addr::CURRENT_LIMIT).unwrap().default, 1193);
        assert_eq!(t.item_covering(addr::PRESENT_POSITION + 3).unwrap().name, "Present Position");
        assert!(t.item_covering(14).is_none());
    }

    #[test]
    fn signed_decoding() {
        assert_eq!(decode_le(&[0xFF, 0xFF], true), -1);
        assert_eq!(decode_le(&[0xFF, 0xFF], false), 65535);
        assert_eq!(decode_le(&[0xFE, 0xFF, 0xFF, 0xFF], true), -2);
    }
}
