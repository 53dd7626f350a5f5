//! Zero allocations (and frees) per cycle on the RT thread after start: `wait_next`, stats
//! `record` and `publish`, state push, setpoint pop, counted by a per-thread counting global
//! allocator. Never gated on timing: overruns on this VM are fine, only the counts are asserted.

use npidd::rt::clock::Period;
use npidd::rt::{ring, stats, thread};
use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::Duration;

struct Counting;

thread_local! {
    // Per thread, so the harness, the reader thread and parallel tests are not counted.
    static ALLOCS: Cell<usize> = const { Cell::new(0) };
    static FREES: Cell<usize> = const { Cell::new(0) };
}

unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, l: Layout) -> *mut u8 {
        let _ = ALLOCS.try_with(|c| c.set(c.get() + 1));
        unsafe { System.alloc(l) }
    }
    unsafe fn alloc_zeroed(&self, l: Layout) -> *mut u8 {
        let _ = ALLOCS.try_with(|c| c.set(c.get() + 1));
        unsafe { System.alloc_zeroed(l) }
    }
    unsafe fn dealloc(&self, p: *mut u8, l: Layout) {
        let _ = FREES.try_with(|c| c.set(c.get() + 1));
        unsafe { System.dealloc(p, l) }
    }
    unsafe fn realloc(&self, p: *mut u8, l: Layout, n: usize) -> *mut u8 {
        let _ = ALLOCS.try_with(|c| c.set(c.get() + 1));
        unsafe { System.realloc(p, l, n) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

fn counts() -> (usize, usize) {
    (ALLOCS.with(|c| c.get()), FREES.with(|c| c.get()))
}

#[derive(Clone, Copy, Default)]
#[allow(dead_code)]
struct State {
    seq: u64,
    lateness_ns: u64,
    q: [f64; 8],
}

#[derive(Clone, Copy)]
struct Setpoint {
    q: f64,
}

#[test]
fn rt_cycle_does_not_allocate_after_start() {
    const WARMUP: u64 = 20;
    const CYCLES: u64 = 2000;
    let (mut state_tx, mut state_rx) = ring::channel::<State>(256);
    let (mut sp_tx, mut sp_rx) = ring::channel::<Setpoint>(16);
    let (mut rec, mut reader) = stats::channel(stats::StatsConfig::default()).unwrap();
    let done = Arc::new(AtomicBool::new(false));

    // The non-RT side: drains states, sends setpoints, receives stats snapshots.
    let done2 = done.clone();
    let ipc = std::thread::spawn(move || {
        let (mut states, mut snaps) = (0u64, 0u64);
        while !done2.load(Ordering::Acquire) {
            while state_rx.pop().is_some() {
                states += 1;
            }
            if reader.recv().is_some() {
                snaps += 1;
            }
            sp_tx.push(Setpoint { q: states as f64 });
            std::thread::sleep(Duration::from_millis(1));
        }
        (states, snaps, reader)
    });

    let cfg = thread::RtConfig { name: "rt-alloc".into(), ..Default::default() };
    let rt = thread::spawn(cfg, move |_| {
        let mut period = Period::new(Duration::from_micros(250)).unwrap();
        let mut acc = 0.0;
        let mut extras = 0u64;
        let mut run = |period: &mut Period, n: u64| {
            for _ in 0..n {
                let tick = period.wait_next();
                let t_bus = period.now();
                if let Some((sp, _older)) = sp_rx.pop_latest() {
                    acc += sp.q;
                }
                let bus_ns = period.now().saturating_sub(t_bus);
                let mut q = [0.0; 8];
                q[0] = acc;
                state_tx.push(State { seq: tick.k, lateness_ns: tick.lateness_ns, q });
                let cycle_ns = period.now().saturating_sub(tick.woke);
                rec.record(stats::CycleSample::from_tick(&tick, cycle_ns, bus_ns));
                if tick.k % 100 == 0 {
                    // Out of range on purpose: saturates, must not allocate either.
                    rec.record(stats::CycleSample {
                        lateness_ns: u64::MAX / 2,
                        cycle_ns: 5_000_000_000,
                        bus_ns: 0,
                        skipped: 3,
                    });
                    extras += 1;
                }
                if tick.k % 50 == 0 {
                    rec.publish();
                }
                let _ = period.overrun_tripped(1000);
            }
        };
        run(&mut period, WARMUP);
        let before = counts();
        run(&mut period, CYCLES);
        let after = counts();
        std::hint::black_box(acc);
        (
            after.0 - before.0,
            after.1 - before.1,
            rec,
            state_tx.pushed() + state_tx.dropped(),
            extras,
        )
    })
    .unwrap();
    for w in &rt.applied().warnings {
        eprintln!("RT warning (test still valid): {w}");
    }
    let (allocs, frees, rec, offered, extras) = rt.join().unwrap();
    done.store(true, Ordering::Release);
    let (states, snaps, mut reader) = ipc.join().unwrap();
    assert_eq!(allocs, 0, "{allocs} allocations in {CYCLES} RT cycles");
    assert_eq!(frees, 0, "{frees} frees in {CYCLES} RT cycles");
    assert_eq!(offered, WARMUP + CYCLES);
    assert!(states > 0 && snaps > 0, "the other side saw states {states} and snapshots {snaps}");
    // Nothing recorded was lost in the stats exchange.
    reader.drain();
    let last = rec.into_current();
    reader.absorb(&last);
    let total = reader.total();
    assert_eq!(total.cycles, WARMUP + CYCLES + extras);
    assert_eq!(total.lateness.count(), total.cycles);
    // Each extra sample saturates; a real wake later than 1 s would too (not asserted against).
    assert!(extras > 0 && total.lateness.saturated() >= extras);
    assert!(total.cycle.saturated() >= extras);
    assert_eq!(total.lateness.max_ns(), u64::MAX / 2, "the exact max survives saturation");
}

#[test]
fn the_counter_counts() {
    // Guard against a vacuous pass: an allocation on this thread is seen.
    let before = counts();
    let v: Vec<u64> = std::hint::black_box(vec![1; 16]);
    drop(v);
    let after = counts();
    assert!(after.0 > before.0 && after.1 > before.1);
}
