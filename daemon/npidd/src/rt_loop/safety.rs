//! The safe state as a verified postcondition, trips, the idle watch and the way out.

use super::*;

impl<T: AsyncRead + AsyncWrite + Unpin> Runner<T> {
    /// Every joint in the safe state, verified on the device (written, read back, up to
    /// [`ATTEMPTS`] tries each). A joint that cannot be verified stays `Unverified` and the loop
    /// keeps retrying it; the first error is returned.
    pub async fn safe_all(&mut self) -> Result<(), dynamixel::Error> {
        self.safe_joints(ATTEMPTS).await
    }

    pub(super) async fn safe_joints(&mut self, attempts: usize) -> Result<(), dynamixel::Error> {
        let mut first = Ok(());
        for k in 0..self.cycle.joints.len() {
            let r = self.safe_joint(k, attempts).await;
            if first.is_ok() {
                first = r;
            }
        }
        first
    }

    pub(super) async fn safe_joint(
        &mut self,
        k: usize,
        attempts: usize,
    ) -> Result<(), dynamixel::Error> {
        let id = self.cycle.joints[k].id;
        let state = self.cfg.joints[k].safe();
        self.cycle.joints[k].running = false;
        self.cycle.joints[k].goal_register = 0;
        let r = if self.outage.is_some() {
            Err(dynamixel::Error::Closed)
        } else {
            sequence::make_safe_retrying(&mut self.cycle.master, id, state, attempts).await
        };
        let j = &mut self.cycle.joints[k];
        match r {
            Ok(report) => {
                j.device = report.block;
                j.present = report.block.present;
                j.safe = SafeStatus::Verified { since_k: self.run_k };
                self.held_position[k] = report.block.goal_position;
                if std::mem::take(&mut self.unverified_reported[k]) {
                    let name = self.names[k];
                    self.event(
                        EventKind::SafeStateVerified,
                        k as u8,
                        0,
                        0.0,
                        format_args!("joint {name} (ID {id}): safe state read back as intended"),
                    );
                }
                Ok(())
            }
            Err(e) => {
                j.safe = SafeStatus::Unverified;
                if !self.unverified_reported[k] {
                    self.unverified_reported[k] = true;
                    let name = self.names[k];
                    // Formatting the error allocates: this is a fault path, not the cycle.
                    let why = e.to_string();
                    self.event(
                        EventKind::SafeStateUnverified,
                        k as u8,
                        0,
                        f64::NAN,
                        format_args!(
                            "joint {name} (ID {id}): safe state not verified ({why}); retrying"
                        ),
                    );
                }
                Err(e)
            }
        }
    }

    /// Records a trip (state, atomics for the trip file, event) without bus traffic.
    pub(super) fn latch_trip(&mut self, joint: u8, reason: TripReason, value: f64) {
        self.trip = Some(ActiveTrip { joint, reason, value });
        let h = &self.ports.health;
        h.trip_reason.store(reason as u8, Ordering::Relaxed);
        h.trip_joint.store(joint, Ordering::Relaxed);
        h.trip_value_bits.store(value.to_bits(), Ordering::Relaxed);
        h.trip_run_id.store(self.run_id, Ordering::Relaxed);
        h.trip_seq.fetch_add(1, Ordering::Release);
        self.set_state(RunState::Tripped);
        let name = self.names.get(joint as usize).copied().unwrap_or("all");
        self.event(
            EventKind::GuardTrip,
            joint,
            reason as u8,
            value,
            format_args!("{reason} on joint {name}: value {value:.6}"),
        );
    }

    pub(super) async fn trip_now(&mut self, joint: u8, reason: TripReason, value: f64) {
        let mut value = value;
        if reason == TripReason::DeviceAlert && (joint as usize) < self.cycle.joints.len() {
            // The status packets only carry the Alert flag: the cause is in register 70.
            let id = self.cycle.joints[joint as usize].id;
            if let Ok(r) = self.cycle.master.read_u8(id, addr::HARDWARE_ERROR_STATUS).await {
                self.cycle.joints[joint as usize].health.hardware_error_status = r.data;
                value = r.data as f64;
            }
        }
        let _ = self.safe_all().await;
        self.latch_trip(joint, reason, value);
    }

    /// The idle watch's checks: a joint verified safe whose registers changed was written by
    /// someone else; a torque-off joint that moves is reported. Both at most once a second.
    pub(super) async fn check_idle(&mut self, k: usize) {
        let j = &self.cycle.joints[k];
        let SafeStatus::Verified { since_k } = j.safe else { return };
        if self.run_k < self.quiet_until_k[k] {
            return;
        }
        let state = self.cfg.joints[k].safe();
        let d = j.device;
        // Operating Mode is not in the block; the registers that move a joint are.
        let foreign = state.check(&d, None).is_err()
            || (state == SafeState::Hold && d.goal_position != self.held_position[k]);
        let name = self.names[k];
        let id = j.id;
        let second = self.cfg.rate_hz.ceil() as u64;
        if foreign {
            self.quiet_until_k[k] = self.run_k + second;
            self.event(
                EventKind::ForeignWrite,
                k as u8,
                0,
                d.torque_enable as f64,
                format_args!(
                    "joint {name} (ID {id}) changed while not driven: Torque Enable {}, Goal Current {}, Bus Watchdog {:#04x}; making it safe again",
                    d.torque_enable, d.goal_current, d.bus_watchdog
                ),
            );
            let _ = self.safe_joint(k, ATTEMPTS).await;
            self.rebase();
            return;
        }
        // Coasting right after a stop is not news: watch for motion a second after the check.
        let moving = d.present.velocity.abs() > MOTION_LSB;
        if state != SafeState::Hold && moving && self.run_k >= since_k + second {
            self.quiet_until_k[k] = self.run_k + second;
            let v = dynamixel::units::velocity_rad_s(d.present.velocity);
            self.event(
                EventKind::UnexpectedMotion,
                k as u8,
                0,
                v,
                format_args!(
                    "joint {name} (ID {id}) moves at {v:.3} rad/s while in its safe state (torque off): moved by hand, by gravity or by another master"
                ),
            );
        }
    }

    /// The way out: every joint made safe and verified, retried for up to 2 s (reconnecting if
    /// the bus is down). Exit 0 when every joint was verified, else 4 naming the joints.
    pub(super) async fn shutdown(&mut self) -> Exit {
        self.event(EventKind::DaemonStopping, ipc::ALL_JOINTS, 0, 0.0, format_args!("stopping"));
        let end = MonoTime::now().as_nanos() + 2_000_000_000;
        loop {
            if self.outage.is_some() {
                if let Err(Some(exit)) = self.connect().await {
                    self.fatal.get_or_insert(exit);
                }
            } else {
                let _ = self.safe_all().await;
            }
            let all =
                self.cycle.joints.iter().all(|j| matches!(j.safe, SafeStatus::Verified { .. }));
            if all || MonoTime::now().as_nanos() >= end || self.fatal.is_some() {
                break;
            }
            tokio::time::sleep(Duration::from_millis(100)).await;
        }
        self.set_state(if self.trip.is_some() { RunState::Tripped } else { RunState::Stopped });
        self.ports.health.done.store(true, Ordering::Relaxed);
        if let Some(f) = self.fatal.take() {
            return f;
        }
        let unsafe_joints: Vec<String> = self
            .cycle
            .joints
            .iter()
            .enumerate()
            .filter(|(_, j)| !matches!(j.safe, SafeStatus::Verified { .. }))
            .map(|(k, j)| format!("`{}` (ID {})", self.cfg.joints[k].name, j.id))
            .collect();
        if unsafe_joints.is_empty() {
            Exit { code: crate::exit::OK, message: None }
        } else {
            Exit {
                code: crate::exit::UNSAFE_EXIT,
                message: Some(format!(
                    "stopped without a verified safe state on joint {} (the bus did not answer): the servo's Bus Watchdog is the remaining protection",
                    unsafe_joints.join(", ")
                )),
            }
        }
    }
}
