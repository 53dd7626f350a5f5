//! Run outputs shared by `npid sim` (and later the demo): the samples CSV, a superset of the
//! companion logs' columns, and the metrics table.

use std::error::Error;
use std::io::{BufWriter, Write};
use std::path::Path;

use dynamixel::units::PresentBlock;
use npid::config::Config;
use npid::metrics::{MetricsContext, RunMetrics};
use npid::replay::COLUMNS;
use npid::Sample;

pub fn metrics_context(cfg: &Config) -> MetricsContext {
    cfg.metrics_context()
}

/// Writes `samples.csv`: `t`, `q_meas_rad`, the companion's internal columns (same names and
/// units), `present_current_raw`, then our additions (register values, the rounded goal, the
/// saturation flag).
pub fn write_samples(path: &Path, cfg: &Config, samples: &[Sample], registers: &[PresentBlock], goals: &[i16]) -> Result<(), Box<dyn Error>> {
    let params = cfg.to_params();
    let file = std::fs::File::create(path).map_err(|e| format!("{}: {e}", path.display()))?;
    let mut w = BufWriter::new(file);
    let npid_law = matches!(params.law, npid::Law::Npid(_));
    let cols: Vec<_> = COLUMNS.iter().filter(|(_, npid_only, _)| npid_law || !npid_only).collect();
    write!(w, "t,q_meas_rad")?;
    for (name, _, _) in &cols {
        write!(w, ",{name}")?;
    }
    writeln!(w, ",present_current_raw,present_position_raw,present_velocity_raw,qd_raw_rad_s,goal_current_register,saturated,tripped")?;
    for (k, s) in samples.iter().enumerate() {
        write!(w, "{:.6},{:.10}", s.t, s.q)?;
        for (_, _, get) in &cols {
            write!(w, ",{:.10}", get(s, &params))?;
        }
        let r = registers.get(k).copied().unwrap_or_default();
        writeln!(
            w,
            ",{},{},{},{:.10},{},{},{}",
            r.current,
            r.position,
            r.velocity,
            s.qd_raw,
            goals.get(k).copied().unwrap_or(0),
            s.law.saturated as u8,
            s.trip.is_some() as u8
        )?;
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
