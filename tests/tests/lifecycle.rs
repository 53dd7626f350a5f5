//! The service lifecycle without systemd: the test plays systemd's part through the real
//! protocol. It owns the NOTIFY_SOCKET (a datagram socket), sets WATCHDOG_USEC and WATCHDOG_PID
//! (the daemon's own pid: it is exec'd by a shell that exports its pid first), and reads what
//! npidd sends: READY=1 once the IPC is up, STATUS= lines ("bus ... up", "waiting for bus ..."),
//! WATCHDOG=1 while cycles advance (also while it reconnects, by design: DECISIONS.md) and never
//! while the process is wedged, STOPPING=1 on SIGTERM. Then a replay of systemd's Restart= rules
//! (as written in ops/systemd/npidd.service.in) over the exit codes the daemon really gives for
//! each fault.

use std::os::unix::net::UnixDatagram;
use std::path::Path;
use std::process::{Command, ExitStatus, Stdio};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use nix::sys::signal::Signal;
use system_tests::*;

const S: Duration = Duration::from_secs(1);
/// WATCHDOG_USEC given to the daemon: it pings every half of it (1 s).
const WATCHDOG_USEC: u64 = 2_000_000;

/// The service manager's end of NOTIFY_SOCKET: every datagram with its arrival time.
struct Manager {
    msgs: Arc<Mutex<Vec<(Instant, String)>>>,
    path: std::path::PathBuf,
}

impl Manager {
    fn new(scratch: &Scratch) -> Manager {
        let path = scratch.path("notify.sock");
        let sock = UnixDatagram::bind(&path).unwrap();
        let msgs = Arc::new(Mutex::new(Vec::new()));
        let m = Arc::clone(&msgs);
        std::thread::spawn(move || {
            let mut buf = vec![0u8; 4096];
            while let Ok(n) = sock.recv(&mut buf) {
                let text = String::from_utf8_lossy(&buf[..n]).into_owned();
                // One datagram may carry several newline-separated assignments.
                for line in text.lines() {
                    m.lock().unwrap().push((Instant::now(), line.to_string()));
                }
            }
        });
        Manager { msgs, path }
    }

    fn all(&self) -> Vec<(Instant, String)> {
        self.msgs.lock().unwrap().clone()
    }

    fn dump(&self) -> String {
        self.all().iter().map(|(_, m)| m.as_str()).collect::<Vec<_>>().join("\n")
    }

    /// Waits for a message starting with `pat` that arrived at or after `since`.
    fn wait(&self, pat: &str, since: Instant, timeout: Duration) -> Instant {
        let mut at = None;
        let ok = eventually(timeout, || {
            at = self
                .all()
                .into_iter()
                .find(|(t, m)| *t >= since && m.starts_with(pat))
                .map(|x| x.0);
            at.is_some()
        });
        assert!(ok, "no {pat:?} within {timeout:?}; the daemon sent:\n{}", self.dump());
        at.unwrap()
    }

    fn count(&self, pat: &str, from: Instant, to: Instant) -> usize {
        self.all().iter().filter(|(t, m)| *t >= from && *t <= to && m.starts_with(pat)).count()
    }
}

/// npidd as systemd starts it: NOTIFY_SOCKET, WATCHDOG_USEC, and WATCHDOG_PID = its own pid.
fn start_service(manager: &Manager, config: &Path, prefix: &str) -> Proc {
    let child = Command::new("sh")
        .arg("-c")
        .arg("WATCHDOG_PID=$$; export WATCHDOG_PID; exec \"$0\" \"$@\"")
        .arg(bin("npidd"))
        .arg("--config")
        .arg(config)
        .args(["--ipc-prefix", prefix])
        .env("NOTIFY_SOCKET", &manager.path)
        .env("WATCHDOG_USEC", WATCHDOG_USEC.to_string())
        .stdout(Stdio::null())
        .stderr(Stdio::inherit())
        .spawn()
        .unwrap();
    Proc(child)
}

#[test]
fn notify_protocol_ready_status_watchdog_through_an_outage_and_a_wedge_then_stopping() {
    let scratch = Scratch::new("life-notify");
    let sim = DxlSim::start(&scratch, &[]);
    let cfg = daemon_config(&scratch, &sim.link, "config/headline.toml", "");
    let p = prefix("life-notify");
    let manager = Manager::new(&scratch);
    let t0 = Instant::now();
    let mut daemon = start_service(&manager, &cfg, &p);
    let link = sim.link.display().to_string();

    // READY=1 once the IPC is up: a client can attach when it arrives.
    let ready = manager.wait("READY=1", t0, 30 * S);
    let _ipc = Ipc::connect(&p, 2 * S);
    let up = manager.wait(&format!("STATUS=bus {link} up"), t0, 10 * S);
    assert!(up >= ready, "STATUS before READY:\n{}", manager.dump());
    // Exactly one READY=1.
    std::thread::sleep(3 * S);
    assert_eq!(manager.count("READY=1", t0, Instant::now()), 1, "{}", manager.dump());
    // WATCHDOG=1 about every WATCHDOG_USEC/2 while the (idle) cycle advances.
    let a = Instant::now();
    std::thread::sleep(4 * S);
    let n = manager.count("WATCHDOG=1", a, Instant::now());
    assert!(n >= 2, "only {n} WATCHDOG=1 in 4 s:\n{}", manager.dump());

    // The bus goes silent: npidd stays up, says it is waiting, and keeps pinging while it
    // reconnects (that is the daemon working as designed, not a hang).
    assert_eq!(sim.ctl("fault 6 silent on"), "ok");
    let silent = Instant::now();
    let waiting = manager.wait(&format!("STATUS=waiting for bus {link}"), silent, 20 * S);
    std::thread::sleep(4 * S);
    let n = manager.count("WATCHDOG=1", waiting, Instant::now());
    assert!(n >= 2, "WATCHDOG=1 stopped while reconnecting ({n} in 4 s):\n{}", manager.dump());
    assert!(daemon.0.try_wait().unwrap().is_none(), "npidd exited on bus loss");

    // The bus comes back: STATUS says so.
    assert_eq!(sim.ctl("fault 6 silent off"), "ok");
    let back = Instant::now();
    manager.wait(&format!("STATUS=bus {link} up"), back, 30 * S);

    // Wedged (SIGSTOP): no WATCHDOG=1 at all, so systemd's watchdog would fire.
    daemon.signal(Signal::SIGSTOP);
    std::thread::sleep(S / 2); // a datagram already in flight
    let stopped = Instant::now();
    std::thread::sleep(3 * S);
    let n = manager.count("WATCHDOG=1", stopped, Instant::now());
    assert_eq!(n, 0, "WATCHDOG=1 from a stopped process:\n{}", manager.dump());
    daemon.signal(Signal::SIGCONT);
    let cont = Instant::now();
    manager.wait("WATCHDOG=1", cont, 10 * S);

    // SIGTERM: STOPPING=1, then exit 0 with the joint safe.
    let term = Instant::now();
    daemon.signal(Signal::SIGTERM);
    manager.wait("STOPPING=1", term, 10 * S);
    let status = daemon.wait_timeout(10 * S).expect("npidd did not exit on SIGTERM");
    assert_eq!(status.code(), Some(0), "{status}");
    assert_eq!(sim.safe_registers(6), (0, 0, 0), "not safe after SIGTERM");
}

#[test]
fn an_absent_port_at_start_is_waited_for_then_opened() {
    let scratch = Scratch::new("life-absent");
    let link = scratch.path("ttyDXL");
    let cfg = daemon_config(&scratch, &link, "config/headline.toml", "");
    let p = prefix("life-absent");
    let manager = Manager::new(&scratch);
    let t0 = Instant::now();
    let mut daemon = start_service(&manager, &cfg, &p);
    let ready = manager.wait("READY=1", t0, 30 * S);
    let ipc = Ipc::connect(&p, 10 * S);
    let sub = ipc.client.state_subscriber("wrist").unwrap();
    std::thread::sleep(3 * S);
    assert!(daemon.0.try_wait().unwrap().is_none(), "npidd exited on an absent port");
    assert!(manager.count("WATCHDOG=1", ready, Instant::now()) >= 1, "{}", manager.dump());
    let early = ipc.states(&sub, 10, S);
    assert!(
        early.iter().all(|s| s.link == ipc::LinkState::Down as u8),
        "samples say the link is up while the port is absent"
    );
    // The port appears: npidd opens it by itself and the samples carry the device's position.
    let sim = DxlSim::start(&scratch, &[]);
    let mut got = None;
    let ok = eventually(60 * S, || {
        got = ipc
            .states(&sub, 5, S / 2)
            .into_iter()
            .rev()
            .find(|s| s.link == ipc::LinkState::Up as u8 && s.q_rad.is_finite());
        got.is_some()
    });
    assert!(ok, "npidd did not open the port once it appeared:\n{}", manager.dump());
    daemon.signal(Signal::SIGTERM);
    manager.wait("STOPPING=1", t0, 10 * S);
    let status = daemon.wait_timeout(10 * S).expect("npidd did not exit on SIGTERM");
    assert_eq!(status.code(), Some(0), "{status}");
    assert_eq!(sim.safe_registers(6), (0, 0, 0));
}

/// DECISIONS.md: STATUS= says "waiting for bus ..." until the joints answered, also when the
/// port is absent at start (this test found npidd saying "bus ... up" there: the link state
/// started as Up; fixed in npidd, 1ce257c).
#[test]
fn an_absent_port_at_start_says_waiting_for_bus_in_status() {
    let scratch = Scratch::new("life-absent-status");
    let link = scratch.path("ttyDXL");
    let cfg = daemon_config(&scratch, &link, "config/headline.toml", "");
    let manager = Manager::new(&scratch);
    let t0 = Instant::now();
    let mut daemon = start_service(&manager, &cfg, &prefix("life-absent-status"));
    let ready = manager.wait("READY=1", t0, 30 * S);
    let waiting = manager.wait(&format!("STATUS=waiting for bus {}", link.display()), t0, 10 * S);
    assert!(waiting >= ready);
    assert_eq!(manager.count("STATUS=bus", t0, Instant::now()), 0, "{}", manager.dump());
    let sim = DxlSim::start(&scratch, &[]);
    let appeared = Instant::now();
    manager.wait(&format!("STATUS=bus {} up", link.display()), appeared, 60 * S);
    daemon.signal(Signal::SIGTERM);
    assert_eq!(daemon.wait_timeout(10 * S).and_then(|s| s.code()), Some(0));
    assert_eq!(sim.safe_registers(6), (0, 0, 0));
}

/// systemd's Restart= decision (systemd.service(5)) for the settings this test reads from the
/// unit: `Restart=`, `RestartPreventExitStatus=` (exit codes and signal names).
struct RestartPolicy {
    restart: String,
    prevent_codes: Vec<i32>,
    prevent_signals: Vec<String>,
}

enum Outcome {
    Exit(i32),
    Signal(&'static str),
    WatchdogTimeout,
}

impl RestartPolicy {
    fn from_unit(text: &str) -> RestartPolicy {
        let value = |key: &str| {
            text.lines()
                .filter_map(|l| l.trim().strip_prefix(&format!("{key}=")))
                .next_back()
                .map(str::to_string)
        };
        let restart = value("Restart").unwrap_or_else(|| "no".into());
        let mut prevent_codes = Vec::new();
        let mut prevent_signals = Vec::new();
        for w in value("RestartPreventExitStatus").unwrap_or_default().split_whitespace() {
            match w.parse() {
                Ok(c) => prevent_codes.push(c),
                Err(_) => prevent_signals.push(w.to_string()),
            }
        }
        RestartPolicy { restart, prevent_codes, prevent_signals }
    }

    fn restarts(&self, o: &Outcome) -> bool {
        // RestartPreventExitStatus= wins over Restart=.
        match o {
            Outcome::Exit(c) if self.prevent_codes.contains(c) => return false,
            Outcome::Signal(s) if self.prevent_signals.iter().any(|p| p == s) => return false,
            _ => {}
        }
        // A "clean" end: exit 0, or SIGHUP, SIGINT, SIGTERM, SIGPIPE (SuccessExitStatus= aside).
        let clean = match o {
            Outcome::Exit(c) => *c == 0,
            Outcome::Signal(s) => ["SIGHUP", "SIGINT", "SIGTERM", "SIGPIPE"].contains(s),
            Outcome::WatchdogTimeout => false,
        };
        match self.restart.as_str() {
            "no" => false,
            "always" => true,
            "on-success" => clean,
            "on-failure" => !clean,
            "on-abnormal" => {
                matches!(o, Outcome::WatchdogTimeout)
                    || matches!(o, Outcome::Signal(s) if !clean && !s.is_empty())
            }
            "on-watchdog" => matches!(o, Outcome::WatchdogTimeout),
            "on-abort" => matches!(o, Outcome::Signal(s) if !clean && !s.is_empty()),
            other => panic!("Restart={other} is not a systemd value"),
        }
    }
}

fn wait_code(p: &mut Proc, what: &str) -> ExitStatus {
    p.wait_timeout(30 * S).unwrap_or_else(|| panic!("{what}: npidd did not exit"))
}

#[test]
fn the_units_restart_rules_replayed_over_the_exit_code_of_every_fault() {
    use std::os::unix::process::ExitStatusExt;
    let unit = std::fs::read_to_string(repo("ops/systemd/npidd.service.in")).unwrap();
    let policy = RestartPolicy::from_unit(&unit);
    assert_eq!(policy.restart, "on-failure", "the safety issue's policy");

    let scratch = Scratch::new("life-restart");
    let mut seen: Vec<(&str, Outcome, bool)> = Vec::new();

    // Bad configuration: exit 2, not restarted (it cannot heal).
    let bad = scratch.path("bad.toml");
    std::fs::write(&bad, "[bus]\nbaud = 1000000\n").unwrap();
    let mut p = Proc(
        Command::new(bin("npidd")).arg("--config").arg(&bad).stderr(Stdio::null()).spawn().unwrap(),
    );
    let st = wait_code(&mut p, "config");
    assert_eq!(st.code(), Some(npidd::exit::CONFIG as i32), "{st}");
    seen.push(("configuration error", Outcome::Exit(st.code().unwrap()), false));

    // A device of the wrong model: exit 3, not restarted.
    {
        let sc = Scratch::new("life-restart-model");
        let link = sc.path("ttyDXL");
        let mut sim = Command::new(bin("dxl-sim"))
            .arg("--link")
            .arg(&link)
            .args(["--id", "6", "--model", "XH430-W210"])
            .stdout(Stdio::piped())
            .spawn()
            .unwrap();
        let mut line = String::new();
        std::io::BufRead::read_line(
            &mut std::io::BufReader::new(sim.stdout.take().unwrap()),
            &mut line,
        )
        .unwrap();
        let _sim = Proc(sim);
        let cfg = daemon_config(&sc, &link, "config/headline.toml", "");
        let mut d = start_npidd(&cfg, &prefix("life-model"), false);
        let st = wait_code(&mut d, "wrong model");
        assert_eq!(st.code(), Some(npidd::exit::WRONG_DEVICE as i32), "{st}");
        seen.push(("wrong device model", Outcome::Exit(st.code().unwrap()), false));
    }

    let sim = DxlSim::start(&scratch, &[]);
    let cfg = daemon_config(&scratch, &sim.link, "config/headline.toml", "");
    let pfx = prefix("life-restart");
    let mut first = start_npidd(&cfg, &pfx, false);
    let _ipc = Ipc::connect(&pfx, 30 * S);
    // A second daemon on the prefix: exit 8, not restarted.
    let mut second = start_npidd(&cfg, &pfx, false);
    let st = wait_code(&mut second, "prefix in use");
    assert_eq!(st.code(), Some(npidd::exit::PREFIX_IN_USE as i32), "{st}");
    seen.push(("IPC prefix in use", Outcome::Exit(st.code().unwrap()), false));

    // SIGTERM while the bus is silent: no verified safe state, exit 4, restarted (a restarted
    // npidd makes the joint safe again first).
    assert_eq!(sim.ctl("fault 6 silent on"), "ok");
    std::thread::sleep(S);
    first.signal(Signal::SIGTERM);
    let st = wait_code(&mut first, "unsafe exit");
    assert_eq!(st.code(), Some(npidd::exit::UNSAFE_EXIT as i32), "{st}");
    seen.push(("stopped without a verified safe state", Outcome::Exit(st.code().unwrap()), true));
    assert_eq!(sim.ctl("fault 6 silent off"), "ok");

    // SIGTERM with the bus up: exit 0 (systemctl stop), not restarted.
    let mut d = start_npidd(&cfg, &pfx, false);
    let _ipc = Ipc::connect(&pfx, 30 * S);
    std::thread::sleep(S);
    d.signal(Signal::SIGTERM);
    let st = wait_code(&mut d, "SIGTERM");
    assert_eq!(st.code(), Some(0), "{st}");
    seen.push(("stopped on SIGTERM", Outcome::Exit(0), false));

    // Killed (OOM killer, SIGKILL): restarted.
    let mut d = start_npidd(&cfg, &pfx, false);
    let _ipc = Ipc::connect(&pfx, 30 * S);
    d.signal(Signal::SIGKILL);
    let st = wait_code(&mut d, "SIGKILL");
    assert_eq!(st.signal(), Some(libc::SIGKILL), "{st}");
    seen.push(("killed (SIGKILL)", Outcome::Signal("SIGKILL"), true));

    // The codes that cannot be provoked from outside: the contract's values.
    seen.push(("IPC services could not be created", Outcome::Exit(npidd::exit::IPC as i32), true));
    seen.push(("control thread could not start", Outcome::Exit(npidd::exit::RT as i32), true));
    seen.push(("panic", Outcome::Exit(npidd::exit::PANIC as i32), true));
    seen.push(("systemd's watchdog fired (a wedged cycle)", Outcome::WatchdogTimeout, true));

    let mut wrong = Vec::new();
    for (what, outcome, expect) in &seen {
        let got = policy.restarts(outcome);
        let shown = match outcome {
            Outcome::Exit(c) => format!("exit {c}"),
            Outcome::Signal(s) => s.to_string(),
            Outcome::WatchdogTimeout => "watchdog".into(),
        };
        eprintln!("{what:45} {shown:10} -> {}", if got { "restart" } else { "no restart" });
        if got != *expect {
            wrong.push(format!("{what} ({shown}): restart {got}, want {expect}"));
        }
    }
    assert!(wrong.is_empty(), "the unit's Restart= rules disagree with the policy: {wrong:?}");
}
