//! Bus outages: (re)opening the port, identifying the joints, backoff, and the cycles while the
//! bus is down.

use super::*;

impl<T: AsyncRead + AsyncWrite + Unpin> Runner<T> {
    /// Opens the port (when closed), identifies every joint (model; firmware with a watchdog;
    /// the same model and firmware as before an outage) and makes every joint safe, verified.
    /// `Err(None)`: not reachable yet (stay down, retry); `Err(Some(exit))`: a wrong device.
    pub async fn connect(&mut self) -> Result<String, Option<Exit>> {
        let port = self.cfg.bus.port.display().to_string();
        if !self.cycle.master.get_mut().is_open() {
            let others = crate::link::foreign_openers(&self.cfg.bus.port);
            let pids: Vec<u32> = others.iter().map(|o| o.pid).collect();
            let news = pids != self.foreign_pids;
            self.foreign_pids = pids;
            if !others.is_empty() && news {
                let list = others.iter().map(ToString::to_string).collect::<Vec<_>>().join(", ");
                let refuse = self.cfg.bus.foreign_open == ForeignOpen::Refuse;
                tracing::warn!(
                    "{port} is also open in {list}: it can read or write bytes meant for the servos{}",
                    if refuse { "; not using the port until it is closed (bus.foreign_open = \"refuse\")" } else { "" }
                );
                let pid = others[0].pid as f64;
                self.event(
                    EventKind::ForeignOpener,
                    ipc::ALL_JOINTS,
                    0,
                    pid,
                    format_args!("{port} is also open in {list}"),
                );
            }
            if !others.is_empty() && self.cfg.bus.foreign_open == ForeignOpen::Refuse {
                return Err(None);
            }
            match (self.open_port)() {
                Ok(t) => *self.cycle.master.get_mut() = LinkPort::open(t),
                Err(e) => {
                    tracing::debug!("{port}: {e}");
                    return Err(None);
                }
            }
        }
        self.ports.health.busy.store(true, Ordering::Relaxed);
        let r = self.identify_all().await;
        self.ports.health.busy.store(false, Ordering::Relaxed);
        let found = match r {
            Ok(f) => f,
            Err(e) => {
                if e.as_ref().is_none_or(|x| x.code != crate::exit::WRONG_DEVICE) {
                    // An I/O error means the descriptor is dead: close it so the device node
                    // can go and come back under the same name.
                    if self.last_error_was_io() {
                        self.cycle.master.get_mut().close();
                    }
                }
                return Err(e);
            }
        };
        self.outage = None;
        self.ports.health.link.store(LinkState::Up as u8, Ordering::Relaxed);
        let _ = self.safe_all().await;
        Ok(found)
    }

    pub(super) fn last_error_was_io(&self) -> bool {
        matches!(self.cycle.last_error, Some((ErrorKind::Io, _, _)))
    }

    pub(super) async fn identify_all(&mut self) -> Result<String, Option<Exit>> {
        let mut found = Vec::new();
        for k in 0..self.cfg.joints.len() {
            let (id, model) = (self.cfg.joints[k].id, self.cfg.joints[k].model);
            let name = self.names[k];
            let mut r = sequence::identify(&mut self.cycle.master, id, Some(model)).await;
            for _ in 1..ATTEMPTS {
                match &r {
                    Err(e) if matches!(e.kind(), ErrorKind::Timeout | ErrorKind::Corrupt) => {
                        r = sequence::identify(&mut self.cycle.master, id, Some(model)).await;
                    }
                    _ => break,
                }
            }
            let idn = match r {
                Ok(idn) => idn,
                Err(e @ dynamixel::Error::InvalidRequest(_)) => {
                    return Err(Some(Exit {
                        code: crate::exit::WRONG_DEVICE,
                        message: Some(format!("joint `{name}` (ID {id}): {e}")),
                    }))
                }
                Err(e) => {
                    // What decides whether the port is closed before the next attempt.
                    self.cycle.last_error = Some((e.kind(), e.device_error(), id));
                    tracing::debug!("joint `{name}` (ID {id}): {e}");
                    return Err(None);
                }
            };
            if self.cfg.bus.bus_watchdog > 0 && idn.firmware_version < MIN_FIRMWARE_WITH_WATCHDOG {
                return Err(Some(Exit {
                    code: crate::exit::WRONG_DEVICE,
                    message: Some(format!(
                        "joint `{name}` (ID {id}): firmware {} has no Bus Watchdog (needs >= {MIN_FIRMWARE_WITH_WATCHDOG}); update it, or set bus.bus_watchdog = 0 knowingly",
                        idn.firmware_version
                    )),
                }));
            }
            if let Some(before) = self.identities[k] {
                if before.model != idn.model || before.firmware_version != idn.firmware_version {
                    return Err(Some(Exit {
                        code: crate::exit::WRONG_DEVICE,
                        message: Some(format!(
                            "joint `{name}` (ID {id}) came back as a {} fw {}, it was a {} fw {}: a different servo; restart npidd to accept it",
                            idn.model, idn.firmware_version, before.model, before.firmware_version
                        )),
                    }));
                }
            }
            self.identities[k] = Some(idn);
            if idn.alert {
                tracing::warn!(joint = %name, "hardware error latched (status {:#04x}): runs are blocked until a clear (which reboots the servo)", idn.hardware_error_status);
                if self.trip.is_none() {
                    self.latch_trip(
                        k as u8,
                        TripReason::DeviceAlert,
                        idn.hardware_error_status as f64,
                    );
                }
            }
            found.push(format!("{name} = ID {id} {} fw {}", idn.model, idn.firmware_version));
        }
        Ok(found.join(", "))
    }

    /// The bus went away: every joint's safe state becomes unknown, the port is closed on an I/O
    /// error, and reconnecting starts after one period.
    pub(super) fn begin_outage(&mut self, failed_cycles: u32) {
        if self.outage.is_some() {
            return;
        }
        let io = self.last_error_was_io();
        if io {
            self.cycle.master.get_mut().close();
        }
        for j in &mut self.cycle.joints {
            j.safe = SafeStatus::Unverified;
            j.running = false;
        }
        self.outage = Some(Outage {
            since: MonoTime::now(),
            next_try_k: self.run_k + 1,
            backoff: 1,
            attempts: 0,
            failed_cycles,
        });
        self.ports.health.link.store(LinkState::Down as u8, Ordering::Relaxed);
        let port = self.cfg.bus.port.display().to_string();
        let (kind, number, id) = self.cycle.last_error.unwrap_or((ErrorKind::Io, None, 0xFF));
        self.event(
            EventKind::BusLost,
            ipc::ALL_JOINTS,
            0,
            failed_cycles as f64,
            format_args!(
                "bus {port} lost after {failed_cycles} failed cycles ({kind:?} {number:?}, ID {id}){}; reconnecting",
                if io { ", port closed" } else { "" }
            ),
        );
    }

    /// One reconnect attempt when due; backoff doubles from one period to about 2 s.
    pub(super) async fn try_reconnect(&mut self) {
        let Some(o) = self.outage else { return };
        if self.run_k < o.next_try_k {
            return;
        }
        let r = self.connect().await;
        self.rebase();
        match r {
            Ok(found) => {
                let down_s = MonoTime::now().saturating_sub(o.since) as f64 * 1e-9;
                self.event(
                    EventKind::BusRecovered,
                    ipc::ALL_JOINTS,
                    0,
                    down_s,
                    format_args!(
                        "bus back after {down_s:.1} s ({} attempts): {found}",
                        o.attempts + 1
                    ),
                );
            }
            Err(Some(exit)) => self.fatal = Some(exit),
            Err(None) => {
                let cap = (2.0 * self.cfg.rate_hz).ceil().max(1.0) as u64;
                let backoff = (o.backoff * 2).min(cap);
                self.outage = Some(Outage {
                    next_try_k: self.run_k + backoff,
                    backoff,
                    attempts: o.attempts + 1,
                    ..o
                });
            }
        }
    }

    /// A cycle while the bus is down: a reconnect attempt when due, the state published with
    /// `link = Down` (nothing fresh from the devices), commands answered.
    pub(super) async fn outage_cycle(&mut self, tick: &crate::rt::clock::Tick) {
        if self.state == RunState::Running || self.state == RunState::Armed {
            // A run cannot go on without its bus: it ends in a trip that needs a clear.
            let consecutive = self.outage.map_or(0, |o| o.failed_cycles) as f64;
            self.latch_trip(ipc::ALL_JOINTS, TripReason::BusErrors, consecutive);
        }
        self.try_reconnect().await;
        let cycle_ns = MonoTime::now().saturating_sub(tick.woke);
        let t = self.t_run();
        for k in 0..self.cycle.joints.len() {
            self.publish(k, tick, cycle_ns, 0, t);
        }
        self.ports.stats.record(CycleSample::from_tick(tick, cycle_ns, 0));
        if tick.k >= self.next_stats_k {
            self.ports.stats.publish();
            self.next_stats_k = tick.k + (self.cfg.rate_hz.ceil() as u64).max(1);
        }
        // Reconnecting is the daemon working as designed: the heartbeat goes on.
        self.ports.health.cycles.fetch_add(1, Ordering::Relaxed);
        while let Some(sp) = self.ports.setpoint_rx.pop() {
            self.setpoint(sp);
        }
        if let Ok(c) = self.ports.cmd_rx.pop() {
            self.command(c).await;
        }
    }

    /// Refuses a command that needs the bus while it is down.
    pub(super) fn refuse_if_down(&mut self, request_id: u64) -> bool {
        let Some(o) = self.outage else { return false };
        let down_s = MonoTime::now().saturating_sub(o.since) as f64 * 1e-9;
        let port = self.cfg.bus.port.display().to_string();
        self.reply(
            request_id,
            Some((
                RefusalReason::BusDown,
                format_args!("the bus {port} is down since {down_s:.1} s; npidd is reconnecting"),
            )),
        );
        true
    }
}
