//! Commands between cycles: arm (pre-centring, current mode), start, stop, disarm, clear.

use super::*;

impl<T: AsyncRead + AsyncWrite + Unpin> Runner<T> {
    /// Arms every joint: first every pre-centring (each with its own watchdog armed while it
    /// holds torque), then current mode for all joints back to back, so no joint sits armed in
    /// current mode while another is still moving. A lost or corrupted reply reruns the whole
    /// sequence (every step is idempotent), up to [`ATTEMPTS`] times; a joint that does not
    /// settle is not retried.
    pub(super) async fn arm(&mut self) -> Result<(), String> {
        self.ports.health.busy.store(true, Ordering::Relaxed);
        let r = self.arm_attempts().await;
        self.ports.health.busy.store(false, Ordering::Relaxed);
        r
    }

    pub(super) async fn arm_attempts(&mut self) -> Result<(), String> {
        let mut last = Ok(());
        for _ in 0..ATTEMPTS {
            last = self.arm_once().await;
            match &last {
                Ok(()) => return Ok(()),
                Err((e, _))
                    if matches!(
                        e.kind(),
                        dynamixel::ErrorKind::Timeout | dynamixel::ErrorKind::Corrupt
                    ) =>
                {
                    continue
                }
                Err(_) => break,
            }
        }
        last.map_err(|(e, what)| format!("{what}: {e}"))
    }

    pub(super) async fn arm_once(&mut self) -> Result<(), (dynamixel::Error, String)> {
        let wd = self.cfg.bus.bus_watchdog as u8;
        for k in 0..self.cfg.joints.len() {
            let j = &self.cfg.joints[k];
            let st = &j.controller.startup;
            if j.precentre && !st.no_set_current_mode {
                let p = Precentre {
                    target_rad: st.start_center_deg.to_radians(),
                    tolerance_rad: st.start_center_tol_deg.to_radians(),
                    wait: Duration::from_secs_f64(st.start_center_wait_sec),
                    hold: Duration::from_secs_f64(st.start_center_hold_sec),
                    max_travel_rad: st.start_center_max_travel_deg.to_radians(),
                    bus_watchdog: wd,
                };
                let id = j.id;
                sequence::precentre(
                    &mut self.cycle.master,
                    id,
                    &p,
                    &mut SleepUnless(&self.ports.health.stop),
                )
                .await
                .map_err(|e| (e, format!("joint {}: pre-centring", self.cfg.joints[k].name)))?;
            }
        }
        let cm = CurrentMode { return_delay: self.cfg.bus.return_delay as u8, bus_watchdog: wd };
        for k in 0..self.cfg.joints.len() {
            let id = self.cfg.joints[k].id;
            sequence::enter_current_mode(&mut self.cycle.master, id, cm)
                .await
                .map_err(|e| (e, format!("joint {}: current mode", self.cfg.joints[k].name)))?;
            // What the device now reports (torque on, goal 0, watchdog armed) for the state.
            if let Ok((block, _)) = sequence::read_watch(&mut self.cycle.master, id).await {
                self.cycle.joints[k].device = block;
            }
            self.cycle.joints[k].safe = SafeStatus::NotApplicable;
        }
        Ok(())
    }

    /// One command between cycles.
    pub(super) async fn command(&mut self, c: RtCommand) {
        match &c {
            RtCommand::Arm { request_id } | RtCommand::ClearTrip { request_id }
                if self.refuse_if_down(*request_id) =>
            {
                return
            }
            RtCommand::Start { request_id, .. } if self.outage.is_some() => {
                let id = *request_id;
                self.refuse_if_down(id);
                if let RtCommand::Start { plan, .. } = c {
                    let _ = self.ports.garbage_tx.push(plan);
                }
                return;
            }
            _ => {}
        }
        match c {
            RtCommand::Status { request_id } => self.reply(request_id, None),
            RtCommand::Arm { request_id } => match self.state {
                RunState::Tripped => self.reply(
                    request_id,
                    Some((RefusalReason::Tripped, format_args!("tripped: clear the trip first"))),
                ),
                RunState::Running => self.reply(
                    request_id,
                    Some((RefusalReason::Running, format_args!("a run is in progress"))),
                ),
                RunState::Armed => self.reply(request_id, None),
                _ => {
                    let r = self.arm().await;
                    self.rebase();
                    match r {
                        Ok(()) => {
                            self.set_state(RunState::Armed);
                            self.reply(request_id, None);
                        }
                        Err(e) => {
                            let _ = self.safe_all().await;
                            self.set_state(RunState::Idle);
                            self.reply(
                                request_id,
                                Some((RefusalReason::BusDown, format_args!("{e}"))),
                            );
                        }
                    }
                }
            },
            RtCommand::Disarm { request_id } => match self.state {
                RunState::Running => self.reply(
                    request_id,
                    Some((RefusalReason::Running, format_args!("stop the run first"))),
                ),
                RunState::Tripped => self.reply(
                    request_id,
                    Some((RefusalReason::Tripped, format_args!("tripped: clear the trip first"))),
                ),
                _ => {
                    let _ = self.safe_all().await;
                    self.set_state(RunState::Idle);
                    self.reply(request_id, None);
                }
            },
            RtCommand::Start { request_id, plan } => self.start(request_id, plan).await,
            RtCommand::Stop { request_id } => {
                if self.state == RunState::Running {
                    self.end_run(EventKind::RunEnded).await;
                    self.reply(request_id, None);
                } else if self.state == RunState::Armed {
                    // Armed holds torque: a stop makes it safe.
                    let _ = self.safe_all().await;
                    self.set_state(RunState::Idle);
                    self.reply(request_id, None);
                } else {
                    let st = self.state;
                    self.reply(
                        request_id,
                        Some((
                            RefusalReason::NotRunning,
                            format_args!("no run in progress (state {st})"),
                        )),
                    );
                }
            }
            RtCommand::ClearTrip { request_id } => {
                let Some(t) = self.trip else {
                    self.reply(request_id, None);
                    return;
                };
                if t.reason == TripReason::DeviceAlert {
                    // A latched hardware error needs a servo reboot: the clear is the explicit
                    // request for it. Reboot the tripped joint (all when unknown) and check.
                    let n = self.cycle.joints.len();
                    let which = if (t.joint as usize) < n {
                        t.joint as usize..t.joint as usize + 1
                    } else {
                        0..n
                    };
                    for k in which.clone() {
                        let id = self.cycle.joints[k].id;
                        let _ = self.cycle.master.reboot(id).await;
                    }
                    tokio::time::sleep(Duration::from_millis(100)).await;
                    self.rebase();
                    for k in which {
                        let id = self.cycle.joints[k].id;
                        match self.cycle.master.read_u8(id, addr::HARDWARE_ERROR_STATUS).await {
                            Ok(r) if r.data == 0 && !r.alert => {}
                            Ok(r) => return self.reply(request_id, Some((RefusalReason::HardwareError, format_args!("ID {id} still reports hardware error status {:#04x} after a reboot", r.data)))),
                            Err(_) => return self.reply(request_id, Some((RefusalReason::BusDown, format_args!("ID {id} did not answer after its reboot")))),
                        }
                    }
                }
                self.trip = None;
                self.ports.health.clear_seq.fetch_add(1, Ordering::Release);
                for j in &mut self.cycle.joints {
                    j.fault = None;
                    j.controller.clear_trip();
                }
                let _ = self.safe_all().await;
                self.set_state(RunState::Idle);
                self.event(
                    EventKind::TripCleared,
                    t.joint,
                    t.reason as u8,
                    t.value,
                    format_args!("trip {} cleared", t.reason),
                );
                self.reply(request_id, None);
            }
        }
    }

    pub(super) async fn start(&mut self, request_id: u64, plan: Box<RunPlan>) {
        match self.state {
            RunState::Tripped => {
                return self.reply(
                    request_id,
                    Some((RefusalReason::Tripped, format_args!("tripped: clear the trip first"))),
                )
            }
            RunState::Running => {
                return self.reply(
                    request_id,
                    Some((RefusalReason::Running, format_args!("a run is in progress"))),
                )
            }
            RunState::Armed => {}
            _ => {
                let r = self.arm().await;
                self.rebase();
                if let Err(e) = r {
                    let _ = self.safe_all().await;
                    self.set_state(RunState::Idle);
                    let _ = self.ports.garbage_tx.push(plan);
                    return self
                        .reply(request_id, Some((RefusalReason::BusDown, format_args!("{e}"))));
                }
            }
        }
        let mut plan = plan;
        let RunPlan { controllers, retired, .. } = &mut *plan;
        for (j, params) in self.cycle.joints.iter_mut().zip(controllers.drain(..)) {
            retired.push(std::mem::replace(&mut j.controller, npid::Joint::new(params)));
            j.running = true;
            j.fault = None;
            j.goal_register = 0;
        }
        self.duration_s = plan.duration_s;
        self.external = plan.external;
        if let Some(old) = self.plan.replace(plan) {
            let _ = self.ports.garbage_tx.push(old);
        }
        self.run_id += 1;
        self.run_k0 = None;
        self.set_state(RunState::Running);
        let (id, d) = (self.run_id, self.duration_s);
        self.event(
            EventKind::RunStarted,
            ipc::ALL_JOINTS,
            0,
            d,
            format_args!("run {id} for {d} s"),
        );
        self.reply(request_id, None);
    }

    pub(super) async fn end_run(&mut self, kind: EventKind) {
        let t = self.t_run();
        let _ = self.safe_all().await;
        self.set_state(RunState::Stopped);
        let id = self.run_id;
        self.event(kind, ipc::ALL_JOINTS, 0, t, format_args!("run {id} ended at t = {t:.3} s"));
    }
}
