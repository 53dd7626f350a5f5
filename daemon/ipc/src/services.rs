//! Service names and QoS. Every process opens the services through [`Services`], so names and
//! settings live in exactly one place.

use iceoryx2::node::NodeView;
use iceoryx2::port::event_id::EventId;
use iceoryx2::prelude::*;
use iceoryx2::service::port_factory::{event, publish_subscribe, request_response};

use crate::types::{ControlRequest, ControlResponse, Event, Setpoint, State, Timing};
use crate::Error;

/// QoS of every service. The creator (the daemon) fixes them; openers request the same values,
/// which iceoryx2 verifies as minimums, so a mismatched build fails at open, not at run time.
pub mod qos {
    use core::time::Duration;

    /// Nodes that may have any one service open at once (daemon, logger, supervisor, tuner,
    /// npidctl, ad-hoc tools, plus room for dead nodes not cleaned up yet).
    pub const MAX_NODES: usize = 32;

    /// State: a late subscriber gets no history (it wants the live stream; `seq` tells it where
    /// it joined) - history is delivered by the publisher on its send path, so keep it at 0.
    pub const STATE_HISTORY: usize = 0;
    /// Per-subscriber queue: about 1 s at 1 kHz (10 s at 100 Hz). Overflow drops the oldest
    /// sample (safe overflow), never blocks the publisher.
    pub const STATE_BUFFER: usize = 1024;
    pub const STATE_MAX_SUBSCRIBERS: usize = 16;
    /// The daemon plus one spare (a replay/fake publisher, or a restarted daemon while the dead
    /// one's port is still registered).
    pub const STATE_MAX_PUBLISHERS: usize = 2;
    pub const STATE_MAX_BORROWED: usize = 16;

    pub const SETPOINT_HISTORY: usize = 0;
    /// The daemon applies only the newest setpoint per cycle; a short queue suffices.
    pub const SETPOINT_BUFFER: usize = 16;
    pub const SETPOINT_MAX_PUBLISHERS: usize = 4;
    pub const SETPOINT_MAX_SUBSCRIBERS: usize = 4;

    /// Events are rare and important: late subscribers (npidctl, a restarted supervisor) get the
    /// last 32.
    pub const EVENTS_HISTORY: usize = 32;
    pub const EVENTS_BUFFER: usize = 256;
    pub const EVENTS_MAX_SUBSCRIBERS: usize = 16;
    pub const EVENTS_MAX_PUBLISHERS: usize = 2;

    /// Timing: the last window is delivered to a late subscriber.
    pub const TIMING_HISTORY: usize = 1;
    pub const TIMING_BUFFER: usize = 16;
    pub const TIMING_MAX_SUBSCRIBERS: usize = 16;
    pub const TIMING_MAX_PUBLISHERS: usize = 2;

    /// Run lifecycle (RunStarted, RunEnded, GuardTrip, TripCleared, daemon start/stop, bus lost
    /// and back) on its own service, so that bursts of other events (bus faults, refused
    /// setpoints) can never push a trip out of a late subscriber's history (`npidctl runs`).
    pub const LIFECYCLE_HISTORY: usize = 64;
    pub const LIFECYCLE_BUFFER: usize = 256;
    pub const LIFECYCLE_MAX_SUBSCRIBERS: usize = 16;
    pub const LIFECYCLE_MAX_PUBLISHERS: usize = 2;

    /// One server: a second daemon on the same prefix cannot attach a control server, so a
    /// client can never reach two daemons with one command (npidd also holds a prefix lock).
    pub const CONTROL_MAX_SERVERS: usize = 1;
    pub const CONTROL_MAX_CLIENTS: usize = 16;
    pub const CONTROL_MAX_ACTIVE_REQUESTS_PER_CLIENT: usize = 4;
    pub const CONTROL_RESPONSE_BUFFER: usize = 4;
    pub const CONTROL_MAX_LOANED_REQUESTS: usize = 4;

    /// The daemon notifies `heartbeat` every `HEARTBEAT_PERIOD` while its cycle is healthy;
    /// the service's deadline is `HEARTBEAT_DEADLINE` (a listener attached with
    /// `WaitSet::attach_deadline` wakes when no notification arrived within it).
    pub const HEARTBEAT_PERIOD: Duration = Duration::from_millis(100);
    pub const HEARTBEAT_DEADLINE: Duration = Duration::from_millis(500);
    pub const HEARTBEAT_MAX_NOTIFIERS: usize = 2;
    pub const HEARTBEAT_MAX_LISTENERS: usize = 16;
    pub const HEARTBEAT_EVENT_ID_MAX: usize = 7;
}

/// Who a client is. The system's own clients each get their own control and setpoint services
/// (`<prefix>/control/<role>`, `<prefix>/joint/<j>/setpoint/<role>`), so a foreign program that
/// takes every client or publisher slot of the general services cannot lock out the supervisor's
/// Stop, npidctl, the tuner or the bridge. Third-party code uses [`ClientRole::General`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum ClientRole {
    General,
    Supervisor,
    Ctl,
    Tuner,
    Bridge,
}

impl ClientRole {
    pub const ALL: [ClientRole; 5] = [
        ClientRole::General,
        ClientRole::Supervisor,
        ClientRole::Ctl,
        ClientRole::Tuner,
        ClientRole::Bridge,
    ];
    /// The suffix after `control` / `setpoint` ("" for General).
    pub const fn suffix(self) -> &'static str {
        match self {
            ClientRole::General => "",
            ClientRole::Supervisor => "/supervisor",
            ClientRole::Ctl => "/ctl",
            ClientRole::Tuner => "/tuner",
            ClientRole::Bridge => "/bridge",
        }
    }
}

/// Event ids on the heartbeat service.
pub mod heartbeat_id {
    /// Emitted by the daemon every `qos::HEARTBEAT_PERIOD` while the cycle is healthy.
    pub const BEAT: usize = 1;
    /// Emitted by iceoryx2 when the daemon's notifier is created (daemon up).
    pub const NOTIFIER_CREATED: usize = 2;
    /// Emitted by iceoryx2 when the notifier is dropped (orderly daemon exit).
    pub const NOTIFIER_DROPPED: usize = 3;
    /// Emitted by iceoryx2 when a dead daemon's node is cleaned up.
    pub const NOTIFIER_DEAD: usize = 4;
    /// Emitted by the daemon when the cycle is unhealthy (tripped, overrun burst) but alive.
    pub const DEGRADED: usize = 5;
}

pub type StateService<S = ipc::Service> = publish_subscribe::PortFactory<S, State, ()>;
pub type SetpointService<S = ipc::Service> = publish_subscribe::PortFactory<S, Setpoint, ()>;
pub type EventsService<S = ipc::Service> = publish_subscribe::PortFactory<S, Event, ()>;
pub type TimingService<S = ipc::Service> = publish_subscribe::PortFactory<S, Timing, ()>;
pub type ControlService<S = ipc::Service> =
    request_response::PortFactory<S, ControlRequest, (), ControlResponse, ()>;
pub type HeartbeatService<S = ipc::Service> = event::PortFactory<S>;

/// How a service is obtained: the daemon creates (or re-opens after a restart), clients only open
/// (and so fail with a clear error while the daemon is absent).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Mode {
    OpenOrCreate,
    Open,
}

/// The contract's service names under one prefix (`--ipc-prefix NAME`, not iceoryx2's file
/// prefix), with one constructor per service applying the QoS of [`qos`].
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Services {
    prefix: String,
}

/// Joint names: 1..=64 of `[A-Za-z0-9_-]`.
pub fn valid_joint_name(name: &str) -> bool {
    !name.is_empty()
        && name.len() <= 64
        && name.bytes().all(|b| b.is_ascii_alphanumeric() || b == b'_' || b == b'-')
}

impl Services {
    /// The default prefix used by the installed daemon and clients.
    pub const DEFAULT_PREFIX: &'static str = "npid";

    /// `prefix`: 1..=128 bytes of `[A-Za-z0-9_.-]` and `/` (no leading/trailing `/`, no `//`).
    pub fn new(prefix: &str) -> Result<Self, Error> {
        let ok_chars = prefix
            .bytes()
            .all(|b| b.is_ascii_alphanumeric() || matches!(b, b'_' | b'-' | b'.' | b'/'));
        if prefix.is_empty()
            || prefix.len() > 128
            || !ok_chars
            || prefix.starts_with('/')
            || prefix.ends_with('/')
            || prefix.contains("//")
        {
            return Err(Error::msg(format!(
                "invalid IPC prefix {prefix:?}: 1..=128 characters of [A-Za-z0-9_.-/], no leading, trailing or double '/'"
            )));
        }
        Ok(Services { prefix: prefix.to_owned() })
    }

    pub fn prefix(&self) -> &str {
        &self.prefix
    }

    fn name(&self, s: String) -> Result<ServiceName, Error> {
        ServiceName::new(&s).map_err(|e| Error::with(format!("service name {s:?}"), e))
    }

    fn joint_name(&self, joint: &str, leaf: &str) -> Result<ServiceName, Error> {
        if !valid_joint_name(joint) {
            return Err(Error::msg(format!(
                "invalid joint name {joint:?}: 1..=64 characters of [A-Za-z0-9_-]"
            )));
        }
        self.name(format!("{}/joint/{}/{}", self.prefix, joint, leaf))
    }

    /// `<prefix>/joint/<joint>/state`
    pub fn state_name(&self, joint: &str) -> Result<ServiceName, Error> {
        self.joint_name(joint, "state")
    }
    /// `<prefix>/joint/<joint>/setpoint`
    /// `<prefix>/joint/<joint>/setpoint[/<role>]`
    pub fn setpoint_name_for(&self, joint: &str, role: ClientRole) -> Result<ServiceName, Error> {
        self.joint_name(joint, &format!("setpoint{}", role.suffix()))
    }
    /// `<prefix>/control[/<role>]`
    pub fn control_name_for(&self, role: ClientRole) -> Result<ServiceName, Error> {
        self.name(format!("{}/control{}", self.prefix, role.suffix()))
    }
    /// `<prefix>/lifecycle`
    pub fn lifecycle_name(&self) -> Result<ServiceName, Error> {
        self.name(format!("{}/lifecycle", self.prefix))
    }
    pub fn setpoint_name(&self, joint: &str) -> Result<ServiceName, Error> {
        self.setpoint_name_for(joint, ClientRole::General)
    }
    /// `<prefix>/control`
    pub fn control_name(&self) -> Result<ServiceName, Error> {
        self.control_name_for(ClientRole::General)
    }
    /// `<prefix>/events`
    pub fn events_name(&self) -> Result<ServiceName, Error> {
        self.name(format!("{}/events", self.prefix))
    }
    /// `<prefix>/timing`
    pub fn timing_name(&self) -> Result<ServiceName, Error> {
        self.name(format!("{}/timing", self.prefix))
    }
    /// `<prefix>/heartbeat` (event service with a deadline)
    pub fn heartbeat_name(&self) -> Result<ServiceName, Error> {
        self.name(format!("{}/heartbeat", self.prefix))
    }

    /// The per-joint state service.
    pub fn state<S: Service>(
        &self,
        node: &Node<S>,
        joint: &str,
        mode: Mode,
    ) -> Result<StateService<S>, Error> {
        let name = self.state_name(joint)?;
        let b = node
            .service_builder(&name)
            .publish_subscribe::<State>()
            .enable_safe_overflow(true)
            .history_size(qos::STATE_HISTORY)
            .subscriber_max_buffer_size(qos::STATE_BUFFER)
            .subscriber_max_borrowed_samples(qos::STATE_MAX_BORROWED)
            .max_publishers(qos::STATE_MAX_PUBLISHERS)
            .max_subscribers(qos::STATE_MAX_SUBSCRIBERS)
            .max_nodes(qos::MAX_NODES);
        open_ps(b, mode, &name)
    }

    /// The per-joint setpoint service.
    pub fn setpoint<S: Service>(
        &self,
        node: &Node<S>,
        joint: &str,
        mode: Mode,
    ) -> Result<SetpointService<S>, Error> {
        self.setpoint_for(node, joint, ClientRole::General, mode)
    }

    /// The per-joint setpoint service of one client role.
    pub fn setpoint_for<S: Service>(
        &self,
        node: &Node<S>,
        joint: &str,
        role: ClientRole,
        mode: Mode,
    ) -> Result<SetpointService<S>, Error> {
        let name = self.setpoint_name_for(joint, role)?;
        let b = node
            .service_builder(&name)
            .publish_subscribe::<Setpoint>()
            .enable_safe_overflow(true)
            .history_size(qos::SETPOINT_HISTORY)
            .subscriber_max_buffer_size(qos::SETPOINT_BUFFER)
            .max_publishers(qos::SETPOINT_MAX_PUBLISHERS)
            .max_subscribers(qos::SETPOINT_MAX_SUBSCRIBERS)
            .max_nodes(qos::MAX_NODES);
        open_ps(b, mode, &name)
    }

    /// The events service.
    pub fn events<S: Service>(
        &self,
        node: &Node<S>,
        mode: Mode,
    ) -> Result<EventsService<S>, Error> {
        let name = self.events_name()?;
        let b = node
            .service_builder(&name)
            .publish_subscribe::<Event>()
            .enable_safe_overflow(true)
            .history_size(qos::EVENTS_HISTORY)
            .subscriber_max_buffer_size(qos::EVENTS_BUFFER)
            .max_publishers(qos::EVENTS_MAX_PUBLISHERS)
            .max_subscribers(qos::EVENTS_MAX_SUBSCRIBERS)
            .max_nodes(qos::MAX_NODES);
        open_ps(b, mode, &name)
    }

    /// The timing service.
    pub fn timing<S: Service>(
        &self,
        node: &Node<S>,
        mode: Mode,
    ) -> Result<TimingService<S>, Error> {
        let name = self.timing_name()?;
        let b = node
            .service_builder(&name)
            .publish_subscribe::<Timing>()
            .enable_safe_overflow(true)
            .history_size(qos::TIMING_HISTORY)
            .subscriber_max_buffer_size(qos::TIMING_BUFFER)
            .max_publishers(qos::TIMING_MAX_PUBLISHERS)
            .max_subscribers(qos::TIMING_MAX_SUBSCRIBERS)
            .max_nodes(qos::MAX_NODES);
        open_ps(b, mode, &name)
    }

    /// The control request-response service. Safe overflow on both directions: neither a client
    /// that stops reading nor a server that falls behind can block the other side.
    pub fn control<S: Service>(
        &self,
        node: &Node<S>,
        mode: Mode,
    ) -> Result<ControlService<S>, Error> {
        self.control_for(node, ClientRole::General, mode)
    }

    /// The lifecycle events service (same [`Event`] type as `events`, a longer history).
    pub fn lifecycle<S: Service>(
        &self,
        node: &Node<S>,
        mode: Mode,
    ) -> Result<EventsService<S>, Error> {
        let name = self.lifecycle_name()?;
        let b = node
            .service_builder(&name)
            .publish_subscribe::<Event>()
            .enable_safe_overflow(true)
            .history_size(qos::LIFECYCLE_HISTORY)
            .subscriber_max_buffer_size(qos::LIFECYCLE_BUFFER)
            .max_publishers(qos::LIFECYCLE_MAX_PUBLISHERS)
            .max_subscribers(qos::LIFECYCLE_MAX_SUBSCRIBERS)
            .max_nodes(qos::MAX_NODES);
        open_ps(b, mode, &name)
    }

    /// The control service of one client role.
    pub fn control_for<S: Service>(
        &self,
        node: &Node<S>,
        role: ClientRole,
        mode: Mode,
    ) -> Result<ControlService<S>, Error> {
        let name = self.control_name_for(role)?;
        let b = node
            .service_builder(&name)
            .request_response::<ControlRequest, ControlResponse>()
            .enable_safe_overflow_for_requests(true)
            .enable_safe_overflow_for_responses(true)
            .enable_fire_and_forget_requests(false)
            .max_active_requests_per_client(qos::CONTROL_MAX_ACTIVE_REQUESTS_PER_CLIENT)
            .max_response_buffer_size(qos::CONTROL_RESPONSE_BUFFER)
            .max_loaned_requests(qos::CONTROL_MAX_LOANED_REQUESTS)
            .max_servers(qos::CONTROL_MAX_SERVERS)
            .max_clients(qos::CONTROL_MAX_CLIENTS)
            .max_nodes(qos::MAX_NODES);
        match mode {
            Mode::OpenOrCreate => {
                b.open_or_create().map_err(|e| Error::with(format!("open or create {name}"), e))
            }
            Mode::Open => b.open().map_err(|e| Error::with(format!("open {name}"), e)),
        }
    }

    /// The heartbeat event service, with a deadline of `qos::HEARTBEAT_DEADLINE`.
    pub fn heartbeat<S: Service>(
        &self,
        node: &Node<S>,
        mode: Mode,
    ) -> Result<HeartbeatService<S>, Error> {
        let name = self.heartbeat_name()?;
        let b = node
            .service_builder(&name)
            .event()
            .deadline(qos::HEARTBEAT_DEADLINE)
            .max_notifiers(qos::HEARTBEAT_MAX_NOTIFIERS)
            .max_listeners(qos::HEARTBEAT_MAX_LISTENERS)
            .event_id_max_value(qos::HEARTBEAT_EVENT_ID_MAX)
            .notifier_created_event(EventId::new(heartbeat_id::NOTIFIER_CREATED))
            .notifier_dropped_event(EventId::new(heartbeat_id::NOTIFIER_DROPPED))
            .notifier_dead_event(EventId::new(heartbeat_id::NOTIFIER_DEAD))
            .max_nodes(qos::MAX_NODES);
        match mode {
            Mode::OpenOrCreate => {
                b.open_or_create().map_err(|e| Error::with(format!("open or create {name}"), e))
            }
            Mode::Open => b.open().map_err(|e| Error::with(format!("open {name}"), e)),
        }
    }

    /// Joint names that have a state service under this prefix, sorted by name.
    pub fn list_joints(&self, config: &Config) -> Result<Vec<String>, Error> {
        let head = format!("{}/joint/", self.prefix);
        let mut joints = Vec::new();
        ipc::Service::list(config, |details| {
            let name = details.static_details.name().as_str();
            if let Some(rest) = name.strip_prefix(&head) {
                if let Some(joint) = rest.strip_suffix("/state") {
                    if valid_joint_name(joint) {
                        joints.push(joint.to_owned());
                    }
                }
            }
            CallbackProgression::Continue
        })
        .map_err(|e| Error::with("list services".into(), e))?;
        joints.sort();
        joints.dedup();
        Ok(joints)
    }
}

fn open_ps<S: Service, P: core::fmt::Debug + ZeroCopySend>(
    b: iceoryx2::service::builder::publish_subscribe::Builder<P, (), S>,
    mode: Mode,
    name: &ServiceName,
) -> Result<publish_subscribe::PortFactory<S, P, ()>, Error> {
    match mode {
        Mode::OpenOrCreate => {
            b.open_or_create().map_err(|e| Error::with(format!("open or create {name}"), e))
        }
        Mode::Open => b.open().map_err(|e| Error::with(format!("open {name}"), e)),
    }
}

/// A node for a contract process. Signal handling is left to the process
/// (`SignalHandlingMode::Disabled`): the daemon installs its own SIGTERM/SIGINT handling, and
/// iceoryx2's default handler would otherwise swallow them.
pub fn node<S: Service>(name: &str) -> Result<Node<S>, Error> {
    check_access(Config::global_config())?;
    let node_name =
        NodeName::new(name).map_err(|e| Error::with(format!("node name {name:?}"), e))?;
    NodeBuilder::new()
        .name(&node_name)
        .signal_handling_mode(SignalHandlingMode::Disabled)
        .create::<S>()
        .map_err(|e| Error::with(format!("create node {name:?}"), e))
}

/// iceoryx2 0.10 creates its files 0600 for the creating user and has no group permissions: a
/// process of another uid gets an opaque InternalError. The access boundary is therefore "every
/// process of the contract runs as the same user" (the npidd user on a robot; see
/// docs/real-hardware.md); this check turns a mismatch into an error that says so.
pub fn check_access(config: &Config) -> Result<(), Error> {
    use std::os::unix::fs::MetadataExt;
    let root = config.global.root_path().to_string();
    let Ok(meta) = std::fs::metadata(&root) else { return Ok(()) }; // created by the first node
                                                                    // SAFETY: geteuid has no preconditions.
    let me = unsafe { libc::geteuid() };
    if meta.uid() != me && me != 0 {
        return Err(Error::msg(format!(
            "iceoryx2's files under {root} belong to uid {}, this process runs as uid {me}: iceoryx2 has no group permissions, so every npid process must run as the same user (the npidd user on a robot: `sudo -u npidd COMMAND`)",
            meta.uid()
        )));
    }
    Ok(())
}

/// Outcome of [`cleanup_dead_nodes`].
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct CleanupReport {
    /// Nodes found alive.
    pub alive: usize,
    /// Dead nodes whose resources were removed: (node name, pid).
    pub cleaned: Vec<(String, u32)>,
    /// Dead nodes that could not be cleaned (permissions, another process cleaning).
    pub failed: Vec<(String, u32)>,
    /// Nodes in an inaccessible or undefined state.
    pub other: usize,
}

/// Finds every node of the iceoryx2 instance described by `config` (all prefixes), and removes
/// the stale resources of dead ones (a process that was killed without dropping its node). This
/// removes the dead node's ports from every service it had open, so publishers stop keeping
/// connections and samples for it, and services with no remaining node are removed.
/// Safe to call at any time from any process (the supervisor does, periodically).
pub fn cleanup_dead_nodes(config: &Config) -> Result<CleanupReport, Error> {
    let mut report = CleanupReport::default();
    let mut dead = Vec::new();
    Node::<ipc::Service>::list(config, |state| {
        match state {
            NodeState::Alive(_) => report.alive += 1,
            NodeState::Dead(view) => dead.push(view),
            NodeState::Inaccessible(_) | NodeState::Undefined(_) => report.other += 1,
        }
        CallbackProgression::Continue
    })
    .map_err(|e| Error::with("list nodes".into(), e))?;
    for view in dead {
        let (name, pid) = match view.details() {
            Some(d) => (d.name().as_str().to_owned(), d.process_id().value() as u32),
            None => (String::new(), 0),
        };
        match view.try_remove_stale_resources() {
            Ok(()) => report.cleaned.push((name, pid)),
            Err(_) => report.failed.push((name, pid)),
        }
    }
    Ok(report)
}
