//! One daemon per IPC prefix (DECISIONS.md): npidd claims its prefix with `flock` on
//! `<lock_dir>/<prefix>.lock`, which holds its pid, for as long as it runs (bus outages
//! included). A second daemon on the prefix exits 8 naming the holder; the supervisor takes the
//! bus over only while the lock is free. The kernel drops the lock when the holder dies, so a
//! kill -9 never leaves a stale claim.

use std::fs::{File, OpenOptions};
use std::io::{Read, Seek, SeekFrom, Write};
use std::os::fd::AsRawFd;
use std::path::{Path, PathBuf};

/// The claim; released on drop (or by the kernel when the process dies).
#[derive(Debug)]
pub struct PrefixLock {
    _file: File,
    pub path: PathBuf,
}

#[derive(Debug, thiserror::Error)]
pub enum LockError {
    #[error("IPC prefix `{prefix}` is in use by another npidd (pid {pid}; lock {path})", pid = .pid.map_or("unknown".to_string(), |p| p.to_string()), path = .path.display())]
    Held { prefix: String, pid: Option<u32>, path: PathBuf },
    #[error("lock file {path}: {message}", path = .path.display())]
    Io { path: PathBuf, message: String },
}

/// `<dir>/<prefix>.lock`, with `/` in the prefix written as `%2F` (one file per prefix).
pub fn lock_path(dir: &Path, prefix: &str) -> PathBuf {
    dir.join(format!("{}.lock", prefix.replace('%', "%25").replace('/', "%2F")))
}

fn open(path: &Path) -> Result<File, LockError> {
    if let Some(d) = path.parent() {
        std::fs::create_dir_all(d).map_err(|e| LockError::Io {
            path: path.to_path_buf(),
            message: format!("cannot create {}: {e}", d.display()),
        })?;
    }
    OpenOptions::new()
        .read(true)
        .write(true)
        .create(true)
        .truncate(false)
        .open(path)
        .map_err(|e| LockError::Io { path: path.to_path_buf(), message: e.to_string() })
}

fn try_flock(f: &File) -> std::io::Result<bool> {
    // SAFETY: flock on a descriptor owned by `f`.
    let r = unsafe { libc::flock(f.as_raw_fd(), libc::LOCK_EX | libc::LOCK_NB) };
    if r == 0 {
        return Ok(true);
    }
    let e = std::io::Error::last_os_error();
    if e.raw_os_error() == Some(libc::EWOULDBLOCK) {
        Ok(false)
    } else {
        Err(e)
    }
}

fn read_pid(f: &mut File) -> Option<u32> {
    let mut s = String::new();
    f.seek(SeekFrom::Start(0)).ok()?;
    f.read_to_string(&mut s).ok()?;
    s.trim().parse().ok()
}

impl PrefixLock {
    /// Claims `prefix`, writing our pid into the lock file.
    pub fn acquire(dir: &Path, prefix: &str) -> Result<PrefixLock, LockError> {
        let path = lock_path(dir, prefix);
        let mut f = open(&path)?;
        match try_flock(&f) {
            Ok(true) => {}
            Ok(false) => {
                return Err(LockError::Held {
                    prefix: prefix.to_string(),
                    pid: read_pid(&mut f),
                    path,
                })
            }
            Err(e) => return Err(LockError::Io { path, message: format!("flock: {e}") }),
        }
        let io = |e: std::io::Error| LockError::Io { path: path.clone(), message: e.to_string() };
        f.set_len(0).map_err(io)?;
        f.seek(SeekFrom::Start(0)).map_err(io)?;
        writeln!(f, "{}", std::process::id()).map_err(io)?;
        f.flush().map_err(io)?;
        Ok(PrefixLock { _file: f, path })
    }
}

/// Who holds `prefix` right now: `Some(pid)` (pid 0 when unreadable) while a daemon holds it,
/// `None` when it is free. Probes with a non-blocking flock that is released at once.
pub fn holder(dir: &Path, prefix: &str) -> Result<Option<u32>, LockError> {
    let path = lock_path(dir, prefix);
    if !path.exists() {
        return Ok(None);
    }
    let mut f = open(&path)?;
    match try_flock(&f) {
        Ok(true) => Ok(None), // dropped with `f`: the probe releases at once
        Ok(false) => Ok(Some(read_pid(&mut f).unwrap_or(0))),
        Err(e) => Err(LockError::Io { path, message: format!("flock: {e}") }),
    }
}

/// The lock folder: `ipc.lock_dir` when configured; else /run/npid when it can be created
/// (root, or the service's RuntimeDirectory), else $XDG_RUNTIME_DIR/npid, else /tmp/npid-<uid>.
pub fn resolve_dir(configured: Option<&Path>) -> PathBuf {
    if let Some(d) = configured {
        return d.to_path_buf();
    }
    let run = PathBuf::from("/run/npid");
    if std::fs::create_dir_all(&run).is_ok() && writable(&run) {
        return run;
    }
    if let Some(x) = std::env::var_os("XDG_RUNTIME_DIR") {
        return PathBuf::from(x).join("npid");
    }
    // SAFETY: getuid has no preconditions.
    PathBuf::from(format!("/tmp/npid-{}", unsafe { libc::getuid() }))
}

fn writable(d: &Path) -> bool {
    let c = std::ffi::CString::new(d.as_os_str().as_encoded_bytes()).unwrap_or_default();
    // SAFETY: access() on a NUL-terminated path.
    unsafe { libc::access(c.as_ptr(), libc::W_OK) == 0 }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_second_claim_names_the_first_holder() {
        let d = std::env::temp_dir().join(format!("npidd-lock-{}", std::process::id()));
        let a = PrefixLock::acquire(&d, "a/b").unwrap();
        assert!(a.path.ends_with("a%2Fb.lock"));
        // flock locks belong to the open file description: a second open in the same process
        // conflicts like another process would.
        match PrefixLock::acquire(&d, "a/b") {
            Err(LockError::Held { pid, .. }) => assert_eq!(pid, Some(std::process::id())),
            other => panic!("{other:?}"),
        }
        assert_eq!(holder(&d, "a/b").unwrap(), Some(std::process::id()));
        assert_eq!(holder(&d, "other").unwrap(), None);
        drop(a);
        assert_eq!(holder(&d, "a/b").unwrap(), None);
        let _b = PrefixLock::acquire(&d, "a/b").unwrap();
        let _ = std::fs::remove_dir_all(&d);
    }
}
