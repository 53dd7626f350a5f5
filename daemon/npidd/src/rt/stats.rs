//! Timing statistics of the cycle: wake lateness, cycle time, bus time (ARCHITECTURE.md §4, §7
//! `<prefix>/timing`).
//!
//! # How the statistics leave the RT thread
//!
//! The RT thread records into its own preallocated [`hdrhistogram`] histograms and hands whole
//! interval snapshots to a non-RT thread by **double buffering through two SPSC rings**:
//!
//! ```text
//!        RT thread (StatsRecorder)                     non-RT thread (StatsReader)
//!   current: Box<CycleStats> <- record() per cycle
//!   publish(): pop a spare   <----- empty ring ------  reset(), push back
//!              push current  ------ full ring  ----->  summarise, add into the run total
//! ```
//!
//! Every buffer is allocated by [`channel`] before the loop starts; afterwards only the `Box`
//! pointers travel. [`StatsRecorder::publish`] swaps only when a spare is available and the full
//! ring has room (single producer, so the check cannot be invalidated), otherwise it keeps
//! recording into the same buffer and the interval simply grows: **no sample is ever lost**, no
//! lock is shared, nothing is allocated or freed on the RT thread, and the reader may stall for as
//! long as it likes.
//!
//! Why this rather than sending raw samples through a ring to a reader that owns the
//! histograms: raw samples are lost when the reader stalls longer than the ring (this VM stalls
//! for 10-100 ms; at 1 kHz that is what a ring must absorb, and a client-side stall can be
//! seconds), and the reader then reports statistics of a biased subset exactly when timing is
//! bad. Recording on the RT thread costs one bounded O(1) `record` (an index computation and an
//! increment, no allocation, see below) per metric per cycle, and the exact max is kept.
//!
//! # Bounds and saturation
//!
//! Each histogram is created with fixed bounds (`new_with_bounds(1, max, sigfig)`, auto-resize
//! off). A value above `max` is recorded *at* `max` and counted in [`Metric::saturated`]; the true
//! maximum is kept separately in [`Metric::max_ns`]. So `record` never resizes, never fails and
//! never allocates (`tests/rt_alloc.rs` counts it, including saturating values).

use crate::rt::clock::Tick;
use hdrhistogram::Histogram;
use std::time::Duration;

/// Histogram bounds and buffering.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct StatsConfig {
    /// Largest wake lateness tracked exactly; above it values saturate (counted).
    pub lateness_max: Duration,
    /// Largest cycle time tracked exactly.
    pub cycle_max: Duration,
    /// Largest bus time tracked exactly.
    pub bus_max: Duration,
    /// Significant decimal digits of the histograms (1..=5); 3 gives 0.1% resolution.
    pub sigfig: u8,
    /// Buffers in the exchange (>= 2): one being recorded, the others spare or in flight.
    pub buffers: usize,
}

impl Default for StatsConfig {
    fn default() -> Self {
        StatsConfig {
            lateness_max: Duration::from_secs(1),
            cycle_max: Duration::from_secs(1),
            bus_max: Duration::from_secs(1),
            sigfig: 3,
            buffers: 3,
        }
    }
}

/// Why the statistics could not be set up.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum StatsError {
    /// hdrhistogram refused the bounds.
    Bounds { metric: &'static str, max_ns: u64, sigfig: u8, reason: String },
    /// Fewer than two buffers.
    Buffers(usize),
}

impl std::fmt::Display for StatsError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            StatsError::Bounds { metric, max_ns, sigfig, reason } => write!(
                f,
                "{metric} histogram: bounds 1..={max_ns} ns with {sigfig} significant digits refused: {reason}"
            ),
            StatsError::Buffers(n) => write!(f, "stats exchange needs at least 2 buffers, got {n}"),
        }
    }
}

impl std::error::Error for StatsError {}

/// One histogram with fixed bounds, a saturation count and the exact max.
#[derive(Clone, Debug)]
pub struct Metric {
    hist: Histogram<u64>,
    saturated: u64,
    max: u64,
}

/// Percentiles of one [`Metric`], in nanoseconds.
#[derive(Copy, Clone, Debug, Default, PartialEq)]
pub struct MetricSummary {
    pub count: u64,
    pub p50_ns: u64,
    pub p99_ns: u64,
    pub p999_ns: u64,
    /// Exact maximum, including saturated values.
    pub max_ns: u64,
    pub mean_ns: f64,
    /// Values above the histogram's bound (recorded at the bound).
    pub saturated: u64,
}

impl Metric {
    /// A histogram tracking 1..=`max_ns` with `sigfig` significant digits. All its memory is
    /// allocated and written here (so it is resident, and locked under `mlockall`).
    pub fn new(name: &'static str, max_ns: u64, sigfig: u8) -> Result<Self, StatsError> {
        let mut hist = Histogram::new_with_bounds(1, max_ns.max(2), sigfig).map_err(|e| {
            StatsError::Bounds { metric: name, max_ns, sigfig, reason: format!("{e:?}") }
        })?;
        hist.auto(false);
        hist.reset(); // touches every counter page
        Ok(Metric { hist, saturated: 0, max: 0 })
    }

    /// Record one value. Never allocates: above the bound it is recorded at the bound and
    /// counted as saturated.
    #[inline]
    pub fn record(&mut self, ns: u64) {
        if ns > self.max {
            self.max = ns;
        }
        let high = self.hist.high();
        let v = if ns > high {
            self.saturated += 1;
            high
        } else {
            ns
        };
        if self.hist.record(v).is_err() {
            // Unreachable: v is within [0, high]. Count rather than lose it silently.
            self.saturated += 1;
        }
    }

    /// The histogram.
    pub fn histogram(&self) -> &Histogram<u64> {
        &self.hist
    }

    /// Values recorded.
    pub fn count(&self) -> u64 {
        self.hist.len()
    }

    /// Values above the bound.
    pub fn saturated(&self) -> u64 {
        self.saturated
    }

    /// The exact maximum recorded (0 if none).
    pub fn max_ns(&self) -> u64 {
        self.max
    }

    /// The upper bound tracked exactly.
    pub fn bound_ns(&self) -> u64 {
        self.hist.high()
    }

    /// The value at quantile `q` (0..=1), in ns.
    pub fn quantile_ns(&self, q: f64) -> u64 {
        if self.hist.is_empty() {
            0
        } else {
            self.hist.value_at_quantile(q).min(self.max)
        }
    }

    /// Forget everything (keeps the memory).
    pub fn reset(&mut self) {
        self.hist.reset();
        self.saturated = 0;
        self.max = 0;
    }

    /// Add `other` into `self` (same bounds; not for the RT thread).
    pub fn add(&mut self, other: &Metric) {
        let _ = self.hist.add(&other.hist);
        self.saturated += other.saturated;
        self.max = self.max.max(other.max);
    }

    /// p50/p99/p99.9/max.
    pub fn summary(&self) -> MetricSummary {
        MetricSummary {
            count: self.count(),
            p50_ns: self.quantile_ns(0.50),
            p99_ns: self.quantile_ns(0.99),
            p999_ns: self.quantile_ns(0.999),
            max_ns: self.max,
            mean_ns: if self.hist.is_empty() { 0.0 } else { self.hist.mean() },
            saturated: self.saturated,
        }
    }
}

/// What one cycle contributes.
#[derive(Copy, Clone, Debug, Default, PartialEq, Eq)]
pub struct CycleSample {
    /// Wake lateness ([`Tick::lateness_ns`]).
    pub lateness_ns: u64,
    /// Wake to end of the cycle's work.
    pub cycle_ns: u64,
    /// Time in bus transactions this cycle.
    pub bus_ns: u64,
    /// Periods skipped by this wake ([`Tick::skipped`]).
    pub skipped: u64,
}

impl CycleSample {
    /// The sample of `tick` with the cycle's measured cycle and bus times.
    #[inline]
    pub fn from_tick(tick: &Tick, cycle_ns: u64, bus_ns: u64) -> Self {
        CycleSample { lateness_ns: tick.lateness_ns, cycle_ns, bus_ns, skipped: tick.skipped }
    }
}

/// The three histograms of an interval (or of a whole run) and the overrun counts.
#[derive(Clone, Debug)]
pub struct CycleStats {
    pub lateness: Metric,
    pub cycle: Metric,
    pub bus: Metric,
    /// Cycles recorded.
    pub cycles: u64,
    /// Cycles whose wake skipped at least one period.
    pub overruns: u64,
    /// Periods skipped.
    pub skipped: u64,
    /// Interval number (1, 2, ... in publish order; 0 before the first publish).
    pub seq: u64,
}

/// Summary of a [`CycleStats`].
#[derive(Copy, Clone, Debug, Default, PartialEq)]
pub struct StatsSummary {
    pub seq: u64,
    pub cycles: u64,
    pub overruns: u64,
    pub skipped: u64,
    pub lateness: MetricSummary,
    pub cycle: MetricSummary,
    pub bus: MetricSummary,
}

fn ns_of(d: Duration) -> u64 {
    d.as_nanos().min(u64::MAX as u128) as u64
}

impl CycleStats {
    /// Empty statistics with `cfg`'s bounds, fully allocated.
    pub fn new(cfg: &StatsConfig) -> Result<Self, StatsError> {
        Ok(CycleStats {
            lateness: Metric::new("lateness", ns_of(cfg.lateness_max), cfg.sigfig)?,
            cycle: Metric::new("cycle", ns_of(cfg.cycle_max), cfg.sigfig)?,
            bus: Metric::new("bus", ns_of(cfg.bus_max), cfg.sigfig)?,
            cycles: 0,
            overruns: 0,
            skipped: 0,
            seq: 0,
        })
    }

    /// Record one cycle. Never allocates.
    #[inline]
    pub fn record(&mut self, s: &CycleSample) {
        self.lateness.record(s.lateness_ns);
        self.cycle.record(s.cycle_ns);
        self.bus.record(s.bus_ns);
        self.cycles += 1;
        if s.skipped > 0 {
            self.overruns += 1;
            self.skipped += s.skipped;
        }
    }

    /// Forget everything (keeps the memory).
    pub fn reset(&mut self) {
        self.lateness.reset();
        self.cycle.reset();
        self.bus.reset();
        self.cycles = 0;
        self.overruns = 0;
        self.skipped = 0;
    }

    /// Add `other` into `self` (not for the RT thread); `seq` becomes the newer one.
    pub fn add(&mut self, other: &CycleStats) {
        self.lateness.add(&other.lateness);
        self.cycle.add(&other.cycle);
        self.bus.add(&other.bus);
        self.cycles += other.cycles;
        self.overruns += other.overruns;
        self.skipped += other.skipped;
        self.seq = self.seq.max(other.seq);
    }

    /// p50/p99/p99.9/max of each metric and the counts.
    pub fn summary(&self) -> StatsSummary {
        StatsSummary {
            seq: self.seq,
            cycles: self.cycles,
            overruns: self.overruns,
            skipped: self.skipped,
            lateness: self.lateness.summary(),
            cycle: self.cycle.summary(),
            bus: self.bus.summary(),
        }
    }
}

/// The RT thread's side: records cycles, publishes interval snapshots.
pub struct StatsRecorder {
    current: Box<CycleStats>,
    full_tx: rtrb::Producer<Box<CycleStats>>,
    empty_rx: rtrb::Consumer<Box<CycleStats>>,
    seq: u64,
    deferred: u64,
}

/// The non-RT thread's side: receives snapshots, keeps the run's total.
pub struct StatsReader {
    full_rx: rtrb::Consumer<Box<CycleStats>>,
    empty_tx: rtrb::Producer<Box<CycleStats>>,
    total: CycleStats,
    last: Option<StatsSummary>,
}

/// Allocate every buffer of the exchange (`cfg.buffers` of them) and return both sides.
pub fn channel(cfg: StatsConfig) -> Result<(StatsRecorder, StatsReader), StatsError> {
    if cfg.buffers < 2 {
        return Err(StatsError::Buffers(cfg.buffers));
    }
    let (full_tx, full_rx) = rtrb::RingBuffer::new(cfg.buffers);
    let (mut empty_tx, empty_rx) = rtrb::RingBuffer::new(cfg.buffers);
    for _ in 1..cfg.buffers {
        let spare = Box::new(CycleStats::new(&cfg)?);
        if empty_tx.push(spare).is_err() {
            unreachable!("ring sized for every buffer");
        }
    }
    let current = Box::new(CycleStats::new(&cfg)?);
    let total = CycleStats::new(&cfg)?;
    Ok((
        StatsRecorder { current, full_tx, empty_rx, seq: 0, deferred: 0 },
        StatsReader { full_rx, empty_tx, total, last: None },
    ))
}

impl StatsRecorder {
    /// Record one cycle into the current interval. Never allocates, never blocks.
    #[inline]
    pub fn record(&mut self, s: CycleSample) {
        self.current.record(&s);
    }

    /// Hand the current interval to the reader and start a new one, if a spare buffer is back
    /// and the full ring has room; otherwise keep recording into the same interval (nothing is
    /// lost) and return false. Never allocates, frees or blocks.
    #[inline]
    pub fn publish(&mut self) -> bool {
        if self.full_tx.slots() == 0 {
            self.deferred += 1;
            return false;
        }
        let Ok(mut spare) = self.empty_rx.pop() else {
            self.deferred += 1;
            return false;
        };
        self.seq += 1;
        self.current.seq = self.seq;
        std::mem::swap(&mut self.current, &mut spare);
        // `spare` now holds the full interval. The slot was checked above and this is the only
        // producer, so the push succeeds. The Err arm is never taken; if it were, it keeps the
        // data and leaks the empty buffer rather than free memory on the RT thread.
        if let Err(rtrb::PushError::Full(back)) = self.full_tx.push(spare) {
            self.seq -= 1;
            std::mem::forget(std::mem::replace(&mut self.current, back));
            return false;
        }
        true
    }

    /// The interval being recorded.
    pub fn current(&self) -> &CycleStats {
        &self.current
    }

    /// Intervals published.
    pub fn published(&self) -> u64 {
        self.seq
    }

    /// `publish` calls that found no spare buffer (the reader was behind).
    pub fn deferred(&self) -> u64 {
        self.deferred
    }

    /// The unpublished interval, at the end of a run (off the cycle path: the caller frees it).
    pub fn into_current(mut self) -> Box<CycleStats> {
        self.seq += 1;
        self.current.seq = self.seq;
        self.current
    }
}

impl StatsReader {
    /// Take one published interval, if any: add it into the total, return the buffer to the RT
    /// side, and return the interval's summary.
    pub fn recv(&mut self) -> Option<StatsSummary> {
        self.recv_with(|s| s.summary())
    }

    /// Like [`StatsReader::recv`], but hand the interval's histograms to `f` first.
    pub fn recv_with<R>(&mut self, f: impl FnOnce(&CycleStats) -> R) -> Option<R> {
        let mut b = self.full_rx.pop().ok()?;
        let r = f(&b);
        self.last = Some(b.summary());
        self.total.add(&b);
        b.reset();
        // Capacity covers every buffer, so this cannot be full; if it were, `b` is freed here,
        // on the non-RT side, and the recorder merely keeps recording into its interval.
        let _ = self.empty_tx.push(b);
        Some(r)
    }

    /// Take every published interval now; returns how many.
    pub fn drain(&mut self) -> usize {
        let mut n = 0;
        while self.recv_with(|_| ()).is_some() {
            n += 1;
        }
        n
    }

    /// Add a final interval ([`StatsRecorder::into_current`]) into the total.
    pub fn absorb(&mut self, s: &CycleStats) {
        self.last = Some(s.summary());
        self.total.add(s);
    }

    /// Everything received since start.
    pub fn total(&self) -> &CycleStats {
        &self.total
    }

    /// The summary of the last interval received.
    pub fn last(&self) -> Option<&StatsSummary> {
        self.last.as_ref()
    }

    /// Whether the recorder is gone.
    pub fn is_abandoned(&self) -> bool {
        self.full_rx.is_abandoned()
    }
}
