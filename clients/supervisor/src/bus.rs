//! Bus take-over after the daemon died: only when the prefix lock and the port lock are free
//! (npidd holds both), make every configured joint safe with the same verified sequence npidd
//! uses (`dynamixel::sequence::make_safe_as`), honouring each joint's `safe_state`.

use std::fs::{File, OpenOptions};
use std::os::fd::AsRawFd;
use std::os::unix::fs::OpenOptionsExt;
use std::path::Path;
use std::time::Duration;

use dynamixel::master::serial;
use dynamixel::Master;

#[derive(Debug)]
pub enum TakeoverError {
    /// Someone (the daemon, alive or restarted) holds the port lock: the bus is not ours.
    Locked,
    /// A daemon holds the IPC prefix (pid): it owns the bus, even while reconnecting.
    PrefixHeld(u32),
    /// The port could not be opened or locked.
    Open(String),
}

impl std::fmt::Display for TakeoverError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            TakeoverError::Locked => {
                f.write_str("the port lock is held (the daemon or another process owns the bus)")
            }
            TakeoverError::PrefixHeld(pid) => {
                write!(f, "npidd pid {pid} holds the IPC prefix (it owns the bus)")
            }
            TakeoverError::Open(e) => f.write_str(e),
        }
    }
}

/// The port's advisory lock, held for the take-over.
pub struct PortLock {
    _file: File,
}

/// `flock(LOCK_EX | LOCK_NB)` on `port` (the link is followed: the lock is on the device).
pub fn try_lock(port: &Path) -> Result<PortLock, TakeoverError> {
    let file = OpenOptions::new()
        .read(true)
        .write(true)
        .custom_flags(libc::O_NOCTTY | libc::O_NONBLOCK)
        .open(port)
        .map_err(|e| TakeoverError::Open(format!("open {}: {e}", port.display())))?;
    // SAFETY: flock on a valid, owned descriptor.
    let r = unsafe { libc::flock(file.as_raw_fd(), libc::LOCK_EX | libc::LOCK_NB) };
    if r != 0 {
        let e = std::io::Error::last_os_error();
        return if e.raw_os_error() == Some(libc::EWOULDBLOCK) {
            Err(TakeoverError::Locked)
        } else {
            Err(TakeoverError::Open(format!("flock {}: {e}", port.display())))
        };
    }
    Ok(PortLock { _file: file })
}

/// Result of making one joint safe.
#[derive(Debug, Clone, PartialEq)]
pub struct JointOutcome {
    pub name: String,
    pub id: u8,
    pub result: Result<(), String>,
}

/// Probes the port lock (LOCK_EX|LOCK_NB), then opens the port with `serial::open`, which takes
/// the same exclusive flock and TIOCEXCL itself (as npidd does): a daemon that grabbed the port
/// between the probe and the open makes the open fail, reported as `Locked`. Runs `make_safe` on
/// every `(name, id)` (each attempted up to `attempts` times), then clears exclusivity and closes
/// the port (releasing the lock), so that a restarted daemon can take it.
pub fn make_bus_safe(
    port: &Path,
    baud: u32,
    margin: Duration,
    joints: &[(String, u8, dynamixel::sequence::SafeState)],
    attempts: u32,
) -> Result<Vec<JointOutcome>, TakeoverError> {
    drop(try_lock(port)?);
    let rt = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .map_err(|e| TakeoverError::Open(format!("tokio runtime: {e}")))?;
    rt.block_on(async {
        let path = port
            .to_str()
            .ok_or_else(|| TakeoverError::Open(format!("{}: not UTF-8", port.display())))?;
        let stream = serial::open(path, baud).map_err(|e| {
            if e.to_string().contains("lock") {
                TakeoverError::Locked
            } else {
                TakeoverError::Open(format!("open {path} at {baud} Bd: {e}"))
            }
        })?;
        let mut m = Master::new(stream, baud);
        m.set_margin(margin);
        let mut out = Vec::new();
        for (name, id, safe) in joints {
            let mut result = Err(String::from("not attempted"));
            for _ in 0..attempts.max(1) {
                let r = tokio::time::timeout(
                    Duration::from_secs(2),
                    dynamixel::sequence::make_safe_as(&mut m, *id, *safe),
                )
                .await;
                result = match r {
                    Ok(Ok(_report)) => Ok(()),
                    Ok(Err(e)) => Err(e.to_string()),
                    Err(_) => Err("timed out".into()),
                };
                if result.is_ok() {
                    break;
                }
            }
            out.push(JointOutcome { name: name.clone(), id: *id, result });
        }
        // Leave the port as the daemon expects to find it.
        let _ = m.get_mut().set_exclusive(false);
        Ok(out)
    })
}
