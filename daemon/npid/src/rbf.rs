//! The RBF regressor phi of the NN term (kappa_Delta = alpha psi_hat . phi).
//!
//! # What the deployed code used ([`PhiForm::DeployedVector`], the default)
//!
//! Identified exactly from the published hardware logs (../phi/FINDINGS.md, reference
//! implementation ../phi/phi.py; ops notes in ../shared/reference/npid.md B.7 predate it):
//!
//! ```text
//! c      = linspace(rbf_center_min, rbf_center_max, n)           n = rbf_nodes (11 published)
//! x      = [e, e_dot, q_pred, Psi]                               q_pred = q + h qd_f = q_ref - e
//! C[i,d] = c[(i - d) mod n]                                      column d is c rotated by d nodes
//! phi_i  = exp(-||x - C[i,:]||^2 / (2 rbf_width^2))              B_i = w^2 I, eq. (5)
//! kappa_delta_k = alpha psi_hat_(k-1) . phi_k
//! psi_hat_k = psi_hat_(k-1) + dt gamma_adapt (alpha Psi_k^2 phi_k - sigma_mod psi_hat_(k-1))
//!             (only when not saturated; psi_hat_0 = 0)
//! psi_hat_norm = ||psi_hat||                                     the log column
//! ```
//!
//! psi_hat is a VECTOR of n weights. This is the paper's eqs. (6)-(7) with psi_hat -> -psi_hat
//! (same kappa, same norm) and Gamma = gamma_adapt I; it differs from part A in the input
//! (not [Psi, q, qd]) and in the centres, which wrap: each input dimension uses the same
//! linspace rotated by one more node. The scalar "Phi" of npid.md B.7 is
//! kappa_k / ||psi_hat_(k-1)|| = alpha (psi_hat/||psi_hat||)_(k-1) . phi_k: it depends on the
//! direction of psi_hat, hence on history, which is why no static fit of it worked.
//!
//! How it was found (FINDINGS.md section 1): the scalar update with Phi = kappa/psi_hat_prev
//! missed psi_hat_norm one-sidedly (the signature of a vector norm); under a vector model one
//! step's logged kappa and norms give ||phi_k|| exactly; a quadratic fit of log ||phi||^2 had a
//! Hessian null direction along equal [Psi, e, e_dot, q_pred] (a shared-centre RBF over those
//! four); free per-dimension centre offsets came out at exactly 1, 2 and 3 node spacings;
//! wrap-around fits to noise level (6e-7; truncation leaves 5e-4). Driven by each log's own e,
//! e_dot, q_ref - e and Psi from psi_hat = 0, this regressor reproduces kappa_delta to 2.7e-10
//! (headline, t < 14 s, fit) and 3.1e-10 (t >= 14 s, validation), psi_hat_norm to 1.2e-10, and
//! on the paper-pure log (with its recovered alpha, gamma_adapt, sigma_mod) both to 1.06e-10,
//! at the logs' print precision of 1e-10. Sensitivity: width x1.0001 misses by 3e-5, width 1.46
//! by 7e-4, centres +-3.0 by 5.7e-3. The node order is not identifiable (any fixed permutation
//! of the nodes gives the same kappa and norm); this ordering is the simplest.
//! The closed replay in this crate (tests/replay.rs) confirms it on every logged column.
//!
//! # The paper's form ([`PhiForm::PaperA`])
//!
//! Eqs. (4)-(5): chi = [Psi, q, qd], c_i = c_i [1, 1, 1] (one linspace shared by every input,
//! no rotation). The law and update are the same code (the sign convention above), so only the
//! regressor differs. It does not reproduce the logs.
//!
//! The previous scalar best guesses ("grid_energy", "diag_energy") were wrong and are removed.

/// Most RBF nodes; fixed so a step never allocates (config refuses more).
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
        self.rbf_center_min
            + (self.rbf_center_max - self.rbf_center_min) * j as f64 / (self.rbf_nodes - 1) as f64
    }

    /// All centres, in the first `rbf_nodes` entries.
    #[inline]
    pub fn centres(&self) -> [f64; MAX_RBF_NODES] {
        let mut c = [0.0; MAX_RBF_NODES];
        for (j, cj) in c.iter_mut().enumerate().take(self.rbf_nodes) {
            *cj = self.centre(j);
        }
        c
    }
}

/// Everything a regressor may depend on at one step (rad, rad/s).
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct RegressorInput {
    pub psi: f64,
    pub q: f64,
    /// Filtered velocity qd_f.
    pub qd: f64,
    pub e: f64,
    pub e_dot: f64,
    /// q + h qd_f, the predicted position the error is taken at (= q_ref - e).
    pub q_pred: f64,
}

/// Which regressor phi the NN term uses.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum PhiForm {
    /// What the hardware ran (identified; see the module docs): x = [e, e_dot, q_pred, Psi],
    /// centres rotated by one node per input dimension.
    #[default]
    DeployedVector,
    /// The paper's eqs. (4)-(5): chi = [Psi, q, qd], shared (unrotated) centres.
    PaperA,
}

impl PhiForm {
    pub fn name(self) -> &'static str {
        match self {
            PhiForm::DeployedVector => "deployed_vector",
            PhiForm::PaperA => "paper_a",
        }
    }

    /// phi(x) into the first `rbf_nodes` entries of `out`; returns that slice.
    #[inline]
    pub fn phi<'a>(
        self,
        p: &RbfParams,
        x: &RegressorInput,
        out: &'a mut [f64; MAX_RBF_NODES],
    ) -> &'a [f64] {
        match self {
            PhiForm::DeployedVector => phi_rotated(p, &[x.e, x.e_dot, x.q_pred, x.psi], 1, out),
            PhiForm::PaperA => phi_rotated(p, &[x.psi, x.q, x.qd], 0, out),
        }
    }
}

/// Gaussian RBF with B = w^2 I over inputs `x` whose dimension d uses the centres rotated by
/// `d * rotation` nodes: phi_i = exp(-sum_d (x_d - c[(i - d rotation) mod n])^2 / (2 w^2)).
/// rotation 1 is the deployed layout, 0 part A's diagonal layout. Public so tests can show that
/// only rotation 1 reproduces the logs.
#[inline]
pub fn phi_rotated<'a, const D: usize>(
    p: &RbfParams,
    x: &[f64; D],
    rotation: usize,
    out: &'a mut [f64; MAX_RBF_NODES],
) -> &'a [f64] {
    let n = p.rbf_nodes.clamp(1, MAX_RBF_NODES);
    let c = p.centres();
    let k = -0.5 / (p.rbf_width * p.rbf_width);
    let mut d2 = [0.0; MAX_RBF_NODES];
    for (d, xd) in x.iter().enumerate() {
        // j = (i - d rotation) mod n, stepped with i so the inner loop has no division.
        let mut j = (n - (d * rotation) % n) % n;
        for acc in d2.iter_mut().take(n) {
            let r = xd - c[j];
            *acc += r * r;
            j += 1;
            if j == n {
                j = 0;
            }
        }
    }
    for (o, s) in out.iter_mut().zip(&d2).take(n) {
        *o = (k * s).exp();
    }
    &out[..n]
}
