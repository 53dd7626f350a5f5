//! The real-time server behind `dxl-sim`: one bus on a pseudo-terminal, advanced by the wall
//! clock, plus a control socket at `LINK.ctl`.
//!
//! The server keeps its own handle on the PTY's slave side open, so a master that dies (kill -9)
//! or closes the port causes no hang-up: the next process that opens the link is served.

use std::io::{BufRead, BufReader, ErrorKind, Write};
use std::os::fd::{AsFd, OwnedFd};
use std::os::unix::net::{UnixListener, UnixStream};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use nix::fcntl::{fcntl, FcntlArg, OFlag};
use nix::poll::{poll, PollFd, PollFlags, PollTimeout};
use nix::sys::termios;

use dynamixel::control_table::hardware_error;
use dynamixel::units::wire_time_s;

use crate::actuator::Actuator;
use crate::bus::{Bus, Reply};

/// How the server paces the line.
#[derive(Debug, Clone, Copy)]
pub struct LineConfig {
    pub baud: u32,
    /// Add the wire time of request and reply at `baud` before each reply.
    pub pace: bool,
    /// A partial packet is dropped after this much silence (the protocol says 1.5 ms).
    pub interbyte_timeout: Duration,
}

pub struct Pty {
    master: OwnedFd,
    /// Held open so the master never sees a hang-up when clients come and go.
    _slave: OwnedFd,
    pub slave_path: PathBuf,
}

impl Pty {
    /// Opens a raw-mode pseudo-terminal pair.
    pub fn open() -> nix::Result<Pty> {
        let pair = nix::pty::openpty(None, None)?;
        let mut t = termios::tcgetattr(&pair.slave)?;
        termios::cfmakeraw(&mut t);
        termios::tcsetattr(&pair.slave, termios::SetArg::TCSANOW, &t)?;
        let slave_path = nix::unistd::ttyname(&pair.slave)?;
        let flags = OFlag::from_bits_truncate(fcntl(&pair.master, FcntlArg::F_GETFL)?);
        fcntl(&pair.master, FcntlArg::F_SETFL(flags | OFlag::O_NONBLOCK))?;
        Ok(Pty { master: pair.master, _slave: pair.slave, slave_path })
    }
}

/// Creates `link` as a symlink to `target`, replacing a stale symlink (never a regular file).
pub fn make_link(link: &Path, target: &Path) -> std::io::Result<()> {
    match std::fs::symlink_metadata(link) {
        Ok(m) if m.file_type().is_symlink() => std::fs::remove_file(link)?,
        Ok(_) => {
            return Err(std::io::Error::new(
                ErrorKind::AlreadyExists,
                format!("{} exists and is not a symlink", link.display()),
            ))
        }
        Err(_) => {}
    }
    std::os::unix::fs::symlink(target, link)
}

/// The path of the control socket of a link.
pub fn control_path(link: &Path) -> PathBuf {
    let mut s = link.as_os_str().to_owned();
    s.push(".ctl");
    PathBuf::from(s)
}

pub struct Server<A> {
    pty: Pty,
    bus: Bus<A>,
    line: LineConfig,
    control: UnixListener,
    clients: Vec<BufReader<UnixStream>>,
    replies: Vec<Reply>,
    stop: Arc<AtomicBool>,
}

impl<A: Actuator> Server<A> {
    pub fn new(
        pty: Pty,
        bus: Bus<A>,
        line: LineConfig,
        control: UnixListener,
        stop: Arc<AtomicBool>,
    ) -> std::io::Result<Self> {
        control.set_nonblocking(true)?;
        Ok(Server { pty, bus, line, control, clients: Vec::new(), replies: Vec::new(), stop })
    }

    pub fn bus(&self) -> &Bus<A> {
        &self.bus
    }

    /// Serves until `stop` is set.
    pub fn run(&mut self) -> std::io::Result<()> {
        let mut last = Instant::now();
        let mut last_rx = Instant::now();
        let mut buf = [0u8; 4096];
        while !self.stop.load(Ordering::Relaxed) && !SIGNALLED.load(Ordering::Relaxed) {
            let wait_ms: u16 = if self.bus.has_partial() { 1 } else { 5 };
            let (master_ready, control_ready, client_ready) = {
                let mut fds = Vec::with_capacity(2 + self.clients.len());
                fds.push(PollFd::new(self.pty.master.as_fd(), PollFlags::POLLIN));
                fds.push(PollFd::new(self.control.as_fd(), PollFlags::POLLIN));
                for c in &self.clients {
                    fds.push(PollFd::new(c.get_ref().as_fd(), PollFlags::POLLIN));
                }
                match poll(&mut fds, PollTimeout::from(wait_ms)) {
                    Ok(_) => {}
                    Err(nix::errno::Errno::EINTR) => continue,
                    Err(e) => return Err(e.into()),
                }
                let ready = |f: &PollFd| f.revents().is_some_and(|r| !r.is_empty());
                (ready(&fds[0]), ready(&fds[1]), fds[2..].iter().map(ready).collect::<Vec<_>>())
            };
            let now = Instant::now();
            self.bus.advance(now.duration_since(last).as_secs_f64());
            last = now;

            if master_ready {
                match nix::unistd::read(self.pty.master.as_fd(), &mut buf) {
                    Ok(n) if n > 0 => {
                        last_rx = now;
                        let mut replies = std::mem::take(&mut self.replies);
                        self.bus.receive(&buf[..n], &mut replies);
                        self.send(&mut replies, n)?;
                        self.replies = replies;
                    }
                    // EIO cannot happen while we hold the slave; EAGAIN is a spurious wake-up.
                    Ok(_) | Err(nix::errno::Errno::EAGAIN) | Err(nix::errno::Errno::EIO) => {}
                    Err(e) => return Err(e.into()),
                }
            }
            if self.bus.has_partial() && now.duration_since(last_rx) > self.line.interbyte_timeout {
                let mut replies = std::mem::take(&mut self.replies);
                self.bus.on_gap(&mut replies);
                self.send(&mut replies, 0)?;
                self.replies = replies;
            }
            if control_ready {
                loop {
                    match self.control.accept() {
                        Ok((s, _)) => {
                            s.set_nonblocking(false)?;
                            s.set_read_timeout(Some(Duration::from_millis(200)))?;
                            self.clients.push(BufReader::new(s));
                        }
                        Err(e) if e.kind() == ErrorKind::WouldBlock => break,
                        Err(e) => return Err(e),
                    }
                }
            }
            let mut closed = Vec::new();
            for (i, ready) in client_ready.iter().enumerate() {
                if *ready && !self.serve_control(i) {
                    closed.push(i);
                }
            }
            for i in closed.into_iter().rev() {
                self.clients.remove(i);
            }
        }
        Ok(())
    }

    /// Writes the replies, honouring Return Delay Time, injected delays and optional pacing.
    fn send(&mut self, replies: &mut Vec<Reply>, request_bytes: usize) -> std::io::Result<()> {
        let mut first = true;
        for r in replies.drain(..) {
            let mut delay = r.delay_s;
            if self.line.pace {
                let req = if first { request_bytes } else { 0 };
                delay += wire_time_s(req + r.bytes.len(), self.line.baud);
            }
            first = false;
            if delay > 0.0 {
                std::thread::sleep(Duration::from_secs_f64(delay));
            }
            self.write_all(&r.bytes)?;
        }
        Ok(())
    }

    fn write_all(&mut self, mut bytes: &[u8]) -> std::io::Result<()> {
        let give_up = Instant::now() + Duration::from_millis(50);
        while !bytes.is_empty() {
            match nix::unistd::write(&self.pty.master, bytes) {
                Ok(n) => bytes = &bytes[n..],
                Err(nix::errno::Errno::EAGAIN) => {
                    // Nobody reads the slave side: the buffer is full. Drop, like a line
                    // without a listener.
                    if Instant::now() > give_up {
                        return Ok(());
                    }
                    std::thread::sleep(Duration::from_micros(200));
                }
                Err(nix::errno::Errno::EIO) => return Ok(()),
                Err(e) => return Err(e.into()),
            }
        }
        Ok(())
    }

    /// Serves the lines client `i` sent (all of them: a BufReader may hold several after one
    /// wake-up); false when the client is gone.
    fn serve_control(&mut self, i: usize) -> bool {
        loop {
            let mut line = String::new();
            match self.clients[i].read_line(&mut line) {
                Ok(0) | Err(_) => return false,
                Ok(_) => {}
            }
            let reply = control_command(&mut self.bus, line.trim());
            let s = self.clients[i].get_mut();
            if s.write_all(reply.as_bytes()).and_then(|_| s.write_all(b"\n")).is_err() {
                return false;
            }
            if self.clients[i].buffer().is_empty() {
                return true;
            }
        }
    }
}

/// One command of the control socket; returns the reply line.
///
/// `get ID ADDR LEN` -> `ok HEX...`; `write ID ADDR HEX` -> `ok` (as another master's Write
/// instruction would); `fault ID KIND [VALUE]` with KIND in drop, corrupt,
/// delay_ms, silent, hwerror -> `ok`; `clear ID` -> `ok`; `state ID` -> `ok key=value ...`.
pub fn control_command<A: Actuator>(bus: &mut Bus<A>, line: &str) -> String {
    match control_inner(bus, line) {
        Ok(s) => s,
        Err(e) => format!("err {e}"),
    }
}

fn parse<T: std::str::FromStr>(what: &str, s: Option<&str>) -> Result<T, String> {
    let s = s.ok_or_else(|| format!("missing {what}"))?;
    s.parse().map_err(|_| format!("invalid {what} '{s}'"))
}

fn control_inner<A: Actuator>(bus: &mut Bus<A>, line: &str) -> Result<String, String> {
    let mut w = line.split_whitespace();
    let cmd = w.next().ok_or("empty command")?;
    match cmd {
        "get" => {
            let id: u8 = parse("ID", w.next())?;
            let address: u16 = parse("ADDR", w.next())?;
            let len: u16 = parse("LEN", w.next())?;
            let d = bus.device(id).ok_or_else(|| format!("no device with ID {id}"))?;
            let bytes = d
                .peek(address, len)
                .ok_or_else(|| format!("{address}+{len} is outside the control table"))?;
            let hex: Vec<String> = bytes.iter().map(|b| format!("{b:02X}")).collect();
            Ok(format!("ok {}", hex.join("")))
        }
        "write" => {
            // What another master on the bus would do (a Write instruction with the device's
            // semantics: ranges, access, EEPROM lock), for tests of foreign writes.
            let id: u8 = parse("ID", w.next())?;
            let address: u16 = parse("ADDR", w.next())?;
            let hex = w.next().ok_or("missing HEX")?;
            if hex.len() % 2 != 0 || hex.is_empty() {
                return Err(format!("HEX '{hex}' is not whole bytes"));
            }
            let data = (0..hex.len())
                .step_by(2)
                .map(|i| u8::from_str_radix(&hex[i..i + 2], 16))
                .collect::<Result<Vec<u8>, _>>()
                .map_err(|_| format!("HEX '{hex}' is not hexadecimal"))?;
            let slot = bus.slot_mut(id).ok_or_else(|| format!("no device with ID {id}"))?;
            slot.device.write(address, &data).map_err(|e| format!("device refused: {e}"))?;
            Ok("ok".into())
        }
        "fault" => {
            let id: u8 = parse("ID", w.next())?;
            let kind = w.next().ok_or("missing KIND")?;
            let value = w.next();
            apply_fault(bus, id, kind, value)?;
            Ok("ok".into())
        }
        "clear" => {
            let id: u8 = parse("ID", w.next())?;
            let slot = bus.slot_mut(id).ok_or_else(|| format!("no device with ID {id}"))?;
            slot.faults = Default::default();
            Ok("ok".into())
        }
        "state" => {
            let id: u8 = parse("ID", w.next())?;
            let d = bus.device(id).ok_or_else(|| format!("no device with ID {id}"))?;
            Ok(format!(
                "ok q_rad={:.9} qd_rad_s={:.9} current_a={:.6} output={} watchdog_expired={} hw_error={} t_s={:.6}",
                d.actuator().true_position_rad(),
                d.actuator().true_velocity_rad_s(),
                d.actuator().present_current_a(),
                d.output_enabled() as u8,
                d.watchdog_expired() as u8,
                d.hardware_error_status(),
                d.time_s()
            ))
        }
        other => Err(format!("unknown command '{other}' (get, write, fault, clear, state)")),
    }
}

/// Applies one fault (`drop RATE`, `corrupt RATE`, `delay_ms MS`, `silent on|off`,
/// `hwerror NAME|BITS`).
pub fn apply_fault<A: Actuator>(
    bus: &mut Bus<A>,
    id: u8,
    kind: &str,
    value: Option<&str>,
) -> Result<(), String> {
    let slot = bus.slot_mut(id).ok_or_else(|| format!("no device with ID {id}"))?;
    let rate = |v: Option<&str>| -> Result<f64, String> {
        let r: f64 = parse("rate", v)?;
        if (0.0..=1.0).contains(&r) {
            Ok(r)
        } else {
            Err(format!("rate {r} outside 0..=1"))
        }
    };
    match kind {
        "drop" => slot.faults.drop_rate = rate(value)?,
        "corrupt" => slot.faults.corrupt_rate = rate(value)?,
        "delay_ms" => {
            let ms: f64 = parse("milliseconds", value)?;
            if !(0.0..=10_000.0).contains(&ms) {
                return Err(format!("delay {ms} ms outside 0..=10000"));
            }
            slot.faults.delay_s = ms / 1000.0;
        }
        "silent" => {
            slot.faults.silent = match value.unwrap_or("on") {
                "on" | "1" | "true" => true,
                "off" | "0" | "false" => false,
                v => return Err(format!("silent takes on or off, not '{v}'")),
            }
        }
        "hwerror" => {
            let v = value.ok_or("missing error bit name")?;
            let bits = hardware_error::from_name(v)
                .or_else(|| v.strip_prefix("0x").and_then(|h| u8::from_str_radix(h, 16).ok()))
                .or_else(|| v.parse().ok())
                .ok_or_else(|| {
                    let names: Vec<&str> = hardware_error::NAMES.iter().map(|(n, _)| *n).collect();
                    format!("unknown hardware error '{v}' (one of {})", names.join(", "))
                })?;
            slot.device.raise_hardware_error(bits);
        }
        other => {
            return Err(format!(
                "unknown fault '{other}' (drop, corrupt, delay_ms, silent, hwerror)"
            ))
        }
    }
    Ok(())
}

/// Set by SIGINT/SIGTERM once [`stop_on_signals`] installed the handlers; every server stops.
pub static SIGNALLED: AtomicBool = AtomicBool::new(false);

/// Installs SIGINT/SIGTERM handlers that set [`SIGNALLED`].
pub fn stop_on_signals() -> nix::Result<()> {
    extern "C" fn on_signal(_: nix::libc::c_int) {
        SIGNALLED.store(true, Ordering::Relaxed);
    }
    let action = nix::sys::signal::SigAction::new(
        nix::sys::signal::SigHandler::Handler(on_signal),
        nix::sys::signal::SaFlags::empty(),
        nix::sys::signal::SigSet::empty(),
    );
    for sig in [nix::sys::signal::Signal::SIGINT, nix::sys::signal::Signal::SIGTERM] {
        // SAFETY: the handler only stores to an atomic.
        unsafe { nix::sys::signal::sigaction(sig, &action)? };
    }
    Ok(())
}
