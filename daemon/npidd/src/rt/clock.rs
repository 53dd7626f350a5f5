//! Absolute-deadline periodic timer on `CLOCK_MONOTONIC` (ARCHITECTURE.md §4, step 1).
//!
//! Period k has the deadline `t0 + k*T`. [`Period::wait_next`] sleeps with
//! `clock_nanosleep(CLOCK_MONOTONIC, TIMER_ABSTIME)` to the next deadline, so lateness never
//! accumulates: a late wake does not shift later deadlines. When the thread wakes at or past the
//! deadline after the one it slept to (an overrun: the previous cycle ran too long or the VM
//! stalled), the missed periods are skipped and counted, and a consecutive-overrun counter lets
//! the caller trip its deadline guard after N overruns in a row.
//!
//! The skip arithmetic is the pure function [`schedule`]; the time source is the [`Clock`] trait,
//! so tests drive [`Period`] with a fake clock. Nothing here allocates or locks.

use std::time::Duration;

/// Nanoseconds in one second.
pub const NANOS_PER_SEC: u64 = 1_000_000_000;

/// A point on `CLOCK_MONOTONIC`, in nanoseconds since that clock's origin.
#[derive(Copy, Clone, Debug, Default, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub struct MonoTime(pub u64);

impl MonoTime {
    /// Nanoseconds since the clock's origin.
    pub const fn as_nanos(self) -> u64 {
        self.0
    }

    /// `self - earlier` in nanoseconds, 0 if `earlier` is later.
    pub const fn saturating_sub(self, earlier: MonoTime) -> u64 {
        self.0.saturating_sub(earlier.0)
    }

    /// `self + ns`, saturating at the end of time.
    pub const fn saturating_add_ns(self, ns: u64) -> MonoTime {
        MonoTime(self.0.saturating_add(ns))
    }

    /// The current time on `CLOCK_MONOTONIC`.
    pub fn now() -> MonoTime {
        Monotonic.now()
    }
}

/// A time source that can sleep until an absolute time.
pub trait Clock {
    /// The current time.
    fn now(&self) -> MonoTime;
    /// Block until [`Clock::now`] is at or past `deadline`; return at once if it already is.
    fn sleep_until(&mut self, deadline: MonoTime);
}

/// The real clock: `CLOCK_MONOTONIC`, slept on with `clock_nanosleep(TIMER_ABSTIME)`.
#[derive(Copy, Clone, Debug, Default)]
pub struct Monotonic;

fn timespec_of(t: MonoTime) -> libc::timespec {
    libc::timespec {
        tv_sec: (t.0 / NANOS_PER_SEC) as libc::time_t,
        tv_nsec: (t.0 % NANOS_PER_SEC) as libc::c_long,
    }
}

impl Clock for Monotonic {
    #[inline]
    fn now(&self) -> MonoTime {
        let mut ts = libc::timespec { tv_sec: 0, tv_nsec: 0 };
        // SAFETY: a valid out-pointer; CLOCK_MONOTONIC always exists on Linux (vDSO, no syscall).
        let r = unsafe { libc::clock_gettime(libc::CLOCK_MONOTONIC, &mut ts) };
        debug_assert_eq!(r, 0);
        MonoTime(ts.tv_sec as u64 * NANOS_PER_SEC + ts.tv_nsec as u64)
    }

    fn sleep_until(&mut self, deadline: MonoTime) {
        let ts = timespec_of(deadline);
        loop {
            // SAFETY: valid timespec (tv_nsec < 1e9 by construction); no remainder is wanted
            // with TIMER_ABSTIME.
            let r = unsafe {
                libc::clock_nanosleep(
                    libc::CLOCK_MONOTONIC,
                    libc::TIMER_ABSTIME,
                    &ts,
                    std::ptr::null_mut(),
                )
            };
            match r {
                0 => return,
                // A signal: sleep again to the same absolute deadline. Each retry needs a new
                // signal, so this never spins by itself.
                libc::EINTR => continue,
                _ => {
                    // Cannot happen with a valid timespec on CLOCK_MONOTONIC. Never spin on a
                    // SCHED_FIFO thread: fall back to a relative sleep for what is left.
                    let left = deadline.saturating_sub(self.now());
                    std::thread::sleep(Duration::from_nanos(left));
                    return;
                }
            }
        }
    }
}

/// Where a wake lands in the schedule `t0 + k*T` (the result of [`schedule`]).
#[derive(Copy, Clone, Debug, PartialEq, Eq)]
pub struct Slot {
    /// The period now served.
    pub k: u64,
    /// Periods skipped: `k - next`.
    pub skipped: u64,
}

/// The deadline of period `k`: `t0 + k*T`, saturating.
#[inline]
pub const fn deadline_of(t0: MonoTime, period_ns: u64, k: u64) -> MonoTime {
    t0.saturating_add_ns(k.saturating_mul(period_ns))
}

/// The skip rule, as a pure function. The thread slept to the deadline of period `next` and woke
/// at `woke`. If it woke before the deadline of `next + 1`, it serves `next` (0 skipped; a wake
/// before the deadline itself, which `TIMER_ABSTIME` never gives, also serves `next`). If it woke
/// at or past the deadline of `next + m` (m >= 1), periods `next .. next+m-1` are missed: it
/// serves `next + m` and reports m skipped. `period_ns` must be > 0.
#[inline]
pub const fn schedule(t0: MonoTime, period_ns: u64, next: u64, woke: MonoTime) -> Slot {
    let late = woke.saturating_sub(deadline_of(t0, period_ns, next));
    let skipped = late / period_ns;
    Slot { k: next.saturating_add(skipped), skipped }
}

/// One wake of [`Period::wait_next`].
#[derive(Copy, Clone, Debug, PartialEq, Eq)]
pub struct Tick {
    /// The period served by this wake (0-based; increases by 1 + `skipped` per wake).
    pub k: u64,
    /// The deadline of period `k`.
    pub deadline: MonoTime,
    /// When the thread woke (read right after `clock_nanosleep` returned).
    pub woke: MonoTime,
    /// Wake lateness: `woke` minus the deadline the thread slept to (that of period
    /// `k - skipped`), what `cyclictest` calls latency. This is what the lateness histogram
    /// records; it includes the skipped periods, so a 50 ms stall shows as 50 ms.
    pub lateness_ns: u64,
    /// Periods skipped by this wake (0 when on time).
    pub skipped: u64,
    /// Overruns in a row including this one (0 when this wake was on time).
    pub consecutive_overruns: u32,
}

/// Why a [`Period`] could not be made.
#[derive(Copy, Clone, Debug, PartialEq, Eq)]
pub enum PeriodError {
    /// The period is zero.
    Zero,
    /// The period does not fit in u64 nanoseconds.
    TooLong,
}

impl std::fmt::Display for PeriodError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            PeriodError::Zero => write!(f, "the loop period must be > 0"),
            PeriodError::TooLong => write!(f, "the loop period must be < 584 years"),
        }
    }
}

impl std::error::Error for PeriodError {}

/// A periodic timer with absolute deadlines, skip-and-count on overrun.
#[derive(Debug)]
pub struct Period<C: Clock = Monotonic> {
    clock: C,
    t0: MonoTime,
    period_ns: u64,
    next: u64,
    consecutive: u32,
    overruns: u64,
    skipped_total: u64,
    ticks: u64,
}

fn period_ns_of(period: Duration) -> Result<u64, PeriodError> {
    let ns = period.as_nanos();
    if ns == 0 {
        Err(PeriodError::Zero)
    } else if ns > u64::MAX as u128 {
        Err(PeriodError::TooLong)
    } else {
        Ok(ns as u64)
    }
}

impl Period<Monotonic> {
    /// A timer on `CLOCK_MONOTONIC` whose first deadline (period 0) is one period from now.
    pub fn new(period: Duration) -> Result<Self, PeriodError> {
        Self::with_clock(period, Monotonic)
    }
}

impl<C: Clock> Period<C> {
    /// A timer on `clock` whose first deadline (period 0) is one period from `clock.now()`.
    pub fn with_clock(period: Duration, clock: C) -> Result<Self, PeriodError> {
        let ns = period_ns_of(period)?;
        let first = clock.now().saturating_add_ns(ns);
        Self::starting_at(period, clock, first)
    }

    /// A timer on `clock` whose period 0 has the deadline `first`.
    pub fn starting_at(period: Duration, clock: C, first: MonoTime) -> Result<Self, PeriodError> {
        let period_ns = period_ns_of(period)?;
        Ok(Period {
            clock,
            t0: first,
            period_ns,
            next: 0,
            consecutive: 0,
            overruns: 0,
            skipped_total: 0,
            ticks: 0,
        })
    }

    /// Sleep to the next deadline and report the wake. On overrun (woke at or past the deadline
    /// after the one slept to), the missed periods are skipped and counted in the returned tick.
    pub fn wait_next(&mut self) -> Tick {
        let target = deadline_of(self.t0, self.period_ns, self.next);
        self.clock.sleep_until(target);
        let woke = self.clock.now();
        let slot = schedule(self.t0, self.period_ns, self.next, woke);
        if slot.skipped > 0 {
            self.consecutive = self.consecutive.saturating_add(1);
            self.overruns += 1;
            self.skipped_total = self.skipped_total.saturating_add(slot.skipped);
        } else {
            self.consecutive = 0;
        }
        self.ticks += 1;
        self.next = slot.k.saturating_add(1);
        Tick {
            k: slot.k,
            deadline: deadline_of(self.t0, self.period_ns, slot.k),
            woke,
            lateness_ns: woke.saturating_sub(target),
            skipped: slot.skipped,
            consecutive_overruns: self.consecutive,
        }
    }

    /// The current time on this timer's clock (for cycle and bus time measurements).
    #[inline]
    pub fn now(&self) -> MonoTime {
        self.clock.now()
    }

    /// The period.
    pub fn period(&self) -> Duration {
        Duration::from_nanos(self.period_ns)
    }

    /// The period in nanoseconds.
    pub fn period_ns(&self) -> u64 {
        self.period_ns
    }

    /// The deadline of period `k`.
    pub fn deadline(&self, k: u64) -> MonoTime {
        deadline_of(self.t0, self.period_ns, k)
    }

    /// The deadline the next [`Period::wait_next`] sleeps to.
    pub fn next_deadline(&self) -> MonoTime {
        self.deadline(self.next)
    }

    /// Overruns in a row up to the last wake (0 if the last wake was on time). Trip the deadline
    /// guard when this reaches the configured N.
    pub fn consecutive_overruns(&self) -> u32 {
        self.consecutive
    }

    /// `consecutive_overruns() >= limit` (a limit of 0 never trips).
    pub fn overrun_tripped(&self, limit: u32) -> bool {
        limit > 0 && self.consecutive >= limit
    }

    /// Wakes that skipped at least one period, since start.
    pub fn overruns(&self) -> u64 {
        self.overruns
    }

    /// Periods skipped since start.
    pub fn skipped_total(&self) -> u64 {
        self.skipped_total
    }

    /// Wakes since start.
    pub fn ticks(&self) -> u64 {
        self.ticks
    }

    /// The clock.
    pub fn clock(&self) -> &C {
        &self.clock
    }

    /// The clock, mutably (a fake clock in tests).
    pub fn clock_mut(&mut self) -> &mut C {
        &mut self.clock
    }
}
