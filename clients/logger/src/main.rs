//! `npid-logger --ipc-prefix NAME [--joint J]... [--out DIR] [--config DAEMON.toml]`
//!
//! Subscribes to every joint's state and to the events and timing services under the prefix
//! (waiting for the daemon if it is not up yet) and records each run. Prints one line per event
//! on stdout: `attached prefix=P joints=a,b`, `run-started ...`, `run-finished ...`. On SIGINT or
//! SIGTERM it closes the runs being recorded (files written, marked incomplete) and exits 0.

use std::io::Write;
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use clap::Parser;
use ipc::{Client, EventSubscriber, Services, StateSubscriber, TimingSubscriber};
use logger::engine::{Engine, Note, Options};
use logger::split::EndCause;

#[derive(Parser, Debug)]
#[command(
    name = "npid-logger",
    version,
    about = "Records npidd runs: samples CSV, JSON summary and plots per run"
)]
struct Args {
    /// Service-name prefix of the daemon (default: the config's ipc.prefix, else `npid`).
    #[arg(long)]
    ipc_prefix: Option<String>,
    /// Joint to record (repeatable). Default: the config's joints, else every joint found under
    /// the prefix.
    #[arg(long = "joint")]
    joints: Vec<String>,
    /// Output folder; each run goes to DIR/<yyyymmdd-hhmmss>-r<run_id>/.
    #[arg(long, default_value = "runs")]
    out: PathBuf,
    /// The daemon config (its joints name the controller configs the metrics context and the
    /// plot's zeta0 come from). Without it they are inferred from the stream.
    #[arg(long)]
    config: Option<PathBuf>,
    /// Close a run that received no sample for this long (s).
    #[arg(long, default_value_t = 5.0)]
    stall_timeout: f64,
    /// Exit after this long (s); for tests and scripted captures.
    #[arg(long)]
    duration: Option<f64>,
}

static STOP: AtomicBool = AtomicBool::new(false);

extern "C" fn on_signal(_: libc::c_int) {
    STOP.store(true, Ordering::SeqCst);
}

fn install_signals() {
    for sig in [libc::SIGINT, libc::SIGTERM] {
        // SAFETY: the handler only stores to an atomic.
        unsafe {
            let mut sa: libc::sigaction = std::mem::zeroed();
            sa.sa_sigaction = on_signal as extern "C" fn(libc::c_int) as usize;
            sa.sa_flags = libc::SA_RESTART;
            libc::sigemptyset(&mut sa.sa_mask);
            libc::sigaction(sig, &sa, std::ptr::null_mut());
        }
    }
}

fn say(line: String) {
    let mut out = std::io::stdout().lock();
    let _ = writeln!(out, "{line}");
    let _ = out.flush();
}

fn report(engine: &mut Engine) {
    for n in engine.notes.drain(..) {
        match n {
            Note::Started { joint, run_id, dir } => say(format!("run-started joint={joint} run_id={run_id} dir={}", dir.display())),
            Note::Finished { joint, run_id, dir, samples, lost, complete, cause } => say(format!(
                "run-finished joint={joint} run_id={run_id} dir={} samples={samples} lost={} complete={complete} end={cause}",
                dir.display(),
                lost.map_or("unproven".to_string(), |l| l.to_string())
            )),
            Note::Error(e) => eprintln!("npid-logger: {e}"),
        }
    }
}

fn main() {
    let a = Args::parse();
    install_signals();
    let daemon = match &a.config {
        Some(p) => match logger::context::load(p) {
            Ok(d) => Some(d),
            Err(e) => {
                eprintln!("npid-logger: --config: {e}");
                std::process::exit(2);
            }
        },
        None => None,
    };
    let prefix = a
        .ipc_prefix
        .clone()
        .or_else(|| daemon.as_ref().map(|d| d.prefix.clone()))
        .unwrap_or_else(|| "npid".into());
    let services = match Services::new(&prefix) {
        Ok(s) => s,
        Err(e) => {
            eprintln!("npid-logger: --ipc-prefix {prefix}: {e}");
            std::process::exit(2);
        }
    };
    if !(a.stall_timeout.is_finite() && a.stall_timeout > 0.0) {
        eprintln!("npid-logger: --stall-timeout must be > 0");
        std::process::exit(2);
    }
    let node = match ipc::node::<ipc::Ipc>("npid-logger") {
        Ok(n) => n,
        Err(e) => {
            eprintln!("npid-logger: {e}");
            std::process::exit(1);
        }
    };
    let client = Client::new(&services, node);
    let t_start = Instant::now();
    let deadline = a.duration.map(|d| t_start + Duration::from_secs_f64(d.max(0.0)));
    let expired = || STOP.load(Ordering::SeqCst) || deadline.is_some_and(|d| Instant::now() >= d);

    // Joints: --joint, else the config's, else whatever the daemon has created (wait for it).
    let mut joints = a.joints.clone();
    if joints.is_empty() {
        if let Some(d) = &daemon {
            joints = d.joints.iter().map(|j| j.name.clone()).collect();
        }
    }
    while joints.is_empty() {
        if expired() {
            std::process::exit(0);
        }
        joints = client.joints().unwrap_or_default();
        if joints.is_empty() {
            std::thread::sleep(Duration::from_millis(50));
        }
    }
    if let Err(e) = std::fs::create_dir_all(&a.out) {
        eprintln!("npid-logger: {}: {e}", a.out.display());
        std::process::exit(1);
    }
    let opts = Options {
        prefix: prefix.clone(),
        out: a.out.clone(),
        daemon,
        stall_timeout: Duration::from_secs_f64(a.stall_timeout),
        end_grace: Duration::from_millis(500),
    };
    let mut engine = Engine::new(opts, &joints);

    // Subscribers open once the daemon created the services (retried every 50 ms).
    let mut states: Vec<Option<StateSubscriber>> = joints.iter().map(|_| None).collect();
    let mut events: Option<EventSubscriber> = None;
    let mut timing: Option<TimingSubscriber> = None;
    let mut attached = false;
    let mut last_try = Instant::now() - Duration::from_secs(1);
    let mut errors_reported = false;
    loop {
        if expired() {
            break;
        }
        let now = Instant::now();
        if !attached && now.duration_since(last_try) >= Duration::from_millis(50) {
            last_try = now;
            let mut errs = Vec::new();
            for (k, j) in joints.iter().enumerate() {
                if states[k].is_none() {
                    match client.state_subscriber(j) {
                        Ok(s) => states[k] = Some(s),
                        Err(e) => errs.push(e.to_string()),
                    }
                }
            }
            if events.is_none() {
                match client.events_subscriber() {
                    Ok(s) => events = Some(s),
                    Err(e) => errs.push(e.to_string()),
                }
            }
            if timing.is_none() {
                timing = client.timing_subscriber().ok();
            }
            attached = states.iter().all(Option::is_some) && events.is_some();
            if attached {
                say(format!("attached prefix={prefix} joints={}", joints.join(",")));
            } else if !errors_reported && t_start.elapsed() > Duration::from_secs(2) {
                eprintln!("npid-logger: waiting for the daemon: {}", errs.join("; "));
                errors_reported = true;
            }
        }
        // Events first: a RunEnded only closes its run after the grace period, so samples that
        // were published before it and are still queued are taken.
        if let Some(ev) = &events {
            loop {
                match ev.receive() {
                    Ok(Some(e)) => engine.on_event(e.payload()),
                    Ok(None) => break,
                    Err(e) => {
                        eprintln!("npid-logger: events: {e:?}");
                        break;
                    }
                }
            }
        }
        if let Some(tm) = &timing {
            while let Ok(Some(t)) = tm.receive() {
                engine.on_timing(*t.payload());
            }
        }
        for (k, sub) in states.iter().enumerate() {
            let Some(sub) = sub else { continue };
            loop {
                match sub.receive() {
                    Ok(Some(s)) => {
                        let st = *s.payload();
                        drop(s);
                        engine.on_state(k, &st);
                    }
                    Ok(None) => break,
                    Err(e) => {
                        eprintln!("npid-logger: state {}: {e:?}", joints[k]);
                        break;
                    }
                }
            }
        }
        engine.tick(Instant::now());
        report(&mut engine);
        std::thread::sleep(Duration::from_millis(5));
    }
    // Take what is still queued (events too: they may trail the states), then close the open
    // runs.
    if let Some(ev) = &events {
        while let Ok(Some(e)) = ev.receive() {
            engine.on_event(e.payload());
        }
    }
    for (k, sub) in states.iter().enumerate() {
        if let Some(sub) = sub {
            while let Ok(Some(s)) = sub.receive() {
                let st = *s.payload();
                drop(s);
                engine.on_state(k, &st);
            }
        }
    }
    engine.finish_all(EndCause::Signal);
    report(&mut engine);
}
