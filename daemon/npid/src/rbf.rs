//! The RBF regressor. Part A (eqs. 4-5) defines a vector phi(chi) over chi = [Psi, q, qd]; the
//! deployed code (part B.7) used a positive scalar "regressor energy" Phi whose exact form was NOT
//! identified from the published logs. Every candidate is a [`PhiForm`] variant so a new form
//! drops in without touching the law; `npid replay --force kappa_delta` sidesteps Phi entirely.
//!
//! Finding (for whoever identifies Phi): with Phi_k = kappa_k / psi_hat_norm_(k-1), the logged
//! psi_hat_norm exceeds the scalar update of B.12 in 95 % of the headline's unsaturated steps
//! (up to +1.5e-3 relative; the few negative residuals are at print precision, 2e-8). That
//! one-sided excess is what the Euclidean norm of a VECTOR psi_hat does: ||p + d|| >= p^.(p + d).
//! So psi_hat is most likely a weight vector (part A, eq. 7) and psi_hat_norm its norm. The
//! excess then gives |phi(chi_k)| exactly per step (ops/phi_norm_from_log.py); the angle between
//! -psi_hat and phi_k stays small (cos 0.989-1.0, median 0.99994), so Phi / alpha ~ |phi(chi_k)|,
//! a history-free target. Not found yet: sums of Gaussians over linspace(-3.2, 3.2, 11), diagonal
//! or full 3-D grid, inputs from [Psi, q, qd, e, e_dot, e_int, q_ref, qd_ref], free width and
//! scale, leave >= 10 % worst-case error. [`NnForm::VectorA`](crate::law::NnForm) with the
//! diagonal layout below does not reproduce the log (kappa off by 0.8 at worst).

/// Most nodes per input dimension; fixed so a step never allocates.
pub const MAX_RBF_NODES: usize = 32;

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RbfParams {
    pub rbf_nodes: usize,
    pub rbf_width: f64,
    pub rbf_center_min: f64,
    pub rbf_center_max: f64,
}

impl RbfParams {
    /// c_j = linspace(rbf_center_min, rbf_center_max, rbf_nodes)[j].
    #[inline]
    pub fn centre(&self, j: usize) -> f64 {
        if self.rbf_nodes <= 1 {
            return 0.5 * (self.rbf_center_min + self.rbf_center_max);
        }
        self.rbf_center_min + (self.rbf_center_max - self.rbf_center_min) * j as f64 / (self.rbf_nodes - 1) as f64
    }
}

/// Everything a regressor may depend on at one step (rad, rad/s). Candidates in npid.md B.7 draw
/// their inputs from this set.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct RegressorInput {
    pub psi: f64,
    pub q: f64,
    pub qd: f64,
    pub e: f64,
    pub e_dot: f64,
    pub q_ref: f64,
}

/// Candidate forms of the scalar Phi (part B, kappa_delta = psi_hat * Phi).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PhiForm {
    /// Best form known (npid.md B.7): a 3-D grid of centres over chi = [Psi, q, qd] (every
    /// combination of the 1-D centres), Phi = sum_c exp(-2 |chi - c|^2 / w^2) / (2 alpha).
    /// Within about 1 % near t = 0 of the headline log; drifts later (residual in the report).
    GridEnergy,
    /// ||phi||^2 of part A's diagonal nodes (c_i = c_i [1, 1, 1]), a normalisation-free
    /// alternative kept for comparison.
    DiagEnergy,
}

impl PhiForm {
    pub fn name(self) -> &'static str {
        match self {
            PhiForm::GridEnergy => "grid_energy",
            PhiForm::DiagEnergy => "diag_energy",
        }
    }

    /// The scalar Phi > 0.
    pub fn phi(self, p: &RbfParams, alpha: f64, x: &RegressorInput) -> f64 {
        let chi = [x.psi, x.q, x.qd];
        let w2 = p.rbf_width * p.rbf_width;
        match self {
            PhiForm::GridEnergy => {
                // The sum over the 3-D grid factorises into a product of 1-D sums.
                let mut prod = 1.0;
                for &xd in &chi {
                    let mut s = 0.0;
                    for j in 0..p.rbf_nodes {
                        let d = xd - p.centre(j);
                        s += (-2.0 * d * d / w2).exp();
                    }
                    prod *= s;
                }
                if alpha > 0.0 { prod / (2.0 * alpha) } else { prod }
            }
            PhiForm::DiagEnergy => {
                let mut buf = [0.0; MAX_RBF_NODES];
                let phi = phi_vector(p, &chi, &mut buf);
                phi.iter().map(|v| v * v).sum()
            }
        }
    }
}

/// Part A, eqs. (4)-(5): phi_i(chi) = exp(-1/2 (chi - c_i)^T B_i^-1 (chi - c_i)) with
/// B_i = w^2 I and c_i = c_i [1, 1, 1] (the published centres are one linspace shared by every
/// input). Writes `rbf_nodes` values into `out` and returns that slice.
pub fn phi_vector<'a>(p: &RbfParams, chi: &[f64; 3], out: &'a mut [f64; MAX_RBF_NODES]) -> &'a [f64] {
    let w2 = p.rbf_width * p.rbf_width;
    for (j, o) in out.iter_mut().enumerate().take(p.rbf_nodes) {
        let c = p.centre(j);
        let d2: f64 = chi.iter().map(|x| (x - c) * (x - c)).sum();
        *o = (-0.5 * d2 / w2).exp();
    }
    &out[..p.rbf_nodes]
}
