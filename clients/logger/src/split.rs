//! Run splitting and sample-loss accounting, pure (no I/O) so they are unit-tested on synthetic
//! streams.
//!
//! A run is the span of samples with the same non-zero `run_id` while `run_state` is Running. It
//! starts at the first such sample and ends at the first sample that is not (another run_id, or a
//! run_state other than Running), at a RunEnded event for its run_id (after a grace period, so
//! the state samples queued before the event are still taken), when the stream stalls, or when
//! the logger is stopped.
//!
//! Loss is proven from `seq` (+1 per published State of a joint): every seq between the run's
//! bounds that was not received is a missed sample. The lower bound is the sample before the run
//! when it was received (a stream seen before the run started), so samples lost right at the
//! start are counted too; otherwise (joined mid-run) it is the first received seq. The upper
//! bound is the first sample after the run when it was received, otherwise the last received.

use ipc::{RunState, State};

/// Whether a sample belongs to a run.
pub fn in_run(s: &State) -> bool {
    s.run_id != 0 && s.run_state == RunState::Running as u8
}

/// How much of the run's beginning was seen.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Start {
    /// The sample just before the run was received (seq contiguous, or the gap is counted as
    /// missed), or the run's first sample is the stream's first (seq 1, or t_run_s ~ 0).
    Observed,
    /// The logger attached while the run was already going: samples before `first_seq` are not
    /// in the files and not counted.
    JoinedMidRun,
}

/// Why a run's files were closed.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum EndCause {
    /// A sample of the same run_id left Running (Stopped, Tripped, Idle): `run_state` and
    /// `trip_reason` are that sample's.
    StateLeftRunning { run_state: u8, trip_reason: u8, seq: u64 },
    /// A sample of another run arrived first.
    NextRun { seq: u64 },
    /// A RunEnded event for this run_id (`reason` is its TripReason), and no further sample.
    Event { reason: u8 },
    /// No sample for the stall timeout (daemon gone?).
    Stalled,
    /// SIGINT/SIGTERM to the logger.
    Signal,
    /// seq went backwards (a restarted publisher): the accounting stops here.
    SeqReset { seq: u64 },
}

impl EndCause {
    pub fn name(&self) -> &'static str {
        match self {
            EndCause::StateLeftRunning { .. } => "state",
            EndCause::NextRun { .. } => "next_run",
            EndCause::Event { .. } => "event",
            EndCause::Stalled => "stalled",
            EndCause::Signal => "signal",
            EndCause::SeqReset { .. } => "seq_reset",
        }
    }
    /// Whether the run's end was seen (the files hold the whole end of the run).
    pub fn observed(&self) -> bool {
        matches!(
            self,
            EndCause::StateLeftRunning { .. } | EndCause::NextRun { .. } | EndCause::Event { .. }
        )
    }
    /// The first seq after the run, when a sample bounds it.
    pub fn upper_bound(&self) -> Option<u64> {
        match self {
            EndCause::StateLeftRunning { seq, .. } | EndCause::NextRun { seq } => Some(*seq),
            _ => None,
        }
    }
}

/// What [`Splitter::on_state`] decided for one sample, in order: end the current run, begin a
/// new one, append the sample to the (new or current) run.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Decision {
    pub end: Option<(u64, EndCause)>,
    pub begin: Option<Begin>,
    pub append: bool,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Begin {
    pub run_id: u64,
    pub start: Start,
    /// The first seq the run's accounting covers (the seq after the last pre-run sample when
    /// one was seen, else the run's first received seq).
    pub lower_bound: u64,
}

/// One joint's stream split into runs.
#[derive(Debug, Default)]
pub struct Splitter {
    current: Option<u64>,
    prev: Option<(u64, u64, bool)>,
    /// Runs already closed: their later samples are ignored (counted), not a new run.
    closed: Vec<u64>,
    pub ignored_after_close: u64,
}

impl Splitter {
    pub fn current(&self) -> Option<u64> {
        self.current
    }

    pub fn on_state(&mut self, s: &State) -> Decision {
        let mut d = Decision::default();
        if let Some((pseq, _, _)) = self.prev {
            if s.seq <= pseq {
                // A restarted publisher (or a duplicate): close the run, start over.
                if let Some(r) = self.current.take() {
                    d.end = Some((r, EndCause::SeqReset { seq: s.seq }));
                    self.closed.push(r);
                }
                self.prev = None;
            }
        }
        if let Some(r) = self.current {
            if in_run(s) && s.run_id == r {
                d.append = true;
                self.prev = Some((s.seq, s.run_id, true));
                return d;
            }
            let cause = if s.run_id == r {
                EndCause::StateLeftRunning {
                    run_state: s.run_state,
                    trip_reason: s.trip_reason,
                    seq: s.seq,
                }
            } else {
                EndCause::NextRun { seq: s.seq }
            };
            d.end = Some((r, cause));
            self.close(r);
        }
        if in_run(s) {
            if self.closed.contains(&s.run_id) {
                self.ignored_after_close += 1;
            } else {
                let (start, lower_bound) = match self.prev {
                    Some((pseq, prun, prunning)) if !(prun == s.run_id && prunning) => {
                        (Start::Observed, pseq + 1)
                    }
                    _ if s.seq == 1 || s.t_run_s.abs() < 1e-3 => (Start::Observed, s.seq),
                    _ => (Start::JoinedMidRun, s.seq),
                };
                d.begin = Some(Begin { run_id: s.run_id, start, lower_bound });
                d.append = true;
                self.current = Some(s.run_id);
            }
        }
        self.prev = Some((s.seq, s.run_id, in_run(s)));
        d
    }

    /// Closes the current run from outside (event, stall, signal); returns its id.
    pub fn close_current(&mut self) -> Option<u64> {
        let r = self.current.take()?;
        self.close(r);
        Some(r)
    }

    fn close(&mut self, r: u64) {
        self.current = None;
        if !self.closed.contains(&r) {
            self.closed.push(r);
            if self.closed.len() > 64 {
                self.closed.remove(0);
            }
        }
    }
}

/// A run of consecutive missed seqs, inclusive.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
pub struct Gap {
    pub from: u64,
    pub to: u64,
    pub count: u64,
}

/// At most this many gaps are listed (the count is always exact).
pub const MAX_LISTED_GAPS: usize = 1000;

/// Loss accounting over one run's seqs.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct SeqAccount {
    /// The first seq the accounting covers.
    pub lower_bound: u64,
    pub first_seq: Option<u64>,
    pub last_seq: Option<u64>,
    pub received: u64,
    pub missed: u64,
    pub gaps: Vec<Gap>,
    pub gaps_total: u64,
    /// The first seq after the run (when a sample bounded it); seqs in (last, upper) are missed.
    pub upper_bound: Option<u64>,
    /// Out-of-order or repeated seqs; any makes the accounting unproven.
    pub anomalies: u64,
}

impl SeqAccount {
    pub fn new(lower_bound: u64) -> Self {
        SeqAccount {
            lower_bound,
            first_seq: None,
            last_seq: None,
            received: 0,
            missed: 0,
            gaps: Vec::new(),
            gaps_total: 0,
            upper_bound: None,
            anomalies: 0,
        }
    }

    fn gap(&mut self, from: u64, to: u64) {
        if to < from {
            return;
        }
        let count = to - from + 1;
        self.missed += count;
        self.gaps_total += 1;
        if self.gaps.len() < MAX_LISTED_GAPS {
            self.gaps.push(Gap { from, to, count });
        }
    }

    pub fn push(&mut self, seq: u64) {
        let expected = match self.last_seq {
            Some(l) => l + 1,
            None => self.lower_bound,
        };
        if seq < expected {
            self.anomalies += 1;
            return;
        }
        if seq > expected {
            self.gap(expected, seq - 1);
        }
        self.first_seq.get_or_insert(seq);
        self.last_seq = Some(seq);
        self.received += 1;
    }

    /// Closes the accounting at `upper` (the first seq after the run), counting what was missed
    /// between the last received and it.
    pub fn close(&mut self, upper: Option<u64>) {
        if let (Some(u), Some(l)) = (upper, self.last_seq) {
            if u > l + 1 {
                self.gap(l + 1, u - 1);
            }
        }
        self.upper_bound = upper;
    }

    /// Seqs the accounting covers: from the lower bound to the last received (or the upper bound).
    pub fn expected(&self) -> u64 {
        let hi = match (self.upper_bound, self.last_seq) {
            (Some(u), _) => u.saturating_sub(1),
            (None, Some(l)) => l,
            (None, None) => return 0,
        };
        (hi + 1).saturating_sub(self.lower_bound)
    }

    /// The missed seqs, exactly, or None when seq anomalies make the count unproven.
    pub fn lost(&self) -> Option<u64> {
        (self.anomalies == 0 && self.received + self.missed == self.expected())
            .then_some(self.missed)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use ipc::TripReason;

    fn st(seq: u64, run_id: u64, rs: RunState, t: f64) -> State {
        State { seq, run_id, run_state: rs as u8, t_run_s: t, ..State::default() }
    }

    /// Feeds samples through a splitter and per-run accounts, like the logger does.
    fn run(stream: &[State]) -> Vec<(u64, Start, Option<EndCause>, SeqAccount, u64)> {
        let mut sp = Splitter::default();
        let mut out: Vec<(u64, Start, Option<EndCause>, SeqAccount, u64)> = Vec::new();
        for s in stream {
            let d = sp.on_state(s);
            if let Some((r, cause)) = d.end {
                let e = out.iter_mut().find(|x| x.0 == r && x.2.is_none()).unwrap();
                e.3.close(cause.upper_bound());
                e.2 = Some(cause);
            }
            if let Some(b) = d.begin {
                out.push((b.run_id, b.start, None, SeqAccount::new(b.lower_bound), 0));
            }
            if d.append {
                let e = out.last_mut().unwrap();
                e.3.push(s.seq);
                e.4 += 1;
            }
        }
        out
    }

    #[test]
    fn runs_split_on_run_id_and_run_state() {
        let mut v = Vec::new();
        let mut seq = 0;
        let mut push = |v: &mut Vec<State>, run, rs, t| {
            seq += 1;
            v.push(st(seq, run, rs, t));
        };
        for _ in 0..3 {
            push(&mut v, 0, RunState::Idle, f64::NAN);
        }
        for k in 0..5 {
            push(&mut v, 7, RunState::Running, k as f64 * 0.01);
        }
        push(&mut v, 7, RunState::Stopped, 0.05);
        push(&mut v, 7, RunState::Idle, f64::NAN);
        for k in 0..4 {
            push(&mut v, 8, RunState::Running, k as f64 * 0.01);
        }
        for k in 0..2 {
            push(&mut v, 9, RunState::Running, k as f64 * 0.01);
        }
        let mut tripped = st(seq + 1, 9, RunState::Tripped, 0.02);
        tripped.trip_reason = TripReason::ZetaGuard as u8;
        v.push(tripped);
        let runs = run(&v);
        assert_eq!(runs.len(), 3);
        assert_eq!((runs[0].0, runs[0].4, runs[0].1), (7, 5, Start::Observed));
        assert_eq!(
            runs[0].2,
            Some(EndCause::StateLeftRunning {
                run_state: RunState::Stopped as u8,
                trip_reason: 0,
                seq: 9
            })
        );
        assert_eq!((runs[1].0, runs[1].4), (8, 4));
        assert_eq!(runs[1].2, Some(EndCause::NextRun { seq: 15 }));
        assert_eq!((runs[2].0, runs[2].4), (9, 2));
        assert!(
            matches!(runs[2].2, Some(EndCause::StateLeftRunning { trip_reason, .. }) if trip_reason == TripReason::ZetaGuard as u8)
        );
        for r in &runs {
            assert_eq!(r.3.lost(), Some(0), "{r:?}");
            assert!(r.2.unwrap().observed());
        }
        assert_eq!(
            (runs[0].3.first_seq, runs[0].3.last_seq, runs[0].3.received),
            (Some(4), Some(8), 5)
        );
    }

    #[test]
    fn joining_mid_run_is_reported_and_a_closed_run_does_not_reopen() {
        let v: Vec<State> =
            (100..110).map(|s| st(s, 3, RunState::Running, s as f64 * 0.01)).collect();
        let runs = run(&v);
        assert_eq!(runs.len(), 1);
        assert_eq!(runs[0].1, Start::JoinedMidRun);
        assert_eq!(runs[0].3.lost(), Some(0));
        assert_eq!(runs[0].3.expected(), 10);

        let mut sp = Splitter::default();
        sp.on_state(&st(1, 3, RunState::Running, 0.0));
        assert_eq!(sp.close_current(), Some(3));
        let d = sp.on_state(&st(2, 3, RunState::Running, 0.01));
        assert!(d.begin.is_none() && !d.append);
        assert_eq!(sp.ignored_after_close, 1);
    }

    #[test]
    fn a_gap_reports_exactly_the_missed_seqs() {
        // Idle 1..=3, run 5 on 4..=40 with 10..=12, 20 and 39..=40 missing, Stopped at 42 (41 missing).
        let missing = |s: u64| (10..=12).contains(&s) || s == 20 || (39..=41).contains(&s);
        let mut v = Vec::new();
        for s in 1..=3 {
            v.push(st(s, 0, RunState::Idle, f64::NAN));
        }
        for s in 4..=41 {
            if !missing(s) {
                v.push(st(s, 5, RunState::Running, (s - 4) as f64 * 0.01));
            }
        }
        v.push(st(42, 5, RunState::Stopped, 0.5));
        let runs = run(&v);
        assert_eq!(runs.len(), 1);
        let a = &runs[0].3;
        assert_eq!(
            a.gaps,
            vec![
                Gap { from: 10, to: 12, count: 3 },
                Gap { from: 20, to: 20, count: 1 },
                Gap { from: 39, to: 41, count: 3 },
            ]
        );
        assert_eq!(a.missed, 7);
        assert_eq!(a.lost(), Some(7));
        assert_eq!(a.received, 38 - 7);
        assert_eq!(a.expected(), 38);
        assert_eq!((a.first_seq, a.last_seq, a.upper_bound), (Some(4), Some(38), Some(42)));
    }

    #[test]
    fn a_gap_right_at_the_start_is_counted_against_the_run() {
        // The last idle sample is seq 3; the run's first received is 6: 4 and 5 are missed.
        let mut v: Vec<State> = (1..=3).map(|s| st(s, 0, RunState::Idle, f64::NAN)).collect();
        v.extend((6..=9).map(|s| st(s, 2, RunState::Running, 0.1 * s as f64)));
        let runs = run(&v);
        assert_eq!(runs[0].1, Start::Observed);
        assert_eq!(runs[0].3.gaps, vec![Gap { from: 4, to: 5, count: 2 }]);
        assert_eq!(runs[0].3.lost(), Some(2));
    }

    #[test]
    fn a_seq_reset_closes_the_run_and_is_not_proven() {
        let mut a = SeqAccount::new(1);
        a.push(1);
        a.push(2);
        a.push(2);
        assert_eq!(a.anomalies, 1);
        assert_eq!(a.lost(), None);
        let mut sp = Splitter::default();
        sp.on_state(&st(10, 1, RunState::Running, 0.0));
        let d = sp.on_state(&st(3, 1, RunState::Running, 0.0));
        assert_eq!(d.end, Some((1, EndCause::SeqReset { seq: 3 })));
    }
}
