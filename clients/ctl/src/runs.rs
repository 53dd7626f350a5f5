//! The runs in the daemon's lifecycle history (`<prefix>/lifecycle` keeps the last
//! `ipc::qos::LIFECYCLE_HISTORY` run, trip and clear events for a late subscriber; bursts of
//! other events cannot push them out).

use ipc::{Event, EventKind, TripReason};
use serde_json::{json, Value};

/// One run as the history shows it. A field is None when its event is not in the history (it
/// was pushed out, or the run has not ended).
#[derive(Debug, Clone, PartialEq)]
pub struct Run {
    pub run_id: u64,
    pub started_ns: Option<u64>,
    pub ended_ns: Option<u64>,
    /// RunEnded's reason (None = ended normally).
    pub end_reason: Option<TripReason>,
    pub end_detail: String,
    pub trips: Vec<Trip>,
}

#[derive(Debug, Clone, PartialEq)]
pub struct Trip {
    pub t_mono_ns: u64,
    pub joint: u8,
    pub reason: String,
    pub value: f64,
    pub detail: String,
}

impl Run {
    fn new(run_id: u64) -> Run {
        Run {
            run_id,
            started_ns: None,
            ended_ns: None,
            end_reason: None,
            end_detail: String::new(),
            trips: Vec::new(),
        }
    }
    /// "running", "ended", "tripped: PositionGuard", "ended: Shutdown", or "unknown" when only
    /// part of the run is in the history.
    pub fn outcome(&self) -> String {
        if let Some(t) = self.trips.first() {
            return format!("tripped: {}", t.reason);
        }
        match (self.ended_ns, self.end_reason) {
            (Some(_), None | Some(TripReason::None)) => "ended".into(),
            (Some(_), Some(r)) => format!("ended: {r}"),
            (None, _) if self.started_ns.is_some() => "running".into(),
            _ => "unknown".into(),
        }
    }
    pub fn duration_s(&self) -> Option<f64> {
        let end = self.ended_ns.or_else(|| self.trips.first().map(|t| t.t_mono_ns))?;
        Some(end.saturating_sub(self.started_ns?) as f64 * 1e-9)
    }
}

/// Folds events (in any order; sorted by `seq` here) into runs, oldest first. Events without a
/// run id (0) that are not trips are ignored.
pub fn fold(events: &[Event]) -> Vec<Run> {
    let mut ev: Vec<&Event> = events.iter().collect();
    ev.sort_by_key(|e| e.seq);
    ev.dedup_by_key(|e| e.seq);
    let mut runs: Vec<Run> = Vec::new();
    for e in ev {
        let Ok(kind) = e.kind() else { continue };
        if !matches!(kind, EventKind::RunStarted | EventKind::RunEnded | EventKind::GuardTrip)
            || e.run_id == 0
        {
            continue;
        }
        let i = match runs.iter().position(|r| r.run_id == e.run_id) {
            Some(i) => i,
            None => {
                runs.push(Run::new(e.run_id));
                runs.len() - 1
            }
        };
        let r = &mut runs[i];
        match kind {
            EventKind::RunStarted => r.started_ns = Some(e.t_mono_ns),
            EventKind::RunEnded => {
                r.ended_ns = Some(e.t_mono_ns);
                r.end_reason = TripReason::try_from(e.reason).ok();
                r.end_detail = e.detail().to_owned();
            }
            EventKind::GuardTrip => r.trips.push(Trip {
                t_mono_ns: e.t_mono_ns,
                joint: e.joint,
                reason: e
                    .reason_name()
                    .map_or_else(|| format!("reason {}", e.reason), str::to_owned),
                value: e.value,
                detail: e.detail().to_owned(),
            }),
            _ => {}
        }
    }
    runs
}

/// One event as JSON (times as CLOCK_MONOTONIC ns and as approximate Unix seconds).
pub fn event_json(e: &Event, now_mono_ns: u64, now_unix_s: f64) -> Value {
    json!({
        "seq": e.seq,
        "kind": e.kind().map_or_else(|k| format!("kind {k}"), |k| k.name().to_owned()),
        "run_id": e.run_id,
        "joint": e.joint,
        "reason": e.reason_name(),
        "value": e.value,
        "detail": e.detail(),
        "t_mono_ns": e.t_mono_ns,
        "t_unix_s": unix_of(e.t_mono_ns, now_mono_ns, now_unix_s),
    })
}

/// The Unix time of a CLOCK_MONOTONIC instant, from the current pair of both clocks.
pub fn unix_of(t_mono_ns: u64, now_mono_ns: u64, now_unix_s: f64) -> f64 {
    now_unix_s - (now_mono_ns as f64 - t_mono_ns as f64) * 1e-9
}

pub fn runs_json(runs: &[Run], now_mono_ns: u64, now_unix_s: f64) -> Value {
    let t = |ns: Option<u64>| ns.map(|n| unix_of(n, now_mono_ns, now_unix_s));
    Value::Array(
        runs.iter()
            .map(|r| {
                json!({
                    "run_id": r.run_id,
                    "outcome": r.outcome(),
                    "started_unix_s": t(r.started_ns),
                    "ended_unix_s": t(r.ended_ns),
                    "duration_s": r.duration_s(),
                    "end_reason": r.end_reason.map(|x| x.name()),
                    "end_detail": r.end_detail,
                    "trips": r.trips.iter().map(|tr| json!({
                        "reason": tr.reason,
                        "joint": tr.joint,
                        "value": tr.value,
                        "detail": tr.detail,
                        "t_unix_s": unix_of(tr.t_mono_ns, now_mono_ns, now_unix_s),
                    })).collect::<Vec<_>>(),
                })
            })
            .collect(),
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ev(seq: u64, kind: EventKind, run: u64, t_s: f64, reason: u8) -> Event {
        let mut e = Event::new(kind, 0, run);
        e.seq = seq;
        e.t_mono_ns = (t_s * 1e9) as u64;
        e.reason = reason;
        e
    }

    #[test]
    fn runs_fold_from_their_events() {
        let mut trip = ev(5, EventKind::GuardTrip, 2, 30.0, TripReason::PositionGuard as u8);
        trip.value = 1.7;
        ipc::write_text(&mut trip.detail, "|q - centre| 1.7 deg > 1.5");
        let events = vec![
            ev(4, EventKind::RunStarted, 2, 20.0, 0),
            ev(1, EventKind::DaemonStarted, 0, 1.0, 0),
            ev(2, EventKind::RunStarted, 1, 10.0, 0),
            ev(3, EventKind::RunEnded, 1, 15.0, TripReason::None as u8),
            trip,
            ev(6, EventKind::RunEnded, 2, 30.0, TripReason::PositionGuard as u8),
            ev(7, EventKind::RunStarted, 3, 40.0, 0),
            ev(7, EventKind::RunStarted, 3, 40.0, 0),
        ];
        let runs = fold(&events);
        assert_eq!(runs.iter().map(|r| r.run_id).collect::<Vec<_>>(), vec![1, 2, 3]);
        assert_eq!(runs[0].outcome(), "ended");
        assert!((runs[0].duration_s().unwrap() - 5.0).abs() < 1e-9);
        assert_eq!(runs[1].outcome(), "tripped: PositionGuard");
        assert_eq!(runs[1].trips[0].detail, "|q - centre| 1.7 deg > 1.5");
        assert_eq!(runs[1].trips[0].value, 1.7);
        assert_eq!(runs[2].outcome(), "running");
        assert_eq!(runs[2].duration_s(), None);
    }

    #[test]
    fn a_run_whose_start_left_the_history_is_still_listed() {
        let runs = fold(&[ev(9, EventKind::RunEnded, 4, 5.0, TripReason::Shutdown as u8)]);
        assert_eq!(runs.len(), 1);
        assert_eq!(runs[0].outcome(), "ended: Shutdown");
        assert_eq!(runs[0].started_ns, None);
    }

    #[test]
    fn json_has_unix_times_and_nulls_for_unknowns() {
        let runs = fold(&[ev(1, EventKind::RunStarted, 1, 10.0, 0)]);
        let v = runs_json(&runs, 20_000_000_000, 1000.0);
        assert_eq!(v[0]["run_id"], 1);
        assert_eq!(v[0]["outcome"], "running");
        assert_eq!(v[0]["started_unix_s"], 990.0);
        assert!(v[0]["ended_unix_s"].is_null());
        let e = event_json(&ev(3, EventKind::RunEnded, 1, 15.0, 0), 20_000_000_000, 1000.0);
        assert_eq!(e["kind"], "RunEnded");
        assert_eq!(e["reason"], "None");
        assert!(e["value"].is_null(), "NaN is null in JSON");
    }
}
