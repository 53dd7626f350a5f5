//! Helpers of the cross-process tests: locate the built binaries, start dxl-sim and npidd on a
//! private link, IPC prefix and trip file, talk to dxl-sim's control socket and to the daemon's
//! control service.
//!
//! The binaries come from the workspace build (`ops/test` builds every target first); a test
//! fails with a clear message when one is missing.

use std::io::{BufRead, BufReader, Write};
use std::os::unix::net::UnixStream;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus, Stdio};
use std::time::{Duration, Instant};

use ipc::{Client, ControlRequest, ControlResponse, Services};

/// target/<profile>/ of this build.
pub fn bin_dir() -> PathBuf {
    let exe = std::env::current_exe().expect("test executable path");
    // target/<profile>/deps/<test> -> target/<profile>
    exe.parent().and_then(Path::parent).expect("target dir").to_path_buf()
}

pub fn bin(name: &str) -> PathBuf {
    let p = bin_dir().join(name);
    assert!(
        p.exists(),
        "{} is not built: run `cargo build --workspace --all-targets` (ops/test does)",
        p.display()
    );
    p
}

pub fn repo(rel: &str) -> PathBuf {
    PathBuf::from(concat!(env!("CARGO_MANIFEST_DIR"), "/..")).join(rel)
}

/// A private folder, removed on drop.
pub struct Scratch(pub PathBuf);

impl Scratch {
    pub fn new(name: &str) -> Scratch {
        let d = std::env::temp_dir().join(format!("npid-sys-{name}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&d);
        std::fs::create_dir_all(&d).unwrap();
        Scratch(d)
    }
    pub fn path(&self, rel: &str) -> PathBuf {
        self.0.join(rel)
    }
}

impl Drop for Scratch {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

/// A child process killed on drop.
pub struct Proc(pub Child);

impl Proc {
    pub fn signal(&self, sig: nix::sys::signal::Signal) {
        let _ = nix::sys::signal::kill(nix::unistd::Pid::from_raw(self.0.id() as i32), sig);
    }
    /// Waits for the exit at most `timeout`.
    pub fn wait_timeout(&mut self, timeout: Duration) -> Option<ExitStatus> {
        let end = Instant::now() + timeout;
        loop {
            if let Ok(Some(s)) = self.0.try_wait() {
                return Some(s);
            }
            if Instant::now() > end {
                return None;
            }
            std::thread::sleep(Duration::from_millis(20));
        }
    }
}

impl Drop for Proc {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

pub struct DxlSim {
    pub proc: Proc,
    pub link: PathBuf,
}

impl DxlSim {
    pub fn start(scratch: &Scratch, extra: &[&str]) -> DxlSim {
        DxlSim::start_with_bus(scratch, &repo("config/sim/wrist.toml"), extra)
    }

    /// As [`DxlSim::start`] with another bus description (e.g. a device on another plant).
    pub fn start_with_bus(scratch: &Scratch, bus: &Path, extra: &[&str]) -> DxlSim {
        let link = scratch.path("ttyDXL");
        let mut child = Command::new(bin("dxl-sim"))
            .arg("--link")
            .arg(&link)
            .arg("--config")
            .arg(bus)
            .args(extra)
            .stdout(Stdio::piped())
            .stderr(Stdio::inherit())
            .spawn()
            .unwrap();
        let mut line = String::new();
        BufReader::new(child.stdout.take().unwrap()).read_line(&mut line).unwrap();
        assert!(line.starts_with("link="), "dxl-sim: {line}");
        DxlSim { proc: Proc(child), link }
    }

    pub fn ctl(&self, cmd: &str) -> String {
        let mut s = UnixStream::connect(format!("{}.ctl", self.link.display())).unwrap();
        s.set_read_timeout(Some(Duration::from_secs(5))).unwrap();
        writeln!(s, "{cmd}").unwrap();
        let mut line = String::new();
        BufReader::new(s).read_line(&mut line).unwrap();
        line.trim().to_string()
    }

    /// `len` bytes of device `id`'s control table at `addr`, read without the bus.
    pub fn reg(&self, id: u8, addr: u16, len: u16) -> Vec<u8> {
        let r = self.ctl(&format!("get {id} {addr} {len}"));
        let h = r.strip_prefix("ok ").unwrap_or_else(|| panic!("{r}"));
        (0..h.len()).step_by(2).map(|i| u8::from_str_radix(&h[i..i + 2], 16).unwrap()).collect()
    }

    /// Torque Enable, Goal Current and Bus Watchdog of device `id` (the safe state is 0, 0, 0).
    pub fn safe_registers(&self, id: u8) -> (u8, i16, u8) {
        let (t, g) = self.torque_and_goal(id);
        (t, g, self.reg(id, 98, 1)[0])
    }

    /// Torque Enable and Goal Current of device `id`, read without the bus.
    pub fn torque_and_goal(&self, id: u8) -> (u8, i16) {
        let t = self.ctl(&format!("get {id} 64 1"));
        let g = self.ctl(&format!("get {id} 102 2"));
        let hex = |s: &str| -> Vec<u8> {
            let h = s.strip_prefix("ok ").unwrap_or_else(|| panic!("{s}"));
            (0..h.len()).step_by(2).map(|i| u8::from_str_radix(&h[i..i + 2], 16).unwrap()).collect()
        };
        let g = hex(&g);
        (hex(&t)[0], i16::from_le_bytes([g[0], g[1]]))
    }
}

/// Writes a daemon config for the test: the given controller config (absolute path), the
/// test's link, prefix and trip file, plus extra TOML appended to the joint table.
pub fn daemon_config(
    scratch: &Scratch,
    link: &Path,
    controller: &str,
    joint_extra: &str,
) -> PathBuf {
    let text = format!(
        r#"[bus]
port = "{link}"
baud = 1000000
return_delay = 0
# Tolerant of this shared VM's 10-100 ms stalls (a spurious trip is a flaky test): 500 ms
# watchdog, 25 failed cycles before the bus-error trip.
bus_watchdog = 25
reply_margin_ms = 40.0
max_consecutive_errors = 25

[loop]
rt_priority = 80
max_consecutive_overruns = 50

[ipc]
lock_dir = "{lock_dir}"

[state]
trip_file = "{trip}"

[[joint]]
name = "wrist"
id = 6
model = "XM430-W350"
controller = "{controller}"
{joint_extra}
"#,
        link = link.display(),
        trip = scratch.path("trip.json").display(),
        lock_dir = scratch.path("locks").display(),
        controller = repo(controller).display(),
    );
    let p = scratch.path("npidd.toml");
    std::fs::write(&p, text).unwrap();
    p
}

pub fn start_npidd(config: &Path, prefix: &str, run_on_start: bool) -> Proc {
    let mut cmd = Command::new(bin("npidd"));
    cmd.arg("--config").arg(config).args(["--ipc-prefix", prefix]);
    if run_on_start {
        cmd.arg("--run-on-start");
    }
    Proc(cmd.stdout(Stdio::null()).stderr(Stdio::inherit()).spawn().unwrap())
}

/// A unique prefix per test, so tests run side by side.
pub fn prefix(name: &str) -> String {
    format!("sys-{name}-{}", std::process::id())
}

/// An IPC client of the daemon under `prefix`, waiting up to `timeout` for its services.
pub struct Ipc {
    pub client: Client,
}

impl Ipc {
    pub fn connect(prefix: &str, timeout: Duration) -> Ipc {
        let services = Services::new(prefix).unwrap();
        let node = ipc::node::<ipc::Ipc>(&format!("test-{prefix}")).unwrap();
        let client = Client::new(&services, node);
        let end = Instant::now() + timeout;
        // The heartbeat service is opened last by the daemon: when it exists, all do.
        while client.state_subscriber("wrist").is_err() || client.heartbeat_listener().is_err() {
            assert!(Instant::now() < end, "the daemon's services under {prefix} did not appear");
            std::thread::sleep(Duration::from_millis(50));
        }
        Ipc { client }
    }

    pub fn request(&self, req: ControlRequest) -> ControlResponse {
        let ctl = self.client.control_client().unwrap();
        self.client.request(&ctl, req, Duration::from_secs(30)).unwrap()
    }

    /// Collects state samples until `n` arrived or `timeout`.
    pub fn states(
        &self,
        sub: &ipc::StateSubscriber,
        n: usize,
        timeout: Duration,
    ) -> Vec<ipc::State> {
        let end = Instant::now() + timeout;
        let mut v = Vec::new();
        while v.len() < n && Instant::now() < end {
            while let Ok(Some(s)) = sub.receive() {
                v.push(*s.payload());
            }
            std::thread::sleep(Duration::from_millis(5));
        }
        v
    }

    /// Waits for an event of `kind`.
    pub fn wait_event(
        &self,
        sub: &ipc::EventSubscriber,
        kind: ipc::EventKind,
        timeout: Duration,
    ) -> Option<ipc::Event> {
        let end = Instant::now() + timeout;
        while Instant::now() < end {
            while let Ok(Some(e)) = sub.receive() {
                if e.kind() == Ok(kind) {
                    return Some(*e.payload());
                }
            }
            std::thread::sleep(Duration::from_millis(10));
        }
        None
    }
}

/// Waits until `f` holds.
pub fn eventually(timeout: Duration, mut f: impl FnMut() -> bool) -> bool {
    let end = Instant::now() + timeout;
    while Instant::now() < end {
        if f() {
            return true;
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    f()
}

/// A child whose stdout lines are collected, for tests that wait for what a process reports.
/// Dropped: SIGTERM, up to 3 s to exit, then SIGKILL.
pub struct Piped {
    pub child: Child,
    lines: std::sync::mpsc::Receiver<(String, Instant)>,
    /// Lines read but not yet matched by [`Piped::expect`], with their arrival times.
    pending: Vec<(String, Instant)>,
    /// Every line so far, for failure messages.
    pub seen: Vec<String>,
}

impl Piped {
    /// Spawns `cmd` with stdout piped (stderr inherited unless the caller set it).
    pub fn spawn(cmd: &mut Command) -> Piped {
        let mut child =
            cmd.stdout(Stdio::piped()).spawn().unwrap_or_else(|e| panic!("spawn {cmd:?}: {e}"));
        let out = child.stdout.take().unwrap();
        let (tx, rx) = std::sync::mpsc::channel();
        std::thread::spawn(move || {
            for line in BufReader::new(out).lines().map_while(Result::ok) {
                if tx.send((line, Instant::now())).is_err() {
                    break;
                }
            }
        });
        Piped { child, lines: rx, pending: Vec::new(), seen: Vec::new() }
    }

    /// The first line (earlier unmatched ones first) containing `pat`, and when it arrived;
    /// `None` after `within`.
    pub fn try_expect(&mut self, pat: &str, within: Duration) -> Option<(String, Instant)> {
        if let Some(i) = self.pending.iter().position(|(l, _)| l.contains(pat)) {
            return Some(self.pending.remove(i));
        }
        let end = Instant::now() + within;
        loop {
            let left = end.checked_duration_since(Instant::now())?;
            let (l, at) = self.lines.recv_timeout(left).ok()?;
            self.seen.push(l.clone());
            if l.contains(pat) {
                return Some((l, at));
            }
            self.pending.push((l, at));
        }
    }

    /// Like [`Piped::try_expect`], panicking with everything seen when the line does not come.
    pub fn expect(&mut self, pat: &str, within: Duration) -> (String, Instant) {
        match self.try_expect(pat, within) {
            Some(x) => x,
            None => {
                panic!("no line with {pat:?} within {within:?}; saw:\n{}", self.seen.join("\n"))
            }
        }
    }

    /// Forgets the lines not matched so far: later expectations see only new lines.
    pub fn forget(&mut self) {
        while let Ok(l) = self.lines.try_recv() {
            self.seen.push(l.0);
        }
        self.pending.clear();
    }

    pub fn signal(&self, sig: nix::sys::signal::Signal) {
        let _ = nix::sys::signal::kill(nix::unistd::Pid::from_raw(self.child.id() as i32), sig);
    }

    /// Waits for the exit at most `timeout`.
    pub fn wait_timeout(&mut self, timeout: Duration) -> Option<ExitStatus> {
        let end = Instant::now() + timeout;
        loop {
            if let Ok(Some(s)) = self.child.try_wait() {
                return Some(s);
            }
            if Instant::now() > end {
                return None;
            }
            std::thread::sleep(Duration::from_millis(20));
        }
    }
}

impl Drop for Piped {
    fn drop(&mut self) {
        if let Ok(None) = self.child.try_wait() {
            self.signal(nix::sys::signal::Signal::SIGTERM);
            if self.wait_timeout(Duration::from_secs(3)).is_none() {
                let _ = self.child.kill();
                let _ = self.child.wait();
            }
        }
    }
}
