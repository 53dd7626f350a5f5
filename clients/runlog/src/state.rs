//! An [`ipc::State`] (one published cycle) as an [`npid::Sample`], so the offline metrics and
//! the CSV getters apply to the live stream. Values the State does not carry are NaN (`q_pred`,
//! `qdd_ref`, `target_raw`), the weight vector is empty (`rbf_nodes = 0`; only its norm is
//! published), and a trip keeps its reason with NaN value and limit.

use ipc::{RunState, State, TripReason};
use npid::controller::Sample;
use npid::deploy::Current;
use npid::guard::{Trip, TripReason as GuardReason};
use npid::law::LawOutput;
use npid::reference::RefSample;
use npid::tracking::Errors;

use crate::csv::Registers;

/// The controller's guard reason for a daemon trip reason, where there is one.
pub fn guard_reason(r: TripReason) -> Option<GuardReason> {
    match r {
        TripReason::PositionGuard => Some(GuardReason::Position),
        TripReason::VelocityGuard => Some(GuardReason::Velocity),
        TripReason::CurrentGuard => Some(GuardReason::Current),
        TripReason::ZetaGuard => Some(GuardReason::Zeta),
        _ => None,
    }
}

/// Whether this sample reports a trip (state Tripped, or a trip reason other than None).
pub fn is_tripped(s: &State) -> bool {
    s.run_state == RunState::Tripped as u8 || s.trip_reason != TripReason::None as u8
}

pub fn to_sample(s: &State) -> Sample {
    let nan = f64::NAN;
    let trip = is_tripped(s).then(|| {
        // A daemon-level reason (overrun, bus, ...) has no controller guard; Position stands in
        // with the reason kept in the CSV's trip_reason column.
        let reason = TripReason::try_from(s.trip_reason)
            .ok()
            .and_then(guard_reason)
            .unwrap_or(GuardReason::Position);
        Trip { reason, value: nan, limit: nan }
    });
    let mut law = LawOutput::default();
    law.kappa_delta = s.kappa_delta;
    law.nussbaum_n = s.nussbaum_n;
    law.zeta = s.zeta;
    law.zeta_dot = s.zeta_dot;
    law.u_aux = s.u_aux;
    law.u_fric = s.u_fric;
    law.tail_activation = s.tail_activation;
    law.u_raw = s.u_raw;
    law.u_cmd = s.u_cmd;
    law.saturated = s.saturated != 0;
    law.psi_hat_norm = s.psi_hat_norm;
    law.rbf_nodes = 0;
    Sample {
        t: s.t_run_s,
        q: s.q_rad,
        qd_raw: s.qd_raw_rad_s,
        reference: RefSample { q_ref: s.q_ref_rad, qd_ref: s.qd_ref_rad_s, qdd_ref: nan },
        errors: Errors {
            qd_f: s.qd_f_rad_s,
            q_pred: nan,
            e: s.e_rad,
            e_dot: s.e_dot_rad_s,
            e_int: s.e_int,
            psi: s.psi,
            psi_dot: s.psi_dot,
        },
        law,
        current: Current {
            current_from_u_raw: s.current_from_u_raw,
            target_raw: nan,
            goal_current_raw: s.goal_current_raw,
        },
        present_current_raw: Some(s.present_current_raw as f64),
        trip,
    }
}

pub fn registers(s: &State) -> Registers {
    Registers {
        present_current_raw: s.present_current_raw as i32,
        present_position_raw: s.present_position_raw,
        present_velocity_raw: s.present_velocity_raw,
        goal_current_register: s.goal_current_register as i32,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fields_land_where_the_metrics_and_csv_read_them() {
        let st = State {
            t_run_s: 1.5,
            q_rad: 2.0,
            q_ref_rad: 2.1,
            e_rad: 0.1,
            zeta: 0.9,
            goal_current_raw: -4.5,
            u_cmd: 0.02,
            saturated: 1,
            present_current_raw: -5,
            ..State::default()
        };
        let s = to_sample(&st);
        assert_eq!(
            (s.t, s.q, s.reference.q_ref, s.errors.e, s.law.zeta),
            (1.5, 2.0, 2.1, 0.1, 0.9)
        );
        assert_eq!(s.current.goal_current_raw, -4.5);
        assert!(s.law.saturated);
        assert_eq!(s.present_current_raw, Some(-5.0));
        assert!(s.trip.is_none());
        let tripped = State {
            run_state: RunState::Tripped as u8,
            trip_reason: TripReason::ZetaGuard as u8,
            ..st
        };
        assert_eq!(to_sample(&tripped).trip.unwrap().reason, GuardReason::Zeta);
    }
}
