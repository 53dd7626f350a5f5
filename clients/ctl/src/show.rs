//! Text and JSON of what the daemon reports.

use std::fmt::Write as _;
use std::time::Instant;

use ipc::{ControlResponse, RefusalReason, RunState, State, Timing, TripReason};
use serde_json::{json, Value};

use crate::daemon::Liveness;

/// A name for a wire enum byte: the variant's name, or `?N` for an unknown value.
fn name<T: TryFrom<u8> + Copy>(v: u8, f: impl Fn(T) -> &'static str) -> String {
    T::try_from(v).map_or_else(|_| format!("?{v}"), |t| f(t).to_owned())
}

pub fn run_state_name(v: u8) -> String {
    name::<RunState>(v, RunState::name)
}
pub fn trip_name(v: u8) -> String {
    name::<TripReason>(v, TripReason::name)
}
pub fn refusal_name(v: u8) -> String {
    name::<RefusalReason>(v, RefusalReason::name)
}

/// The line printed for an accepted command.
pub fn accepted(what: &str, r: &ControlResponse) -> String {
    let mut s = format!("ok: {what}; run state {}", run_state_name(r.run_state));
    if r.run_id != 0 {
        let _ = write!(s, ", run {}", r.run_id);
    }
    if !r.detail().is_empty() {
        let _ = write!(s, " ({})", r.detail());
    }
    s
}

/// The message of a refusal: its reason's name and the daemon's detail text.
pub fn refused(what: &str, r: &ControlResponse) -> String {
    let mut s = format!("refused: {what}: {}", refusal_name(r.refusal));
    if !r.detail().is_empty() {
        let _ = write!(s, ": {}", r.detail());
    }
    let _ = write!(s, " (run state {}", run_state_name(r.run_state));
    if r.trip_reason != TripReason::None as u8 {
        let _ = write!(s, ", trip {}", trip_name(r.trip_reason));
    }
    s.push(')');
    s
}

/// Nanoseconds as a short human duration ("850 ns", "12.3 us", "4.56 ms", "1.20 s").
pub fn ns(v: i64) -> String {
    let a = v.unsigned_abs() as f64;
    let sign = if v < 0 { "-" } else { "" };
    if a < 1e3 {
        format!("{sign}{a:.0} ns")
    } else if a < 1e6 {
        format!("{sign}{:.1} us", a / 1e3)
    } else if a < 1e9 {
        format!("{sign}{:.2} ms", a / 1e6)
    } else {
        format!("{sign}{:.2} s", a / 1e9)
    }
}

/// A float with `prec` decimals, or "-" for NaN.
pub fn num(v: f64, prec: usize) -> String {
    if v.is_nan() {
        "-".into()
    } else {
        format!("{v:.prec$}")
    }
}

/// Everything `status` reports.
pub struct StatusReport {
    pub prefix: String,
    pub response: ControlResponse,
    /// Every joint under the prefix and its latest sample, if one arrived.
    pub joints: Vec<(String, Option<State>)>,
    pub timing: Option<Timing>,
    pub liveness: Liveness,
    pub now_mono_ns: u64,
    pub now: Instant,
}

pub fn state_json(s: &State, now_mono_ns: u64) -> Value {
    json!({
        "seq": s.seq,
        "run_id": s.run_id,
        "run_state": run_state_name(s.run_state),
        "trip_reason": trip_name(s.trip_reason),
        "age_ms": now_mono_ns.saturating_sub(s.t_mono_ns) as f64 * 1e-6,
        "t_run_s": s.t_run_s,
        "q_deg": s.q_rad.to_degrees(),
        "q_ref_deg": s.q_ref_rad.to_degrees(),
        "e_deg": s.e_rad.to_degrees(),
        "zeta": s.zeta,
        "psi_hat_norm": s.psi_hat_norm,
        "u_cmd": s.u_cmd,
        "goal_current_register": s.goal_current_register,
        "goal_current_raw": s.goal_current_raw,
        "present_current_raw": s.present_current_raw,
        "saturated": s.saturated != 0,
        "wake_lateness_ns": s.wake_lateness_ns,
        "skipped_periods": s.skipped_periods,
        "bus_errors": s.bus_errors,
        "alert": s.alert != 0,
    })
}

pub fn timing_json(t: &Timing) -> Value {
    // Every field of the contract type, under its own name (the type derives Serialize).
    let mut v = serde_json::to_value(t).expect("plain numbers serialise");
    if let Some(o) = v.as_object_mut() {
        o.remove("t_mono_ns");
    }
    v
}

impl StatusReport {
    pub fn json(&self) -> Value {
        let r = &self.response;
        json!({
            "prefix": self.prefix,
            "run_state": run_state_name(r.run_state),
            "run_id": r.run_id,
            "trip_reason": trip_name(r.trip_reason),
            "detail": r.detail(),
            "daemon": {
                "liveness": self.liveness.verdict(self.now),
                "heartbeat_age_ms": self.liveness.age(self.now).map(|d| d.as_secs_f64() * 1e3),
                "beats": self.liveness.beats,
            },
            "joints": self.joints.iter().map(|(n, s)| {
                let mut v = s.as_ref().map_or_else(|| json!({}), |s| state_json(s, self.now_mono_ns));
                v["name"] = json!(n);
                v["sample"] = json!(s.is_some());
                v
            }).collect::<Vec<_>>(),
            "timing": self.timing.as_ref().map(timing_json),
        })
    }

    pub fn text(&self) -> String {
        let r = &self.response;
        let mut o = String::new();
        let live = self.liveness.verdict(self.now);
        let age = self.liveness.age(self.now).map_or_else(String::new, |d| {
            format!(", last heartbeat {} ago", ns(d.as_nanos() as i64))
        });
        let _ = writeln!(o, "npidd [{}]: {live}{age}", self.prefix);
        let _ = write!(o, "run state {}", run_state_name(r.run_state));
        if r.run_id != 0 {
            let _ = write!(o, ", run {}", r.run_id);
        }
        if r.trip_reason != TripReason::None as u8 || r.run_state == RunState::Tripped as u8 {
            let _ = write!(o, ", tripped: {}", trip_name(r.trip_reason));
        }
        if !r.detail().is_empty() {
            let _ = write!(o, " ({})", r.detail());
        }
        o.push('\n');
        for (n, s) in &self.joints {
            match s {
                None => {
                    let _ = writeln!(o, "joint {n}: no sample");
                }
                Some(s) => {
                    let age = self.now_mono_ns.saturating_sub(s.t_mono_ns) as i64;
                    let _ = writeln!(
                        o,
                        "joint {n}: {} seq {} ({} ago), t_run {} s",
                        run_state_name(s.run_state),
                        s.seq,
                        ns(age),
                        num(s.t_run_s, 2)
                    );
                    let _ = writeln!(
                        o,
                        "  q {} deg  q_ref {} deg  e {} deg  zeta {}",
                        num(s.q_rad.to_degrees(), 3),
                        num(s.q_ref_rad.to_degrees(), 3),
                        num(s.e_rad.to_degrees(), 3),
                        num(s.zeta, 4)
                    );
                    let _ = writeln!(
                        o,
                        "  current: goal {} (slew {}), present {} [raw units]{}{}",
                        s.goal_current_register,
                        num(s.goal_current_raw, 1),
                        s.present_current_raw,
                        if s.saturated != 0 { ", saturated" } else { "" },
                        if s.bus_errors != 0 {
                            format!(", {} bus errors", s.bus_errors)
                        } else {
                            String::new()
                        }
                    );
                }
            }
        }
        match &self.timing {
            None => o.push_str("timing: none received\n"),
            Some(t) => {
                let _ = writeln!(
                    o,
                    "timing ({:.1} s window): lateness p50 {}  p99 {}  max {}; cycle p99 {}; overruns {} of {} cycles",
                    t.window_s,
                    ns(t.lateness_p50_ns),
                    ns(t.lateness_p99_ns),
                    ns(t.lateness_max_ns),
                    ns(t.cycle_p99_ns as i64),
                    t.overruns,
                    t.cycles
                );
            }
        }
        o
    }
}

/// Civil UTC time of a Unix time in seconds, `YYYY-MM-DD HH:MM:SS`.
pub fn utc(unix_s: f64) -> String {
    let secs = unix_s.floor() as i64;
    let days = secs.div_euclid(86_400);
    let tod = secs.rem_euclid(86_400);
    // Howard Hinnant's civil_from_days.
    let z = days + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z.rem_euclid(146_097);
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let d = doy - (153 * mp + 2) / 5 + 1;
    let m = if mp < 10 { mp + 3 } else { mp - 9 };
    let y = yoe + era * 400 + i64::from(m <= 2);
    format!("{y:04}-{m:02}-{d:02} {:02}:{:02}:{:02}", tod / 3600, tod % 3600 / 60, tod % 60)
}

#[cfg(test)]
mod tests {
    use super::*;
    use ipc::heartbeat_id;

    #[test]
    fn durations_read_well() {
        assert_eq!(ns(850), "850 ns");
        assert_eq!(ns(12_345), "12.3 us");
        assert_eq!(ns(-4_560_000), "-4.56 ms");
        assert_eq!(ns(1_200_000_000), "1.20 s");
    }

    #[test]
    fn utc_is_civil_time() {
        assert_eq!(utc(0.0), "1970-01-01 00:00:00");
        assert_eq!(utc(951_782_400.0), "2000-02-29 00:00:00");
        assert_eq!(utc(1_775_000_000.5), "2026-03-31 23:33:20");
    }

    #[test]
    fn a_refusal_names_its_reason_and_detail() {
        let r = ControlResponse::refused(
            1,
            RefusalReason::OutOfEnvelope,
            RunState::Running,
            "max_control = -1 is out of range",
        );
        let s = refused("SetParams", &r);
        assert!(
            s.contains("OutOfEnvelope")
                && s.contains("max_control = -1 is out of range")
                && s.contains("Running"),
            "{s}"
        );
        let mut r = ControlResponse::accepted(2, RunState::Running, 7);
        ipc::write_text(&mut r.detail, "accepted");
        assert_eq!(accepted("StartRun", &r), "ok: StartRun; run state Running, run 7 (accepted)");
        assert_eq!(refusal_name(200), "?200");
    }

    #[test]
    fn status_json_has_every_part_with_degrees_and_nulls() {
        let s = State {
            run_state: RunState::Running as u8,
            q_rad: 140.0f64.to_radians(),
            e_rad: 0.5f64.to_radians(),
            t_mono_ns: 1_000_000_000,
            present_current_raw: -12,
            ..State::default()
        };
        let mut liveness = Liveness::default();
        liveness.add(&[heartbeat_id::BEAT]);
        let rep = StatusReport {
            prefix: "p".into(),
            response: ControlResponse::accepted(1, RunState::Running, 3),
            joints: vec![("wrist".into(), Some(s)), ("elbow".into(), None)],
            timing: Some(Timing { lateness_p99_ns: 1500, overruns: 2, ..Timing::default() }),
            liveness,
            now_mono_ns: 1_020_000_000,
            now: Instant::now(),
        };
        let v = rep.json();
        assert_eq!(v["run_state"], "Running");
        assert_eq!(v["run_id"], 3);
        assert_eq!(v["trip_reason"], "None");
        assert_eq!(v["daemon"]["liveness"], "alive");
        let w = &v["joints"][0];
        assert_eq!(w["name"], "wrist");
        assert!((w["q_deg"].as_f64().unwrap() - 140.0).abs() < 1e-9);
        assert!((w["e_deg"].as_f64().unwrap() - 0.5).abs() < 1e-9);
        assert!(w["zeta"].is_null(), "NaN is null");
        assert_eq!(w["present_current_raw"], -12);
        assert!((w["age_ms"].as_f64().unwrap() - 20.0).abs() < 1e-6);
        assert_eq!(v["joints"][1]["sample"], false);
        assert_eq!(v["timing"]["lateness_p99_ns"], 1500);
        assert_eq!(v["timing"]["overruns"], 2);
        let t = rep.text();
        assert!(
            t.contains("run state Running, run 3")
                && t.contains("joint wrist")
                && t.contains("elbow: no sample")
                && t.contains("overruns 2"),
            "{t}"
        );
    }
}
