//! The bus link: a serial transport that can be closed and reopened under a running master, and
//! the check for other processes that have the bus device open.
//!
//! On an outage the port is closed at once: a process that keeps the descriptor of an unplugged
//! USB adapter keeps its device node alive, and the adapter re-enumerates under another name
//! (ttyUSB1) when it comes back. While closed, every transaction fails with `NotConnected`.

use std::io;
use std::os::unix::fs::{FileTypeExt, MetadataExt};
use std::path::Path;
use std::pin::Pin;
use std::task::{Context, Poll};

use tokio::io::{AsyncRead, AsyncWrite, ReadBuf};

/// A transport that may be absent (closed).
pub struct LinkPort<T>(Option<T>);

impl<T> LinkPort<T> {
    pub fn open(t: T) -> Self {
        LinkPort(Some(t))
    }
    pub fn closed() -> Self {
        LinkPort(None)
    }
    pub fn is_open(&self) -> bool {
        self.0.is_some()
    }
    /// Drops the transport (closing its descriptor).
    pub fn close(&mut self) {
        self.0 = None;
    }
    pub fn get_mut(&mut self) -> Option<&mut T> {
        self.0.as_mut()
    }
}

fn not_connected() -> io::Error {
    io::Error::new(io::ErrorKind::NotConnected, "the bus port is closed (outage)")
}

impl<T: AsyncRead + Unpin> AsyncRead for LinkPort<T> {
    fn poll_read(
        self: Pin<&mut Self>,
        cx: &mut Context<'_>,
        buf: &mut ReadBuf<'_>,
    ) -> Poll<io::Result<()>> {
        match &mut self.get_mut().0 {
            Some(t) => Pin::new(t).poll_read(cx, buf),
            None => Poll::Ready(Err(not_connected())),
        }
    }
}

impl<T: AsyncWrite + Unpin> AsyncWrite for LinkPort<T> {
    fn poll_write(self: Pin<&mut Self>, cx: &mut Context<'_>, b: &[u8]) -> Poll<io::Result<usize>> {
        match &mut self.get_mut().0 {
            Some(t) => Pin::new(t).poll_write(cx, b),
            None => Poll::Ready(Err(not_connected())),
        }
    }
    fn poll_flush(self: Pin<&mut Self>, cx: &mut Context<'_>) -> Poll<io::Result<()>> {
        match &mut self.get_mut().0 {
            Some(t) => Pin::new(t).poll_flush(cx),
            None => Poll::Ready(Err(not_connected())),
        }
    }
    fn poll_shutdown(self: Pin<&mut Self>, cx: &mut Context<'_>) -> Poll<io::Result<()>> {
        match &mut self.get_mut().0 {
            Some(t) => Pin::new(t).poll_shutdown(cx),
            None => Poll::Ready(Ok(())),
        }
    }
}

/// Another process with the bus device open.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Opener {
    pub pid: u32,
    pub command: String,
}

impl std::fmt::Display for Opener {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "pid {} ({})", self.pid, self.command)
    }
}

/// Processes other than this one that have `port`'s device open (by device number, so links and
/// aliases count). Advisory locks stop only lock-aware openers; a plain `open()` by another
/// program would share the bytes on the wire. The process serving a pseudo-terminal (it holds
/// the PTY's master: dxl-sim) is the device side, not a foreign opener. Processes whose /proc
/// entries we may not read are not seen.
pub fn foreign_openers(port: &Path) -> Vec<Opener> {
    let Ok(meta) = std::fs::metadata(port) else { return Vec::new() };
    if !meta.file_type().is_char_device() {
        return Vec::new();
    }
    let rdev = meta.rdev();
    let pty_index = pty_index(port);
    let me = std::process::id();
    let mut found = Vec::new();
    let Ok(procs) = std::fs::read_dir("/proc") else { return found };
    for p in procs.flatten() {
        let Some(pid) = p.file_name().to_str().and_then(|s| s.parse::<u32>().ok()) else {
            continue;
        };
        if pid == me {
            continue;
        }
        let Ok(fds) = std::fs::read_dir(p.path().join("fd")) else { continue };
        let mut opens = false;
        let mut serves = false;
        for fd in fds.flatten() {
            let Ok(m) = std::fs::metadata(fd.path()) else { continue };
            if !m.file_type().is_char_device() {
                continue;
            }
            if m.rdev() == rdev {
                opens = true;
            } else if let Some(k) = pty_index {
                // A PTY master (ptmx) fd: fdinfo names the slave it serves.
                let info = p.path().join("fdinfo").join(fd.file_name());
                if let Ok(text) = std::fs::read_to_string(info) {
                    serves |= text.lines().any(|l| {
                        l.strip_prefix("tty-index:").map(str::trim) == Some(&*k.to_string())
                    });
                }
            }
        }
        if opens && !serves {
            let command = std::fs::read_to_string(p.path().join("comm"))
                .map(|s| s.trim().to_string())
                .unwrap_or_else(|_| "?".into());
            found.push(Opener { pid, command });
        }
    }
    found
}

/// K for /dev/pts/K.
fn pty_index(port: &Path) -> Option<u32> {
    let real = std::fs::canonicalize(port).ok()?;
    let rest = real.to_str()?.strip_prefix("/dev/pts/")?;
    rest.parse().ok()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn finds_a_foreign_opener_of_a_pty_but_not_its_server() {
        // This process serves a PTY (holds the master); a child opens the slave.
        let pty = nix::pty::openpty(None, None).unwrap();
        // openpty's descriptors are inheritable: the child must not inherit the master (it
        // would then serve the PTY itself and rightly not count).
        nix::fcntl::fcntl(
            &pty.master,
            nix::fcntl::FcntlArg::F_SETFD(nix::fcntl::FdFlag::FD_CLOEXEC),
        )
        .unwrap();
        let slave = nix::unistd::ttyname(&pty.slave).unwrap();
        drop(pty.slave);
        let mut child = std::process::Command::new("sleep")
            .arg("30")
            .stdin(std::fs::File::open(&slave).unwrap())
            .spawn()
            .unwrap();
        std::thread::sleep(std::time::Duration::from_millis(100));
        let found = foreign_openers(&slave);
        let _ = child.kill();
        let _ = child.wait();
        assert!(found.iter().any(|o| o.pid == child.id() && o.command == "sleep"), "{found:?}");
        drop(pty.master);
    }
}
