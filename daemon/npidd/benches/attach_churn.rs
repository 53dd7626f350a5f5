//! Attach/detach churn against a running npidd (not a test; `ops/bench/attach-churn.sh` runs it
//! beside the daemon while `daemon_probe` measures the cycle).
//!
//! ```text
//! cargo bench -p npidd --bench attach_churn -- --prefix P --seconds 10 [--joint wrist] \
//!     [--rate-hz 20] [--fresh-node 1]
//! ```
//!
//! `--rate-hz` times a second: (with `--fresh-node 1`, the default, create a new iceoryx2 node,
//! which also runs iceoryx2's dead-node cleanup, as a client process starting would), open the
//! joint's state, the events and the timing services, create a subscriber on each, receive once
//! from each, and drop them all (the node too). Waits first (up to a minute) for the daemon's
//! services; stops after `--seconds` or on SIGTERM/SIGINT and prints
//! `RESULT mode=churn attaches=N errors=E rate_hz=R fresh_node=F`.

mod common;

use ipc::{Client, Services};
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

static STOP: AtomicBool = AtomicBool::new(false);

extern "C" fn on_signal(_: libc::c_int) {
    STOP.store(true, Ordering::Relaxed);
}

fn main() {
    let a = common::Args::parse(&["--prefix", "--joint", "--seconds", "--rate-hz", "--fresh-node"]);
    let prefix = a.get("--prefix").expect("--prefix").to_string();
    let joint = a.string("--joint", "wrist");
    let seconds: f64 = a.or("--seconds", 10.0);
    let rate: f64 = a.or("--rate-hz", 20.0);
    let fresh: u8 = a.or("--fresh-node", 1);
    let services = Services::new(&prefix).expect("--prefix");
    let name = format!("bench-churn-{}", std::process::id());
    let mut kept = if fresh == 0 {
        Some(Client::new(&services, ipc::node::<ipc::Ipc>(&name).expect("node")))
    } else {
        None
    };
    for sig in [libc::SIGTERM, libc::SIGINT] {
        // SAFETY: the handler only stores to an atomic.
        unsafe { libc::signal(sig, on_signal as *const () as libc::sighandler_t) };
    }
    {
        let probe = Client::new(&services, ipc::node::<ipc::Ipc>(&name).expect("node"));
        let t0 = Instant::now();
        while probe.state_subscriber(&joint).is_err() && !STOP.load(Ordering::Relaxed) {
            assert!(t0.elapsed() < Duration::from_secs(60), "no daemon under {prefix}");
            std::thread::sleep(Duration::from_millis(20));
        }
    }
    let period = Duration::from_secs_f64(1.0 / rate);
    let start = Instant::now();
    let (mut attaches, mut errors) = (0u64, 0u64);
    let mut next = start;
    while start.elapsed().as_secs_f64() < seconds && !STOP.load(Ordering::Relaxed) {
        let fresh_client;
        let client = match &mut kept {
            Some(c) => &*c,
            None => {
                fresh_client = Client::new(&services, ipc::node::<ipc::Ipc>(&name).expect("node"));
                &fresh_client
            }
        };
        let r = (|| -> Result<(), ipc::Error> {
            let s = client.state_subscriber(&joint)?;
            let e = client.events_subscriber()?;
            let t = client.timing_subscriber()?;
            let _ = s.receive();
            let _ = e.receive();
            let _ = t.receive();
            Ok(())
        })();
        match r {
            Ok(()) => attaches += 1,
            Err(e) => {
                if errors == 0 {
                    eprintln!("attach_churn: {e}");
                }
                errors += 1;
            }
        }
        next += period;
        if let Some(d) = next.checked_duration_since(Instant::now()) {
            std::thread::sleep(d);
        }
    }
    println!(
        "RESULT mode=churn attaches={attaches} errors={errors} rate_hz={rate} fresh_node={fresh}"
    );
}
