//! The daemon's public contract (issue 4): iceoryx2 service names under a configurable prefix,
//! their QoS, and the `#[repr(C)]` message types. See README.md in this crate for the full
//! contract; `clients/python/npid_ipc.py` mirrors the State and Event layouts.
//!
//! - [`types`]: [`State`], [`Setpoint`], [`ControlRequest`]/[`ControlResponse`], [`Event`],
//!   [`Timing`] and their enums.
//! - [`services`]: [`Services`] (names + one constructor per service with the QoS of
//!   [`services::qos`]), [`node`], [`cleanup_dead_nodes`].
//! - [`Daemon`] / [`Client`]: thin bundles of the ports each side opens.

use core::fmt;
use core::time::Duration;
use std::time::Instant;

pub use iceoryx2;
use iceoryx2::port::client::Client as IoxClient;
use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::server::Server;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::*;

pub mod services;
pub mod types;

pub use services::{
    cleanup_dead_nodes, heartbeat_id, node, qos, valid_joint_name, CleanupReport, ClientRole,
    ControlService, EventsService, HeartbeatService, Mode, Services, SetpointService, StateService,
    TimingService,
};
pub use types::*;

/// The iceoryx2 service flavour every contract process uses (inter-process, single-threaded
/// ports: a port is used by the thread that created it).
pub type Ipc = ipc::Service;

/// Errors of this crate: what was being done, and iceoryx2's error as text.
#[derive(Debug)]
pub struct Error {
    what: String,
    cause: Option<String>,
}

impl Error {
    pub(crate) fn msg(what: String) -> Self {
        Error { what, cause: None }
    }
    pub(crate) fn with(what: String, cause: impl fmt::Debug) -> Self {
        Error { what, cause: Some(format!("{cause:?}")) }
    }
    /// The iceoryx2 error variant, as text (e.g. `DoesNotExist`), if any.
    pub fn cause(&self) -> Option<&str> {
        self.cause.as_deref()
    }
}

impl fmt::Display for Error {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match &self.cause {
            Some(c) => write!(f, "{}: {}", self.what, c),
            None => f.write_str(&self.what),
        }
    }
}

impl std::error::Error for Error {}

pub type StatePublisher = Publisher<Ipc, State, ()>;
pub type StateSubscriber = Subscriber<Ipc, State, ()>;
pub type SetpointPublisher = Publisher<Ipc, Setpoint, ()>;
pub type SetpointSubscriber = Subscriber<Ipc, Setpoint, ()>;
pub type EventPublisher = Publisher<Ipc, Event, ()>;
pub type EventSubscriber = Subscriber<Ipc, Event, ()>;
pub type TimingPublisher = Publisher<Ipc, Timing, ()>;
pub type TimingSubscriber = Subscriber<Ipc, Timing, ()>;
pub type ControlServer = Server<Ipc, ControlRequest, (), ControlResponse, ()>;
pub type ControlClient = IoxClient<Ipc, ControlRequest, (), ControlResponse, ()>;

/// Publisher settings shared by every publisher of the contract: DiscardData backpressure (only
/// relevant if a service were ever created without safe overflow; with safe overflow the oldest
/// queued sample is overwritten) and 2 loans (one in flight, one spare).
pub const PUBLISHER_MAX_LOANED: usize = 2;

fn publisher<P: fmt::Debug + ZeroCopySend>(
    svc: &iceoryx2::service::port_factory::publish_subscribe::PortFactory<Ipc, P, ()>,
) -> Result<Publisher<Ipc, P, ()>, Error> {
    svc.publisher_builder()
        .max_loaned_samples(PUBLISHER_MAX_LOANED)
        .backpressure_strategy(BackpressureStrategy::DiscardData)
        .create()
        .map_err(|e| Error::with(format!("create publisher on {}", svc.name()), e))
}

fn subscriber<P: fmt::Debug + ZeroCopySend>(
    svc: &iceoryx2::service::port_factory::publish_subscribe::PortFactory<Ipc, P, ()>,
) -> Result<Subscriber<Ipc, P, ()>, Error> {
    svc.subscriber_builder()
        .create()
        .map_err(|e| Error::with(format!("create subscriber on {}", svc.name()), e))
}

/// The ports of one joint on the daemon side.
pub struct DaemonJoint {
    pub name: String,
    pub state: StatePublisher,
    /// One subscriber per [`ClientRole`], in `ClientRole::ALL` order.
    pub setpoints: Vec<SetpointSubscriber>,
    _services: (StateService, Vec<SetpointService>),
}

/// Every port the daemon owns. Create it on the thread that will use the ports (they are not
/// `Send`); in npidd that is the IPC thread, fed from the RT thread by a lock-free ring.
pub struct Daemon {
    pub services: Services,
    pub node: Node<Ipc>,
    pub joints: Vec<DaemonJoint>,
    /// One server per [`ClientRole`], in `ClientRole::ALL` order.
    pub controls: Vec<(ClientRole, ControlServer)>,
    pub events: EventPublisher,
    /// Lifecycle events (also sent on `events`).
    pub lifecycle: EventPublisher,
    pub timing: TimingPublisher,
    pub heartbeat: Notifier<Ipc>,
    _services: (Vec<ControlService>, EventsService, EventsService, TimingService, HeartbeatService),
}

impl Daemon {
    /// Creates (or re-opens, after a restart) every service of the contract for `joints` and
    /// opens the daemon's ports on `node` (see [`node`]; e.g. `node::<Ipc>("npidd")`).
    pub fn open(services: &Services, node: Node<Ipc>, joints: &[&str]) -> Result<Self, Error> {
        let mut js = Vec::with_capacity(joints.len());
        for &j in joints {
            let st = services.state(&node, j, Mode::OpenOrCreate)?;
            let mut sps = Vec::new();
            let mut subs = Vec::new();
            for role in ClientRole::ALL {
                let sp = services.setpoint_for(&node, j, role, Mode::OpenOrCreate)?;
                subs.push(subscriber(&sp)?);
                sps.push(sp);
            }
            js.push(DaemonJoint {
                name: j.to_owned(),
                state: publisher(&st)?,
                setpoints: subs,
                _services: (st, sps),
            });
        }
        let mut controls = Vec::new();
        let mut control_services = Vec::new();
        for role in ClientRole::ALL {
            let control = services.control_for(&node, role, Mode::OpenOrCreate)?;
            // max_servers is 1: a second daemon on the prefix fails here even without the lock.
            let server = control
                .server_builder()
                .backpressure_strategy(BackpressureStrategy::DiscardData)
                .create()
                .map_err(|e| Error::with(format!("create server on {}", control.name()), e))?;
            controls.push((role, server));
            control_services.push(control);
        }
        let events = services.events(&node, Mode::OpenOrCreate)?;
        let lifecycle = services.lifecycle(&node, Mode::OpenOrCreate)?;
        let timing = services.timing(&node, Mode::OpenOrCreate)?;
        let heartbeat = services.heartbeat(&node, Mode::OpenOrCreate)?;
        let notifier = heartbeat
            .notifier_builder()
            .default_event_id(EventId::new(heartbeat_id::BEAT))
            .create()
            .map_err(|e| Error::with(format!("create notifier on {}", heartbeat.name()), e))?;
        Ok(Daemon {
            services: services.clone(),
            events: publisher(&events)?,
            lifecycle: publisher(&lifecycle)?,
            timing: publisher(&timing)?,
            node,
            joints: js,
            controls,
            heartbeat: notifier,
            _services: (control_services, events, lifecycle, timing, heartbeat),
        })
    }

    /// Connects publishers to subscribers that attached since the last send, delivering history
    /// (events, timing) to them. iceoryx2 does this implicitly on every send, but a publisher
    /// that sends rarely (events) would leave a late subscriber without its history until the
    /// next event: call this periodically from the IPC thread (e.g. with the heartbeat).
    /// Opening a new subscriber's connection maps shared memory (syscalls): keep it off the RT
    /// thread.
    pub fn update_connections(&self) -> Result<(), Error> {
        use iceoryx2::port::update_connections::UpdateConnections;
        for j in &self.joints {
            j.state
                .update_connections()
                .map_err(|e| Error::with(format!("update connections of {}", j.name), e))?;
        }
        self.events
            .update_connections()
            .map_err(|e| Error::with("update connections of events".into(), e))?;
        self.lifecycle
            .update_connections()
            .map_err(|e| Error::with("update connections of lifecycle".into(), e))?;
        self.timing
            .update_connections()
            .map_err(|e| Error::with("update connections of timing".into(), e))?;
        Ok(())
    }

    /// Notifies one heartbeat. A missed deadline (the previous beat is older than
    /// `qos::HEARTBEAT_DEADLINE`) is reported as Err but the beat was still delivered.
    pub fn beat(&self) -> Result<usize, Error> {
        self.heartbeat.notify().map_err(|e| Error::with("heartbeat".into(), e))
    }
}

/// A client's view: a node plus constructors for the ports a client needs. Every port is
/// opened with [`Mode::Open`], so it fails (`DoesNotExist`) while no daemon created the service.
pub struct Client {
    pub services: Services,
    pub node: Node<Ipc>,
}

impl Client {
    pub fn new(services: &Services, node: Node<Ipc>) -> Self {
        Client { services: services.clone(), node }
    }

    /// Joints that have a state service under the prefix.
    pub fn joints(&self) -> Result<Vec<String>, Error> {
        self.services.list_joints(self.node.config())
    }

    pub fn state_subscriber(&self, joint: &str) -> Result<StateSubscriber, Error> {
        subscriber(&self.services.state(&self.node, joint, Mode::Open)?)
    }

    pub fn setpoint_publisher(&self, joint: &str) -> Result<SetpointPublisher, Error> {
        self.setpoint_publisher_as(joint, ClientRole::General)
    }

    /// A setpoint publisher on the service reserved for `role`.
    pub fn setpoint_publisher_as(
        &self,
        joint: &str,
        role: ClientRole,
    ) -> Result<SetpointPublisher, Error> {
        publisher(&self.services.setpoint_for(&self.node, joint, role, Mode::Open)?)
    }

    /// The lifecycle events (run start/end, trips, clears; history of 64).
    pub fn lifecycle_subscriber(&self) -> Result<EventSubscriber, Error> {
        subscriber(&self.services.lifecycle(&self.node, Mode::Open)?)
    }

    pub fn events_subscriber(&self) -> Result<EventSubscriber, Error> {
        subscriber(&self.services.events(&self.node, Mode::Open)?)
    }

    pub fn timing_subscriber(&self) -> Result<TimingSubscriber, Error> {
        subscriber(&self.services.timing(&self.node, Mode::Open)?)
    }

    pub fn control_client(&self) -> Result<ControlClient, Error> {
        self.control_client_as(ClientRole::General)
    }

    /// A control client on the service reserved for `role`.
    pub fn control_client_as(&self, role: ClientRole) -> Result<ControlClient, Error> {
        let svc = self.services.control_for(&self.node, role, Mode::Open)?;
        svc.client_builder()
            .backpressure_strategy(BackpressureStrategy::DiscardData)
            .create()
            .map_err(|e| Error::with(format!("create client on {}", svc.name()), e))
    }

    pub fn heartbeat_listener(&self) -> Result<Listener<Ipc>, Error> {
        let svc = self.services.heartbeat(&self.node, Mode::Open)?;
        svc.listener_builder()
            .create()
            .map_err(|e| Error::with(format!("create listener on {}", svc.name()), e))
    }

    /// Sends `req` and polls for the response until `timeout` (1 ms steps). Blocking; not for an
    /// RT thread. Err on timeout or when no server is connected.
    pub fn request(
        &self,
        client: &ControlClient,
        req: ControlRequest,
        timeout: Duration,
    ) -> Result<ControlResponse, Error> {
        let pending =
            client.send_copy(req).map_err(|e| Error::with("send control request".into(), e))?;
        let start = Instant::now();
        loop {
            if let Some(resp) =
                pending.receive().map_err(|e| Error::with("receive control response".into(), e))?
            {
                return Ok(*resp.payload());
            }
            if start.elapsed() >= timeout {
                return Err(Error::msg(format!("no control response within {timeout:?}")));
            }
            std::thread::sleep(Duration::from_millis(1));
        }
    }
}
