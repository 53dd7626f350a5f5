//! `npid-supervisor --ipc-prefix NAME [--config DAEMON.toml] [--port PATH --baud B --id N ...]
//! [--metrics 127.0.0.1:PORT] [thresholds...]`

use std::net::SocketAddr;
use std::path::PathBuf;
use std::process::ExitCode;
use std::sync::{Arc, Mutex};
use std::time::Duration;

use clap::Parser;

use supervisor::limits::{
    check_range, default_daemon_nodes, BusSettings, JointLimits, Settings, SettingsError,
    Thresholds,
};
use supervisor::metrics::{self, Metrics};
use supervisor::run::{install_signal_handlers, Options, Supervisor};

#[derive(Parser, Debug)]
#[command(
    name = "npid-supervisor",
    version,
    about = "Independent guard, timing and liveness watch over npidd; stops a run on a breach, makes the bus safe when the daemon is dead"
)]
struct Cli {
    /// Service-name prefix (as npidd's --ipc-prefix); default: the config's ipc.prefix, else npid.
    #[arg(long)]
    ipc_prefix: Option<String>,
    /// The daemon config (bus, joints, guards, loop rate).
    #[arg(long)]
    config: Option<PathBuf>,
    /// Serial port (overrides bus.port).
    #[arg(long)]
    port: Option<PathBuf>,
    /// Baud rate (overrides bus.baud).
    #[arg(long)]
    baud: Option<u32>,
    /// Joint name, with --config: restricts to these; without: the joints (paired with --id).
    #[arg(long = "joint")]
    joints: Vec<String>,
    /// Device ID per joint (without --config; with it, overrides the IDs in order).
    #[arg(long = "id")]
    ids: Vec<u8>,
    /// Prometheus endpoint, e.g. 127.0.0.1:9108 (loopback only unless --metrics-allow-remote).
    #[arg(long)]
    metrics: Option<SocketAddr>,
    #[arg(long)]
    metrics_allow_remote: bool,
    /// Loop rate (Hz) of the daemon (default: the config's; 24 without one).
    #[arg(long)]
    rate_hz: Option<f64>,
    /// Position guard centre (deg), for every joint.
    #[arg(long)]
    centre_deg: Option<f64>,
    /// Slack added to the position limit while the centre is the configured one (deg).
    #[arg(long)]
    centre_slack_deg: Option<f64>,
    #[arg(long)]
    q_abs_guard_deg: Option<f64>,
    #[arg(long)]
    velocity_abs_max_rad_s: Option<f64>,
    #[arg(long)]
    current_abs_max_raw: Option<f64>,
    #[arg(long)]
    zeta_abs_max: Option<f64>,
    /// A run with no new sample for this many periods is stale.
    #[arg(long)]
    stale_periods: Option<u32>,
    /// Wake lateness above this is late (ms).
    #[arg(long)]
    lateness_ms: Option<f64>,
    /// This many late samples within --window is a breach.
    #[arg(long)]
    lateness_count: Option<u32>,
    /// Sliding window (samples).
    #[arg(long)]
    window: Option<u32>,
    /// This many skipped periods within --window is a breach.
    #[arg(long)]
    overrun_count: Option<u32>,
    /// An unanswered Stop after this long means a dead daemon (ms).
    #[arg(long)]
    stop_timeout_ms: Option<f64>,
    /// Heartbeat deadline (ms; default the service's 500).
    #[arg(long)]
    heartbeat_deadline_ms: Option<f64>,
    /// Main loop tick (ms).
    #[arg(long)]
    poll_ms: Option<f64>,
    /// Reply margin of the take-over's bus transactions (ms).
    #[arg(long)]
    reply_margin_ms: Option<f64>,
    /// Node names identifying the daemon (default npidd and npid-ipc-fake).
    #[arg(long = "daemon-node")]
    daemon_nodes: Vec<String>,
    /// Report a dead daemon but never open the bus.
    #[arg(long)]
    no_takeover: bool,
    /// Exit after the first take-over: 0 every joint safe, 3 a joint failed, 4 port locked/unusable.
    #[arg(long)]
    exit_after_takeover: bool,
    /// Publish findings on the events service (GuardTrip, reason Supervisor, seq 0).
    #[arg(long)]
    publish_events: bool,
}

fn ms(key: &str, v: f64, lo: f64, hi: f64) -> Result<Duration, SettingsError> {
    Ok(Duration::from_secs_f64(check_range(key, v, lo, hi)? * 1e-3))
}

fn settings(cli: &Cli) -> Result<Settings, String> {
    let mut s = if let Some(path) = &cli.config {
        let c = npidd::config::DaemonConfig::load(path).map_err(|e| e.to_string())?;
        let mut s = Settings::from_daemon_config(&c);
        if !cli.joints.is_empty() {
            if let Some(j) = cli.joints.iter().find(|j| !s.joints.iter().any(|x| &x.name == *j)) {
                return Err(format!("--joint {j}: not a joint of {}", path.display()));
            }
            s.joints.retain(|j| cli.joints.contains(&j.name));
        }
        if !cli.ids.is_empty() {
            if cli.ids.len() != s.joints.len() {
                return Err(format!(
                    "--id given {} times for {} joints",
                    cli.ids.len(),
                    s.joints.len()
                ));
            }
            for (j, id) in s.joints.iter_mut().zip(&cli.ids) {
                j.id = *id;
            }
        }
        s
    } else {
        let names =
            if cli.joints.is_empty() { vec!["wrist".to_string()] } else { cli.joints.clone() };
        if !cli.ids.is_empty() && cli.ids.len() != names.len() {
            return Err(format!(
                "--id given {} times for {} joints (--joint)",
                cli.ids.len(),
                names.len()
            ));
        }
        let rate = cli.rate_hz.unwrap_or(24.0);
        check_range("rate_hz", rate, 0.1, 10_000.0).map_err(|e| e.to_string())?;
        let joints = names
            .iter()
            .enumerate()
            .map(|(k, n)| JointLimits {
                name: n.clone(),
                id: cli.ids.get(k).copied().unwrap_or(1),
                centre_rad: cli.centre_deg.unwrap_or(0.0).to_radians(),
                centre_slack_deg: 0.0,
                centre_from_run_start: false,
                q_abs_guard_deg: None,
                velocity_abs_max_rad_s: None,
                current_abs_max_raw: None,
                zeta_abs_max: None,
                safe: dynamixel::sequence::SafeState::TorqueOff,
            })
            .collect();
        if cli.q_abs_guard_deg.is_some() && cli.centre_deg.is_none() {
            return Err("--q-abs-guard-deg without --config needs --centre-deg".into());
        }
        Settings {
            prefix: "npid".into(),
            joints,
            thresholds: Thresholds::defaults(rate, 5),
            bus: cli.port.as_ref().map(|p| BusSettings {
                port: p.clone(),
                baud: cli.baud.unwrap_or(1_000_000),
                margin: Duration::from_millis(20),
                lock_dir: npidd::prefix_lock::resolve_dir(None),
            }),
            daemon_nodes: default_daemon_nodes(),
        }
    };
    if let Some(p) = &cli.ipc_prefix {
        s.prefix = p.clone();
    }
    if let Some(b) = &mut s.bus {
        if let Some(p) = &cli.port {
            b.port = p.clone();
        }
        if let Some(baud) = cli.baud {
            b.baud = baud;
        }
        if let Some(m) = cli.reply_margin_ms {
            b.margin = ms("reply_margin_ms", m, 0.1, 1000.0).map_err(|e| e.to_string())?;
        }
    }
    if !cli.ids.is_empty() && s.bus.is_none() {
        return Err("--id without a bus: give --port (or --config)".into());
    }
    for j in &mut s.joints {
        if let Some(c) = cli.centre_deg {
            j.centre_rad = c.to_radians();
            j.centre_from_run_start = false;
        }
        if let Some(v) = cli.centre_slack_deg {
            j.centre_slack_deg = v;
        }
        j.q_abs_guard_deg = cli.q_abs_guard_deg.or(j.q_abs_guard_deg);
        j.velocity_abs_max_rad_s = cli.velocity_abs_max_rad_s.or(j.velocity_abs_max_rad_s);
        j.current_abs_max_raw = cli.current_abs_max_raw.or(j.current_abs_max_raw);
        j.zeta_abs_max = cli.zeta_abs_max.or(j.zeta_abs_max);
    }
    let t = &mut s.thresholds;
    if let Some(r) = cli.rate_hz {
        // Every rate-derived default follows the new rate; explicit options below still win.
        let r = check_range("rate_hz", r, 0.1, 10_000.0).map_err(|e| e.to_string())?;
        *t = Thresholds::defaults(r, t.overrun_count);
    }
    let e = |e: SettingsError| e.to_string();
    if let Some(v) = cli.stale_periods {
        t.stale_periods = v;
    }
    if let Some(v) = cli.lateness_ms {
        t.lateness_ms = v;
    }
    if let Some(v) = cli.lateness_count {
        t.lateness_count = v;
    }
    if let Some(v) = cli.window {
        t.window = v;
    }
    if let Some(v) = cli.overrun_count {
        t.overrun_count = v;
    }
    if let Some(v) = cli.stop_timeout_ms {
        t.stop_timeout = ms("stop_timeout_ms", v, 1.0, 60_000.0).map_err(e)?;
    }
    if let Some(v) = cli.heartbeat_deadline_ms {
        t.heartbeat_deadline = ms("heartbeat_deadline_ms", v, 10.0, 60_000.0).map_err(e)?;
    }
    if let Some(v) = cli.poll_ms {
        t.poll = ms("poll_ms", v, 0.5, 1000.0).map_err(e)?;
    }
    if !cli.daemon_nodes.is_empty() {
        s.daemon_nodes = cli.daemon_nodes.clone();
    }
    s.validate().map_err(|e| e.to_string())?;
    Ok(s)
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    let s = match settings(&cli) {
        Ok(s) => s,
        Err(e) => {
            eprintln!("npid-supervisor: {e}");
            return ExitCode::from(2);
        }
    };
    install_signal_handlers();
    let m = Arc::new(Mutex::new(Metrics::default()));
    if let Some(addr) = cli.metrics {
        match metrics::serve(addr, cli.metrics_allow_remote, m.clone()) {
            Ok(a) => println!("metrics http://{a}/metrics"),
            Err(e) => {
                eprintln!("npid-supervisor: --metrics {addr}: {e}");
                return ExitCode::from(2);
            }
        }
    }
    let t = &s.thresholds;
    println!(
        "settings period_ms={:.2} stale_periods={} lateness_ms={} lateness_count={} window={} overrun_count={} stop_timeout_ms={} heartbeat_deadline_ms={} bus={}",
        t.period_s * 1e3,
        t.stale_periods,
        t.lateness_ms,
        t.lateness_count,
        t.window,
        t.overrun_count,
        t.stop_timeout.as_millis(),
        t.heartbeat_deadline.as_millis(),
        s.bus.as_ref().map(|b| format!("{}@{}", b.port.display(), b.baud)).unwrap_or_else(|| "none".into())
    );
    let opts = Options {
        no_takeover: cli.no_takeover,
        exit_after_takeover: cli.exit_after_takeover,
        publish_events: cli.publish_events,
    };
    let mut sup = match Supervisor::new(s, opts, m) {
        Ok(s) => s,
        Err(e) => {
            eprintln!("npid-supervisor: {e}");
            return ExitCode::from(1);
        }
    };
    ExitCode::from(sup.run() as u8)
}
