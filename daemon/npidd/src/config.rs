//! The daemon config (bus, loop, IPC, joints). Each joint names its controller config by path,
//! relative to the daemon config's folder, with optional overrides merged into it before it is
//! validated, so one value lives in one place (DECISIONS.md "Configuration").

use std::path::{Path, PathBuf};

use serde::Deserialize;

use dynamixel::Model;
use npid::config::Config as ControllerConfig;

#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    #[error("{file}: cannot read: {message}")]
    Io { file: String, message: String },
    #[error("{file}: {message}")]
    Parse { file: String, message: String },
    #[error("{file}: key `{key}` = {value} is out of range; allowed {range}")]
    OutOfRange { file: String, key: String, value: String, range: String },
    #[error("{file}: key `{key}`: {message}")]
    Invalid { file: String, key: String, message: String },
    #[error("{0}")]
    Controller(#[from] npid::config::ConfigError),
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BusSection {
    /// Serial port (a PTY link for dxl-sim).
    pub port: PathBuf,
    pub baud: u32,
    /// Return Delay Time written at startup (2 us units).
    #[serde(default)]
    pub return_delay: u32,
    /// Bus Watchdog written at startup (20 ms units; 0 disables it).
    #[serde(default = "default_watchdog")]
    pub bus_watchdog: u32,
    /// Added to every reply deadline (ms).
    #[serde(default = "default_margin")]
    pub reply_margin_ms: f64,
    /// Consecutive failed cycles before the bus-error guard trips.
    #[serde(default = "default_bus_errors")]
    pub max_consecutive_errors: u32,
    /// Try Fast Sync Read first (falls back to Sync Read when it fails).
    #[serde(default)]
    pub fast_sync_read: bool,
    /// How Goal Current is written: "ack" waits for the status of a one-joint Write (a refused
    /// write is seen at once); "no_reply" always uses Sync Write, which saves a round trip per
    /// cycle (needed at 1 kHz) and checks the Bus Watchdog in the health slot instead.
    #[serde(default)]
    pub goal_write: GoalWrite,
    /// Another process (not lock-aware) has the bus device open: "warn" (default; an event and
    /// a log line naming its pid, the bus is used anyway) or "refuse" (the port is not used
    /// until the other process has closed it; npidd retries).
    #[serde(default)]
    pub foreign_open: ForeignOpen,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum ForeignOpen {
    #[default]
    Warn,
    Refuse,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum GoalWrite {
    #[default]
    Ack,
    NoReply,
}

fn default_watchdog() -> u32 {
    5
}
fn default_margin() -> f64 {
    3.0
}
fn default_bus_errors() -> u32 {
    5
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LoopSection {
    /// Loop rate (Hz); absent: the controllers' run.rate (which must agree). Given: an explicit
    /// override of every joint's rate.
    pub rate_hz: Option<f64>,
    /// SCHED_FIFO priority of the control thread (1..=99).
    #[serde(default = "default_priority")]
    pub rt_priority: u32,
    /// CPU the control thread is pinned to.
    pub cpu: Option<usize>,
    /// Consecutive overruns before the overrun guard trips.
    #[serde(default = "default_overruns")]
    pub max_consecutive_overruns: u32,
}

fn default_priority() -> u32 {
    80
}
fn default_overruns() -> u32 {
    5
}

impl Default for LoopSection {
    fn default() -> Self {
        LoopSection {
            rate_hz: None,
            rt_priority: default_priority(),
            cpu: None,
            max_consecutive_overruns: default_overruns(),
        }
    }
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct IpcSection {
    /// Service-name prefix (`PREFIX/joint/<name>/state`, ...).
    #[serde(default = "default_prefix")]
    pub prefix: String,
    /// Where the prefix lock lives (one daemon per prefix); default /run/npid (falls back to
    /// $XDG_RUNTIME_DIR/npid or /tmp/npid-<uid> when /run/npid cannot be created). Relative to
    /// the daemon config's folder.
    pub lock_dir: Option<PathBuf>,
}

fn default_prefix() -> String {
    "npid".into()
}

impl Default for IpcSection {
    fn default() -> Self {
        IpcSection { prefix: default_prefix(), lock_dir: None }
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum SafeState {
    /// Goal Current 0, torque off (the default).
    #[default]
    TorqueOff,
    /// Hold position in position mode (for gravity-loaded joints).
    Hold,
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct JointSection {
    pub name: String,
    pub id: u32,
    pub model: String,
    /// Controller config, relative to the daemon config's folder.
    pub controller: PathBuf,
    /// Merged into the controller config before validation, e.g. `{ npid = { max_control = 0.05 } }`.
    #[serde(default)]
    pub overrides: toml::Table,
    #[serde(default)]
    pub safe_state: SafeState,
    /// Pre-centre in position mode before each run (the paper does).
    #[serde(default = "yes")]
    pub precentre: bool,
    /// Health guards, checked about once a second: Present Temperature above this trips.
    #[serde(default = "default_temperature_max")]
    pub temperature_max_c: f64,
    /// Present Input Voltage outside [min, max] trips.
    #[serde(default = "default_voltage_min")]
    pub voltage_min_v: f64,
    #[serde(default = "default_voltage_max")]
    pub voltage_max_v: f64,
}

fn default_temperature_max() -> f64 {
    // The X430's Temperature Limit (31) defaults to 80 C; trip before the servo shuts down.
    70.0
}
fn default_voltage_min() -> f64 {
    // The X430's Min/Max Voltage Limit defaults (9.5 V, 16.0 V).
    9.5
}
fn default_voltage_max() -> f64 {
    16.0
}

fn yes() -> bool {
    true
}

#[derive(Debug, Clone, Deserialize, Default)]
#[serde(deny_unknown_fields)]
pub struct StateSection {
    /// Where a trip is persisted until cleared; relative to the daemon config's folder.
    pub trip_file: Option<PathBuf>,
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
struct File {
    bus: BusSection,
    #[serde(default, rename = "loop")]
    loop_: LoopSection,
    #[serde(default)]
    ipc: IpcSection,
    #[serde(default)]
    state: StateSection,
    joint: Vec<JointSection>,
}

impl Joint {
    /// The safe state of this joint for the bus sequences (npidd and the supervisor's
    /// take-over use the same): `safe_state = "hold"`, or torque off, restoring the controller's
    /// `startup.default_mode` when `startup.restore_mode` is set.
    pub fn safe(&self) -> dynamixel::sequence::SafeState {
        use dynamixel::sequence::SafeState as S;
        match self.safe_state {
            SafeState::Hold => S::Hold,
            SafeState::TorqueOff if self.controller.startup.restore_mode => {
                S::RestoreMode(self.controller.startup.default_mode)
            }
            SafeState::TorqueOff => S::TorqueOff,
        }
    }
}

/// One joint, resolved: its model and its validated controller config.
#[derive(Debug, Clone)]
pub struct Joint {
    pub name: String,
    pub id: u8,
    pub model: Model,
    pub controller_path: PathBuf,
    pub controller: ControllerConfig,
    pub safe_state: SafeState,
    pub precentre: bool,
    pub temperature_max_c: f64,
    pub voltage_min_v: f64,
    pub voltage_max_v: f64,
}

#[derive(Debug, Clone)]
pub struct DaemonConfig {
    pub path: PathBuf,
    pub bus: BusSection,
    pub loop_: LoopSection,
    pub ipc: IpcSection,
    pub trip_file: Option<PathBuf>,
    pub joints: Vec<Joint>,
    /// The loop rate every joint runs at (Hz).
    pub rate_hz: f64,
}

impl DaemonConfig {
    /// The prefix lock's folder ([`crate::prefix_lock::resolve_dir`]).
    pub fn lock_dir(&self) -> PathBuf {
        crate::prefix_lock::resolve_dir(self.ipc.lock_dir.as_deref())
    }

    pub fn load(path: &Path) -> Result<DaemonConfig, ConfigError> {
        let file = path.display().to_string();
        let text = std::fs::read_to_string(path)
            .map_err(|e| ConfigError::Io { file: file.clone(), message: e.to_string() })?;
        Self::parse(&text, path)
    }

    pub fn parse(text: &str, path: &Path) -> Result<DaemonConfig, ConfigError> {
        let file = path.display().to_string();
        let f: File = toml::from_str(text)
            .map_err(|e| ConfigError::Parse { file: file.clone(), message: e.to_string() })?;
        let dir = path.parent().unwrap_or(Path::new("."));
        let range = |key: &str, value: String, range: &str| ConfigError::OutOfRange {
            file: file.clone(),
            key: key.into(),
            value,
            range: range.into(),
        };
        let invalid = |key: &str, message: String| ConfigError::Invalid {
            file: file.clone(),
            key: key.into(),
            message,
        };

        if dynamixel::control_table::code_from_baud(f.bus.baud).is_none() {
            return Err(range(
                "bus.baud",
                f.bus.baud.to_string(),
                "one of 9600, 57600, 115200, 1000000, 2000000, 3000000, 4000000, 4500000",
            ));
        }
        if f.bus.return_delay > 254 {
            return Err(range("bus.return_delay", f.bus.return_delay.to_string(), "[0, 254]"));
        }
        if f.bus.bus_watchdog > 127 {
            return Err(range(
                "bus.bus_watchdog",
                f.bus.bus_watchdog.to_string(),
                "[0, 127] (20 ms units)",
            ));
        }
        if !(f.bus.reply_margin_ms.is_finite() && (0.1..=1000.0).contains(&f.bus.reply_margin_ms)) {
            return Err(range(
                "bus.reply_margin_ms",
                f.bus.reply_margin_ms.to_string(),
                "[0.1, 1000]",
            ));
        }
        if !(1..=1000).contains(&f.bus.max_consecutive_errors) {
            return Err(range(
                "bus.max_consecutive_errors",
                f.bus.max_consecutive_errors.to_string(),
                "[1, 1000]",
            ));
        }
        if !(1..=99).contains(&f.loop_.rt_priority) {
            return Err(range("loop.rt_priority", f.loop_.rt_priority.to_string(), "[1, 99]"));
        }
        if !(1..=10_000).contains(&f.loop_.max_consecutive_overruns) {
            return Err(range(
                "loop.max_consecutive_overruns",
                f.loop_.max_consecutive_overruns.to_string(),
                "[1, 10000]",
            ));
        }
        if let Some(r) = f.loop_.rate_hz {
            if !(r.is_finite() && r > 0.0 && r <= 2000.0) {
                return Err(range("loop.rate_hz", r.to_string(), "(0, 2000]"));
            }
        }
        let p = &f.ipc.prefix;
        if p.is_empty()
            || p.len() > 64
            || !p.chars().all(|c| c.is_ascii_alphanumeric() || "-_.".contains(c))
        {
            return Err(invalid(
                "ipc.prefix",
                format!("`{p}`: 1..=64 characters of A-Z a-z 0-9 - _ ."),
            ));
        }
        if f.joint.is_empty() {
            return Err(invalid("joint", "no [[joint]] table".into()));
        }
        let mut joints = Vec::new();
        for (k, j) in f.joint.iter().enumerate() {
            let key = |s: &str| format!("joint[{k}].{s}");
            if j.name.is_empty()
                || !j.name.chars().all(|c| c.is_ascii_alphanumeric() || "-_".contains(c))
            {
                return Err(invalid(
                    &key("name"),
                    format!("`{}`: letters, digits, - and _ only", j.name),
                ));
            }
            if j.id > 252 {
                return Err(range(&key("id"), j.id.to_string(), "[0, 252]"));
            }
            if f.joint[..k].iter().any(|o| o.id == j.id || o.name == j.name) {
                return Err(invalid(
                    &key("id"),
                    format!("joint `{}` (ID {}) is configured twice", j.name, j.id),
                ));
            }
            if !(j.temperature_max_c.is_finite() && (20.0..=100.0).contains(&j.temperature_max_c)) {
                return Err(range(
                    &key("temperature_max_c"),
                    j.temperature_max_c.to_string(),
                    "[20, 100]",
                ));
            }
            if !(j.voltage_min_v.is_finite() && (0.0..=30.0).contains(&j.voltage_min_v)) {
                return Err(range(&key("voltage_min_v"), j.voltage_min_v.to_string(), "[0, 30]"));
            }
            if !(j.voltage_max_v.is_finite()
                && j.voltage_max_v > j.voltage_min_v
                && j.voltage_max_v <= 30.0)
            {
                return Err(range(
                    &key("voltage_max_v"),
                    j.voltage_max_v.to_string(),
                    "(voltage_min_v, 30]",
                ));
            }
            let model = Model::from_name(&j.model).ok_or_else(|| {
                invalid(
                    &key("model"),
                    format!("`{}`: one of XM430-W350, XM430-W210, XH430-W350, XH430-W210", j.model),
                )
            })?;
            let controller_path = dir.join(&j.controller);
            let mut controller =
                load_with_overrides(&controller_path, &j.overrides, f.loop_.rate_hz)?;
            if let Some(r) = f.loop_.rate_hz {
                controller.run.rate = r;
            }
            joints.push(Joint {
                name: j.name.clone(),
                id: j.id as u8,
                model,
                controller_path,
                controller,
                safe_state: j.safe_state,
                precentre: j.precentre,
                temperature_max_c: j.temperature_max_c,
                voltage_min_v: j.voltage_min_v,
                voltage_max_v: j.voltage_max_v,
            });
        }
        let rate_hz = joints[0].controller.run.rate;
        // The watchdog must outlast a period with room for one late cycle, or every goal write
        // after the first pause is refused.
        let wd_s = f.bus.bus_watchdog as f64 * 0.020;
        if f.bus.bus_watchdog > 0 && wd_s < 2.0 / rate_hz {
            return Err(range(
                "bus.bus_watchdog",
                f.bus.bus_watchdog.to_string(),
                &format!(
                    "0 (off) or >= {} (20 ms units: at least two periods of {rate_hz} Hz)",
                    (2.0 / rate_hz / 0.020).ceil()
                ),
            ));
        }
        if let Some(j) = joints.iter().find(|j| j.controller.run.rate != rate_hz) {
            return Err(invalid(
                "loop.rate_hz",
                format!("joint `{}` runs at {} Hz, joint `{}` at {} Hz: set loop.rate_hz to run them together", j.name, j.controller.run.rate, joints[0].name, rate_hz),
            ));
        }
        let mut ipc = f.ipc;
        ipc.lock_dir = ipc.lock_dir.map(|d| dir.join(d));
        Ok(DaemonConfig {
            path: path.to_path_buf(),
            bus: f.bus,
            loop_: f.loop_,
            ipc,
            trip_file: f.state.trip_file.map(|t| dir.join(t)),
            joints,
            rate_hz,
        })
    }
}

/// Reads a controller config, merges `overrides` (tables merge key by key, values replace), and
/// validates the result with the controller's own checks.
fn load_with_overrides(
    path: &Path,
    overrides: &toml::Table,
    rate: Option<f64>,
) -> Result<ControllerConfig, ConfigError> {
    let file = path.display().to_string();
    let text = std::fs::read_to_string(path)
        .map_err(|e| ConfigError::Io { file: file.clone(), message: e.to_string() })?;
    if overrides.is_empty() && rate.is_none() {
        return Ok(ControllerConfig::from_toml_str(&text, &file)?);
    }
    let mut base: toml::Table = toml::from_str(&text)
        .map_err(|e| ConfigError::Parse { file: file.clone(), message: e.to_string() })?;
    merge(&mut base, overrides);
    if let Some(r) = rate {
        let run = base.entry("run").or_insert_with(|| toml::Value::Table(Default::default()));
        if let toml::Value::Table(t) = run {
            t.insert("rate".into(), toml::Value::Float(r));
        }
    }
    let merged = toml::to_string(&base).expect("a TOML table serialises");
    Ok(ControllerConfig::from_toml_str(&merged, &format!("{file} (with overrides)"))?)
}

fn merge(base: &mut toml::Table, over: &toml::Table) {
    for (k, v) in over {
        match (base.get_mut(k), v) {
            (Some(toml::Value::Table(b)), toml::Value::Table(o)) => merge(b, o),
            _ => {
                base.insert(k.clone(), v.clone());
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cfg_dir() -> PathBuf {
        PathBuf::from(concat!(env!("CARGO_MANIFEST_DIR"), "/../../config"))
    }

    fn parse(text: &str) -> Result<DaemonConfig, ConfigError> {
        DaemonConfig::parse(text, &cfg_dir().join("test.toml"))
    }

    const BASE: &str = r#"
[bus]
port = "/tmp/ttyDXL"
baud = 1000000
[[joint]]
name = "wrist"
id = 6
model = "XM430-W350"
controller = "headline.toml"
"#;

    #[test]
    fn the_shipped_configs_load() {
        for f in ["npidd-sim.toml", "npidd-ned3pro.toml"] {
            let c = DaemonConfig::load(&cfg_dir().join(f)).unwrap_or_else(|e| panic!("{f}: {e}"));
            assert_eq!(c.joints[0].id, 6);
            assert_eq!(c.rate_hz, 24.0);
        }
    }

    #[test]
    fn minimal_config_and_defaults() {
        let c = parse(BASE).unwrap();
        assert_eq!(c.bus.bus_watchdog, 5);
        assert_eq!(c.ipc.prefix, "npid");
        assert_eq!(c.joints[0].model, Model::Xm430W350);
    }

    #[test]
    fn unknown_keys_and_bad_values_name_the_key() {
        let e = parse(&BASE.replace("baud = 1000000", "baud = 1000000\nbaudrate = 3"))
            .unwrap_err()
            .to_string();
        assert!(e.contains("baudrate"), "{e}");
        let e = parse(&BASE.replace("1000000", "12345")).unwrap_err().to_string();
        assert!(e.contains("bus.baud") && e.contains("12345"), "{e}");
        let e = parse(&BASE.replace("id = 6", "id = 253")).unwrap_err().to_string();
        assert!(e.contains("joint[0].id"), "{e}");
        let e = parse(&BASE.replace("XM430-W350", "MX-28")).unwrap_err().to_string();
        assert!(e.contains("joint[0].model"), "{e}");
        let e = parse(&format!("{BASE}[loop]\nrt_priority = 0\n")).unwrap_err().to_string();
        assert!(e.contains("loop.rt_priority"), "{e}");
        let e = parse(&format!("{BASE}[ipc]\nprefix = \"a/b\"\n")).unwrap_err().to_string();
        assert!(e.contains("ipc.prefix"), "{e}");
    }

    #[test]
    fn a_watchdog_shorter_than_two_periods_is_refused() {
        let e = parse(&BASE.replace("baud = 1000000", "baud = 1000000\nbus_watchdog = 2"))
            .unwrap_err()
            .to_string();
        assert!(e.contains("bus.bus_watchdog") && e.contains("two periods"), "{e}");
        parse(&BASE.replace("baud = 1000000", "baud = 1000000\nbus_watchdog = 0")).unwrap();
        parse(&BASE.replace("baud = 1000000", "baud = 1000000\nbus_watchdog = 5")).unwrap();
    }

    #[test]
    fn overrides_are_validated_by_the_controller_checks() {
        let ok =
            parse(&format!("{BASE}[joint.overrides]\nnpid = {{ max_control = 0.05 }}\n")).unwrap();
        assert_eq!(ok.joints[0].controller.npid.max_control, 0.05);
        let e = parse(&format!("{BASE}[joint.overrides]\nnpid = {{ max_control = -1.0 }}\n"))
            .unwrap_err()
            .to_string();
        assert!(e.contains("npid.max_control"), "{e}");
        let e = parse(&format!("{BASE}[joint.overrides]\nnpid = {{ no_such_key = 1.0 }}\n"))
            .unwrap_err()
            .to_string();
        assert!(e.contains("no_such_key"), "{e}");
    }
}
