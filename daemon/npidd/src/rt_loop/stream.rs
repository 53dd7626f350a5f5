//! What crosses to the IPC thread per cycle: state samples out, setpoints in.

use super::*;

impl<T: AsyncRead + AsyncWrite + Unpin> Runner<T> {
    pub(super) fn setpoint(&mut self, sp: SetpointMsg) {
        let k = sp.joint as usize;
        let (q, qd) = (sp.setpoint.q_ref_rad, sp.setpoint.qd_ref_rad_s);
        // The event's reason is a RefusalReason (Event's contract for SetpointRefused).
        let refuse = |r: &mut Self, reason: RefusalReason, why: std::fmt::Arguments<'_>| {
            r.event(EventKind::SetpointRefused, sp.joint, reason as u8, q, why)
        };
        if k >= self.cycle.joints.len() {
            return refuse(
                self,
                RefusalReason::UnknownJoint,
                format_args!("joint index {k} does not exist"),
            );
        }
        if self.state != RunState::Running || !self.external {
            return refuse(
                self,
                RefusalReason::NotRunning,
                format_args!("no run with an external reference"),
            );
        }
        if !(q.is_finite() && qd.is_finite()) {
            return refuse(self, RefusalReason::NotFinite, format_args!("setpoint is not finite"));
        }
        let Some(centre) = self.cycle.joints[k].controller.centre() else {
            return refuse(self, RefusalReason::NotArmed, format_args!("no centre yet"));
        };
        let g = &self.cfg.joints[k].controller.guard;
        let Some(guard_deg) = g.q_abs_guard_deg else {
            return refuse(
                self,
                RefusalReason::OutOfEnvelope,
                format_args!("no q_abs_guard_deg configured: external setpoints need an envelope"),
            );
        };
        if (q - centre).abs() > guard_deg.to_radians() {
            return refuse(
                self,
                RefusalReason::OutOfEnvelope,
                format_args!(
                    "setpoint {:.3} deg is {:.3} deg from the centre, beyond the guard",
                    q.to_degrees(),
                    (q - centre).to_degrees()
                ),
            );
        }
        if let Some(vmax) = g.velocity_abs_max_rad_s {
            if qd.abs() > vmax {
                return refuse(
                    self,
                    RefusalReason::OutOfEnvelope,
                    format_args!(
                        "setpoint velocity {qd:.3} rad/s beyond the velocity guard {vmax} rad/s"
                    ),
                );
            }
        }
        if let Reference::External(x) = self.cycle.joints[k].controller.reference_mut() {
            let _ = x.set(q - centre, qd);
        }
    }

    pub(super) fn publish(
        &mut self,
        k: usize,
        tick: &crate::rt::clock::Tick,
        cycle_ns: u64,
        bus_ns: u64,
        t: f64,
    ) {
        self.seq[k] += 1;
        let j = &self.cycle.joints[k];
        let mut s = ipc::State {
            seq: self.seq[k],
            run_id: self.run_id,
            t_mono_ns: tick.woke.as_nanos(),
            ..ipc::State::default()
        };
        s.q_rad = j.present.position_rad();
        s.qd_raw_rad_s = j.present.velocity_rad_s();
        s.present_current_raw = j.present.current;
        s.present_velocity_raw = j.present.velocity;
        s.present_position_raw = j.present.position;
        s.alert = j.alert as u8;
        if j.running || j.fault.is_some() {
            let x = &j.sample;
            s.t_run_s = t;
            s.q_ref_rad = x.reference.q_ref;
            s.qd_ref_rad_s = x.reference.qd_ref;
            s.qd_f_rad_s = x.errors.qd_f;
            s.e_rad = x.errors.e;
            s.e_dot_rad_s = x.errors.e_dot;
            s.e_int = x.errors.e_int;
            s.psi = x.errors.psi;
            s.psi_dot = x.errors.psi_dot;
            s.kappa_delta = x.law.kappa_delta;
            s.nussbaum_n = x.law.nussbaum_n;
            s.zeta = x.law.zeta;
            s.zeta_dot = x.law.zeta_dot;
            s.psi_hat_norm = x.law.psi_hat_norm;
            s.u_raw = x.law.u_raw;
            s.u_cmd = x.law.u_cmd;
            s.u_aux = x.law.u_aux;
            s.u_fric = x.law.u_fric;
            s.tail_activation = x.law.tail_activation;
            s.current_from_u_raw = x.current.current_from_u_raw;
            s.goal_current_raw = x.current.goal_current_raw;
            s.saturated = x.law.saturated as u8;
        }
        s.goal_current_register = j.goal_register;
        s.device_goal_current = j.device.goal_current;
        s.device_torque_enable = j.device.torque_enable;
        s.device_bus_watchdog = j.device.bus_watchdog;
        s.link = if self.outage.is_some() { LinkState::Down } else { LinkState::Up } as u8;
        s.safe = match j.safe {
            SafeStatus::NotApplicable => SafeCheck::NotApplicable,
            SafeStatus::Verified { .. } => SafeCheck::Verified,
            SafeStatus::Unverified => SafeCheck::Unverified,
        } as u8;
        s.run_state = self.state as u8;
        s.trip_reason = self.trip.map_or(TripReason::None, |t| t.reason) as u8;
        s.wake_lateness_ns = tick.lateness_ns as i64;
        s.cycle_time_ns = cycle_ns;
        s.bus_time_ns = bus_ns;
        s.skipped_periods = self.period.skipped_total() as u32;
        s.bus_errors = self.cycle.bus_errors_total() as u32;
        self.ports.state_tx.push(StateMsg { joint: k as u8, state: s });
    }
}
