//! The daemon's own timing as a client sees it (not a test; `ops/bench/daemon-jitter.sh` and
//! `ops/bench/attach-churn.sh` drive it against npidd on dxl-sim).
//!
//! ```text
//! cargo bench -p npidd --bench daemon_probe -- --prefix P --interval-us 1000 --seconds 10 \
//!     [--joint wrist] [--warmup 2] [--poll-us 100] [--mode npidd] [--wait-s 60]
//! ```
//!
//! Subscribes to `P/joint/<joint>/state` and `P/timing`, waits until the joint's state says
//! `running`, lets `--warmup` seconds pass, then for `--seconds` records every state sample:
//!
//! - the cycle's own numbers carried by the sample: `wake_lateness_ns` (into the lateness
//!   histogram: the same quantity as `jitter`'s and cyclictest's), `cycle_time_ns`,
//!   `bus_time_ns`, and the increase of `skipped_periods` (an overrun when > 0);
//! - publish -> subscriber latency: CLOCK_MONOTONIC at receive minus `t_mono_ns` (the cycle's
//!   wake) = `pub_wake`, and minus `t_mono_ns + cycle_time_ns` (the cycle's end, when the sample
//!   enters the RT -> IPC ring) = `pub_end`. Includes up to `--poll-us` of this subscriber's own
//!   polling;
//! - `sched_*`: the lateness of only those wakes whose deadline was still ahead when the previous
//!   cycle's work ended (`t_mono_ns + cycle_time_ns` of the previous sample), i.e. the OS's wake
//!   latency proper, comparable to cyclictest's; `late_by_work` counts the other wakes, late
//!   because the previous cycle ran past this deadline (the cycle, not the scheduler);
//! - `seq` gaps (samples this subscriber lost: its queue overflowed) and samples not `running`;
//! - the daemon's `Timing` messages in the window: the median of their per-window p99 and p99.9,
//!   the largest max, and the increase of the daemon's cumulative `overruns` and `cycles`.
//!
//! Prints one `RESULT` line in `jitter`'s format (lateness fields first), `cycle_*`, `bus_*`,
//! `pub_wake_*`, `pub_end_*` and `timing_*` fields after. Exits 1 when the daemon never ran.

mod common;

use common::{kv, metric_fields, result_line, us};
use ipc::{Client, RunState, Services};
use npidd::rt::clock::MonoTime;
use npidd::rt::stats::{CycleSample, CycleStats, Metric, StatsConfig};
use std::time::{Duration, Instant};

fn median(mut v: Vec<i64>) -> i64 {
    if v.is_empty() {
        return 0;
    }
    v.sort_unstable();
    v[v.len() / 2]
}

fn main() {
    let a = common::Args::parse(&[
        "--prefix",
        "--joint",
        "--interval-us",
        "--seconds",
        "--warmup",
        "--poll-us",
        "--mode",
        "--wait-s",
    ]);
    let prefix = a.get("--prefix").expect("--prefix").to_string();
    let joint = a.string("--joint", "wrist");
    let interval_us: u64 = a.or("--interval-us", 1000);
    let seconds: f64 = a.or("--seconds", 10.0);
    let warmup: f64 = a.or("--warmup", 2.0);
    let poll = Duration::from_micros(a.or("--poll-us", 100));
    let mode = a.string("--mode", "npidd");
    let wait = Duration::from_secs_f64(a.or("--wait-s", 60.0));

    let services = Services::new(&prefix).expect("--prefix");
    let node = ipc::node::<ipc::Ipc>(&format!("bench-probe-{}", std::process::id()))
        .expect("iceoryx2 node");
    let client = Client::new(&services, node);
    let start = Instant::now();
    // The daemon creates its services one after the other: wait for both.
    let (state, timing) = loop {
        match client.state_subscriber(&joint).and_then(|s| Ok((s, client.timing_subscriber()?))) {
            Ok(st) => break st,
            Err(e) if start.elapsed() > wait => {
                eprintln!("daemon_probe: no state service under {prefix}: {e}");
                std::process::exit(1);
            }
            Err(_) => std::thread::sleep(Duration::from_millis(50)),
        }
    };

    // Wait for `running`, then the warm-up.
    let mut running_since: Option<Instant> = None;
    let mut last_timing: Option<ipc::Timing> = None;
    loop {
        while let Ok(Some(s)) = state.receive() {
            if running_since.is_none() && s.run_state() == Ok(RunState::Running) {
                running_since = Some(Instant::now());
            }
        }
        while let Ok(Some(t)) = timing.receive() {
            last_timing = Some(*t.payload());
        }
        match running_since {
            Some(t0) if t0.elapsed().as_secs_f64() >= warmup => break,
            None if start.elapsed() > wait => {
                eprintln!(
                    "daemon_probe: the joint {joint} under {prefix} never reported `running`"
                );
                std::process::exit(1);
            }
            _ => std::thread::sleep(Duration::from_millis(5)),
        }
    }

    let cfg = StatsConfig::default();
    let mut stats = CycleStats::new(&cfg).unwrap();
    let mut pub_wake = Metric::new("pub_wake", 1_000_000_000, 3).unwrap();
    let mut pub_end = Metric::new("pub_end", 1_000_000_000, 3).unwrap();
    let mut sched = Metric::new("sched", 1_000_000_000, 3).unwrap();
    let mut late_by_work = 0u64;
    let mut prev_end: Option<u64> = None;
    let (mut prev_seq, mut prev_skipped): (Option<u64>, Option<u32>) = (None, None);
    let (mut gaps, mut lost, mut not_running) = (0u64, 0u64, 0u64);
    let mut windows: Vec<ipc::Timing> = Vec::new();
    let baseline = last_timing;
    let end = Instant::now() + Duration::from_secs_f64(seconds);
    while Instant::now() < end {
        while let Ok(Some(sample)) = state.receive() {
            let now = MonoTime::now().as_nanos();
            let s = *sample.payload();
            drop(sample);
            pub_wake.record(now.saturating_sub(s.t_mono_ns));
            pub_end.record(now.saturating_sub(s.t_mono_ns + s.cycle_time_ns));
            if let Some(p) = prev_seq {
                if s.seq != p + 1 {
                    gaps += 1;
                    lost += s.seq.saturating_sub(p + 1);
                }
            }
            let lateness = s.wake_lateness_ns.max(0) as u64;
            let deadline = s.t_mono_ns.saturating_sub(lateness);
            match prev_end {
                Some(e) if prev_seq == Some(s.seq.wrapping_sub(1)) && e >= deadline => {
                    late_by_work += 1
                }
                Some(_) if prev_seq == Some(s.seq.wrapping_sub(1)) => sched.record(lateness),
                _ => {}
            }
            prev_end = Some(s.t_mono_ns + s.cycle_time_ns);
            prev_seq = Some(s.seq);
            let skipped = prev_skipped.map_or(0, |p| s.skipped_periods.saturating_sub(p)) as u64;
            prev_skipped = Some(s.skipped_periods);
            if s.run_state() != Ok(RunState::Running) {
                not_running += 1;
            }
            stats.record(&CycleSample {
                lateness_ns: lateness,
                cycle_ns: s.cycle_time_ns,
                bus_ns: s.bus_time_ns,
                skipped,
            });
        }
        while let Ok(Some(t)) = timing.receive() {
            windows.push(*t.payload());
        }
        std::thread::sleep(poll);
    }

    let first = baseline.or_else(|| windows.first().copied());
    let last = windows.last().copied();
    let (d_overruns, d_cycles) = match (first, last) {
        (Some(f), Some(l)) => {
            (l.overruns.saturating_sub(f.overruns), l.cycles.saturating_sub(f.cycles))
        }
        _ => (0, 0),
    };
    let mut extra = vec![kv("period_us", interval_us)];
    extra.extend(metric_fields("cycle", &stats.cycle));
    extra.extend(metric_fields("bus", &stats.bus));
    extra.extend(metric_fields("sched", &sched));
    extra.push(kv("late_by_work", late_by_work));
    extra.extend(metric_fields("pub_wake", &pub_wake));
    extra.extend(metric_fields("pub_end", &pub_end));
    extra.extend([
        kv("seq_gaps", gaps),
        kv("seq_lost", lost),
        kv("not_running", not_running),
        kv("timing_windows", windows.len()),
        kv(
            "timing_p99_med_us",
            us(median(windows.iter().map(|t| t.lateness_p99_ns).collect()).max(0) as u64),
        ),
        kv(
            "timing_p999_med_us",
            us(median(windows.iter().map(|t| t.lateness_p999_ns).collect()).max(0) as u64),
        ),
        kv(
            "timing_max_us",
            us(windows.iter().map(|t| t.lateness_max_ns).max().unwrap_or(0).max(0) as u64),
        ),
        kv(
            "timing_bus_p99_med_us",
            us(median(windows.iter().map(|t| t.bus_p99_ns as i64).collect()).max(0) as u64),
        ),
        kv("timing_overruns", d_overruns),
        kv("timing_cycles", d_cycles),
    ]);
    println!("{}", result_line(&mode, interval_us, &stats, &extra));
    if stats.cycles == 0 {
        std::process::exit(1);
    }
}
