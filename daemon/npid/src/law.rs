//! The Nussbaum-PID law. Default: the hardware-aware law exactly as the published hardware logs
//! show it (npid.md part B, steps 7-12). The direct baseline of eqs. (12)-(13) is the same code
//! with zeta_leak = 0, tail_kd = 0 and fric_coulomb = 0 (see [`NpidParams::is_direct_baseline`]).
//!
//! The NN term: psi_hat is a vector of rbf_nodes weights, kappa_delta = alpha psi_hat_prev . phi,
//! psi_hat += dt gamma_adapt (alpha Psi^2 phi - sigma_mod psi_hat_prev) while not saturated
//! (eqs. 6-7 with psi_hat -> -psi_hat, which changes neither kappa nor ||psi_hat||). The
//! regressor phi is [`PhiForm::DeployedVector`] by default (identified from the logs, see
//! [`crate::rbf`]).
//!
//! Where part A (the paper's text) differs from part B it is selectable:
//! - [`PhiForm::PaperA`]: phi over chi = [Psi, q, qd] with shared centres (eqs. 4-5). Its
//!   weights are stored with the same sign convention, i.e. as -psi_hat of eq. (7).
//! - part A's e = q_d - q is `predict_horizon_sec = 0` in [`crate::tracking`].
//!
//! Everything else (N(zeta) = zeta^2 cos zeta at the previous zeta, the one-sided leak of eq. 14,
//! the smoothstep tail of eqs. 16-17, the feedforward of eq. 15, saturation of eq. 18) is common.

use crate::rbf::{PhiForm, RbfParams, RegressorInput, MAX_RBF_NODES};
use crate::tracking::Errors;
use crate::units::{deg, smoothstep};

/// Velocity-reference feedforward, eq. (15) / B.10: u_fric = fric_coulomb tanh(qd_ref / fric_vel_scale).
/// Shared with the PID + feedforward baseline.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Feedforward {
    pub fric_coulomb: f64,
    pub fric_vel_scale: f64,
}

impl Feedforward {
    #[inline]
    pub fn u(&self, qd_ref: f64) -> f64 {
        if self.fric_coulomb == 0.0 {
            return 0.0;
        }
        self.fric_coulomb * (qd_ref / self.fric_vel_scale).tanh()
    }
}

/// Output saturation of eq. (18) / B.11: saturated iff |u_raw| >= max_control.
#[inline]
pub fn saturate(u_raw: f64, max_control: f64) -> (f64, bool) {
    (u_raw.clamp(-max_control, max_control), u_raw.abs() >= max_control)
}

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct NpidParams {
    pub k_delta: f64,
    pub zeta0: f64,
    /// lambda_zeta of eq. (14); 0 gives the direct law (13).
    pub zeta_leak: f64,
    pub zeta_soft: f64,
    pub tail_kd: f64,
    pub tail_err_thresh_deg: f64,
    pub tail_err_full_deg: f64,
    pub feedforward: Feedforward,
    pub alpha: f64,
    /// Gamma of eq. (7).
    pub gamma_adapt: f64,
    /// sigma_m of eq. (7).
    pub sigma_mod: f64,
    pub rbf: RbfParams,
    pub max_control: f64,
    /// The regressor of the NN term.
    pub phi_form: PhiForm,
    /// Keep adapting psi_hat while saturated (companion switch).
    pub disable_freeze_nn_on_saturation: bool,
    /// Keep adapting zeta while saturated (companion switch).
    pub disable_freeze_zeta_on_saturation: bool,
}

impl NpidParams {
    /// The direct baseline of eqs. (12)-(13): no leak, no tail, no feedforward.
    pub fn is_direct_baseline(&self) -> bool {
        self.zeta_leak == 0.0 && self.tail_kd == 0.0 && self.feedforward.fric_coulomb == 0.0
    }

    /// N(zeta) = zeta^2 cos(zeta), eq. (8).
    #[inline]
    pub fn nussbaum(zeta: f64) -> f64 {
        zeta * zeta * zeta.cos()
    }

    /// a_tail(|e|) of eqs. (16)-(17), thresholds in degrees as the companion configures them.
    #[inline]
    pub fn tail_activation(&self, e: f64) -> f64 {
        let span = self.tail_err_full_deg - self.tail_err_thresh_deg;
        smoothstep((deg(e.abs()) - self.tail_err_thresh_deg) / span)
    }
}

/// Adaptive state.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct NpidState {
    pub zeta: f64,
    /// NN weights; the first rbf_nodes entries are used, the rest stay 0.
    pub psi_hat: [f64; MAX_RBF_NODES],
}

impl NpidState {
    pub fn new(p: &NpidParams) -> Self {
        NpidState { zeta: p.zeta0, psi_hat: [0.0; MAX_RBF_NODES] }
    }

    /// ||psi_hat|| (the logs' psi_hat_norm).
    pub fn psi_hat_norm(&self) -> f64 {
        norm(&self.psi_hat)
    }
}

#[inline]
fn norm(v: &[f64]) -> f64 {
    v.iter().map(|w| w * w).sum::<f64>().sqrt()
}

/// Values taken from a log instead of being computed (replay `--force`). Each replaces the
/// internal before anything downstream uses it; states are replaced after their update. A
/// forced psi_hat_norm rescales the weight vector to that norm (its direction is kept; a zero
/// vector stays zero, having no direction).
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Forcing {
    pub kappa_delta: Option<f64>,
    pub zeta: Option<f64>,
    pub psi_hat_norm: Option<f64>,
    pub goal_current_raw: Option<f64>,
}

impl Forcing {
    pub const NONE: Forcing =
        Forcing { kappa_delta: None, zeta: None, psi_hat_norm: None, goal_current_raw: None };
}

/// The law's internals at one step (the companion log's names).
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct LawOutput {
    pub kappa_delta: f64,
    pub nussbaum_n: f64,
    pub zeta: f64,
    /// The rate actually applied (0 while frozen), as logged.
    pub zeta_dot: f64,
    pub u_aux: f64,
    pub u_fric: f64,
    pub tail_activation: f64,
    pub u_raw: f64,
    pub u_cmd: f64,
    pub saturated: bool,
    /// ||psi_hat|| after this step's update.
    pub psi_hat_norm: f64,
    /// psi_hat after this step's update; entries from `rbf_nodes` on are 0 (see [`Self::psi_hat`]).
    pub psi_hat: [f64; MAX_RBF_NODES],
    /// Number of used entries of `psi_hat` (0 for laws without an NN term).
    pub rbf_nodes: usize,
}

impl LawOutput {
    /// The used part of the weight vector.
    pub fn psi_hat(&self) -> &[f64] {
        &self.psi_hat[..self.rbf_nodes.min(MAX_RBF_NODES)]
    }
}

impl NpidParams {
    /// One step of part B, steps 7-12. `x` carries q and qd; `qd_ref` drives the feedforward.
    pub fn step(
        &self,
        st: &mut NpidState,
        err: &Errors,
        x: &RegressorInput,
        qd_ref: f64,
        dt: f64,
        f: &Forcing,
    ) -> LawOutput {
        let psi = err.psi;
        // 7. NN term.
        let n = self.rbf.rbf_nodes.clamp(1, MAX_RBF_NODES);
        let mut phi_buf = [0.0; MAX_RBF_NODES];
        let phi = self.phi_form.phi(&self.rbf, x, &mut phi_buf);
        let dot: f64 = phi.iter().zip(&st.psi_hat[..n]).map(|(a, b)| a * b).sum();
        let kappa_delta = f.kappa_delta.unwrap_or(self.alpha * dot);
        // 8. Nussbaum gain at the previous zeta.
        let v = (self.k_delta + kappa_delta) * psi;
        let nussbaum_n = Self::nussbaum(st.zeta);
        // 9-10. Tail damping and feedforward.
        let tail_activation = self.tail_activation(err.e);
        let u_aux = -self.tail_kd * err.e_dot;
        let u_fric = self.feedforward.u(qd_ref);
        // 11. Command and saturation.
        let u_raw = -nussbaum_n * v + u_fric + tail_activation * u_aux;
        let (u_cmd, saturated) = saturate(u_raw, self.max_control);
        // 12. Adaptation, frozen while saturated unless switched off.
        let zeta_rate = psi * v - self.zeta_leak * (st.zeta - self.zeta_soft).max(0.0);
        let zeta_dot =
            if saturated && !self.disable_freeze_zeta_on_saturation { 0.0 } else { zeta_rate };
        let adapt_nn = !saturated || self.disable_freeze_nn_on_saturation;
        if adapt_nn {
            let a = self.alpha * psi * psi;
            let g = dt * self.gamma_adapt;
            for (w, ph) in st.psi_hat[..n].iter_mut().zip(phi) {
                *w += g * (a * ph - self.sigma_mod * *w);
            }
        }
        let mut psi_hat_norm = norm(&st.psi_hat[..n]);
        if let Some(p) = f.psi_hat_norm {
            if psi_hat_norm > 0.0 {
                let s = p / psi_hat_norm;
                st.psi_hat[..n].iter_mut().for_each(|w| *w *= s);
                psi_hat_norm = norm(&st.psi_hat[..n]);
            }
        }
        st.zeta += dt * zeta_dot;
        if let Some(z) = f.zeta {
            st.zeta = z;
        }
        LawOutput {
            kappa_delta,
            nussbaum_n,
            zeta: st.zeta,
            zeta_dot,
            u_aux,
            u_fric,
            tail_activation,
            u_raw,
            u_cmd,
            saturated,
            psi_hat_norm,
            psi_hat: st.psi_hat,
            rbf_nodes: n,
        }
    }
}
