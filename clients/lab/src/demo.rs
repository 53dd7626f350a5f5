//! `npid demo [--duration S] [--out DIR] [--seed N]`: the headline experiment end to end on the
//! virtual actuator, with dxl-sim, npidd, npid-supervisor and npid-logger as separate processes
//! (the way a user runs the system on a robot, with dxl-sim in place of the servo).
//!
//! It builds the binaries it launches when they are missing next to itself (so `cargo run
//! --release --bin npid -- demo` works on a fresh clone), starts them on a private link and IPC
//! prefix, starts the run over the control service, shows progress from the state stream, waits
//! for the logger to close the run, and prints where the files are and the metrics table.
//! Ctrl-C stops the run and every process cleanly.

use std::error::Error;
use std::io::{BufRead, BufReader, Write};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc;
use std::time::{Duration, Instant};

use ipc::{Client, ControlKind, ControlRequest, EventKind, ReferenceSpec, RunState, Services};

#[derive(clap::Args)]
pub struct Args {
    /// Run length (s); the paper's runs are 300 s.
    #[arg(long, default_value_t = 300.0)]
    duration: f64,
    /// Output folder; each run goes to DIR/<run-id>/.
    #[arg(long, default_value = "runs")]
    out: PathBuf,
    /// Seed of the virtual actuator's measurement noise.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Controller config of the run.
    #[arg(long)]
    config: Option<PathBuf>,
}

const BINARIES: [(&str, &str); 4] = [
    ("dxl-sim", "plant"),
    ("npidd", "npidd"),
    ("npid-supervisor", "supervisor"),
    ("npid-logger", "logger"),
];

static INTERRUPTED: AtomicBool = AtomicBool::new(false);

extern "C" fn on_signal(_: libc::c_int) {
    INTERRUPTED.store(true, Ordering::Relaxed);
}

fn repo() -> PathBuf {
    PathBuf::from(concat!(env!("CARGO_MANIFEST_DIR"), "/../.."))
}

/// The folder of this executable (target/<profile>/), where the other binaries are built.
fn bin_dir() -> PathBuf {
    std::env::current_exe()
        .ok()
        .and_then(|p| p.parent().map(Path::to_path_buf))
        .unwrap_or_else(|| PathBuf::from("."))
}

/// Builds the launched binaries with the same profile as this one when any is missing.
fn ensure_binaries() -> Result<(), Box<dyn Error>> {
    let dir = bin_dir();
    let missing: Vec<&str> =
        BINARIES.iter().filter(|(b, _)| !dir.join(b).exists()).map(|(b, _)| *b).collect();
    if missing.is_empty() {
        return Ok(());
    }
    let release = dir.file_name().is_some_and(|n| n == "release");
    eprintln!("npid demo: building {} ...", missing.join(", "));
    let cargo = std::env::var("CARGO").unwrap_or_else(|_| "cargo".into());
    let mut cmd = Command::new(cargo);
    cmd.arg("build").arg("--manifest-path").arg(repo().join("Cargo.toml"));
    if release {
        cmd.arg("--release");
    }
    for (b, p) in BINARIES {
        cmd.args(["-p", p, "--bin", b]);
    }
    let status = cmd.status()?;
    if !status.success() {
        return Err(format!("building {} failed ({status})", missing.join(", ")).into());
    }
    Ok(())
}

struct Proc {
    name: &'static str,
    child: Child,
}

impl Proc {
    fn terminate(&mut self) {
        let _ = nix::sys::signal::kill(
            nix::unistd::Pid::from_raw(self.child.id() as i32),
            nix::sys::signal::Signal::SIGTERM,
        );
    }
    fn wait(&mut self, timeout: Duration) -> Option<std::process::ExitStatus> {
        let end = Instant::now() + timeout;
        loop {
            if let Ok(Some(s)) = self.child.try_wait() {
                return Some(s);
            }
            if Instant::now() > end {
                let _ = self.child.kill();
                return self.child.wait().ok();
            }
            std::thread::sleep(Duration::from_millis(20));
        }
    }
}

impl Drop for Proc {
    fn drop(&mut self) {
        if let Ok(None) = self.child.try_wait() {
            self.terminate();
            self.wait(Duration::from_secs(5));
        }
    }
}

/// Spawns with stdout lines forwarded to a channel (tagged with the process name).
fn spawn(
    name: &'static str,
    cmd: &mut Command,
    lines: &mpsc::Sender<(&'static str, String)>,
) -> Result<Proc, Box<dyn Error>> {
    let mut child = cmd
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .map_err(|e| format!("{name}: {e}"))?;
    for (pipe, is_err) in [
        (child.stdout.take().map(|p| Box::new(p) as Box<dyn std::io::Read + Send>), false),
        (child.stderr.take().map(|p| Box::new(p) as Box<dyn std::io::Read + Send>), true),
    ] {
        let Some(pipe) = pipe else { continue };
        let tx = lines.clone();
        std::thread::spawn(move || {
            for line in BufReader::new(pipe).lines().map_while(Result::ok) {
                let tagged = if is_err { format!("! {line}") } else { line };
                if tx.send((name, tagged)).is_err() {
                    break;
                }
            }
        });
    }
    Ok(Proc { name, child })
}

pub fn run(a: Args) -> Result<(), Box<dyn Error>> {
    if !(a.duration.is_finite() && a.duration > 0.0 && a.duration <= 86_400.0) {
        return Err(format!("--duration {}: outside (0, 86400] s", a.duration).into());
    }
    ensure_binaries()?;
    let controller = match &a.config {
        Some(c) => {
            std::fs::canonicalize(c).map_err(|e| format!("--config {}: {e}", c.display()))?
        }
        None => repo().join("config/headline.toml"),
    };
    // Validate it now, with the controller's own checks, before anything starts.
    let ctl_cfg = npid::config::Config::load(&controller)?;
    let bin = bin_dir();
    let scratch = std::env::temp_dir().join(format!("npid-demo-{}", std::process::id()));
    std::fs::create_dir_all(&scratch)?;
    std::fs::create_dir_all(&a.out).map_err(|e| format!("{}: {e}", a.out.display()))?;
    let out = std::fs::canonicalize(&a.out)?;
    let link = scratch.join("ttyDXL");
    let prefix = format!("demo-{}", std::process::id());
    let daemon_cfg = scratch.join("npidd.toml");
    std::fs::write(
        &daemon_cfg,
        format!(
            "# npid demo: config/npidd-sim.toml with a private link, prefix and trip file.\n[bus]\nport = \"{}\"\nbaud = 1000000\nreturn_delay = 0\nbus_watchdog = 10\nreply_margin_ms = 20.0\nmax_consecutive_errors = 10\n\n[loop]\nrt_priority = 80\nmax_consecutive_overruns = 5\n\n[ipc]\nprefix = \"{prefix}\"\n\n[state]\ntrip_file = \"{}\"\n\n[[joint]]\nname = \"wrist\"\nid = 6\nmodel = \"XM430-W350\"\ncontroller = \"{}\"\n",
            link.display(),
            scratch.join("trip.json").display(),
            controller.display()
        ),
    )?;
    // SAFETY: the handler only stores to an atomic.
    unsafe {
        let action = nix::sys::signal::SigAction::new(
            nix::sys::signal::SigHandler::Handler(on_signal),
            nix::sys::signal::SaFlags::empty(),
            nix::sys::signal::SigSet::empty(),
        );
        let _ = nix::sys::signal::sigaction(nix::sys::signal::Signal::SIGINT, &action);
        let _ = nix::sys::signal::sigaction(nix::sys::signal::Signal::SIGTERM, &action);
    }

    let (tx, rx) = mpsc::channel::<(&'static str, String)>();
    println!(
        "npid demo: {} s of {} on the virtual NED3 Pro wrist (dxl-sim, ID 6, seed {})",
        a.duration,
        controller.display(),
        a.seed
    );
    let mut sim = spawn(
        "dxl-sim",
        Command::new(bin.join("dxl-sim"))
            .arg("--link")
            .arg(&link)
            .arg("--config")
            .arg(repo().join("config/sim/wrist.toml"))
            .args(["--seed", &a.seed.to_string()]),
        &tx,
    )?;
    wait_for(&rx, "dxl-sim", "link=", Duration::from_secs(10)).ok_or("dxl-sim did not come up")?;
    let mut daemon =
        spawn("npidd", Command::new(bin.join("npidd")).arg("--config").arg(&daemon_cfg), &tx)?;
    let services = Services::new(&prefix)?;
    let client = Client::new(&services, ipc::node::<ipc::Ipc>("npid-demo")?);
    let up = Instant::now();
    while client.heartbeat_listener().is_err() {
        if let Ok(Some(s)) = daemon.child.try_wait() {
            drain(&rx);
            return Err(format!("npidd exited at startup ({s})").into());
        }
        if up.elapsed() > Duration::from_secs(20) {
            return Err("npidd's services did not appear within 20 s".into());
        }
        std::thread::sleep(Duration::from_millis(50));
    }
    let mut supervisor = spawn(
        "npid-supervisor",
        Command::new(bin.join("npid-supervisor")).arg("--config").arg(&daemon_cfg),
        &tx,
    )?;
    let mut logger = spawn(
        "npid-logger",
        Command::new(bin.join("npid-logger"))
            .arg("--config")
            .arg(&daemon_cfg)
            .arg("--out")
            .arg(&out),
        &tx,
    )?;
    wait_for(&rx, "npid-logger", "attached", Duration::from_secs(20))
        .ok_or("the logger did not attach")?;
    println!(
        "processes: dxl-sim {}, npidd {}, npid-supervisor {}, npid-logger {} (IPC prefix {prefix})",
        sim.child.id(),
        daemon.child.id(),
        supervisor.child.id(),
        logger.child.id()
    );

    let ctl = client.control_client()?;
    let mut spec = ReferenceSpec::default();
    spec.duration_s = a.duration;
    let r = client.request(&ctl, ControlRequest::start_run(1, spec), Duration::from_secs(30))?;
    if r.ok == 0 {
        return Err(format!("the daemon refused the run: {:?}: {}", r.refusal(), r.detail()).into());
    }
    let run_id = r.run_id;
    let state = client.state_subscriber("wrist")?;
    let events = client.events_subscriber()?;
    let started = Instant::now();
    let mut last_print = Instant::now();
    let (mut received, mut last_seq, mut gaps) = (0u64, 0u64, 0u64);
    let mut latest: Option<ipc::State> = None;
    let mut outcome = "ended";
    let mut trip_text = String::new();
    'run: loop {
        while let Ok(Some(s)) = state.receive() {
            let s = *s.payload();
            if last_seq != 0 && s.seq != last_seq + 1 {
                gaps += s.seq.saturating_sub(last_seq + 1);
            }
            last_seq = s.seq;
            received += 1;
            latest = Some(s);
        }
        while let Ok(Some(e)) = events.receive() {
            match e.kind() {
                Ok(EventKind::RunEnded) if e.run_id == run_id => break 'run,
                Ok(EventKind::GuardTrip) => {
                    outcome = "tripped";
                    trip_text = e.detail().to_string();
                    break 'run;
                }
                _ => {}
            }
        }
        while let Ok((who, line)) = rx.try_recv() {
            if who == "npid-supervisor" && (line.contains("breach") || line.contains("dead"))
                || line.starts_with("! ") && line.contains("ERROR")
            {
                println!("[{who}] {line}");
            }
        }
        if INTERRUPTED.load(Ordering::Relaxed) {
            println!("\ninterrupted: stopping the run");
            let _ = client.request(
                &ctl,
                ControlRequest::new(ControlKind::Stop, 2),
                Duration::from_secs(10),
            );
            outcome = "interrupted";
            break;
        }
        if let Ok(Some(s)) = daemon.child.try_wait() {
            return Err(format!("npidd exited during the run ({s})").into());
        }
        if last_print.elapsed() >= Duration::from_secs(1) {
            last_print = Instant::now();
            if let Some(s) = latest {
                print!(
                    "\r  t = {:6.1} / {:.0} s  e = {:+6.2} deg  zeta = {:.3}  current = {:+4} raw  lateness = {:5.0} us  samples {} lost {}   ",
                    s.t_run_s,
                    a.duration,
                    s.e_rad.to_degrees(),
                    s.zeta,
                    s.goal_current_register,
                    s.wake_lateness_ns as f64 / 1e3,
                    received,
                    gaps
                );
                let _ = std::io::stdout().flush();
            }
        }
        if started.elapsed().as_secs_f64() > a.duration + 120.0 {
            return Err("the run did not end in time".into());
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    println!();
    if latest.is_some_and(|s| s.run_state == RunState::Tripped as u8) || outcome == "tripped" {
        println!("guard trip: {trip_text}");
    }
    // The logger closes the run (files written) shortly after the run ends.
    let finished = wait_for(&rx, "npid-logger", "run-finished", Duration::from_secs(30));
    for p in [&mut logger, &mut supervisor, &mut daemon] {
        p.terminate();
    }
    for p in [&mut logger, &mut supervisor, &mut daemon] {
        let s = p.wait(Duration::from_secs(10));
        if !s.is_some_and(|s| s.success()) {
            eprintln!("npid demo: {} exited with {s:?}", p.name);
        }
    }
    sim.terminate();
    sim.wait(Duration::from_secs(5));
    let _ = std::fs::remove_dir_all(&scratch);
    let finished = finished.ok_or("the logger did not report the finished run")?;
    let dir = finished
        .split_whitespace()
        .find_map(|w| w.strip_prefix("dir="))
        .map(PathBuf::from)
        .ok_or("the logger did not say where the run is")?;
    // The effective configuration, software version and seed beside the logger's files.
    std::fs::write(dir.join("controller.toml"), ctl_cfg.to_toml_string())?;
    let meta = serde_json::json!({
        "tool": "npid demo",
        "version": env!("CARGO_PKG_VERSION"),
        "git": option_env!("NPID_GIT_REV"),
        "seed": a.seed,
        "duration_s": a.duration,
        "controller_config": controller.display().to_string(),
        "plant": "config/plant/ned3pro-wrist.toml (dxl-sim, config/sim/wrist.toml)",
        "run_id": run_id,
        "outcome": outcome,
        "samples_seen_by_demo": received,
        "gaps_seen_by_demo": gaps,
    });
    std::fs::write(dir.join("run.json"), serde_json::to_string_pretty(&meta)? + "\n")?;
    let summary: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("summary.json"))?)?;
    println!("run {run_id} {outcome}; files in {}:", dir.display());
    for f in [
        "samples.csv",
        "summary.json",
        "overview.png",
        "overview.svg",
        "controller.toml",
        "run.json",
    ] {
        println!("  {}", dir.join(f).display());
    }
    print_table(&summary);
    Ok(())
}

fn wait_for(
    rx: &mpsc::Receiver<(&'static str, String)>,
    who: &str,
    what: &str,
    timeout: Duration,
) -> Option<String> {
    let end = Instant::now() + timeout;
    while let Some(left) = end.checked_duration_since(Instant::now()) {
        match rx.recv_timeout(left) {
            Ok((w, line)) if w == who && line.contains(what) => return Some(line),
            Ok((w, line))
                if line.starts_with("! ")
                    && !line.contains("Config::global_config")
                    && !line.contains("No config file") =>
            {
                eprintln!("[{w}] {}", &line[2..])
            }
            Ok(_) => {}
            Err(_) => return None,
        }
    }
    None
}

fn drain(rx: &mpsc::Receiver<(&'static str, String)>) {
    while let Ok((w, line)) = rx.try_recv() {
        eprintln!("[{w}] {line}");
    }
}

/// The paper's Table 3 columns, from the logger's summary, beside the published headline run.
fn print_table(s: &serde_json::Value) {
    let m = &s["metrics"];
    let f = |k: &str| m[k].as_f64().map_or("-".into(), |v| format!("{v:.3}"));
    let published = [
        ("mae_deg", 1.054),
        ("rmse_deg", 1.283),
        ("p95_deg", 2.145),
        ("max_deg", 6.530),
        ("u_sat_ratio", 0.012),
        ("zeta_growth", 0.194),
    ];
    println!("\n{:<16}{:>12}{:>22}", "metric", "this run", "published (hardware)");
    for (k, p) in published {
        println!("{k:<16}{:>12}{p:>22.3}", f(k));
    }
    for k in ["effort_ratio", "span_ratio", "amplitude_ratio", "phase_lag_deg", "correlation"] {
        println!("{k:<16}{:>12}", f(k));
    }
    let t = &s["timing"]["wake_lateness_ns"];
    if let (Some(p50), Some(p99), Some(max)) =
        (t["p50"].as_f64(), t["p99"].as_f64(), t["max"].as_f64())
    {
        println!("{:<16}{:>12}", "lateness p50", format!("{:.0} us", p50 / 1e3));
        println!("{:<16}{:>12}", "lateness p99", format!("{:.0} us", p99 / 1e3));
        println!("{:<16}{:>12}", "lateness max", format!("{:.0} us", max / 1e3));
    }
    println!("{:<16}{:>12}", "samples lost", s["lost"].to_string());
}
