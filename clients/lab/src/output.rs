//! Run outputs of `npid sim` (and later the demo): the samples CSV, a superset of the
//! companion logs' columns (written by the `runlog` crate shared with `npid-logger`), and the
//! metrics table.

use std::error::Error;
use std::io::{BufWriter, Write};
use std::path::Path;

use dynamixel::units::PresentBlock;
use npid::config::Config;
use npid::metrics::{MetricsContext, RunMetrics};
use npid::Sample;
use runlog::{Registers, SampleCsv};

pub fn metrics_context(cfg: &Config) -> MetricsContext {
    cfg.metrics_context()
}

/// Writes `samples.csv` with the shared writer ([`runlog::SampleCsv`], also used by
/// `npid-logger`): `t`, `q_meas_rad`, the companion's internal columns (same names and units),
/// `present_current_raw`, then our additions (register values, the rounded goal, the saturation
/// and trip flags). NPID-only columns are left out for PID laws.
pub fn write_samples(
    path: &Path,
    cfg: &Config,
    samples: &[Sample],
    registers: &[PresentBlock],
    goals: &[i16],
) -> Result<(), Box<dyn Error>> {
    let file = std::fs::File::create(path).map_err(|e| format!("{}: {e}", path.display()))?;
    let mut w = SampleCsv::new(BufWriter::new(file), cfg.to_params(), false, &[])?;
    for (k, s) in samples.iter().enumerate() {
        let r = registers.get(k).copied().unwrap_or_default();
        let regs = Registers {
            present_current_raw: r.current as i32,
            present_position_raw: r.position,
            present_velocity_raw: r.velocity,
            goal_current_register: goals.get(k).copied().unwrap_or(0) as i32,
        };
        w.row(s, &regs, &[])?;
    }
    w.flush()?;
    Ok(())
}

/// The metrics table, in the paper's Table 3 order.
pub fn print_metrics(out: &mut impl Write, m: &RunMetrics) -> std::io::Result<()> {
    let opt = |v: Option<f64>| v.map_or("-".to_string(), |x| format!("{x:.3}"));
    writeln!(out, "{:<24}{:>12}", "metric", "value")?;
    let rows: [(&str, String); 12] = [
        ("samples", m.samples.to_string()),
        ("MAE (deg)", format!("{:.3}", m.errors.mae_deg)),
        ("RMSE (deg)", format!("{:.3}", m.errors.rmse_deg)),
        ("P95 (deg)", format!("{:.3}", m.errors.p95_deg)),
        ("max (deg)", format!("{:.3}", m.errors.max_deg)),
        ("saturation ratio", format!("{:.3}", m.u_sat_ratio)),
        ("zeta growth", format!("{:.3}", m.zeta_growth)),
        ("effort ratio", format!("{:.3}", m.effort_ratio)),
        ("span ratio", format!("{:.3}", m.span_ratio)),
        ("amplitude ratio", opt(m.amplitude_ratio)),
        ("phase lag (deg)", opt(m.phase_lag_deg)),
        ("correlation", format!("{:.3}", m.correlation)),
    ];
    for (k, v) in rows {
        writeln!(out, "{k:<24}{v:>12}")?;
    }
    Ok(())
}
