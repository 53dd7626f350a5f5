//! `npidd --config DAEMON.toml [--port PATH] [--ipc-prefix NAME] [--run-on-start]`
//!
//! Threads: the RT thread (SCHED_FIFO, owns the bus and the cycle), the IPC thread (owns the
//! iceoryx2 ports), and the main thread (signals, startup handshake, exit). Exit codes: see
//! `npidd::exit` and the README.

use std::os::fd::AsRawFd;
use std::path::PathBuf;
use std::process::ExitCode;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{mpsc, Arc};
use std::time::Duration;

use clap::Parser;

use dynamixel::master::serial;
use dynamixel::{sequence, Master};
use ipc::{ControlRequest, ReferenceSpec, TripReason};
use npidd::config::DaemonConfig;
use npidd::exit;
use npidd::ipc_loop::{self, IpcPorts, IpcSetup};
use npidd::notify::Notifier;
use npidd::prefix_lock::PrefixLock;
use npidd::rt::{ring, stats, thread};
use npidd::rt_loop::{ActiveTrip, Exit, Health, RtPorts, Runner};
use npidd::trip_file::TripFile;

#[derive(Parser, Debug)]
#[command(name = "npidd", version, about = "Real-time NPID control daemon for Dynamixel actuators")]
struct Cli {
    /// Daemon config (TOML), e.g. config/npidd-sim.toml.
    #[arg(long)]
    config: PathBuf,
    /// Serial port, overriding bus.port.
    #[arg(long)]
    port: Option<PathBuf>,
    /// Service-name prefix, overriding ipc.prefix.
    #[arg(long)]
    ipc_prefix: Option<String>,
    /// Start the configured run as soon as the bus is up (development and tests).
    #[arg(long)]
    run_on_start: bool,
}

static SIGNALLED: AtomicBool = AtomicBool::new(false);

extern "C" fn on_signal(_: libc::c_int) {
    SIGNALLED.store(true, Ordering::Relaxed);
}

fn install_signals() {
    let action = nix::sys::signal::SigAction::new(
        nix::sys::signal::SigHandler::Handler(on_signal),
        nix::sys::signal::SaFlags::empty(),
        nix::sys::signal::SigSet::empty(),
    );
    // SIGHUP (the terminal that started it closed) and SIGQUIT also end in the safe state.
    for sig in [
        nix::sys::signal::Signal::SIGINT,
        nix::sys::signal::Signal::SIGTERM,
        nix::sys::signal::Signal::SIGHUP,
        nix::sys::signal::Signal::SIGQUIT,
    ] {
        // SAFETY: the handler only stores to an atomic.
        unsafe {
            let _ = nix::sys::signal::sigaction(sig, &action);
        }
    }
}

/// On USB adapters the FTDI latency timer (default 16 ms) ruins the loop: warn loudly.
fn check_latency_timer(port: &std::path::Path) {
    let Ok(real) = std::fs::canonicalize(port) else { return };
    let Some(name) = real.file_name().and_then(|n| n.to_str()) else { return };
    if !name.starts_with("ttyUSB") {
        return;
    }
    let p = format!("/sys/bus/usb-serial/devices/{name}/latency_timer");
    match std::fs::read_to_string(&p).ok().and_then(|s| s.trim().parse::<u32>().ok()) {
        Some(ms) if ms > 1 => tracing::warn!(
            "{p} is {ms} ms: every bus transaction can wait that long. Set it to 1 (ops/udev/99-dynamixel-latency.rules, or `echo 1 > {p}`)"
        ),
        Some(_) => tracing::info!("{p} is 1 ms"),
        None => tracing::warn!("cannot read {p}: check the FTDI latency timer by hand"),
    }
}

fn lock_port(fd: i32, port: &std::path::Path) -> Result<(), String> {
    // SAFETY: flock on an open descriptor.
    let r = unsafe { libc::flock(fd, libc::LOCK_EX | libc::LOCK_NB) };
    if r != 0 {
        return Err(format!(
            "{} is locked by another process (another npidd, or the supervisor making it safe)",
            port.display()
        ));
    }
    Ok(())
}

/// Opens and locks the bus port; the loop calls it again after an outage.
fn open_port(port: &std::path::Path, baud: u32) -> Result<tokio_serial::SerialStream, String> {
    let p = serial::open(&port.display().to_string(), baud)
        .map_err(|e| format!("{}: {e}", port.display()))?;
    lock_port(p.as_raw_fd(), port)?;
    check_latency_timer(port);
    Ok(p)
}

/// The trip file must be writable before anything moves: a trip that cannot be persisted would
/// be forgotten by a restart.
fn check_trip_file(path: Option<&std::path::Path>) -> Result<(), String> {
    let Some(p) = path else { return Ok(()) };
    let dir = p.parent().unwrap_or(std::path::Path::new("."));
    std::fs::create_dir_all(dir).map_err(|e| format!("cannot create {}: {e}", dir.display()))?;
    let probe = p.with_extension("probe");
    std::fs::write(&probe, b"").map_err(|e| format!("cannot write in {}: {e}", dir.display()))?;
    let _ = std::fs::remove_file(&probe);
    if p.exists() {
        std::fs::OpenOptions::new()
            .append(true)
            .open(p)
            .map_err(|e| format!("cannot write {}: {e}", p.display()))?;
    }
    Ok(())
}

enum Startup {
    Ready(String),
    Failed(u8, String),
}

fn main() -> ExitCode {
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env().unwrap_or_else(|_| "info".into()),
        )
        .with_writer(std::io::stderr)
        .init();
    let cli = Cli::parse();
    let mut cfg = match DaemonConfig::load(&cli.config) {
        Ok(c) => c,
        Err(e) => {
            eprintln!("npidd: {e}");
            return ExitCode::from(exit::CONFIG);
        }
    };
    if let Some(p) = cli.port {
        cfg.bus.port = p;
    }
    if let Some(p) = cli.ipc_prefix {
        if ipc::Services::new(&p).is_err() || p.is_empty() {
            eprintln!("npidd: --ipc-prefix `{p}`: not a valid service-name prefix");
            return ExitCode::from(exit::CONFIG);
        }
        cfg.ipc.prefix = p;
    }
    if cfg.bus.bus_watchdog == 0 {
        tracing::warn!(
            "bus.bus_watchdog = 0: the servos will NOT stop by themselves if npidd dies or hangs"
        );
    }
    for j in &cfg.joints {
        let want = j.model.spec().current_raw_per_nm();
        let have = j.controller.deploy.torque_to_current;
        if (have - want).abs() > 0.05 * want {
            tracing::warn!(joint = %j.name, "deploy.torque_to_current = {have} raw/(N*m), but a {} has {want:.1}: currents will be scaled wrongly", j.model);
        }
    }
    if let Err(e) = check_trip_file(cfg.trip_file.as_deref()) {
        eprintln!("npidd: {}: key `state.trip_file`: {e}", cfg.path.display());
        return ExitCode::from(exit::CONFIG);
    }
    // One daemon per prefix: claimed before any service is opened, held to the end.
    let lock_dir = cfg.lock_dir();
    let _prefix_lock = match PrefixLock::acquire(&lock_dir, &cfg.ipc.prefix) {
        Ok(l) => l,
        Err(e @ npidd::prefix_lock::LockError::Held { .. }) => {
            eprintln!("npidd: {e}");
            return ExitCode::from(exit::PREFIX_IN_USE);
        }
        Err(e) => {
            eprintln!("npidd: {}: key `ipc.lock_dir`: {e}", cfg.path.display());
            return ExitCode::from(exit::CONFIG);
        }
    };
    let trip_file = TripFile::new(cfg.trip_file.clone());
    let initial_trip = trip_file.load().map(|t| {
        tracing::warn!(
            "a trip persists from an earlier run ({}, joint `{}`, value {:?}); clear it to run",
            t.reason,
            t.joint,
            t.value
        );
        let joint =
            cfg.joints.iter().position(|j| j.name == t.joint).map_or(ipc::ALL_JOINTS, |k| k as u8);
        ActiveTrip {
            joint,
            reason: TripReason::from_name(&t.reason).unwrap_or(TripReason::Supervisor),
            value: t.value.unwrap_or(f64::NAN),
        }
    });
    install_signals();

    let run_on_start = if cli.run_on_start {
        let configs: Vec<_> = cfg.joints.iter().map(|j| j.controller.clone()).collect();
        let files: Vec<_> =
            cfg.joints.iter().map(|j| j.controller_path.display().to_string()).collect();
        match npidd::plan::plan_for(
            &configs,
            &files,
            &ControlRequest::start_run(0, ReferenceSpec::default()),
        ) {
            Ok(p) => Some(Box::new(p)),
            Err(e) => {
                eprintln!("npidd: --run-on-start: {}", e.detail);
                return ExitCode::from(exit::CONFIG);
            }
        }
    } else {
        None
    };

    // Rings between the threads, sized once.
    let (state_tx, state_rx) = ring::channel(4096);
    let (event_tx, event_rx) = ring::channel(256);
    let (reply_tx, reply_rx) = ring::channel(64);
    let (setpoint_tx, setpoint_rx) = ring::channel(256);
    let (cmd_tx, cmd_rx) = rtrb::RingBuffer::new(16);
    let (garbage_tx, garbage_rx) = rtrb::RingBuffer::new(16);
    let (rec, reader) = match stats::channel(stats::StatsConfig::default()) {
        Ok(x) => x,
        Err(e) => {
            eprintln!("npidd: timing statistics: {e}");
            return ExitCode::from(exit::RT);
        }
    };
    let health = Arc::new(Health::default());

    // The IPC thread opens its ports itself (they cannot move between threads).
    let setup = IpcSetup {
        prefix: cfg.ipc.prefix.clone(),
        joints: cfg.joints.iter().map(|j| j.name.clone()).collect(),
        configs: cfg.joints.iter().map(|j| j.controller.clone()).collect(),
        files: cfg.joints.iter().map(|j| j.controller_path.display().to_string()).collect(),
        trip_file,
        notifier: Notifier::from_env(),
    };
    let ipc_ports = IpcPorts {
        state_rx,
        event_rx,
        reply_rx,
        setpoint_tx,
        cmd_tx,
        garbage_rx,
        stats: reader,
        health: Arc::clone(&health),
    };
    let (ipc_ready_tx, ipc_ready_rx) = mpsc::channel::<Result<(), String>>();
    let ipc_thread = std::thread::Builder::new()
        .name("npidd-ipc".into())
        .spawn(move || match ipc_loop::open(&setup) {
            Ok(d) => {
                let _ = ipc_ready_tx.send(Ok(()));
                ipc_loop::run(d, setup, ipc_ports);
            }
            Err(e) => {
                let _ = ipc_ready_tx.send(Err(e));
            }
        })
        .expect("spawn the IPC thread");
    match ipc_ready_rx.recv() {
        Ok(Ok(())) => {}
        Ok(Err(e)) => {
            eprintln!("npidd: {e}");
            return ExitCode::from(exit::IPC);
        }
        Err(_) => {
            eprintln!("npidd: the IPC thread died at startup");
            return ExitCode::from(exit::IPC);
        }
    }

    let rt_ports = RtPorts {
        state_tx,
        event_tx,
        reply_tx,
        setpoint_rx,
        cmd_rx,
        garbage_tx,
        stats: rec,
        health: Arc::clone(&health),
    };
    let (startup_tx, startup_rx) = mpsc::channel::<Startup>();
    let rt_cfg = thread::RtConfig {
        priority: cfg.loop_.rt_priority as u8,
        cpus: cfg.loop_.cpu.into_iter().collect(),
        ..Default::default()
    };
    let cfg_rt = cfg.clone();
    let rt = thread::spawn(rt_cfg, move |_applied| {
        rt_main(cfg_rt, rt_ports, initial_trip, run_on_start, startup_tx)
    });
    let rt = match rt {
        Ok(t) => t,
        Err(e) => {
            eprintln!("npidd: cannot start the control thread: {e}");
            health.done.store(true, Ordering::Relaxed);
            let _ = ipc_thread.join();
            return ExitCode::from(exit::RT);
        }
    };
    let a = rt.applied();
    for w in &a.warnings {
        tracing::warn!("real-time: {w}");
    }
    tracing::info!(policy = ?a.policy, priority = a.priority, cpus = ?a.cpus, memory_locked = a.memory_locked, "control thread");

    let notifier = Notifier::from_env();
    let mut ready = false;
    let mut code = None;
    let mut link_seen = u8::MAX;
    while !rt.is_finished() {
        let link = health.link.load(Ordering::Relaxed);
        if ready && link != link_seen {
            link_seen = link;
            let s = if link == ipc::LinkState::Up as u8 {
                format!("STATUS=bus {} up", cfg.bus.port.display())
            } else {
                format!("STATUS=waiting for bus {} (reconnecting)", cfg.bus.port.display())
            };
            notifier.send(&s);
        }
        if SIGNALLED.load(Ordering::Relaxed) {
            health.stop.store(true, Ordering::Relaxed);
        }
        if ipc_thread.is_finished() && !health.stop.load(Ordering::Relaxed) {
            // Without its IPC thread nobody can see or command the loop: stop safely.
            tracing::error!("the IPC thread ended unexpectedly; stopping the control loop");
            health.stop.store(true, Ordering::Relaxed);
            code = Some(exit::IPC);
        }
        if !ready {
            match startup_rx.recv_timeout(Duration::from_millis(10)) {
                Ok(Startup::Ready(what)) => {
                    ready = true;
                    notifier.send("READY=1");
                    tracing::info!("ready: {what}; services under `{}/`", cfg.ipc.prefix);
                }
                Ok(Startup::Failed(c, why)) => {
                    eprintln!("npidd: {why}");
                    code = Some(c);
                }
                Err(_) => {}
            }
        } else {
            std::thread::sleep(Duration::from_millis(10));
        }
    }
    notifier.send("STOPPING=1");
    // A failure reported just before the thread ended must still be printed.
    while let Ok(m) = startup_rx.try_recv() {
        if let Startup::Failed(c, why) = m {
            eprintln!("npidd: {why}");
            code.get_or_insert(c);
        }
    }
    let rt_code = match rt.join() {
        Ok(Exit { code, message }) => {
            if let Some(m) = message {
                eprintln!("npidd: {m}");
            }
            code
        }
        Err(_) => {
            // The RT thread panicked: the Bus Watchdog stops the motor within its timeout; make
            // the actuator safe explicitly as well.
            tracing::error!("the control thread panicked; making the actuator safe");
            emergency_safe(&cfg);
            exit::PANIC
        }
    };
    health.done.store(true, Ordering::Relaxed);
    let _ = ipc_thread.join();
    ExitCode::from(code.unwrap_or(rt_code))
}

/// The RT thread's body: bus startup, then the loop.
fn rt_main(
    cfg: DaemonConfig,
    ports: RtPorts,
    trip: Option<ActiveTrip>,
    run_on_start: Option<Box<npidd::plan::RunPlan>>,
    startup: mpsc::Sender<Startup>,
) -> Exit {
    let runtime = match tokio::runtime::Builder::new_current_thread().enable_all().build() {
        Ok(r) => r,
        Err(e) => {
            let _ = startup.send(Startup::Failed(exit::RT, format!("runtime: {e}")));
            return Exit { code: exit::RT, message: None };
        }
    };
    let health = Arc::clone(&ports.health);
    let exit = runtime.block_on(async move {
        let (port, baud) = (cfg.bus.port.clone(), cfg.bus.baud);
        let opener = Box::new(move || open_port(&port, baud));
        let mut runner = Runner::new(cfg.clone(), opener, ports, trip);
        // An absent port or silent devices are not fatal: the loop reconnects with backoff.
        let what = match runner.connect().await {
            Ok(found) => found,
            Err(Some(e)) => {
                let _ = startup.send(Startup::Failed(e.code, e.message.unwrap_or_default()));
                return Exit { code: exit::WRONG_DEVICE, message: None };
            }
            Err(None) => {
                tracing::warn!(
                    "bus {} not reachable yet (absent, locked, or no answer from the joints): waiting for it, safe state pending",
                    cfg.bus.port.display()
                );
                format!("waiting for bus {}", cfg.bus.port.display())
            }
        };
        let _ = startup.send(Startup::Ready(what));
        runner.run(run_on_start).await
    });
    health.done.store(true, Ordering::Relaxed);
    exit
}

/// After a panic of the control thread: open the bus again and make every joint safe.
fn emergency_safe(cfg: &DaemonConfig) {
    let Ok(rt) = tokio::runtime::Builder::new_current_thread().enable_all().build() else { return };
    rt.block_on(async {
        let Ok(port) = serial::open(&cfg.bus.port.display().to_string(), cfg.bus.baud) else {
            return;
        };
        let mut m = Master::new(port, cfg.bus.baud);
        m.set_margin(Duration::from_secs_f64(cfg.bus.reply_margin_ms / 1000.0));
        for j in &cfg.joints {
            let _ = sequence::make_safe_retrying(&mut m, j.id, j.safe(), npidd::rt_loop::ATTEMPTS)
                .await;
        }
    });
}
