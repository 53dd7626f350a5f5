//! The daemon's control cycle allocates nothing in steady state: the real Runner (bus read,
//! controller step, bus write, state publishing, stats) on its own thread against dxl-sim over
//! a PTY, with a counting allocator that counts only that thread's allocations.

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;
use std::time::Duration;

use dynamixel::master::serial;
use ipc::{ControlRequest, ReferenceSpec};
use npidd::config::DaemonConfig;
use npidd::rt::{ring, stats};
use npidd::rt_loop::{Health, RtPorts, Runner};
use system_tests::*;

struct Counting;
static ALLOCS: AtomicU64 = AtomicU64::new(0);
thread_local!(static COUNT_HERE: Cell<bool> = const { Cell::new(false) });

unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, l: Layout) -> *mut u8 {
        if COUNT_HERE.with(|c| c.get()) {
            ALLOCS.fetch_add(1, Ordering::Relaxed);
        }
        unsafe { System.alloc(l) }
    }
    unsafe fn dealloc(&self, p: *mut u8, l: Layout) {
        if COUNT_HERE.with(|c| c.get()) {
            ALLOCS.fetch_add(1, Ordering::Relaxed);
        }
        unsafe { System.dealloc(p, l) }
    }
    unsafe fn realloc(&self, p: *mut u8, l: Layout, n: usize) -> *mut u8 {
        if COUNT_HERE.with(|c| c.get()) {
            ALLOCS.fetch_add(1, Ordering::Relaxed);
        }
        unsafe { System.realloc(p, l, n) }
    }
}

#[global_allocator]
static A: Counting = Counting;

#[test]
fn steady_state_cycles_do_not_allocate() {
    steady_state(true);
}

/// Idle, stopped or tripped, the cycle reads the watch block and checks it for foreign writes
/// and motion every cycle: that path allocates nothing either.
#[test]
fn the_idle_watch_does_not_allocate() {
    steady_state(false);
}

/// The allocation counter is one per process: the two tests take turns.
static ONE_AT_A_TIME: std::sync::Mutex<()> = std::sync::Mutex::new(());

fn steady_state(run: bool) {
    let _turn = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    let scratch = Scratch::new(if run { "alloc" } else { "alloc-idle" });
    let sim = DxlSim::start(&scratch, &[]);
    let text = format!(
        "[bus]\nport = \"{}\"\nbaud = 1000000\nreply_margin_ms = 50.0\n[loop]\nrate_hz = 100.0\nmax_consecutive_overruns = 1000\n[[joint]]\nname = \"wrist\"\nid = 6\nmodel = \"XM430-W350\"\ncontroller = \"{}\"\nprecentre = false\n",
        sim.link.display(),
        repo("config/headline.toml").display()
    );
    let cfg = DaemonConfig::parse(&text, &scratch.path("npidd.toml")).unwrap();
    let configs: Vec<_> = cfg.joints.iter().map(|j| j.controller.clone()).collect();
    let files = vec!["headline".to_string()];
    let plan = npidd::plan::plan_for(
        &configs,
        &files,
        &ControlRequest::start_run(0, ReferenceSpec::default()),
    )
    .unwrap();

    let (state_tx, mut state_rx) = ring::channel(4096);
    let (event_tx, mut event_rx) = ring::channel(256);
    let (reply_tx, _reply_rx) = ring::channel(64);
    let (_setpoint_tx, setpoint_rx) = ring::channel(16);
    let (_cmd_tx, cmd_rx) = rtrb::RingBuffer::new(4);
    let (garbage_tx, _garbage_rx) = rtrb::RingBuffer::new(4);
    let (rec, mut reader) = stats::channel(stats::StatsConfig::default()).unwrap();
    let health = Arc::new(Health::default());
    let ports = RtPorts {
        state_tx,
        event_tx,
        reply_tx,
        setpoint_rx,
        cmd_rx,
        garbage_tx,
        stats: rec,
        health: Arc::clone(&health),
    };
    let port = sim.link.display().to_string();
    let rt = std::thread::spawn(move || {
        let runtime = tokio::runtime::Builder::new_current_thread().enable_all().build().unwrap();
        runtime.block_on(async move {
            let opener =
                Box::new(move || serial::open(&port, 1_000_000).map_err(|e| e.to_string()));
            let mut runner = Runner::new(cfg, opener, ports, None);
            runner.connect().await.unwrap();
            COUNT_HERE.with(|c| c.set(true));
            runner.run(run.then(|| Box::new(plan))).await
        })
    });
    // Consume like the IPC thread would, and sample the counter once the run is warm.
    let mut states = 0u64;
    let wait_cycles = |n: u64| {
        while health.cycles.load(Ordering::Relaxed) < n {
            std::thread::sleep(Duration::from_millis(5));
        }
    };
    let drain = |states: &mut u64,
                 state_rx: &mut ring::Consumer<_>,
                 event_rx: &mut ring::Consumer<_>,
                 reader: &mut stats::StatsReader| {
        while let Some(_s) = state_rx.pop() {
            *states += 1;
        }
        while event_rx.pop().is_some() {}
        reader.drain();
    };
    wait_cycles(100);
    drain(&mut states, &mut state_rx, &mut event_rx, &mut reader);
    let before = ALLOCS.load(Ordering::Relaxed);
    let c0 = health.cycles.load(Ordering::Relaxed);
    for n in [150, 200, 250, 300] {
        wait_cycles(n);
        drain(&mut states, &mut state_rx, &mut event_rx, &mut reader);
    }
    let after = ALLOCS.load(Ordering::Relaxed);
    let c1 = health.cycles.load(Ordering::Relaxed);
    health.stop.store(true, Ordering::Relaxed);
    assert_eq!(rt.join().unwrap().code, npidd::exit::OK);
    assert!(c1 - c0 >= 150);
    assert_eq!(
        after - before,
        0,
        "{} allocations in {} steady-state cycles",
        after - before,
        c1 - c0
    );
    assert!(states >= 200);
}
