//! Cross-process: the real `npid-supervisor` against the IPC crate's `fake_daemon` (unique
//! prefixes) and the real `dxl-sim`. Needs `cargo build -p ipc --example fake_daemon -p plant
//! --bin dxl-sim` in the same target directory (checked, with a clear message).

use std::io::{BufRead, BufReader, Read, Write};
use std::os::unix::net::UnixStream;
use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::{Duration, Instant};
use system_tests::Piped;

use dynamixel::control_table::addr;
use dynamixel::master::serial;
use dynamixel::Master;

fn target_dir() -> PathBuf {
    // .../target/<profile>/deps/cross_process-HASH
    let exe = std::env::current_exe().unwrap();
    exe.parent().unwrap().parent().unwrap().to_path_buf()
}

fn tool(rel: &str) -> PathBuf {
    let p = target_dir().join(rel);
    assert!(p.exists(), "{} is missing: run `cargo build -p ipc --example fake_daemon -p plant --bin dxl-sim` first (same CARGO_TARGET_DIR and profile)", p.display());
    p
}

fn prefix(name: &str) -> String {
    format!("suptest-{name}-{}", std::process::id())
}

fn fake(prefix: &str, extra: &[&str]) -> Piped {
    let mut p = Piped::spawn(
        Command::new(tool("examples/fake_daemon"))
            .args(["--prefix", prefix, "--rate", "100"])
            .args(extra),
    );
    p.expect("ready", Duration::from_secs(20));
    p
}

fn supervisor(prefix: &str, extra: &[&str]) -> Piped {
    let cfg = concat!(env!("CARGO_MANIFEST_DIR"), "/../../config/npidd-sim.toml");
    let mut p = Piped::spawn(
        Command::new(env!("CARGO_BIN_EXE_npid-supervisor"))
            .args(["--config", cfg, "--ipc-prefix", prefix, "--rate-hz", "100"])
            // A shared 2-core machine: the fake daemon's 100 Hz jitters by tens of ms under load.
            .args(if extra.contains(&"--stale-periods") {
                &[][..]
            } else {
                &["--stale-periods", "20"][..]
            })
            .args(extra),
    );
    p.expect("ready", Duration::from_secs(20));
    p.expect("daemon alive", Duration::from_secs(20));
    p
}

fn ctl(link: &Path, cmd: &str) -> String {
    let mut s = UnixStream::connect(format!("{}.ctl", link.display())).unwrap();
    s.set_read_timeout(Some(Duration::from_secs(5))).unwrap();
    writeln!(s, "{cmd}").unwrap();
    let mut line = String::new();
    BufReader::new(s).read_line(&mut line).unwrap();
    line.trim().to_string()
}

#[test]
fn kill_9_of_the_daemon_is_reported_and_the_bus_is_made_safe() {
    let dir = std::env::temp_dir().join(format!("suptest-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    let link = dir.join("ttyDXL");
    let mut sim = Piped::spawn(Command::new(tool("dxl-sim")).arg("--link").arg(&link).args([
        "--id",
        "6",
        "--model",
        "XM430-W350",
        "--baud",
        "1000000",
    ]));
    sim.expect("link=", Duration::from_secs(20));

    // Torque on with a nonzero goal current, through our master, then close the port.
    tokio::runtime::Builder::new_current_thread().enable_all().build().unwrap().block_on(async {
        let mut m =
            Master::new(serial::open(link.to_str().unwrap(), 1_000_000).unwrap(), 1_000_000);
        m.set_margin(Duration::from_millis(100));
        m.write_u8(6, addr::TORQUE_ENABLE, 0).await.unwrap();
        m.write_u8(6, addr::OPERATING_MODE, 0).await.unwrap();
        m.write_u8(6, addr::TORQUE_ENABLE, 1).await.unwrap();
        m.write_i16(6, addr::GOAL_CURRENT, 30).await.unwrap();
    });
    assert_eq!(ctl(&link, "get 6 64 1"), "ok 01");
    assert_eq!(ctl(&link, "get 6 102 2"), "ok 1E00");

    let p = prefix("kill");
    let mut daemon = fake(&p, &[]);
    let mut sup = supervisor(&p, &["--port", link.to_str().unwrap()]);
    std::thread::sleep(Duration::from_millis(500));
    let killed = Instant::now();
    daemon.child.kill().unwrap(); // SIGKILL
    let (line, at) = sup.expect("daemon dead", Duration::from_secs(5));
    let latency = at.duration_since(killed);
    eprintln!("dead verdict after {latency:?}: {line}");
    assert!(latency < Duration::from_secs(2), "{latency:?}");
    let (line, _) = sup.expect("takeover port=", Duration::from_secs(10));
    assert!(line.contains("result=ok"), "{line}\n{}", sup.seen.join("\n"));
    eprintln!("bus safe after {:?}", killed.elapsed());
    assert_eq!(ctl(&link, "get 6 64 1"), "ok 00", "Torque Enable");
    assert_eq!(ctl(&link, "get 6 102 2"), "ok 0000", "Goal Current");

    // A restarted daemon is noticed.
    sup.forget();
    let _daemon2 = fake(&p, &[]);
    sup.expect("daemon alive", Duration::from_secs(10));
    drop(sim);
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_position_breach_sends_a_stop_that_the_daemon_acknowledges() {
    let p = prefix("breach");
    let mut daemon = fake(&p, &["--breach-after", "1.5"]);
    // Only the position breach is under test: a stale-stream Stop under load would end the run first.
    let mut sup = supervisor(&p, &["--no-takeover", "--stale-periods", "100"]);
    let (line, _) = sup.expect("breach joint=wrist kind=position", Duration::from_secs(10));
    assert!(line.contains("action=stop"), "{line}");
    sup.expect("stop sent", Duration::from_secs(2));
    daemon.expect("control Stop request_id=", Duration::from_secs(5));
    let (ans, _) = sup.expect("stop answered", Duration::from_secs(5));
    assert!(ans.contains("ok=1") && ans.contains("run_state=Stopped"), "{ans}");
}

#[test]
fn a_stalled_daemon_is_declared_dead_after_an_unanswered_heartbeat_and_stream() {
    let p = prefix("stall");
    let _daemon = fake(&p, &["--stall-after", "1.0"]);
    let mut sup = supervisor(&p, &["--no-takeover"]);
    // The stream stops during a run: stale-stream breach and a Stop (the fake still answers it).
    let (line, _) = sup.expect("kind=stale_stream", Duration::from_secs(10));
    assert!(line.contains("action=stop"), "{line}");
    sup.expect("stop answered", Duration::from_secs(5));
    // No heartbeat and no stream past the deadline: a silent (hung) daemon.
    let (line, _) = sup.expect("daemon dead", Duration::from_secs(5));
    assert!(line.contains("cause=heartbeat_and_stream_silent"), "{line}");
}

#[test]
fn metrics_serve_parseable_prometheus_text() {
    let p = prefix("metrics");
    let _daemon = fake(&p, &[]);
    let port = 20000 + (std::process::id() % 20000) as u16;
    let addr = format!("127.0.0.1:{port}");
    let _sup = supervisor(&p, &["--no-takeover", "--metrics", &addr]);
    let get = || {
        let mut s = std::net::TcpStream::connect(&addr).unwrap();
        s.set_read_timeout(Some(Duration::from_secs(5))).unwrap();
        write!(s, "GET /metrics HTTP/1.1\r\nHost: x\r\n\r\n").unwrap();
        let mut text = String::new();
        s.read_to_string(&mut text).unwrap();
        text
    };
    // Wait (generously, on a shared machine) until samples have arrived.
    let end = Instant::now() + Duration::from_secs(10);
    let mut text = get();
    while !text.contains("state=\"Running\"} 1") && Instant::now() < end {
        std::thread::sleep(Duration::from_millis(100));
        text = get();
    }
    let (head, body) = text.split_once("\r\n\r\n").unwrap();
    assert!(
        head.starts_with("HTTP/1.1 200") && head.contains("text/plain; version=0.0.4"),
        "{head}"
    );
    let mut names = std::collections::BTreeSet::new();
    for l in body.lines() {
        if l.starts_with('#') {
            assert!(l.starts_with("# HELP ") || l.starts_with("# TYPE "), "{l}");
            continue;
        }
        // name{labels} value
        let (series, value) = l.rsplit_once(' ').unwrap_or_else(|| panic!("{l}"));
        value.parse::<f64>().unwrap_or_else(|_| panic!("value of {l}"));
        let name = series.split('{').next().unwrap();
        assert!(name.chars().all(|c| c.is_ascii_alphanumeric() || c == '_'), "{l}");
        if let Some(labels) = series.strip_prefix(name) {
            if !labels.is_empty() {
                assert!(labels.starts_with('{') && labels.ends_with('}'), "{l}");
            }
        }
        names.insert(name.to_string());
    }
    for n in [
        "npid_wake_lateness_seconds_bucket",
        "npid_wake_lateness_seconds_count",
        "npid_overruns_total",
        "npid_supervisor_trips_total",
        "npid_bus_errors",
        "npid_run_state",
        "npid_daemon_alive",
    ] {
        assert!(names.contains(n), "{n} missing:\n{body}");
    }
    assert!(body.contains("npid_daemon_alive 1"), "{body}");
    assert!(body.contains("npid_run_state{joint=\"wrist\",state=\"Running\"} 1"), "{body}");
}
