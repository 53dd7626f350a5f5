//! Settings: the envelope and bus come from the daemon config (`npidd::config::DaemonConfig`),
//! every value can be overridden on the command line, and every value is range-checked with an
//! error naming its key.

use std::path::PathBuf;
use std::time::Duration;

/// The envelope of one joint, as the supervisor re-checks it.
#[derive(Debug, Clone, PartialEq)]
pub struct JointLimits {
    pub name: String,
    pub id: u8,
    /// Centre of the position guard, rad.
    pub centre_rad: f64,
    /// Added to q_abs_guard_deg while the centre is the configured one rather than the run's
    /// latched centre (lock mode: the run centres where pre-centring left the joint).
    pub centre_slack_deg: f64,
    /// Latch the centre from the first sample of a run (the controller's lock mode).
    pub centre_from_run_start: bool,
    pub q_abs_guard_deg: Option<f64>,
    pub velocity_abs_max_rad_s: Option<f64>,
    pub current_abs_max_raw: Option<f64>,
    pub zeta_abs_max: Option<f64>,
    /// The joint's safe state for the take-over (the daemon config's, shared with npidd).
    pub safe: dynamixel::sequence::SafeState,
}

/// Timing and liveness thresholds.
#[derive(Debug, Clone, PartialEq)]
pub struct Thresholds {
    /// Control period, s.
    pub period_s: f64,
    /// A run with no new sample for this many periods is a stale stream.
    pub stale_periods: u32,
    /// Wake lateness above this (ms) counts as late.
    pub lateness_ms: f64,
    /// This many late samples in the window is a breach.
    pub lateness_count: u32,
    /// Sliding window, samples.
    pub window: u32,
    /// This many skipped periods in the window is a breach.
    pub overrun_count: u32,
    /// A Stop that is not answered within this is a dead daemon.
    pub stop_timeout: Duration,
    /// No heartbeat notification for this long: the daemon is not healthy.
    pub heartbeat_deadline: Duration,
    /// Main loop tick.
    pub poll: Duration,
}

/// Bus settings for the take-over.
#[derive(Debug, Clone, PartialEq)]
pub struct BusSettings {
    pub port: PathBuf,
    pub baud: u32,
    /// Reply margin for the take-over's transactions.
    pub margin: Duration,
    /// npidd's prefix lock folder: the take-over waits while a daemon holds the prefix.
    pub lock_dir: PathBuf,
}

#[derive(Debug, Clone, PartialEq)]
pub struct Settings {
    pub prefix: String,
    pub joints: Vec<JointLimits>,
    pub thresholds: Thresholds,
    pub bus: Option<BusSettings>,
    /// Node names that identify the daemon among the heartbeat service's nodes.
    pub daemon_nodes: Vec<String>,
}

#[derive(Debug, Clone, PartialEq)]
pub struct SettingsError(pub String);

impl std::fmt::Display for SettingsError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.0)
    }
}
impl std::error::Error for SettingsError {}

/// `key` = `v` must be finite and within [lo, hi].
pub fn check_range(key: &str, v: f64, lo: f64, hi: f64) -> Result<f64, SettingsError> {
    if v.is_finite() && v >= lo && v <= hi {
        Ok(v)
    } else {
        Err(SettingsError(format!("`{key}` = {v} is out of range; allowed [{lo}, {hi}]")))
    }
}

/// Same for an optional limit, which must also be > 0.
pub fn check_limit(key: &str, v: Option<f64>, hi: f64) -> Result<Option<f64>, SettingsError> {
    match v {
        None => Ok(None),
        Some(x) if x.is_finite() && x > 0.0 && x <= hi => Ok(Some(x)),
        Some(x) => Err(SettingsError(format!("`{key}` = {x} is out of range; allowed (0, {hi}]"))),
    }
}

impl Thresholds {
    /// Defaults for a loop at `rate_hz`: stale after 3 periods (at least 30 ms), late above half
    /// a period, 5 late samples or `max_overruns` skipped periods in a 1 s window.
    pub fn defaults(rate_hz: f64, max_overruns: u32) -> Thresholds {
        let period_s = 1.0 / rate_hz;
        Thresholds {
            period_s,
            stale_periods: ((0.030 / period_s).ceil() as u32).max(3),
            lateness_ms: period_s * 1e3 * 0.5,
            lateness_count: 5,
            window: (rate_hz.round() as u32).max(1),
            overrun_count: max_overruns.max(1),
            stop_timeout: Duration::from_millis(500),
            heartbeat_deadline: ipc::qos::HEARTBEAT_DEADLINE,
            poll: Duration::from_millis(5),
        }
    }

    pub fn validate(&self) -> Result<(), SettingsError> {
        check_range("period (1/rate_hz)", self.period_s, 1.0 / 10_000.0, 10.0)?;
        check_range("stale_periods", self.stale_periods as f64, 1.0, 10_000.0)?;
        check_range("lateness_ms", self.lateness_ms, 0.001, 10_000.0)?;
        check_range("lateness_count", self.lateness_count as f64, 1.0, self.window as f64)
            .map_err(|e| SettingsError(format!("{e} (at most `window` = {})", self.window)))?;
        check_range("window", self.window as f64, 1.0, 1_000_000.0)?;
        check_range("overrun_count", self.overrun_count as f64, 1.0, 1_000_000.0)?;
        check_range("stop_timeout_ms", self.stop_timeout.as_secs_f64() * 1e3, 1.0, 60_000.0)?;
        check_range(
            "heartbeat_deadline_ms",
            self.heartbeat_deadline.as_secs_f64() * 1e3,
            10.0,
            60_000.0,
        )?;
        check_range("poll_ms", self.poll.as_secs_f64() * 1e3, 0.5, 1000.0)?;
        Ok(())
    }
}

impl JointLimits {
    pub fn validate(&self) -> Result<(), SettingsError> {
        let k = |s: &str| format!("joint `{}`: {s}", self.name);
        if !ipc::valid_joint_name(&self.name) {
            return Err(SettingsError(format!(
                "joint name `{}`: 1..=64 characters of [A-Za-z0-9_-]",
                self.name
            )));
        }
        check_range(&k("id"), self.id as f64, 0.0, 252.0)?;
        check_range(&k("centre_deg"), self.centre_rad.to_degrees(), -36_000.0, 36_000.0)?;
        check_range(&k("centre_slack_deg"), self.centre_slack_deg, 0.0, 90.0)?;
        check_limit(&k("q_abs_guard_deg"), self.q_abs_guard_deg, 180.0)?;
        check_limit(&k("velocity_abs_max_rad_s"), self.velocity_abs_max_rad_s, 1000.0)?;
        check_limit(&k("current_abs_max_raw"), self.current_abs_max_raw, 2047.0)?;
        check_limit(&k("zeta_abs_max"), self.zeta_abs_max, 1000.0)?;
        Ok(())
    }
}

impl Settings {
    pub fn validate(&self) -> Result<(), SettingsError> {
        ipc::Services::new(&self.prefix)
            .map_err(|e| SettingsError(format!("`ipc-prefix`: {e}")))?;
        if self.joints.is_empty() {
            return Err(SettingsError(
                "no joint: give --config DAEMON.toml or --joint NAME --id N".into(),
            ));
        }
        for (k, j) in self.joints.iter().enumerate() {
            j.validate()?;
            if self.joints[..k].iter().any(|o| o.name == j.name || o.id == j.id) {
                return Err(SettingsError(format!(
                    "joint `{}` (ID {}) is configured twice",
                    j.name, j.id
                )));
            }
        }
        self.thresholds.validate()?;
        if let Some(b) = &self.bus {
            if dynamixel::control_table::code_from_baud(b.baud).is_none() {
                return Err(SettingsError(format!("`baud` = {} is not a Dynamixel baud rate (9600, 57600, 115200, 1000000, 2000000, 3000000, 4000000, 4500000)", b.baud)));
            }
            check_range("bus reply margin (ms)", b.margin.as_secs_f64() * 1e3, 0.1, 1000.0)?;
        }
        Ok(())
    }

    /// Limits from a loaded daemon config.
    pub fn from_daemon_config(c: &npidd::config::DaemonConfig) -> Settings {
        let joints = c
            .joints
            .iter()
            .map(|j| {
                let g = &j.controller.guard;
                let st = &j.controller.startup;
                let lock = matches!(
                    j.controller.reference.sine_center_mode,
                    npid::config::CentreMode::Lock
                );
                JointLimits {
                    name: j.name.clone(),
                    id: j.id,
                    centre_rad: st.start_center_deg.to_radians(),
                    // Lock mode centres where the pre-centring settled: within its tolerance.
                    centre_slack_deg: if lock { st.start_center_tol_deg.abs() } else { 0.0 },
                    centre_from_run_start: lock,
                    q_abs_guard_deg: g.q_abs_guard_deg,
                    velocity_abs_max_rad_s: g.velocity_abs_max_rad_s,
                    current_abs_max_raw: g.current_abs_max_raw,
                    zeta_abs_max: g.zeta_abs_max,
                    safe: j.safe(),
                }
            })
            .collect();
        Settings {
            prefix: c.ipc.prefix.clone(),
            joints,
            thresholds: Thresholds::defaults(c.rate_hz, c.loop_.max_consecutive_overruns),
            bus: Some(BusSettings {
                port: c.bus.port.clone(),
                baud: c.bus.baud,
                margin: Duration::from_secs_f64((c.bus.reply_margin_ms * 1e-3).max(0.02)),
                lock_dir: c.lock_dir(),
            }),
            daemon_nodes: default_daemon_nodes(),
        }
    }
}

/// `npidd` and the IPC crate's fake daemon.
pub fn default_daemon_nodes() -> Vec<String> {
    vec!["npidd".into(), "npid-ipc-fake".into()]
}
