//! Wake-lateness benchmark of the RT loop (not a test; `ops/bench/jitter.sh` drives it and puts
//! it side by side with cyclictest).
//!
//! ```text
//! cargo bench -p npidd --bench jitter -- --mode rt|tokio --interval-us 1000 --seconds 10 \
//!     --priority 80 [--cpu N]
//! ```
//!
//! `rt`: our loop exactly as the daemon runs it: `rt::thread::spawn` (mlockall, SCHED_FIFO,
//! pre-faulted stack, PM QoS `/dev/cpu_dma_latency` 0 as cyclictest sets by default),
//! `Period::wait_next` (clock_nanosleep TIMER_ABSTIME), a state sample pushed
//! through an `rt::ring` to a non-RT consumer, `rt::stats` recording and publishing to a non-RT
//! reader. `tokio`: a current-thread tokio runtime on a thread with the same RT settings,
//! paced by `tokio::time::interval` (missed ticks skipped); lateness = now - the tick's
//! scheduled instant. Prints one `RESULT key=value ...` line; lateness in microseconds.

use npidd::rt::clock::Period;
use npidd::rt::stats::{self, CycleSample, CycleStats, StatsConfig};
use npidd::rt::{ring, thread};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::Duration;

mod common;

struct Args {
    mode: String,
    interval_us: u64,
    seconds: f64,
    priority: u8,
    cpu: Option<usize>,
}

fn parse() -> Args {
    let a = common::Args::parse(&["--mode", "--interval-us", "--seconds", "--priority", "--cpu"]);
    let a = Args {
        mode: a.string("--mode", "rt"),
        interval_us: a.or("--interval-us", 1000),
        seconds: a.or("--seconds", 5.0),
        priority: a.or("--priority", 80),
        cpu: a.get("--cpu").map(|c| c.parse().expect("--cpu")),
    };
    assert!(a.interval_us > 0 && a.seconds > 0.0);
    a
}

#[derive(Clone, Copy, Default)]
#[allow(dead_code)]
struct State {
    seq: u64,
    lateness_ns: u64,
    payload: [f64; 16],
}

fn rt_cfg(a: &Args) -> thread::RtConfig {
    thread::RtConfig {
        name: format!("jitter-{}", a.mode),
        priority: a.priority,
        cpus: a.cpu.into_iter().collect(),
        ..Default::default()
    }
}

fn run_rt(a: &Args, n: u64) -> (CycleStats, thread::Applied, u64) {
    let (mut state_tx, mut state_rx) = ring::channel::<State>(4096);
    let (mut rec, mut reader) = stats::channel(StatsConfig::default()).unwrap();
    let done = Arc::new(AtomicBool::new(false));
    let done2 = done.clone();
    // Non-RT side (SCHED_OTHER): drains states and stats snapshots every 10 ms, as IPC would.
    let ipc = std::thread::spawn(move || {
        let mut states = 0u64;
        loop {
            let finished = done2.load(Ordering::Acquire);
            while state_rx.pop().is_some() {
                states += 1;
            }
            reader.drain();
            if finished {
                break;
            }
            std::thread::sleep(Duration::from_millis(10));
        }
        (reader, states)
    });
    let interval = Duration::from_micros(a.interval_us);
    let publish_every = (100_000 / a.interval_us).max(1);
    let t = thread::spawn(rt_cfg(a), move |_| {
        let mut period = Period::new(interval).unwrap();
        loop {
            let tick = period.wait_next();
            state_tx.push(State {
                seq: tick.k,
                lateness_ns: tick.lateness_ns,
                payload: [tick.k as f64; 16],
            });
            let cycle_ns = period.now().saturating_sub(tick.woke);
            rec.record(CycleSample::from_tick(&tick, cycle_ns, 0));
            if tick.k.is_multiple_of(publish_every) {
                rec.publish();
            }
            if tick.k + 1 >= n {
                break;
            }
        }
        (rec.into_current(), state_tx.dropped())
    })
    .unwrap();
    let applied = t.applied().clone();
    let (last, dropped) = t.join().unwrap();
    done.store(true, Ordering::Release);
    let (mut reader, _states) = ipc.join().unwrap();
    reader.absorb(&last);
    (reader.total().clone(), applied, dropped)
}

fn run_tokio(a: &Args, n: u64) -> (CycleStats, thread::Applied, u64) {
    let interval = Duration::from_micros(a.interval_us);
    let t = thread::spawn(rt_cfg(a), move |_| {
        let mut s = CycleStats::new(&StatsConfig::default()).unwrap();
        let rt = tokio::runtime::Builder::new_current_thread().enable_time().build().unwrap();
        rt.block_on(async {
            let start = tokio::time::Instant::now() + interval;
            let mut iv = tokio::time::interval_at(start, interval);
            iv.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Skip);
            let mut k_prev: Option<u64> = None;
            loop {
                let scheduled = iv.tick().await;
                let now = tokio::time::Instant::now();
                let lateness = now.saturating_duration_since(scheduled).as_nanos() as u64;
                let k = (scheduled - start).as_nanos() as u64 / interval.as_nanos() as u64;
                let skipped = k_prev.map_or(k, |p| k.saturating_sub(p + 1));
                k_prev = Some(k);
                s.record(&CycleSample { lateness_ns: lateness, cycle_ns: 0, bus_ns: 0, skipped });
                if k + 1 >= n {
                    break;
                }
            }
        });
        s
    })
    .unwrap();
    let applied = t.applied().clone();
    (t.join().unwrap(), applied, 0)
}

fn main() {
    let a = parse();
    let n = ((a.seconds * 1e6) / a.interval_us as f64).ceil().max(1.0) as u64;
    let (s, applied, dropped) = match a.mode.as_str() {
        "rt" => run_rt(&a, n),
        "tokio" => run_tokio(&a, n),
        m => panic!("--mode rt|tokio, not {m}"),
    };
    for w in &applied.warnings {
        eprintln!("WARNING: {w}");
    }
    use common::kv;
    let extra = [
        kv("ring_drops", dropped),
        kv("policy", applied.policy),
        kv("priority", applied.priority),
        kv("memory_locked", applied.memory_locked),
        kv(
            "cpu_dma_latency_us",
            applied.cpu_dma_latency_us.map_or("none".to_string(), |v| v.to_string()),
        ),
        kv("cpus", format!("{:?}", applied.cpus)),
        kv("warnings", applied.warnings.len()),
    ];
    println!("{}", common::result_line(&a.mode, a.interval_us, &s, &extra));
}
