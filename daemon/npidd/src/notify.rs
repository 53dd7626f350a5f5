//! systemd notification (sd_notify): READY=1 once the bus is up, WATCHDOG=1 while the cycle is
//! healthy, STOPPING=1 on the way out. A no-op when not started by systemd.

use std::os::unix::net::UnixDatagram;

pub struct Notifier {
    socket: Option<(UnixDatagram, std::os::unix::net::SocketAddr)>,
}

impl Notifier {
    pub fn from_env() -> Notifier {
        let Some(path) = std::env::var_os("NOTIFY_SOCKET") else {
            return Notifier { socket: None };
        };
        let path = path.to_string_lossy().into_owned();
        let addr = if let Some(name) = path.strip_prefix('@') {
            use std::os::linux::net::SocketAddrExt;
            std::os::unix::net::SocketAddr::from_abstract_name(name.as_bytes())
        } else {
            std::os::unix::net::SocketAddr::from_pathname(&path)
        };
        let socket = match (UnixDatagram::unbound(), addr) {
            (Ok(s), Ok(a)) => Some((s, a)),
            _ => None,
        };
        Notifier { socket }
    }

    pub fn enabled(&self) -> bool {
        self.socket.is_some()
    }

    pub fn send(&self, state: &str) {
        if let Some((s, a)) = &self.socket {
            let _ = s.send_to_addr(state.as_bytes(), a);
        }
    }

    /// The watchdog interval systemd asked for (WATCHDOG_USEC), if any.
    pub fn watchdog_interval() -> Option<std::time::Duration> {
        let us: u64 = std::env::var("WATCHDOG_USEC").ok()?.parse().ok()?;
        Some(std::time::Duration::from_micros(us))
    }
}
