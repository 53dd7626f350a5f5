//! Controller configuration: TOML with the companion's parameter names, unknown keys refused,
//! every value range-checked; an error names the file, the key and the allowed range.
//!
//! Sections: [run], [reference], [startup], [controller], [tracking], [npid], [pid], [deploy],
//! [guard], and [companion] for companion keys with no meaning for this controller (kept so an
//! imported parameter set stays complete; never read).

use crate::controller::{Centre, ControllerParams, Law};
use crate::deploy::DeployParams;
use crate::guard::GuardParams;
use crate::law::{Feedforward, NpidParams};
use crate::pid::PidParams;
use crate::rbf::{PhiForm, RbfParams, MAX_RBF_NODES};
use crate::reference::{ExternalSetpoint, Reference, StepSequence, StepShape};
use crate::tracking::TrackingParams;
use crate::units::rad;
use serde::{Deserialize, Serialize};
use std::path::Path;
use thiserror::Error;

#[derive(Debug, Error)]
pub enum ConfigError {
    #[error("{file}: cannot read: {message}")]
    Io { file: String, message: String },
    #[error("{file}: {message}")]
    Parse { file: String, message: String },
    #[error("{file}: key `{key}` = {value} is out of range; allowed {range}")]
    OutOfRange { file: String, key: String, value: String, range: String },
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Config {
    pub run: RunSection,
    pub reference: ReferenceSection,
    #[serde(default)]
    pub startup: StartupSection,
    #[serde(default)]
    pub controller: ControllerSection,
    pub tracking: TrackingSection,
    pub npid: NpidSection,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub pid: Option<PidSection>,
    pub deploy: DeploySection,
    #[serde(default)]
    pub guard: GuardSection,
    #[serde(default, skip_serializing_if = "toml::Table::is_empty")]
    pub companion: toml::Table,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RunSection {
    /// Loop rate (Hz).
    pub rate: f64,
    /// Run length (s).
    pub duration: f64,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ReferenceShape {
    Sine,
    Step,
    Hold,
    External,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum CentreMode {
    /// q at t = 0.
    Lock,
    /// startup.start_center_deg.
    Fixed,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum StepShapeName {
    Step,
    Smoothstep,
}

fn default_soft_start() -> f64 {
    0.0
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ReferenceSection {
    pub reference_shape: ReferenceShape,
    pub sine_center_mode: CentreMode,
    #[serde(default)]
    pub amplitude_deg: f64,
    #[serde(default)]
    pub frequency_hz: f64,
    #[serde(default = "default_soft_start")]
    pub soft_start_sec: f64,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub step_start_sec: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub step_shape: Option<StepShapeName>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub step_ramp_sec: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub step_segment_sec: Option<f64>,
    /// Single step size (deg) when no sequence is given.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub step_delta_deg: Option<f64>,
    /// Comma-separated offsets from the centre (deg), e.g. "40,0,-40,0".
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub step_sequence_deg: Option<String>,
    /// Absolute target (deg); overrides step_delta_deg.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub step_absolute_target_deg: Option<f64>,
}

/// The pre-centring and mode handling before and after a run (npid.md B.14); used by the daemon.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct StartupSection {
    pub start_center_deg: f64,
    pub start_center_wait_sec: f64,
    pub start_center_tol_deg: f64,
    pub start_center_hold_sec: f64,
    pub start_center_max_travel_deg: f64,
    /// Operating mode restored after the run (3 = position).
    pub default_mode: u8,
    pub restore_mode: bool,
    /// Leave the device in its current mode instead of switching to current mode 0.
    #[serde(default)]
    pub no_set_current_mode: bool,
}

impl Default for StartupSection {
    fn default() -> Self {
        StartupSection {
            start_center_deg: 140.0,
            start_center_wait_sec: 3.0,
            start_center_tol_deg: 1.0,
            start_center_hold_sec: 0.2,
            start_center_max_travel_deg: 80.0,
            default_mode: 3,
            restore_mode: true,
            no_set_current_mode: false,
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum ControllerKind {
    #[default]
    Npid,
    Pid,
    PidFf,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
#[serde(deny_unknown_fields)]
pub struct ControllerSection {
    pub kind: ControllerKind,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TrackingSection {
    pub qd_lpf_alpha: f64,
    pub predict_horizon_sec: f64,
    pub max_abs_e_dot: f64,
    pub integral_limit: f64,
    #[serde(default)]
    pub disable_anti_windup: bool,
    /// B.5 conditional integration (the direct baseline's deployed code); default false, and
    /// left out of written configs when false (configs written before the switch stay as they are).
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub freeze_integral_on_saturation: bool,
}

/// The NN regressor ([`PhiForm`]); psi_hat is a vector of rbf_nodes weights in both.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum PhiFormName {
    /// What the hardware ran (identified from the logs): x = [e, e_dot, q + h qd_f, Psi],
    /// centres rotated by one node per input.
    #[default]
    DeployedVector,
    /// The paper's eqs. (4)-(5): chi = [Psi, q, qd], shared centres.
    PaperA,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct NpidSection {
    pub gamma_link: f64,
    pub k_delta: f64,
    pub zeta0: f64,
    pub zeta_leak: f64,
    pub zeta_soft: f64,
    pub tail_kd: f64,
    pub tail_err_thresh_deg: f64,
    pub tail_err_full_deg: f64,
    pub fric_coulomb: f64,
    pub fric_vel_scale: f64,
    pub alpha: f64,
    pub gamma_adapt: f64,
    pub sigma_mod: f64,
    pub rbf_nodes: usize,
    pub rbf_width: f64,
    pub rbf_center_min: f64,
    pub rbf_center_max: f64,
    pub max_control: f64,
    #[serde(default)]
    pub phi_form: PhiFormName,
    #[serde(default)]
    pub disable_freeze_nn_on_saturation: bool,
    #[serde(default)]
    pub disable_freeze_zeta_on_saturation: bool,
}

/// Gains of the PID baselines; absent gains are matched to the NPID at zeta0 ([`PidParams::matched`]).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
#[serde(deny_unknown_fields)]
pub struct PidSection {
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub kp: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub ki: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub kd: Option<f64>,
    /// Feedforward gain of kind = "pid_ff" (signed; negative assists motion, see [`crate::pid`]).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub kf: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub vf: Option<f64>,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DeploySection {
    pub torque_to_current: f64,
    #[serde(default = "one")]
    pub control_output_scale: f64,
    pub current_bias_raw: f64,
    pub command_sign: i8,
    pub max_current_raw: f64,
    pub max_current_slew: f64,
    /// Current Limit register to write at startup; 0 leaves the device's value.
    #[serde(default)]
    pub current_limit_raw: f64,
}

fn one() -> f64 {
    1.0
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
#[serde(deny_unknown_fields)]
pub struct GuardSection {
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub q_abs_guard_deg: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub zeta_abs_max: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub current_abs_max_raw: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub velocity_abs_max_rad_s: Option<f64>,
}

/// Range checks, collecting the file name so every error names it.
struct Check<'a> {
    file: &'a str,
}

impl Check<'_> {
    fn err(&self, key: &str, value: impl std::fmt::Display, range: String) -> ConfigError {
        ConfigError::OutOfRange {
            file: self.file.to_string(),
            key: key.to_string(),
            value: value.to_string(),
            range,
        }
    }
    /// lo <= v <= hi (and finite).
    fn closed(&self, key: &str, v: f64, lo: f64, hi: f64) -> Result<(), ConfigError> {
        if v.is_finite() && v >= lo && v <= hi {
            Ok(())
        } else {
            Err(self.err(key, v, format!("[{lo}, {hi}]")))
        }
    }
    /// lo < v <= hi (and finite).
    fn open_lo(&self, key: &str, v: f64, lo: f64, hi: f64) -> Result<(), ConfigError> {
        if v.is_finite() && v > lo && v <= hi {
            Ok(())
        } else {
            Err(self.err(key, v, format!("({lo}, {hi}]")))
        }
    }
    fn opt_open_lo(&self, key: &str, v: Option<f64>, lo: f64, hi: f64) -> Result<(), ConfigError> {
        v.map_or(Ok(()), |v| self.open_lo(key, v, lo, hi))
    }
}

impl Config {
    pub fn from_toml_str(text: &str, file: &str) -> Result<Config, ConfigError> {
        let cfg: Config = toml::from_str(text)
            .map_err(|e| ConfigError::Parse { file: file.to_string(), message: e.to_string() })?;
        cfg.validate(file)?;
        Ok(cfg)
    }

    pub fn load(path: &Path) -> Result<Config, ConfigError> {
        let file = path.display().to_string();
        let text = std::fs::read_to_string(path)
            .map_err(|e| ConfigError::Io { file: file.clone(), message: e.to_string() })?;
        Self::from_toml_str(&text, &file)
    }

    pub fn to_toml_string(&self) -> String {
        toml::to_string(self).expect("a Config always serialises")
    }

    /// Every value range-checked. Ranges are physical or structural limits, wide enough for every
    /// published run and for tuning, narrow enough to catch a unit or sign mistake.
    pub fn validate(&self, file: &str) -> Result<(), ConfigError> {
        let c = Check { file };
        c.open_lo("run.rate", self.run.rate, 0.0, 10_000.0)?;
        c.open_lo("run.duration", self.run.duration, 0.0, 1.0e6)?;

        let r = &self.reference;
        c.closed("reference.amplitude_deg", r.amplitude_deg, 0.0, 90.0)?;
        c.closed("reference.frequency_hz", r.frequency_hz, 0.0, 50.0)?;
        c.closed("reference.soft_start_sec", r.soft_start_sec, 0.0, 3600.0)?;
        for (k, v) in [
            ("reference.step_start_sec", r.step_start_sec),
            ("reference.step_ramp_sec", r.step_ramp_sec),
            ("reference.step_segment_sec", r.step_segment_sec),
        ] {
            if let Some(v) = v {
                c.closed(k, v, 0.0, 1.0e6)?;
            }
        }
        if let Some(v) = r.step_delta_deg {
            c.closed("reference.step_delta_deg", v, -180.0, 180.0)?;
        }
        if let Some(v) = r.step_absolute_target_deg {
            c.closed("reference.step_absolute_target_deg", v, 0.0, 360.0)?;
        }
        if let Some(s) = &r.step_sequence_deg {
            let targets = parse_sequence(s).map_err(|_| {
                c.err(
                    "reference.step_sequence_deg",
                    format!("{s:?}"),
                    "comma-separated degrees".into(),
                )
            })?;
            for v in targets {
                c.closed("reference.step_sequence_deg", v, -180.0, 180.0)?;
            }
        }

        let s = &self.startup;
        c.closed("startup.start_center_deg", s.start_center_deg, 0.0, 360.0)?;
        c.closed("startup.start_center_wait_sec", s.start_center_wait_sec, 0.0, 600.0)?;
        c.closed("startup.start_center_tol_deg", s.start_center_tol_deg, 0.0, 180.0)?;
        c.closed("startup.start_center_hold_sec", s.start_center_hold_sec, 0.0, 600.0)?;
        c.closed("startup.start_center_max_travel_deg", s.start_center_max_travel_deg, 0.0, 360.0)?;
        c.closed("startup.default_mode", s.default_mode as f64, 0.0, 16.0)?;

        let t = &self.tracking;
        c.open_lo("tracking.qd_lpf_alpha", t.qd_lpf_alpha, 0.0, 1.0)?;
        c.closed("tracking.predict_horizon_sec", t.predict_horizon_sec, 0.0, 1.0)?;
        c.open_lo("tracking.max_abs_e_dot", t.max_abs_e_dot, 0.0, 1000.0)?;
        c.open_lo("tracking.integral_limit", t.integral_limit, 0.0, 1000.0)?;

        let n = &self.npid;
        c.open_lo("npid.gamma_link", n.gamma_link, 0.0, 100.0)?;
        c.closed("npid.k_delta", n.k_delta, 0.0, 100.0)?;
        c.closed("npid.zeta0", n.zeta0, -20.0, 20.0)?;
        c.closed("npid.zeta_leak", n.zeta_leak, 0.0, 100.0)?;
        c.closed("npid.zeta_soft", n.zeta_soft, -20.0, 20.0)?;
        c.closed("npid.tail_kd", n.tail_kd, 0.0, 100.0)?;
        c.closed("npid.tail_err_thresh_deg", n.tail_err_thresh_deg, 0.0, 180.0)?;
        // The smoothstep divides by (full - thresh), so full must lie strictly above thresh.
        if !(n.tail_err_full_deg.is_finite()
            && n.tail_err_full_deg > n.tail_err_thresh_deg
            && n.tail_err_full_deg <= 180.0)
        {
            return Err(c.err(
                "npid.tail_err_full_deg",
                n.tail_err_full_deg,
                format!("(npid.tail_err_thresh_deg = {}, 180]", n.tail_err_thresh_deg),
            ));
        }
        c.closed("npid.fric_coulomb", n.fric_coulomb, 0.0, 10.0)?;
        c.open_lo("npid.fric_vel_scale", n.fric_vel_scale, 0.0, 100.0)?;
        c.closed("npid.alpha", n.alpha, 0.0, 1000.0)?;
        c.closed("npid.gamma_adapt", n.gamma_adapt, 0.0, 1000.0)?;
        c.closed("npid.sigma_mod", n.sigma_mod, 0.0, 1000.0)?;
        c.closed("npid.rbf_nodes", n.rbf_nodes as f64, 1.0, MAX_RBF_NODES as f64)?;
        c.open_lo("npid.rbf_width", n.rbf_width, 0.0, 100.0)?;
        c.closed("npid.rbf_center_min", n.rbf_center_min, -100.0, 100.0)?;
        if !(n.rbf_center_max.is_finite()
            && n.rbf_center_max > n.rbf_center_min
            && n.rbf_center_max <= 100.0)
        {
            return Err(c.err(
                "npid.rbf_center_max",
                n.rbf_center_max,
                format!("(npid.rbf_center_min = {}, 100]", n.rbf_center_min),
            ));
        }
        c.open_lo("npid.max_control", n.max_control, 0.0, 100.0)?;

        if let Some(p) = &self.pid {
            c.opt_open_lo("pid.vf", p.vf, 0.0, 100.0)?;
            for (k, v) in [("pid.kp", p.kp), ("pid.ki", p.ki), ("pid.kd", p.kd)] {
                if let Some(v) = v {
                    c.closed(k, v, 0.0, 1000.0)?;
                }
            }
            if let Some(v) = p.kf {
                c.closed("pid.kf", v, -10.0, 10.0)?;
            }
        }

        let d = &self.deploy;
        c.open_lo("deploy.torque_to_current", d.torque_to_current, 0.0, 10_000.0)?;
        c.open_lo("deploy.control_output_scale", d.control_output_scale, 0.0, 100.0)?;
        c.closed("deploy.current_bias_raw", d.current_bias_raw, -100.0, 100.0)?;
        if d.command_sign != 1 && d.command_sign != -1 {
            return Err(c.err("deploy.command_sign", d.command_sign, "{-1, 1}".into()));
        }
        c.closed("deploy.max_current_raw", d.max_current_raw, 1.0, 2047.0)?;
        c.open_lo("deploy.max_current_slew", d.max_current_slew, 0.0, 1.0e6)?;
        c.closed("deploy.current_limit_raw", d.current_limit_raw, 0.0, 2047.0)?;

        let g = &self.guard;
        c.opt_open_lo("guard.q_abs_guard_deg", g.q_abs_guard_deg, 0.0, 180.0)?;
        c.opt_open_lo("guard.zeta_abs_max", g.zeta_abs_max, 0.0, 1000.0)?;
        c.opt_open_lo("guard.current_abs_max_raw", g.current_abs_max_raw, 0.0, 2047.0)?;
        c.opt_open_lo("guard.velocity_abs_max_rad_s", g.velocity_abs_max_rad_s, 0.0, 1000.0)?;
        Ok(())
    }

    /// The runtime parameters. Assumes [`Config::validate`] passed (every loader calls it).
    /// What the run metrics need from this config.
    pub fn metrics_context(&self) -> crate::metrics::MetricsContext {
        let sine = self.reference.reference_shape == ReferenceShape::Sine;
        let step = self.reference.reference_shape == ReferenceShape::Step;
        crate::metrics::MetricsContext {
            max_control: self.to_params().law.max_control(),
            max_current_raw: self.deploy.max_current_raw,
            frequency_hz: sine.then_some(self.reference.frequency_hz),
            step_start_sec: if step {
                Some(self.reference.step_start_sec.unwrap_or(0.0))
            } else {
                None
            },
            // The paper's step tables use the last 1.5 s as the tail.
            tail_sec: 1.5,
        }
    }

    /// The step targets relative to the centre (deg): the sequence, else the absolute target,
    /// else the single delta.
    pub fn step_targets_deg(&self) -> Vec<f64> {
        let r = &self.reference;
        match (&r.step_sequence_deg, r.step_absolute_target_deg) {
            (Some(s), _) if !s.trim().is_empty() => parse_sequence(s).unwrap_or_default(),
            (_, Some(abs)) => vec![abs - self.startup.start_center_deg],
            _ => vec![r.step_delta_deg.unwrap_or(0.0)],
        }
    }

    /// How far from the centre the configured reference commands the joint (deg), for the
    /// envelope check: the sine's amplitude, the largest step target, 0 for hold and external
    /// (external setpoints are checked one by one). Only the active shape counts: a step size
    /// kept in a sine config does not move the joint.
    pub fn reference_reach_deg(&self) -> f64 {
        match self.reference.reference_shape {
            ReferenceShape::Sine => self.reference.amplitude_deg.abs(),
            ReferenceShape::Step => {
                self.step_targets_deg().into_iter().map(f64::abs).fold(0.0, f64::max)
            }
            ReferenceShape::Hold | ReferenceShape::External => 0.0,
        }
    }

    pub fn to_params(&self) -> ControllerParams {
        let r = &self.reference;
        let reference = match r.reference_shape {
            ReferenceShape::Sine => Reference::Sine {
                amplitude_rad: rad(r.amplitude_deg),
                frequency_hz: r.frequency_hz,
                soft_start_sec: r.soft_start_sec,
            },
            ReferenceShape::Step => {
                let targets_deg = self.step_targets_deg();
                Reference::Steps(StepSequence {
                    start_sec: r.step_start_sec.unwrap_or(0.0),
                    segment_sec: r.step_segment_sec.unwrap_or(0.0),
                    ramp_sec: r.step_ramp_sec.unwrap_or(0.0),
                    shape: match r.step_shape.unwrap_or(StepShapeName::Step) {
                        StepShapeName::Step => StepShape::Hard,
                        StepShapeName::Smoothstep => StepShape::Smoothstep,
                    },
                    targets_rad: targets_deg.into_iter().map(rad).collect(),
                })
            }
            ReferenceShape::Hold => Reference::Hold,
            ReferenceShape::External => Reference::External(ExternalSetpoint::default()),
        };
        let centre = match r.sine_center_mode {
            CentreMode::Lock => Centre::Lock,
            CentreMode::Fixed => Centre::Fixed(rad(self.startup.start_center_deg)),
        };
        let n = &self.npid;
        let tracking = TrackingParams {
            qd_lpf_alpha: self.tracking.qd_lpf_alpha,
            predict_horizon_sec: self.tracking.predict_horizon_sec,
            max_abs_e_dot: self.tracking.max_abs_e_dot,
            integral_limit: self.tracking.integral_limit,
            disable_anti_windup: self.tracking.disable_anti_windup,
            freeze_integral_on_saturation: self.tracking.freeze_integral_on_saturation,
            gamma_link: n.gamma_link,
        };
        let feedforward =
            Feedforward { fric_coulomb: n.fric_coulomb, fric_vel_scale: n.fric_vel_scale };
        let npid = NpidParams {
            k_delta: n.k_delta,
            zeta0: n.zeta0,
            zeta_leak: n.zeta_leak,
            zeta_soft: n.zeta_soft,
            tail_kd: n.tail_kd,
            tail_err_thresh_deg: n.tail_err_thresh_deg,
            tail_err_full_deg: n.tail_err_full_deg,
            feedforward,
            alpha: n.alpha,
            gamma_adapt: n.gamma_adapt,
            sigma_mod: n.sigma_mod,
            rbf: RbfParams {
                rbf_nodes: n.rbf_nodes,
                rbf_width: n.rbf_width,
                rbf_center_min: n.rbf_center_min,
                rbf_center_max: n.rbf_center_max,
            },
            max_control: n.max_control,
            phi_form: match n.phi_form {
                PhiFormName::DeployedVector => PhiForm::DeployedVector,
                PhiFormName::PaperA => PhiForm::PaperA,
            },
            disable_freeze_nn_on_saturation: n.disable_freeze_nn_on_saturation,
            disable_freeze_zeta_on_saturation: n.disable_freeze_zeta_on_saturation,
        };
        let law = match self.controller.kind {
            ControllerKind::Npid => Law::Npid(npid),
            kind => {
                let pid = self.pid.clone().unwrap_or_default();
                let ff = (kind == ControllerKind::PidFf).then(|| Feedforward {
                    fric_coulomb: pid.kf.unwrap_or(-n.fric_coulomb),
                    fric_vel_scale: pid.vf.unwrap_or(n.fric_vel_scale),
                });
                let m = PidParams::matched(&npid, &tracking, ff);
                Law::Pid(PidParams {
                    kp: pid.kp.unwrap_or(m.kp),
                    ki: pid.ki.unwrap_or(m.ki),
                    kd: pid.kd.unwrap_or(m.kd),
                    ..m
                })
            }
        };
        let d = &self.deploy;
        ControllerParams {
            rate: self.run.rate,
            reference,
            centre,
            tracking,
            law,
            deploy: DeployParams {
                torque_to_current: d.torque_to_current,
                control_output_scale: d.control_output_scale,
                current_bias_raw: d.current_bias_raw,
                command_sign: d.command_sign as f64,
                max_current_raw: d.max_current_raw,
                max_current_slew: d.max_current_slew,
            },
            guard: GuardParams {
                q_abs_guard_deg: self.guard.q_abs_guard_deg,
                zeta_abs_max: self.guard.zeta_abs_max,
                current_abs_max_raw: self.guard.current_abs_max_raw,
                velocity_abs_max_rad_s: self.guard.velocity_abs_max_rad_s,
            },
        }
    }
}

/// "40,0,-40,0" -> [40, 0, -40, 0]; an empty string is an empty sequence.
pub fn parse_sequence(s: &str) -> Result<Vec<f64>, std::num::ParseFloatError> {
    s.split(',').map(str::trim).filter(|x| !x.is_empty()).map(str::parse).collect()
}
