//! Stats: bounded histograms saturate (counted, exact max kept); the double-buffered exchange
//! loses nothing, even while the reader is stalled.

use npidd::rt::stats::{self, CycleSample, Metric, StatsConfig, StatsError};
use std::time::Duration;

fn sample(lateness_ns: u64) -> CycleSample {
    CycleSample { lateness_ns, cycle_ns: lateness_ns / 2, bus_ns: 100, skipped: 0 }
}

#[test]
fn out_of_range_values_saturate_at_the_bound_and_are_counted() {
    let mut m = Metric::new("x", 1_000_000, 3).unwrap();
    for v in [0, 1, 10, 999_999, 1_000_000] {
        m.record(v);
    }
    assert_eq!(m.saturated(), 0);
    m.record(5_000_000);
    m.record(u64::MAX);
    assert_eq!(m.saturated(), 2);
    assert_eq!(m.count(), 7);
    assert_eq!(m.max_ns(), u64::MAX);
    assert!(m.histogram().max() >= 1_000_000 && m.histogram().max() <= 1_001_000);
    let s = m.summary();
    assert_eq!((s.count, s.saturated, s.max_ns), (7, 2, u64::MAX));
}

#[test]
fn quantiles_are_within_the_configured_precision() {
    let mut m = Metric::new("x", 1_000_000_000, 3).unwrap();
    for v in 1..=10_000u64 {
        m.record(v * 1000);
    }
    let s = m.summary();
    let close = |got: u64, want: u64| (got as f64 - want as f64).abs() <= want as f64 * 0.002;
    assert!(close(s.p50_ns, 5_000_000), "{s:?}");
    assert!(close(s.p99_ns, 9_900_000), "{s:?}");
    assert!(close(s.p999_ns, 9_990_000), "{s:?}");
    assert_eq!(s.max_ns, 10_000_000);
}

#[test]
fn bad_configs_are_refused() {
    assert_eq!(
        stats::channel(StatsConfig { buffers: 1, ..Default::default() }).err(),
        Some(StatsError::Buffers(1))
    );
    let e = stats::channel(StatsConfig { sigfig: 9, ..Default::default() }).err().unwrap();
    assert!(matches!(e, StatsError::Bounds { metric: "lateness", .. }), "{e}");
}

#[test]
fn a_stalled_reader_delays_snapshots_but_loses_no_sample() {
    let (mut rec, mut reader) =
        stats::channel(StatsConfig { buffers: 2, ..Default::default() }).unwrap();
    for i in 0..10 {
        rec.record(sample(1000 + i));
    }
    assert!(rec.publish(), "the one spare is available");
    for i in 0..10 {
        rec.record(sample(2000 + i));
    }
    // The reader has not returned the buffer: publish defers, recording goes on in place.
    assert!(!rec.publish());
    assert!(!rec.publish());
    assert_eq!(rec.deferred(), 2);
    assert_eq!(rec.current().cycles, 10);
    let first = reader.recv().unwrap();
    assert_eq!((first.seq, first.cycles, first.lateness.max_ns), (1, 10, 1009));
    assert!(reader.recv().is_none());
    for i in 0..5 {
        rec.record(sample(3000 + i));
    }
    assert!(rec.publish(), "spare returned by recv");
    let second = reader.recv().unwrap();
    assert_eq!((second.seq, second.cycles, second.lateness.max_ns), (2, 15, 3004));
    rec.record(sample(1));
    let last = rec.into_current();
    reader.absorb(&last);
    let total = reader.total();
    assert_eq!(total.cycles, 26);
    assert_eq!(total.lateness.count(), 26);
    assert_eq!(total.lateness.max_ns(), 3004);
    assert_eq!(total.seq, 3);
}

#[test]
fn overruns_and_skips_are_counted() {
    let (mut rec, mut reader) = stats::channel(StatsConfig::default()).unwrap();
    rec.record(CycleSample { skipped: 2, ..sample(10) });
    rec.record(CycleSample { skipped: 1, ..sample(10) });
    rec.record(sample(10));
    rec.publish();
    let s = reader.recv().unwrap();
    assert_eq!((s.cycles, s.overruns, s.skipped), (3, 2, 3));
}

#[test]
fn across_threads_the_totals_add_up() {
    const N: u64 = 200_000;
    let (mut rec, mut reader) = stats::channel(StatsConfig {
        lateness_max: Duration::from_millis(10),
        ..Default::default()
    })
    .unwrap();
    let rt = std::thread::spawn(move || {
        for i in 0..N {
            rec.record(sample(i % 20_000_000));
            if i % 1000 == 0 {
                rec.publish();
            }
        }
        rec.into_current()
    });
    let mut intervals = 0;
    while !rt.is_finished() {
        intervals += reader.drain();
        std::thread::yield_now();
    }
    let last = rt.join().unwrap();
    intervals += reader.drain();
    reader.absorb(&last);
    let t = reader.total();
    assert_eq!(t.cycles, N);
    assert_eq!(t.lateness.count(), N);
    assert_eq!(t.lateness.max_ns(), N - 1);
    assert_eq!(t.lateness.saturated(), 0);
    assert!(intervals > 0);
}
