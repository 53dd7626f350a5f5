//! Talking to npidd: the iceoryx2 node, control requests, and the latest samples of the streams.

use std::time::{Duration, Instant};

use ipc::iceoryx2::port::listener::Listener;
use ipc::{
    heartbeat_id, Client, ControlClient, ControlKind, ControlRequest, ControlResponse, Services,
};

use crate::Failure;

/// A connection to the daemon under one prefix.
pub struct Daemon {
    pub client: Client,
    pub prefix: String,
    timeout: Duration,
    control: Option<ControlClient>,
}

fn unreachable(prefix: &str, what: &str, e: impl core::fmt::Display) -> Failure {
    Failure::unreachable(format!("npidd is not reachable under IPC prefix `{prefix}` ({what}: {e}); is it running with --ipc-prefix {prefix}?"))
}

impl Daemon {
    /// A node for this process. Fails with Usage for an invalid prefix; never with Unreachable
    /// (the services are opened on use).
    pub fn new(prefix: &str, timeout: Duration) -> Result<Daemon, Failure> {
        let services = Services::new(prefix).map_err(|e| Failure::usage(e.to_string()))?;
        let node = ipc::node::<ipc::Ipc>(&format!("npidctl-{}", std::process::id()))
            .map_err(|e| Failure::unreachable(format!("cannot create an iceoryx2 node: {e}")))?;
        Ok(Daemon {
            client: Client::new(&services, node),
            prefix: prefix.to_owned(),
            timeout,
            control: None,
        })
    }

    fn control(&mut self) -> Result<&ControlClient, Failure> {
        if self.control.is_none() {
            let c = self
                .client
                .control_client_as(ipc::ClientRole::Ctl)
                .map_err(|e| unreachable(&self.prefix, "control service", e))?;
            self.control = Some(c);
        }
        Ok(self.control.as_ref().expect("set above"))
    }

    /// Sends a request and waits for its answer (a refusal is an answer, not an error).
    pub fn request(&mut self, req: ControlRequest) -> Result<ControlResponse, Failure> {
        let timeout = self.timeout;
        let prefix = self.prefix.clone();
        self.control()?;
        let ctl = self.control.as_ref().expect("opened above");
        // One send only: a resent StartRun could be refused as a duplicate after the first one
        // started the run.
        self.client.request(ctl, req, timeout).map_err(|e| unreachable(&prefix, "no answer", e))
    }

    /// Sends a request of `kind` with no payload.
    pub fn command(&mut self, kind: ControlKind) -> Result<ControlResponse, Failure> {
        self.request(ControlRequest::new(kind, request_id()))
    }

    /// The joints under the prefix (sorted by name).
    pub fn joints(&self) -> Result<Vec<String>, Failure> {
        self.client.joints().map_err(|e| unreachable(&self.prefix, "list joints", e))
    }

    pub fn state(&self, joint: &str) -> Result<ipc::StateSubscriber, Failure> {
        self.client
            .state_subscriber(joint)
            .map_err(|e| unreachable(&self.prefix, "state service", e))
    }
    pub fn timing(&self) -> Result<ipc::TimingSubscriber, Failure> {
        self.client.timing_subscriber().map_err(|e| unreachable(&self.prefix, "timing service", e))
    }
    /// Run lifecycle events (history of `ipc::qos::LIFECYCLE_HISTORY`), for `runs`.
    pub fn lifecycle(&self) -> Result<ipc::EventSubscriber, Failure> {
        self.client
            .lifecycle_subscriber()
            .map_err(|e| unreachable(&self.prefix, "lifecycle service", e))
    }
    pub fn events(&self) -> Result<ipc::EventSubscriber, Failure> {
        self.client.events_subscriber().map_err(|e| unreachable(&self.prefix, "events service", e))
    }
    pub fn heartbeat(&self) -> Result<Listener<ipc::Ipc>, Failure> {
        self.client
            .heartbeat_listener()
            .map_err(|e| unreachable(&self.prefix, "heartbeat service", e))
    }
}

/// A request id that differs between invocations (the daemon echoes it).
pub fn request_id() -> u64 {
    let t = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_nanos() as u64);
    t ^ ((std::process::id() as u64) << 40)
}

/// CLOCK_MONOTONIC now, ns (the clock of `t_mono_ns` in every message).
pub fn mono_now_ns() -> u64 {
    let mut ts = libc::timespec { tv_sec: 0, tv_nsec: 0 };
    // SAFETY: clock_gettime writes a timespec; CLOCK_MONOTONIC always exists on Linux.
    unsafe { libc::clock_gettime(libc::CLOCK_MONOTONIC, &mut ts) };
    ts.tv_sec as u64 * 1_000_000_000 + ts.tv_nsec as u64
}

/// What the heartbeat said recently.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Liveness {
    /// Beats (healthy cycle) seen.
    pub beats: u64,
    /// DEGRADED notifications seen (alive but tripped or overrunning).
    pub degraded: u64,
    /// The notifier went away (orderly exit) or was found dead.
    pub gone: bool,
    /// When the last beat or DEGRADED arrived.
    pub last: Option<Instant>,
}

impl Liveness {
    /// Collects what the listener has without blocking.
    pub fn poll(&mut self, l: &Listener<ipc::Ipc>) {
        let mut ids = Vec::new();
        let _ = l.try_wait(|a| ids.push(a.id.as_value()));
        self.add(&ids);
    }
    pub fn add(&mut self, ids: &[usize]) {
        for &id in ids {
            match id {
                heartbeat_id::BEAT => {
                    self.beats += 1;
                    self.last = Some(Instant::now());
                    self.gone = false;
                }
                heartbeat_id::DEGRADED => {
                    self.degraded += 1;
                    self.last = Some(Instant::now());
                    self.gone = false;
                }
                heartbeat_id::NOTIFIER_DROPPED | heartbeat_id::NOTIFIER_DEAD => self.gone = true,
                _ => {}
            }
        }
    }
    /// "alive", "degraded", "silent" (nothing within the heartbeat deadline) or "gone".
    pub fn verdict(&self, now: Instant) -> &'static str {
        let fresh =
            self.last.is_some_and(|t| now.duration_since(t) <= ipc::qos::HEARTBEAT_DEADLINE);
        if self.gone && !fresh {
            "gone"
        } else if !fresh {
            "silent"
        } else if self.degraded > 0 && self.beats == 0 {
            "degraded"
        } else {
            "alive"
        }
    }
    pub fn age(&self, now: Instant) -> Option<Duration> {
        self.last.map(|t| now.duration_since(t))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn liveness_verdicts() {
        let now = Instant::now();
        let mut l = Liveness::default();
        assert_eq!(l.verdict(now), "silent");
        l.add(&[heartbeat_id::NOTIFIER_CREATED, heartbeat_id::BEAT]);
        assert_eq!(l.verdict(Instant::now()), "alive");
        let mut d = Liveness::default();
        d.add(&[heartbeat_id::DEGRADED]);
        assert_eq!(d.verdict(Instant::now()), "degraded");
        let mut g = Liveness::default();
        g.add(&[heartbeat_id::NOTIFIER_DROPPED]);
        assert_eq!(g.verdict(Instant::now()), "gone");
        // A beat older than the deadline is silence.
        let later = Instant::now() + ipc::qos::HEARTBEAT_DEADLINE + Duration::from_millis(50);
        assert_eq!(l.verdict(later), "silent");
    }

    #[test]
    fn the_monotonic_clock_advances() {
        let a = mono_now_ns();
        std::thread::sleep(Duration::from_millis(2));
        assert!(mono_now_ns() > a + 1_000_000);
    }
}
