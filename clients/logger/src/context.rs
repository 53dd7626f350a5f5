//! What the metrics and plots need beyond the samples: from the daemon config (`--config`), or
//! inferred from the stream with a note in the summary.

use std::path::{Path, PathBuf};

use npid::metrics::MetricsContext;
use npid::ControllerParams;
use serde::Serialize;

use crate::record::Row;

/// A joint's controller as configured.
#[derive(Debug, Clone)]
pub struct JointConfig {
    pub name: String,
    pub controller_path: PathBuf,
    pub metrics: MetricsContext,
    pub params: ControllerParams,
    pub zeta0: f64,
    pub rate_hz: f64,
}

/// The daemon config's joints (in config order, which is the events' joint index).
#[derive(Debug, Clone)]
pub struct DaemonInfo {
    pub path: PathBuf,
    pub prefix: String,
    pub joints: Vec<JointConfig>,
}

pub fn load(path: &Path) -> Result<DaemonInfo, String> {
    let d = npidd::config::DaemonConfig::load(path).map_err(|e| e.to_string())?;
    Ok(DaemonInfo {
        path: path.to_path_buf(),
        prefix: d.ipc.prefix.clone(),
        joints: d
            .joints
            .iter()
            .map(|j| JointConfig {
                name: j.name.clone(),
                controller_path: j.controller_path.clone(),
                metrics: j.controller.metrics_context(),
                params: j.controller.to_params(),
                zeta0: j.controller.npid.zeta0,
                rate_hz: j.controller.run.rate,
            })
            .collect(),
    })
}

/// The context a run's summary reports, with where each value came from.
#[derive(Debug, Clone, Serialize)]
pub struct Context {
    /// "config" or "inferred".
    pub source: &'static str,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub config: Option<String>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub controller: Option<String>,
    pub max_control: f64,
    pub max_current_raw: f64,
    pub frequency_hz: Option<f64>,
    pub step_start_sec: Option<f64>,
    pub tail_sec: f64,
    /// zeta0, for the plot (NaN: unknown).
    pub zeta0: f64,
    pub notes: Vec<String>,
}

impl Context {
    pub fn metrics(&self) -> MetricsContext {
        MetricsContext {
            max_control: self.max_control,
            max_current_raw: self.max_current_raw,
            frequency_hz: self.frequency_hz,
            step_start_sec: self.step_start_sec,
            tail_sec: self.tail_sec,
        }
    }

    pub fn from_config(daemon: &DaemonInfo, j: &JointConfig) -> Context {
        Context {
            source: "config",
            config: Some(daemon.path.display().to_string()),
            controller: Some(j.controller_path.display().to_string()),
            max_control: j.metrics.max_control,
            max_current_raw: j.metrics.max_current_raw,
            frequency_hz: j.metrics.frequency_hz,
            step_start_sec: j.metrics.step_start_sec,
            tail_sec: j.metrics.tail_sec,
            zeta0: j.zeta0,
            notes: vec![
                "metrics context from the controller config; parameter overrides sent with StartRun or SetParams are not seen by the logger".into(),
            ],
        }
    }

    /// Inferred from a run's rows (no `--config`, or the joint is not in it).
    pub fn infer(rows: &[Row]) -> Context {
        let mut notes = vec![
            "no controller config for this joint (--config): context inferred from the stream"
                .to_string(),
        ];
        let sat: Vec<f64> = rows
            .iter()
            .filter(|r| r.saturated)
            .map(|r| r.u_cmd.abs())
            .filter(|x| x.is_finite())
            .collect();
        let u_max =
            rows.iter().map(|r| r.u_cmd.abs()).filter(|x| x.is_finite()).fold(0.0, f64::max);
        let max_control = if let Some(m) = sat.iter().copied().reduce(f64::max) {
            notes.push("max_control = max |u_cmd| over saturated samples".into());
            m
        } else {
            notes.push("max_control = max |u_cmd| (no saturated sample: a lower bound; u_activity_ratio is an upper bound)".into());
            u_max
        };
        let g_max = rows
            .iter()
            .map(|r| r.goal_current_raw.abs())
            .filter(|x| x.is_finite())
            .fold(0.0, f64::max);
        notes.push("max_current_raw = max |goal_current_raw| (a lower bound; effort_ratio is an upper bound)".into());
        let frequency_hz = estimate_frequency(rows);
        match frequency_hz {
            Some(f) => notes.push(format!(
                "frequency_hz = {f:.4} from the zero crossings of q_ref about its mean"
            )),
            None => notes
                .push("no periodic reference found: amplitude ratio and phase lag left out".into()),
        }
        let zeta0 = rows.first().map_or(f64::NAN, |r| r.zeta);
        notes.push("zeta0 (plot line) = zeta of the first sample received".into());
        Context {
            source: "inferred",
            config: None,
            controller: None,
            max_control,
            max_current_raw: g_max,
            frequency_hz,
            step_start_sec: None,
            tail_sec: 1.5,
            zeta0,
            notes,
        }
    }
}

/// The reference frequency from the zero crossings of q_ref about its mean (None when fewer than
/// three crossings).
pub fn estimate_frequency(rows: &[Row]) -> Option<f64> {
    let q: Vec<(f64, f64)> = rows
        .iter()
        .filter(|r| r.q_ref.is_finite() && r.t.is_finite())
        .map(|r| (r.t, r.q_ref))
        .collect();
    if q.len() < 8 {
        return None;
    }
    let m = q.iter().map(|x| x.1).sum::<f64>() / q.len() as f64;
    let span = q.iter().map(|x| x.1).fold(f64::NEG_INFINITY, f64::max)
        - q.iter().map(|x| x.1).fold(f64::INFINITY, f64::min);
    if !(span > 1e-6) {
        return None;
    }
    let mut crossings = Vec::new();
    for w in q.windows(2) {
        let (a, b) = (w[0].1 - m, w[1].1 - m);
        if a < 0.0 && b >= 0.0 || a >= 0.0 && b < 0.0 {
            let t = w[0].0 + (w[1].0 - w[0].0) * (a / (a - b));
            crossings.push(t);
        }
    }
    if crossings.len() < 3 {
        return None;
    }
    let half_periods = (crossings.len() - 1) as f64;
    let dt = crossings.last()? - crossings.first()?;
    (dt > 0.0).then(|| half_periods / (2.0 * dt))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn row(t: f64, q_ref: f64) -> Row {
        Row {
            t,
            q: q_ref,
            q_ref,
            e: 0.0,
            zeta: 0.9,
            zeta_dot: 0.0,
            saturated: false,
            u_cmd: 0.01,
            goal_current_raw: 3.0,
            present_current_raw: 3.0,
            psi_hat_norm: 0.0,
            wake_lateness_ns: 0,
            cycle_time_ns: 0,
            bus_time_ns: 0,
        }
    }

    #[test]
    fn the_reference_frequency_is_inferred_from_zero_crossings() {
        let rows: Vec<Row> = (0..2400)
            .map(|k| k as f64 / 24.0)
            .map(|t| row(t, 2.44 + 0.17 * (std::f64::consts::TAU * 0.05 * t).sin()))
            .collect();
        let f = estimate_frequency(&rows).unwrap();
        assert!((f - 0.05).abs() < 1e-3, "{f}");
        let flat: Vec<Row> = (0..100).map(|k| row(k as f64, 1.0)).collect();
        assert_eq!(estimate_frequency(&flat), None);
        let c = Context::infer(&rows);
        assert_eq!(c.source, "inferred");
        assert_eq!((c.max_control, c.max_current_raw, c.zeta0), (0.01, 3.0, 0.9));
    }
}
