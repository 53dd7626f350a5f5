//! The periodic timer's skip-and-count logic, on a fake clock and as a pure function (proptest),
//! plus a smoke run on the real clock that asserts order, not timing.

use npidd::rt::clock::{deadline_of, schedule, Clock, MonoTime, Period, PeriodError};
use proptest::prelude::*;
use std::collections::VecDeque;
use std::time::Duration;

/// A clock that "sleeps" by jumping to the deadline plus a scripted extra delay per sleep.
struct FakeClock {
    now: u64,
    delays: VecDeque<u64>,
    sleeps: Vec<MonoTime>,
}

impl FakeClock {
    fn new(now: u64, delays: &[u64]) -> Self {
        FakeClock { now, delays: delays.iter().copied().collect(), sleeps: Vec::new() }
    }
}

impl Clock for FakeClock {
    fn now(&self) -> MonoTime {
        MonoTime(self.now)
    }
    fn sleep_until(&mut self, deadline: MonoTime) {
        self.sleeps.push(deadline);
        self.now = self.now.max(deadline.0) + self.delays.pop_front().unwrap_or(0);
    }
}

const T: u64 = 1_000_000; // 1 ms

fn period(start: u64, delays: &[u64]) -> Period<FakeClock> {
    Period::with_clock(Duration::from_nanos(T), FakeClock::new(start, delays)).unwrap()
}

#[test]
fn on_time_ticks_advance_by_one_and_deadlines_are_absolute() {
    let mut p = period(5_000, &[10, 20, 30, 40]);
    for k in 0..4u64 {
        let t = p.wait_next();
        assert_eq!(t.k, k);
        assert_eq!(t.skipped, 0);
        assert_eq!(t.deadline, MonoTime(5_000 + (k + 1) * T));
        assert_eq!(t.lateness_ns, 10 * (k + 1));
        assert_eq!(t.woke.0, t.deadline.0 + t.lateness_ns);
        assert_eq!(t.consecutive_overruns, 0);
    }
    // Lateness never accumulates: the sleeps were to t0 + k*T exactly.
    let sleeps: Vec<u64> = p.clock().sleeps.iter().map(|d| d.0).collect();
    assert_eq!(sleeps, (1..=4).map(|k| 5_000 + k * T).collect::<Vec<_>>());
    assert_eq!((p.overruns(), p.skipped_total(), p.ticks()), (0, 0, 4));
}

#[test]
fn a_stall_skips_the_missed_periods_and_counts_them() {
    // Tick 1 wakes 3.5 periods late: periods 1, 2, 3 are missed, it serves 4.
    let mut p = period(0, &[0, 3 * T + T / 2, 0]);
    assert_eq!(p.wait_next().k, 0);
    let t = p.wait_next();
    assert_eq!((t.k, t.skipped, t.consecutive_overruns), (4, 3, 1));
    assert_eq!(t.lateness_ns, 3 * T + T / 2, "lateness against the deadline slept to");
    assert_eq!(t.deadline, p.deadline(4));
    assert_eq!(t.woke.0 - t.deadline.0, T / 2);
    let t = p.wait_next();
    assert_eq!((t.k, t.skipped, t.consecutive_overruns), (5, 0, 0));
    assert_eq!((p.overruns(), p.skipped_total()), (1, 3));
}

#[test]
fn waking_exactly_on_the_next_deadline_is_an_overrun() {
    let mut p = period(0, &[T]);
    let t = p.wait_next();
    assert_eq!((t.k, t.skipped), (1, 1));
}

#[test]
fn late_but_within_the_period_is_not_an_overrun() {
    let mut p = period(0, &[T - 1]);
    let t = p.wait_next();
    assert_eq!((t.k, t.skipped, t.lateness_ns), (0, 0, T - 1));
}

#[test]
fn consecutive_overruns_trip_after_n_and_reset_on_time() {
    let mut p = period(0, &[2 * T, 2 * T, 2 * T, 0, 2 * T]);
    let limit = 3;
    let mut tripped_at = None;
    for i in 0..3 {
        let t = p.wait_next();
        assert_eq!(t.consecutive_overruns, i + 1);
        if p.overrun_tripped(limit) && tripped_at.is_none() {
            tripped_at = Some(i);
        }
    }
    assert_eq!(tripped_at, Some(2), "trips on the 3rd consecutive overrun");
    assert_eq!(p.wait_next().consecutive_overruns, 0);
    assert!(!p.overrun_tripped(limit));
    assert_eq!(p.wait_next().consecutive_overruns, 1);
    assert!(!p.overrun_tripped(0), "a limit of 0 never trips");
    assert_eq!(p.overruns(), 4);
    assert_eq!(p.skipped_total(), 4 * 2);
}

#[test]
fn slow_cycle_work_before_the_sleep_counts_like_a_late_wake() {
    // The work of a cycle runs past the next deadline(s): the sleep returns at once.
    let mut p = period(0, &[]);
    assert_eq!(p.wait_next().k, 0);
    p.clock_mut().now += 2 * T + 7; // the cycle took 2 periods + 7 ns past its deadline
    let t = p.wait_next();
    assert_eq!((t.k, t.skipped), (2, 1));
    assert_eq!(t.woke.0 - t.deadline.0, 7);
}

#[test]
fn bad_periods_are_refused() {
    assert_eq!(Period::new(Duration::ZERO).unwrap_err(), PeriodError::Zero);
    assert_eq!(Period::new(Duration::from_secs(u64::MAX)).unwrap_err(), PeriodError::TooLong);
}

#[test]
fn real_clock_ticks_in_order() {
    // Order and invariants only; how late the wakes are is the benchmark's business.
    let mut p = Period::new(Duration::from_micros(500)).unwrap();
    let mut last_k = None;
    for _ in 0..50 {
        let target = p.next_deadline();
        let t = p.wait_next();
        assert!(t.woke >= target, "TIMER_ABSTIME never returns early");
        assert!(t.woke >= t.deadline);
        assert_eq!(t.lateness_ns, t.woke.0 - target.0);
        if let Some(k) = last_k {
            assert_eq!(t.k, k + 1 + t.skipped);
        }
        last_k = Some(t.k);
    }
    assert_eq!(p.ticks(), 50);
}

proptest! {
    #[test]
    fn schedule_serves_the_period_the_wake_falls_in(
        t0 in 0u64..1 << 50,
        period_ns in 1u64..1 << 32,
        next in 0u64..1 << 20,
        late in 0u64..1 << 40,
    ) {
        let d = deadline_of(MonoTime(t0), period_ns, next);
        let woke = MonoTime(d.0 + late);
        let s = schedule(MonoTime(t0), period_ns, next, woke);
        prop_assert_eq!(s.k, next + s.skipped);
        prop_assert!(deadline_of(MonoTime(t0), period_ns, s.k) <= woke);
        prop_assert!(woke < deadline_of(MonoTime(t0), period_ns, s.k + 1));
        prop_assert_eq!(s.skipped == 0, late < period_ns);
    }

    #[test]
    fn an_early_wake_serves_next(t0 in 1u64..1 << 50, period_ns in 1u64..1 << 32, next in 0u64..1 << 20, early in 1u64..1 << 40) {
        let d = deadline_of(MonoTime(t0), period_ns, next);
        let woke = MonoTime(d.0.saturating_sub(early));
        let s = schedule(MonoTime(t0), period_ns, next, woke);
        prop_assert_eq!((s.k, s.skipped), (next, 0));
    }

    #[test]
    fn period_counts_match_the_delays(delays in proptest::collection::vec(0u64..5 * T, 1..200)) {
        let mut p = period(123, &delays);
        let (mut k_prev, mut skipped, mut overruns, mut run) = (None::<u64>, 0, 0, 0u32);
        for &d in &delays {
            let t = p.wait_next();
            prop_assert_eq!(t.lateness_ns, d);
            prop_assert_eq!(t.skipped, d / T);
            if let Some(k) = k_prev { prop_assert_eq!(t.k, k + 1 + t.skipped); } else { prop_assert_eq!(t.k, t.skipped); }
            run = if t.skipped > 0 { run + 1 } else { 0 };
            prop_assert_eq!(t.consecutive_overruns, run);
            skipped += t.skipped;
            overruns += (t.skipped > 0) as u64;
            k_prev = Some(t.k);
        }
        prop_assert_eq!(p.skipped_total(), skipped);
        prop_assert_eq!(p.overruns(), overruns);
    }
}
