//! Matched PID baselines (the comparison the paper lacks), in the NPID's output convention so they
//! run behind the same tracking front end, deployment layer and guards.
//!
//! u_raw = -(kp e + ki e_int + kd e_dot) + kf tanh(qd_ref / vf), then saturated at max_control.
//! The minus sign is the NPID's: at zeta0, N > 0 and u = -N k_delta Psi, and the published
//! deployment (command_sign = -1) turns negative u into current that drives q up. In this
//! convention a NEGATIVE kf assists the reference motion; the published NPID runs' positive
//! fric_coulomb opposed it (npid.md B, "observed sign detail").

use crate::law::{saturate, Feedforward, LawOutput, NpidParams};
use crate::tracking::{Errors, TrackingParams};

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PidParams {
    pub kp: f64,
    pub ki: f64,
    pub kd: f64,
    /// None: plain PID; Some: PID + velocity-reference feedforward.
    pub feedforward: Option<Feedforward>,
    pub max_control: f64,
}

impl PidParams {
    /// The NPID frozen at zeta0 with no NN term: u = -N(zeta0) k_delta Psi, expanded with
    /// Psi = e_dot + 2 gamma e + gamma^2 e_int. Same front end, same max_control.
    pub fn matched(
        npid: &NpidParams,
        tracking: &TrackingParams,
        feedforward: Option<Feedforward>,
    ) -> Self {
        let k = NpidParams::nussbaum(npid.zeta0) * npid.k_delta;
        let g = tracking.gamma_link;
        PidParams {
            kp: 2.0 * g * k,
            ki: g * g * k,
            kd: k,
            feedforward,
            max_control: npid.max_control,
        }
    }

    #[inline]
    pub fn step(&self, err: &Errors, qd_ref: f64) -> LawOutput {
        let u_fric = self.feedforward.map_or(0.0, |f| f.u(qd_ref));
        let u_raw = -(self.kp * err.e + self.ki * err.e_int + self.kd * err.e_dot) + u_fric;
        let (u_cmd, saturated) = saturate(u_raw, self.max_control);
        LawOutput { u_fric, u_raw, u_cmd, saturated, ..Default::default() }
    }
}
