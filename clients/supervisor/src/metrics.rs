//! Prometheus text exposition (format 0.0.4) over a std `TcpListener`: `GET /metrics`.

use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::io::{BufRead, BufReader, Write};
use std::net::{SocketAddr, TcpListener};
use std::sync::{Arc, Mutex};
use std::time::Duration;

/// Wake-lateness histogram bucket bounds, s.
pub const LATENESS_BUCKETS_S: [f64; 12] =
    [10e-6, 25e-6, 50e-6, 100e-6, 250e-6, 500e-6, 1e-3, 2.5e-3, 5e-3, 10e-3, 25e-3, 50e-3];

#[derive(Debug, Clone, Default)]
pub struct Histogram {
    /// Non-cumulative counts per bucket of [`LATENESS_BUCKETS_S`], plus +Inf.
    pub counts: [u64; LATENESS_BUCKETS_S.len() + 1],
    pub sum: f64,
    pub count: u64,
}

impl Histogram {
    pub fn observe(&mut self, v: f64) {
        let i = LATENESS_BUCKETS_S.iter().position(|&b| v <= b).unwrap_or(LATENESS_BUCKETS_S.len());
        self.counts[i] += 1;
        self.sum += v;
        self.count += 1;
    }
}

#[derive(Debug, Clone, Default)]
pub struct JointMetrics {
    pub lateness: Histogram,
    pub samples: u64,
    pub lost: u64,
    pub overruns: u64,
    pub bus_errors: u64,
    pub run_state: Option<ipc::RunState>,
    pub trip_reason: Option<ipc::TripReason>,
}

#[derive(Debug, Clone, Default)]
pub struct Metrics {
    pub joints: BTreeMap<String, JointMetrics>,
    /// Daemon trips seen (state stream transitions into Tripped, and GuardTrip events), by reason.
    pub daemon_trips: BTreeMap<String, u64>,
    /// Supervisor breaches, by kind.
    pub breaches: BTreeMap<String, u64>,
    /// Supervisor actions (stop_sent, stop_acked, stop_refused, stop_timeout, takeover_ok, ...).
    pub actions: BTreeMap<String, u64>,
    pub daemon_alive: bool,
    pub daemon_deaths: BTreeMap<String, u64>,
    /// Time from the last sign of life to the dead verdict, s (last one).
    pub last_detection_s: f64,
    pub heartbeats: u64,
    pub degraded_beats: u64,
    pub dead_nodes_cleaned: u64,
    pub timing_overruns: u64,
}

fn esc(s: &str) -> String {
    s.replace('\\', "\\\\").replace('"', "\\\"").replace('\n', "\\n")
}

impl Metrics {
    pub fn count(map: &mut BTreeMap<String, u64>, key: &str) {
        *map.entry(key.to_owned()).or_default() += 1;
    }

    /// The exposition text.
    pub fn render(&self) -> String {
        let mut o = String::new();
        let head = |o: &mut String, name: &str, kind: &str, help: &str| {
            let _ = writeln!(o, "# HELP {name} {help}\n# TYPE {name} {kind}");
        };
        head(
            &mut o,
            "npid_wake_lateness_seconds",
            "histogram",
            "Wake lateness of the control cycle, from the state stream.",
        );
        for (j, m) in &self.joints {
            let mut cum = 0;
            for (i, b) in LATENESS_BUCKETS_S.iter().enumerate() {
                cum += m.lateness.counts[i];
                let _ = writeln!(
                    o,
                    "npid_wake_lateness_seconds_bucket{{joint=\"{}\",le=\"{}\"}} {cum}",
                    esc(j),
                    b
                );
            }
            cum += m.lateness.counts[LATENESS_BUCKETS_S.len()];
            let _ = writeln!(
                o,
                "npid_wake_lateness_seconds_bucket{{joint=\"{}\",le=\"+Inf\"}} {cum}",
                esc(j)
            );
            let _ = writeln!(
                o,
                "npid_wake_lateness_seconds_sum{{joint=\"{}\"}} {}",
                esc(j),
                m.lateness.sum
            );
            let _ = writeln!(
                o,
                "npid_wake_lateness_seconds_count{{joint=\"{}\"}} {}",
                esc(j),
                m.lateness.count
            );
        }
        head(
            &mut o,
            "npid_overruns_total",
            "counter",
            "Skipped control periods (skipped_periods increments) seen in the state stream.",
        );
        for (j, m) in &self.joints {
            let _ = writeln!(o, "npid_overruns_total{{joint=\"{}\"}} {}", esc(j), m.overruns);
        }
        head(
            &mut o,
            "npid_bus_errors",
            "gauge",
            "Cumulative bus errors reported by the daemon (bus_errors of the newest sample).",
        );
        for (j, m) in &self.joints {
            let _ = writeln!(o, "npid_bus_errors{{joint=\"{}\"}} {}", esc(j), m.bus_errors);
        }
        head(&mut o, "npid_state_samples_total", "counter", "State samples received.");
        for (j, m) in &self.joints {
            let _ = writeln!(o, "npid_state_samples_total{{joint=\"{}\"}} {}", esc(j), m.samples);
        }
        head(
            &mut o,
            "npid_state_samples_lost_total",
            "counter",
            "State samples missed (seq gaps).",
        );
        for (j, m) in &self.joints {
            let _ = writeln!(o, "npid_state_samples_lost_total{{joint=\"{}\"}} {}", esc(j), m.lost);
        }
        head(
            &mut o,
            "npid_run_state",
            "gauge",
            "Run state of the newest sample (1 for the current state).",
        );
        for (j, m) in &self.joints {
            for s in ipc::RunState::ALL {
                let v = (m.run_state == Some(*s)) as u8;
                let _ = writeln!(
                    o,
                    "npid_run_state{{joint=\"{}\",state=\"{}\"}} {v}",
                    esc(j),
                    s.name()
                );
            }
        }
        head(&mut o, "npid_daemon_trips_total", "counter", "Daemon guard trips seen, by reason.");
        for (r, n) in &self.daemon_trips {
            let _ = writeln!(o, "npid_daemon_trips_total{{reason=\"{}\"}} {n}", esc(r));
        }
        head(
            &mut o,
            "npid_supervisor_trips_total",
            "counter",
            "Supervisor breaches detected, by reason.",
        );
        for k in crate::monitor::BreachKind::ALL {
            let n = self.breaches.get(k.name()).copied().unwrap_or(0);
            let _ = writeln!(o, "npid_supervisor_trips_total{{reason=\"{}\"}} {n}", k.name());
        }
        head(&mut o, "npid_supervisor_actions_total", "counter", "Supervisor actions, by kind.");
        for (a, n) in &self.actions {
            let _ = writeln!(o, "npid_supervisor_actions_total{{action=\"{}\"}} {n}", esc(a));
        }
        head(
            &mut o,
            "npid_daemon_alive",
            "gauge",
            "1 while the daemon is alive (node alive, heartbeat or stream fresh).",
        );
        let _ = writeln!(o, "npid_daemon_alive {}", self.daemon_alive as u8);
        head(&mut o, "npid_daemon_deaths_total", "counter", "Dead-daemon verdicts, by cause.");
        for (c, n) in &self.daemon_deaths {
            let _ = writeln!(o, "npid_daemon_deaths_total{{cause=\"{}\"}} {n}", esc(c));
        }
        head(
            &mut o,
            "npid_daemon_death_detection_seconds",
            "gauge",
            "Last dead verdict: time since the last sign of life.",
        );
        let _ = writeln!(o, "npid_daemon_death_detection_seconds {}", self.last_detection_s);
        head(
            &mut o,
            "npid_heartbeats_total",
            "counter",
            "Heartbeat notifications received (BEAT and DEGRADED).",
        );
        let _ = writeln!(o, "npid_heartbeats_total {}", self.heartbeats);
        head(
            &mut o,
            "npid_heartbeats_degraded_total",
            "counter",
            "DEGRADED heartbeat notifications.",
        );
        let _ = writeln!(o, "npid_heartbeats_degraded_total {}", self.degraded_beats);
        head(
            &mut o,
            "npid_dead_nodes_cleaned_total",
            "counter",
            "Dead iceoryx2 nodes whose resources the supervisor removed.",
        );
        let _ = writeln!(o, "npid_dead_nodes_cleaned_total {}", self.dead_nodes_cleaned);
        head(
            &mut o,
            "npid_timing_overruns",
            "gauge",
            "Cumulative overruns from the daemon's timing service.",
        );
        let _ = writeln!(o, "npid_timing_overruns {}", self.timing_overruns);
        o
    }
}

/// Serves `GET /metrics` on `addr` from a background thread. Non-loopback addresses are refused
/// unless `allow_remote`.
pub fn serve(
    addr: SocketAddr,
    allow_remote: bool,
    metrics: Arc<Mutex<Metrics>>,
) -> std::io::Result<SocketAddr> {
    if !allow_remote && !addr.ip().is_loopback() {
        return Err(std::io::Error::new(
            std::io::ErrorKind::PermissionDenied,
            format!("--metrics {addr}: not a loopback address (use --metrics-allow-remote to expose it)"),
        ));
    }
    let listener = TcpListener::bind(addr)?;
    let local = listener.local_addr()?;
    std::thread::Builder::new().name("metrics".into()).spawn(move || {
        for conn in listener.incoming() {
            let Ok(mut s) = conn else { continue };
            let _ = s.set_read_timeout(Some(Duration::from_secs(2)));
            let _ = s.set_write_timeout(Some(Duration::from_secs(2)));
            let mut line = String::new();
            let mut r = BufReader::new(match s.try_clone() {
                Ok(c) => c,
                Err(_) => continue,
            });
            if r.read_line(&mut line).is_err() {
                continue;
            }
            // Drain the headers.
            loop {
                let mut h = String::new();
                match r.read_line(&mut h) {
                    Ok(0) | Err(_) => break,
                    Ok(_) if h == "\r\n" || h == "\n" => break,
                    Ok(_) => {}
                }
            }
            let mut parts = line.split_whitespace();
            let (method, path) = (parts.next().unwrap_or(""), parts.next().unwrap_or(""));
            let (status, ctype, body) = if method == "GET" && (path == "/metrics" || path.starts_with("/metrics?")) {
                let body = metrics.lock().map(|m| m.render()).unwrap_or_default();
                ("200 OK", "text/plain; version=0.0.4; charset=utf-8", body)
            } else {
                ("404 Not Found", "text/plain; charset=utf-8", "only GET /metrics\n".to_string())
            };
            let _ = write!(s, "HTTP/1.1 {status}\r\nContent-Type: {ctype}\r\nContent-Length: {}\r\nConnection: close\r\n\r\n{body}", body.len());
        }
    })?;
    Ok(local)
}
