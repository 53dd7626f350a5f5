//! Tracking errors as the deployed code formed them (npid.md B.2, B.4-B.6). Shared by the NPID
//! and the PID baselines, so a "matched" PID sees exactly the same e, e_dot and e_int.

/// Parameters of the error front end.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TrackingParams {
    /// First-order velocity filter coefficient a: qd_f = (1 - a) qd_f_prev + a qd_raw.
    pub qd_lpf_alpha: f64,
    /// Latency prediction h: the error is taken at q + h qd_f (B.4). Zero gives part A's e = q_d - q.
    pub predict_horizon_sec: f64,
    /// |e_dot| clamp (B.4).
    pub max_abs_e_dot: f64,
    /// |e_int| clamp: the anti-windup seen in the logs (B.5).
    pub integral_limit: f64,
    /// The companion switch: integrate without the clamp.
    pub disable_anti_windup: bool,
    /// Conditional integration (B.5, the direct baseline's deployed code): on a saturated step
    /// e_int keeps its previous value and Psi is re-formed from it. Off (the headline run
    /// integrates through saturation) unless a config sets it.
    pub freeze_integral_on_saturation: bool,
    /// Composite-error gain gamma_link of Psi (eq. 3).
    pub gamma_link: f64,
}

/// State carried between steps.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct TrackingState {
    pub qd_f: f64,
    pub e_int: f64,
    /// Previous Psi, for the logged psi_dot. Zero before the first step, as in the logs.
    pub psi: f64,
}

/// What one step of the front end produced.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Errors {
    pub qd_f: f64,
    /// q + h qd_f, the predicted position the error is taken at (e = q_ref - q_pred).
    pub q_pred: f64,
    pub e: f64,
    pub e_dot: f64,
    pub e_int: f64,
    /// Psi = e_dot + 2 gamma e + gamma^2 e_int (eq. 3 / B.6).
    pub psi: f64,
    /// Backward difference (Psi - Psi_prev) / dt, the logs' psi_dot.
    pub psi_dot: f64,
}

impl TrackingParams {
    /// `q_ref`, `qd_ref` are absolute (rad); `qd_raw` is the register velocity (rad/s).
    #[inline]
    pub fn step(
        &self,
        st: &mut TrackingState,
        q: f64,
        qd_raw: f64,
        q_ref: f64,
        qd_ref: f64,
        dt: f64,
    ) -> Errors {
        let a = self.qd_lpf_alpha;
        let qd_f = (1.0 - a) * st.qd_f + a * qd_raw;
        let q_pred = q + self.predict_horizon_sec * qd_f;
        let e = q_ref - q_pred;
        let e_dot = (qd_ref - qd_f).clamp(-self.max_abs_e_dot, self.max_abs_e_dot);
        let mut e_int = st.e_int + e * dt;
        if !self.disable_anti_windup {
            e_int = e_int.clamp(-self.integral_limit, self.integral_limit);
        }
        let g = self.gamma_link;
        let psi = e_dot + 2.0 * g * e + g * g * e_int;
        let psi_dot = (psi - st.psi) / dt;
        st.qd_f = qd_f;
        st.e_int = e_int;
        st.psi = psi;
        Errors { qd_f, q_pred, e, e_dot, e_int, psi, psi_dot }
    }

    /// The B.5 roll-back, applied after the law found this step saturated: e_int returns to
    /// `e_int_prev` (the value before [`Self::step`]) and Psi, psi_dot are re-formed from it, so
    /// the next step integrates from the held value and the logged Psi matches it. The command
    /// itself was already decided (and clamped) from the tentative Psi, which is the order the
    /// full log of the direct baseline shows: every saturated row sits at exactly max_control,
    /// while its Psi matches the held integral (npid.md B.5).
    #[inline]
    pub fn hold_integral(
        &self,
        st: &mut TrackingState,
        err: &mut Errors,
        e_int_prev: f64,
        psi_prev: f64,
        dt: f64,
    ) {
        let g = self.gamma_link;
        err.e_int = e_int_prev;
        err.psi = err.e_dot + 2.0 * g * err.e + g * g * e_int_prev;
        err.psi_dot = (err.psi - psi_prev) / dt;
        st.e_int = e_int_prev;
        st.psi = err.psi;
    }
}
