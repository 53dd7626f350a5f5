//! Physical parameters of the simulated output joint ([`JointParams`]), their TOML form and
//! their validation.
//!
//! All quantities are SI and referred to the **output shaft** (after the 353.5:1 gearbox); the
//! unit is part of every field name. The defaults are the XM430-W350 at 12 V, taken from the
//! ROBOTIS e-Manual data (`shared/reference/dynamixel/xm430.md` section 4) where the datasheet
//! has a number, and marked as estimates where it has none (friction, inertia, current loop).
//! `config/plant/xm430-w350.toml` holds the same values with their sources.
//!
//! The set is deliberately small so it can be fitted to hardware logs: the parameters a fit
//! should free are the friction terms, the inertia, the torque constant and the current-loop
//! lag/dead band; the rail (`rail_*`) and `backlash_rad` are datasheet values.
//!
//! TOML: a flat table whose keys are the field names. A key that is absent takes its default
//! (so a fitted file may list only what was fitted); an unknown key, a non-numeric value or a
//! value out of its range is an error naming the file, the key and the allowed range. Nothing
//! is clamped silently.

use std::fmt;
use std::path::Path;

use serde::{Deserialize, Serialize};

/// Output angular speed of 1 rev/min, in rad/s.
const RPM: f64 = std::f64::consts::TAU / 60.0;

/// Parameters of the joint model. See the module docs and `config/plant/xm430-w350.toml`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct JointParams {
    /// Output torque per ampere of motor current, N*m/A (includes gearbox losses).
    /// Default 4.1 N*m / 2.3 A = 1.783 (stall at 12 V, datasheet).
    pub torque_constant_n_m_per_a: f64,
    /// Motor rotor + gear train inertia reflected to the output, kg*m^2 (estimate).
    pub reflected_inertia_kg_m2: f64,
    /// Inertia of what the output carries (NED3 Pro wrist/tool flange), kg*m^2 (estimate).
    /// Only the sum with `reflected_inertia_kg_m2` is identifiable; a fit should free one of them.
    pub link_inertia_kg_m2: f64,
    /// Coulomb (kinetic) friction torque at the output, N*m.
    pub coulomb_friction_n_m: f64,
    /// Static (breakaway) friction torque, N*m; >= `coulomb_friction_n_m`. The joint sticks
    /// while |applied torque| <= this.
    pub static_friction_n_m: f64,
    /// Stribeck velocity: friction falls from static to Coulomb as exp(-(|w|/v_s)^2), rad/s.
    pub stribeck_velocity_rad_s: f64,
    /// Viscous friction coefficient at the output, N*m*s/rad.
    pub viscous_friction_n_m_s_per_rad: f64,
    /// Time constant of the first-order lag of the device's current loop, s (0 = no lag).
    pub current_lag_s: f64,
    /// Dead band of the current loop, A: the actual current is sign(I)*max(|I| - dead band, 0).
    pub current_deadband_a: f64,
    /// Gravity load amplitude m*g*l, N*m (0 = no gravity load).
    pub gravity_torque_n_m: f64,
    /// Output angle at which the link's centre of mass hangs straight down (the configured
    /// vertical), rad. Gravity torque is -m*g*l*sin(q - this).
    pub gravity_down_angle_rad: f64,
    /// Total backlash (dead zone) between motor side and output, rad.
    pub backlash_rad: f64,
    /// Standard deviation of the Gaussian noise added to Present Position, ticks (4096/rev).
    pub position_noise_ticks: f64,
    /// Standard deviation of the Gaussian noise added to Present Velocity, LSB (0.229 rpm).
    pub velocity_noise_lsb: f64,
    /// Largest internal integration step, s (<= 1 ms, i.e. >= 1 kHz).
    pub integration_step_s: f64,
    /// Current available at standstill from the supply rail (stall current), A. With
    /// `rail_no_load_speed_rad_s` it bounds the current the loop can deliver at speed w to
    /// I_stall*(1 - w/w_nl) (back-EMF against the rail). Not the Current Limit: the device clamps that.
    pub rail_stall_current_a: f64,
    /// Speed at which back-EMF reaches the supply rail (datasheet no-load speed), rad/s.
    pub rail_no_load_speed_rad_s: f64,
    /// Frictional ageing: the breakaway (static) friction of a joint at rest rises from Coulomb
    /// towards `static_friction_n_m` as 1 - exp(-t_rest/this), s; a joint that has just stopped
    /// breaks away more easily than one left at rest (0 = at once, plain Karnopp stiction).
    pub static_friction_rise_s: f64,
    /// Run-to-run variation of friction: each run (seed) scales the static and Coulomb friction
    /// by one factor exp(s*z), z standard normal, s this value (0 = every run the same). Real
    /// gear trains differ between runs (temperature, lubricant, where the teeth mesh).
    pub friction_spread_rel: f64,
    /// Run-to-run variation of where the joint rests before a run: the seed draws an offset,
    /// uniform in +- this value, deg (see [`JointParams::drawn_start_offset_deg`]).
    pub start_spread_deg: f64,
}

impl Default for JointParams {
    fn default() -> Self {
        JointParams {
            torque_constant_n_m_per_a: 4.1 / 2.3,
            reflected_inertia_kg_m2: 2.0e-3,
            link_inertia_kg_m2: 2.0e-4,
            coulomb_friction_n_m: 0.008,
            static_friction_n_m: 0.020,
            stribeck_velocity_rad_s: 0.02,
            viscous_friction_n_m_s_per_rad: 0.018,
            current_lag_s: 1.0e-3,
            current_deadband_a: 2.69e-3,
            gravity_torque_n_m: 0.0,
            gravity_down_angle_rad: 0.0,
            backlash_rad: 0.25_f64.to_radians(),
            position_noise_ticks: 0.2,
            velocity_noise_lsb: 0.3,
            integration_step_s: 5.0e-4,
            rail_stall_current_a: 2.3,
            rail_no_load_speed_rad_s: 46.0 * RPM,
            static_friction_rise_s: 0.0,
            friction_spread_rel: 0.0,
            start_spread_deg: 0.0,
        }
    }
}

/// Mixed into the seed for the start-position draw (an arbitrary constant: "start" in ASCII).
const START_STREAM: u64 = 0x7374_6172_7400_0000;

/// Every key of the TOML form, in declaration order.
pub const KEYS: [&str; 20] = [
    "torque_constant_n_m_per_a",
    "reflected_inertia_kg_m2",
    "link_inertia_kg_m2",
    "coulomb_friction_n_m",
    "static_friction_n_m",
    "stribeck_velocity_rad_s",
    "viscous_friction_n_m_s_per_rad",
    "current_lag_s",
    "current_deadband_a",
    "gravity_torque_n_m",
    "gravity_down_angle_rad",
    "backlash_rad",
    "position_noise_ticks",
    "velocity_noise_lsb",
    "integration_step_s",
    "rail_stall_current_a",
    "rail_no_load_speed_rad_s",
    "static_friction_rise_s",
    "friction_spread_rel",
    "start_spread_deg",
];

/// One value outside its allowed closed range `[min, max]` (NaN and infinities are always out).
#[derive(Debug, Clone, PartialEq)]
pub struct RangeError {
    pub key: &'static str,
    pub value: f64,
    pub min: f64,
    pub max: f64,
    /// Where a bound comes from another parameter, its name (e.g. static >= Coulomb).
    pub note: Option<&'static str>,
}

impl fmt::Display for RangeError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(
            f,
            "`{}` = {} is out of range: allowed [{}, {}]",
            self.key, self.value, self.min, self.max
        )?;
        if let Some(n) = self.note {
            write!(f, " ({n})")?;
        }
        Ok(())
    }
}

impl std::error::Error for RangeError {}

/// Errors of loading parameters; every variant names its origin (file name or given label).
#[derive(Debug, thiserror::Error)]
pub enum ParamsError {
    #[error("{origin}: cannot read: {source}")]
    Io {
        origin: String,
        #[source]
        source: std::io::Error,
    },
    #[error("{origin}: not valid TOML: {message}")]
    Syntax { origin: String, message: String },
    #[error("{origin}: unknown key `{key}` (known keys: {})", KEYS.join(", "))]
    UnknownKey { origin: String, key: String },
    #[error("{origin}: key `{key}` must be a number, found {found}")]
    NotANumber { origin: String, key: String, found: &'static str },
    #[error("{origin}: {error}")]
    OutOfRange {
        origin: String,
        #[source]
        error: RangeError,
    },
}

impl ParamsError {
    /// The offending key, where there is one.
    pub fn key(&self) -> Option<&str> {
        match self {
            ParamsError::UnknownKey { key, .. } | ParamsError::NotANumber { key, .. } => Some(key),
            ParamsError::OutOfRange { error, .. } => Some(error.key),
            _ => None,
        }
    }
}

impl JointParams {
    /// Parses the TOML form; `origin` (usually the file name) is quoted in every error.
    /// The result is validated.
    pub fn from_toml_str(text: &str, origin: &str) -> Result<JointParams, ParamsError> {
        let table: toml::Table = toml::from_str(text).map_err(|e| ParamsError::Syntax {
            origin: origin.to_string(),
            message: e.to_string(),
        })?;
        for (key, value) in &table {
            if !KEYS.contains(&key.as_str()) {
                return Err(ParamsError::UnknownKey {
                    origin: origin.to_string(),
                    key: key.clone(),
                });
            }
            let found = match value {
                toml::Value::Float(_) | toml::Value::Integer(_) => continue,
                toml::Value::String(_) => "a string",
                toml::Value::Boolean(_) => "a boolean",
                toml::Value::Datetime(_) => "a datetime",
                toml::Value::Array(_) => "an array",
                toml::Value::Table(_) => "a table",
            };
            return Err(ParamsError::NotANumber {
                origin: origin.to_string(),
                key: key.clone(),
                found,
            });
        }
        // Keys and types are checked above, so this only fails on something unforeseen.
        let params: JointParams =
            toml::Value::Table(table).try_into().map_err(|e: toml::de::Error| {
                ParamsError::Syntax { origin: origin.to_string(), message: e.to_string() }
            })?;
        params
            .validate()
            .map_err(|error| ParamsError::OutOfRange { origin: origin.to_string(), error })?;
        Ok(params)
    }

    /// Reads and parses a TOML file (see [`JointParams::from_toml_str`]); errors name the path.
    pub fn load(path: impl AsRef<Path>) -> Result<JointParams, ParamsError> {
        let path = path.as_ref();
        let origin = path.display().to_string();
        let text = std::fs::read_to_string(path)
            .map_err(|source| ParamsError::Io { origin: origin.clone(), source })?;
        JointParams::from_toml_str(&text, &origin)
    }

    /// The TOML form (all keys), which [`JointParams::from_toml_str`] reads back unchanged.
    pub fn to_toml_string(&self) -> String {
        toml::to_string(self).expect("a flat table of floats always serialises")
    }

    /// Total inertia about the output axis, kg*m^2.
    pub fn total_inertia_kg_m2(&self) -> f64 {
        self.reflected_inertia_kg_m2 + self.link_inertia_kg_m2
    }

    /// Each key with its value and allowed closed range (and a note for a relative bound).
    pub fn ranges(&self) -> [(&'static str, f64, f64, f64, Option<&'static str>); 20] {
        let p = self;
        [
            ("torque_constant_n_m_per_a", p.torque_constant_n_m_per_a, 0.01, 20.0, None),
            ("reflected_inertia_kg_m2", p.reflected_inertia_kg_m2, 1.0e-5, 1.0, None),
            ("link_inertia_kg_m2", p.link_inertia_kg_m2, 0.0, 1.0, None),
            ("coulomb_friction_n_m", p.coulomb_friction_n_m, 0.0, 2.0, None),
            (
                "static_friction_n_m",
                p.static_friction_n_m,
                // NaN Coulomb is reported under its own key first.
                p.coulomb_friction_n_m,
                4.0,
                Some("lower bound is coulomb_friction_n_m"),
            ),
            ("stribeck_velocity_rad_s", p.stribeck_velocity_rad_s, 1.0e-4, 10.0, None),
            ("viscous_friction_n_m_s_per_rad", p.viscous_friction_n_m_s_per_rad, 0.0, 10.0, None),
            ("current_lag_s", p.current_lag_s, 0.0, 0.1, None),
            ("current_deadband_a", p.current_deadband_a, 0.0, 0.5, None),
            ("gravity_torque_n_m", p.gravity_torque_n_m, 0.0, 20.0, None),
            (
                "gravity_down_angle_rad",
                p.gravity_down_angle_rad,
                -std::f64::consts::TAU,
                std::f64::consts::TAU,
                None,
            ),
            ("backlash_rad", p.backlash_rad, 0.0, 0.1, None),
            ("position_noise_ticks", p.position_noise_ticks, 0.0, 100.0, None),
            ("velocity_noise_lsb", p.velocity_noise_lsb, 0.0, 100.0, None),
            ("integration_step_s", p.integration_step_s, 1.0e-5, 1.0e-3, None),
            ("rail_stall_current_a", p.rail_stall_current_a, 0.01, 20.0, None),
            ("rail_no_load_speed_rad_s", p.rail_no_load_speed_rad_s, 0.01, 100.0, None),
            ("static_friction_rise_s", p.static_friction_rise_s, 0.0, 10.0, None),
            ("friction_spread_rel", p.friction_spread_rel, 0.0, 1.0, None),
            ("start_spread_deg", p.start_spread_deg, 0.0, 30.0, None),
        ]
    }

    /// The offset (deg) from the nominal rest position that run `seed` starts at, uniform in
    /// +- `start_spread_deg`. A stream of its own (not the noise stream), so the start does not
    /// shift the measurement noise of a run.
    pub fn drawn_start_offset_deg(&self, seed: u64) -> f64 {
        use rand::{Rng, SeedableRng};
        if self.start_spread_deg == 0.0 {
            return 0.0;
        }
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed ^ START_STREAM);
        self.start_spread_deg * (2.0 * rng.random::<f64>() - 1.0)
    }

    /// Range-checks every value; the first offending key is reported. Nothing is clamped.
    pub fn validate(&self) -> Result<(), RangeError> {
        for (key, value, min, max, note) in self.ranges() {
            // Written so that NaN fails.
            if !(value >= min && value <= max) {
                return Err(RangeError { key, value, min, max, note });
            }
        }
        Ok(())
    }
}
