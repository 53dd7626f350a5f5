//! One run of one joint being recorded: the CSV (flushed at least every [`FLUSH_EVERY`]), the
//! rows kept for the metrics and the plot, the loss accounting; [`RunRecorder::finish`] writes
//! summary.json, overview.png and overview.svg.

use std::fs::File;
use std::io::{self, BufWriter};
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use ipc::{RunState, State, Timing, TripReason};
use npid::metrics::{percentile, RunMetrics};
use npid::{ControllerParams, Sample};
use runlog::{SampleCsv, Value};
use serde_json::{json, Value as Json};

use crate::context::Context;
use crate::plot;
use crate::split::{Begin, EndCause, SeqAccount, Start};

/// The CSV is flushed when this much time passed since the last flush and rows were added.
pub const FLUSH_EVERY: Duration = Duration::from_millis(250);

/// Columns the logger adds after the shared ones (runlog::csv::REGISTER_COLUMNS). Enums are
/// their integer codes (ipc::RunState, ipc::TripReason) so every field stays numeric.
pub const EXTRA_COLUMNS: [&str; 12] = [
    "seq",
    "run_id",
    "t_mono_ns",
    "run_state",
    "trip_reason",
    "alert",
    "u_raw",
    "wake_lateness_ns",
    "cycle_time_ns",
    "bus_time_ns",
    "skipped_periods",
    "bus_errors",
];

/// What the metrics and the plot need from one sample.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Row {
    pub t: f64,
    pub q: f64,
    pub q_ref: f64,
    pub e: f64,
    pub zeta: f64,
    pub zeta_dot: f64,
    pub saturated: bool,
    pub u_cmd: f64,
    pub goal_current_raw: f64,
    pub present_current_raw: f64,
    pub psi_hat_norm: f64,
    pub wake_lateness_ns: i64,
    pub cycle_time_ns: u64,
    pub bus_time_ns: u64,
}

impl Row {
    pub fn of(s: &State) -> Row {
        Row {
            t: s.t_run_s,
            q: s.q_rad,
            q_ref: s.q_ref_rad,
            e: s.e_rad,
            zeta: s.zeta,
            zeta_dot: s.zeta_dot,
            saturated: s.saturated != 0,
            u_cmd: s.u_cmd,
            goal_current_raw: s.goal_current_raw,
            present_current_raw: s.present_current_raw as f64,
            psi_hat_norm: s.psi_hat_norm,
            wake_lateness_ns: s.wake_lateness_ns,
            cycle_time_ns: s.cycle_time_ns,
            bus_time_ns: s.bus_time_ns,
        }
    }

    /// The sample the metrics read (the fields RunMetrics::compute uses).
    pub fn sample(&self) -> Sample {
        let mut s = Sample { t: self.t, q: self.q, ..Sample::default() };
        s.reference.q_ref = self.q_ref;
        s.errors.e = self.e;
        s.law.zeta = self.zeta;
        s.law.zeta_dot = self.zeta_dot;
        s.law.saturated = self.saturated;
        s.law.u_cmd = self.u_cmd;
        s.current.goal_current_raw = self.goal_current_raw;
        s
    }
}

/// Returns the run directory name `<yyyymmdd-hhmmss>-r<run_id>` (UTC) for a wall-clock time.
pub fn run_dir_name(unix_s: f64, run_id: u64) -> String {
    let secs = unix_s.max(0.0) as i64;
    let (days, rem) = (secs.div_euclid(86_400), secs.rem_euclid(86_400));
    let (y, m, d) = civil_from_days(days);
    format!("{y:04}{m:02}{d:02}-{:02}{:02}{:02}-r{run_id}", rem / 3600, rem % 3600 / 60, rem % 60)
}

/// ISO 8601 UTC for a wall-clock time.
pub fn iso_utc(unix_s: f64) -> String {
    let secs = unix_s.max(0.0) as i64;
    let (days, rem) = (secs.div_euclid(86_400), secs.rem_euclid(86_400));
    let (y, m, d) = civil_from_days(days);
    let ms = ((unix_s - secs as f64) * 1000.0).floor() as i64;
    format!(
        "{y:04}-{m:02}-{d:02}T{:02}:{:02}:{:02}.{ms:03}Z",
        rem / 3600,
        rem % 3600 / 60,
        rem % 60
    )
}

/// Days since 1970-01-01 to (year, month, day) (H. Hinnant's algorithm).
fn civil_from_days(z: i64) -> (i64, u32, u32) {
    let z = z + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z.rem_euclid(146_097);
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let y = yoe + era * 400;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let d = (doy - (153 * mp + 2) / 5 + 1) as u32;
    let m = if mp < 10 { mp + 3 } else { mp - 9 } as u32;
    (if m <= 2 { y + 1 } else { y }, m, d)
}

pub fn unix_now() -> f64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0.0, |d| d.as_secs_f64())
}

pub struct RunRecorder {
    pub run_id: u64,
    pub joint: String,
    pub dir: PathBuf,
    pub start: Start,
    pub account: SeqAccount,
    pub rows: Vec<Row>,
    csv: SampleCsv<BufWriter<File>>,
    last_flush: Instant,
    dirty: bool,
    first: Option<State>,
    last: Option<State>,
    pub last_sample_at: Instant,
    pub wall_start_unix: f64,
    pub from_config: bool,
}

impl RunRecorder {
    /// Creates `dir` and its samples.csv (header written and flushed at once).
    pub fn create(
        dir: &Path,
        joint: &str,
        begin: &Begin,
        params: ControllerParams,
        from_config: bool,
        wall_start_unix: f64,
    ) -> io::Result<Self> {
        std::fs::create_dir_all(dir)?;
        let file = File::create(dir.join("samples.csv"))?;
        let mut csv = SampleCsv::new(
            BufWriter::with_capacity(64 * 1024, file),
            params,
            true,
            &EXTRA_COLUMNS,
        )?;
        csv.flush()?;
        Ok(RunRecorder {
            run_id: begin.run_id,
            joint: joint.to_string(),
            dir: dir.to_path_buf(),
            start: begin.start,
            account: SeqAccount::new(begin.lower_bound),
            rows: Vec::new(),
            csv,
            last_flush: Instant::now(),
            dirty: false,
            first: None,
            last: None,
            last_sample_at: Instant::now(),
            wall_start_unix,
            from_config,
        })
    }

    pub fn push(&mut self, s: &State) -> io::Result<()> {
        self.account.push(s.seq);
        let sample = runlog::state::to_sample(s);
        let extra = [
            Value::U(s.seq),
            Value::U(s.run_id),
            Value::U(s.t_mono_ns),
            Value::U(s.run_state as u64),
            Value::U(s.trip_reason as u64),
            Value::U(s.alert as u64),
            Value::F(s.u_raw),
            Value::I(s.wake_lateness_ns),
            Value::U(s.cycle_time_ns),
            Value::U(s.bus_time_ns),
            Value::U(s.skipped_periods as u64),
            Value::U(s.bus_errors as u64),
        ];
        self.csv.row(&sample, &runlog::state::registers(s), &extra)?;
        self.rows.push(Row::of(s));
        if self.first.is_none() {
            self.first = Some(*s);
        }
        self.last = Some(*s);
        self.dirty = true;
        self.last_sample_at = Instant::now();
        Ok(())
    }

    /// Flushes the CSV when [`FLUSH_EVERY`] has passed since the last flush.
    pub fn maybe_flush(&mut self, now: Instant) -> io::Result<()> {
        if self.dirty && now.duration_since(self.last_flush) >= FLUSH_EVERY {
            self.flush()?;
        }
        Ok(())
    }

    pub fn flush(&mut self) -> io::Result<()> {
        self.csv.flush()?;
        self.dirty = false;
        self.last_flush = Instant::now();
        Ok(())
    }

    /// Closes the CSV and writes summary.json and the plots. `events` are the run's events as
    /// JSON, `timing` the daemon's last Timing window.
    pub fn finish(
        mut self,
        cause: EndCause,
        ctx: Context,
        events: Vec<Json>,
        timing: Option<Timing>,
        prefix: &str,
    ) -> Result<PathBuf, String> {
        self.flush().map_err(|e| format!("{}: {e}", self.dir.display()))?;
        self.account.close(cause.upper_bound());
        let samples: Vec<Sample> = self.rows.iter().map(Row::sample).collect();
        let metrics = RunMetrics::compute(&samples, &ctx.metrics());
        drop(samples);
        let complete =
            self.start == Start::Observed && cause.observed() && self.account.lost().is_some();
        let (end_state, end_reason) = match cause {
            EndCause::StateLeftRunning { run_state, trip_reason, .. } => (
                RunState::try_from(run_state)
                    .map_or_else(|v| v.to_string(), |r| r.name().to_string()),
                TripReason::try_from(trip_reason)
                    .map_or_else(|v| v.to_string(), |r| r.name().to_string()),
            ),
            EndCause::Event { reason } => (
                "ended".to_string(),
                TripReason::try_from(reason)
                    .map_or_else(|v| v.to_string(), |r| r.name().to_string()),
            ),
            _ => ("unknown".to_string(), "unknown".to_string()),
        };
        let a = &self.account;
        let lost = a.lost();
        let loss = json!({
            "first_seq": a.first_seq,
            "last_seq": a.last_seq,
            "lower_bound_seq": a.lower_bound,
            "upper_bound_seq": a.upper_bound,
            "expected": a.expected(),
            "received": a.received,
            "missed": a.missed,
            "gaps": a.gaps,
            "gap_count": a.gaps_total,
            "gaps_listed": a.gaps.len(),
            "seq_anomalies": a.anomalies,
            "proven": lost.is_some(),
            "lost": lost,
            "covers": if self.start == Start::Observed && cause.observed() {
                "the whole run"
            } else if self.start == Start::Observed {
                "from the run's start to the logger's last sample"
            } else {
                "from the logger's first sample (joined mid-run)"
            },
        });
        let timing_json = self.timing_json(timing);
        let summary = json!({
            "tool": "npid-logger",
            "version": env!("CARGO_PKG_VERSION"),
            "ipc_prefix": prefix,
            "joint": self.joint,
            "run_id": self.run_id,
            "run": self.dir.file_name().map(|n| n.to_string_lossy().to_string()),
            "wall_start_utc": iso_utc(self.wall_start_unix),
            "complete": complete,
            "start": match self.start { Start::Observed => "observed", Start::JoinedMidRun => "joined_mid_run" },
            "end": { "cause": cause.name(), "observed": cause.observed(), "run_state": end_state, "trip_reason": end_reason },
            "lost": lost,
            "loss": loss,
            "context": ctx,
            "metrics": metrics,
            "timing": timing_json,
            "events": events,
            "files": { "samples": "samples.csv", "plot_png": "overview.png", "plot_svg": "overview.svg" },
            "csv_columns_note": "run_state and trip_reason are the ipc::RunState / ipc::TripReason codes; tripped, saturated and alert are 0/1 flags; NaN = not produced by the law",
        });
        let text = serde_json::to_string_pretty(&summary).map_err(|e| e.to_string())? + "\n";
        let path = self.dir.join("summary.json");
        let tmp = self.dir.join("summary.json.tmp");
        std::fs::write(&tmp, text)
            .and_then(|_| std::fs::rename(&tmp, &path))
            .map_err(|e| format!("{}: {e}", path.display()))?;
        let title = format!(
            "{} run {} ({}){}",
            self.joint,
            self.run_id,
            self.dir.file_name().map_or(String::new(), |n| n.to_string_lossy().to_string()),
            if complete { "" } else { " - incomplete" }
        );
        let input = plot::PlotInput {
            rows: &self.rows,
            p95_deg: metrics.errors.p95_deg,
            max_current_raw: ctx.max_current_raw,
            zeta0: ctx.zeta0,
            title,
        };
        plot::render_png(&self.dir.join("overview.png"), &input)?;
        plot::render_svg(&self.dir.join("overview.svg"), &input)?;
        Ok(path)
    }

    fn timing_json(&self, daemon: Option<Timing>) -> Json {
        let lat: Vec<f64> = self.rows.iter().map(|r| r.wake_lateness_ns as f64).collect();
        let cyc: Vec<f64> = self.rows.iter().map(|r| r.cycle_time_ns as f64).collect();
        let bus: Vec<f64> = self.rows.iter().map(|r| r.bus_time_ns as f64).collect();
        let stats = |v: &[f64]| {
            json!({
                "p50": percentile(v, 50.0),
                "p99": percentile(v, 99.0),
                "p999": percentile(v, 99.9),
                "max": v.iter().copied().fold(f64::NAN, f64::max),
                "mean": if v.is_empty() { f64::NAN } else { v.iter().sum::<f64>() / v.len() as f64 },
            })
        };
        let delta = |f: fn(&State) -> u32| match (self.first, self.last) {
            (Some(a), Some(b)) => Some(f(&b).wrapping_sub(f(&a))),
            _ => None,
        };
        let mut j = json!({
            "samples": self.rows.len(),
            "wake_lateness_ns": stats(&lat),
            "cycle_time_ns": stats(&cyc),
            "bus_time_ns": stats(&bus),
            "skipped_periods": delta(|s| s.skipped_periods),
            "bus_errors": delta(|s| s.bus_errors),
            "note": "statistics over this run's received samples; skipped_periods and bus_errors are the increase of the daemon's cumulative counters over the run",
        });
        if let Some(t) = daemon {
            j["daemon_window"] = serde_json::to_value(t).expect("plain numbers serialise");
        }
        j
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn run_dir_names_are_utc_timestamps_with_the_run_id() {
        assert_eq!(run_dir_name(0.0, 1), "19700101-000000-r1");
        // 2026-03-01 12:34:56 UTC
        assert_eq!(run_dir_name(1_772_368_496.0, 42), "20260301-123456-r42");
        assert_eq!(iso_utc(1_772_368_496.25), "2026-03-01T12:34:56.250Z");
    }
}
