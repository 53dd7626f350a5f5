#!/usr/bin/env python3
"""Per-step |phi(chi_k)| from the headline log, assuming part A's vector psi_hat (eq. 7), whose
Euclidean norm is the logged psi_hat_norm. Exact for the discrete update
p_k = (1 - dt G sigma) p_(k-1) + d_k, d_k = -dt G alpha Psi_k^2 phi_k, kappa_k = -alpha p_(k-1).phi_k:
  |d_k|^2 = ||p_k||^2 - c^2 ||p_(k-1)||^2 - 2 c (dt G Psi_k^2) ||p_(k-1)|| Phi_k,  c = 1 - dt G sigma,
with Phi_k = kappa_k / ||p_(k-1)||; then |phi_k| = |d_k| / (dt G alpha Psi_k^2). Also prints
cos(angle(-p_(k-1), phi_k)) = Phi_k / (alpha |phi_k|). Gives a history-free target for fitting
the regressor layout. Run from the repo root (stdlib only).
"""
import csv, math, sys
LOG = sys.argv[1] if len(sys.argv) > 1 else "../shared/data/companion/data/best_results/raw/nuss_break_c12a_300.csv"
R = [{k: float(v) for k, v in r.items()} for r in csv.DictReader(open(LOG))]
alpha, G, sig, dt, umax = 7.1072835468, 8.7187500403, 0.2460708825, 1 / 24, 0.0632
print("t q psi qd Phi |phi| cos")
for k in range(1, len(R)):
    r, p0, p1 = R[k], R[k - 1]["psi_hat_norm"], R[k]["psi_hat_norm"]
    a = dt * G * r["psi"] ** 2
    # Saturated steps freeze psi_hat; tiny Psi leaves |d| below print precision.
    if abs(r["u_cmd"]) >= umax - 1e-12 or p0 < 1e-3 or a < 2e-4:
        continue
    c = 1 - dt * G * sig
    phi_cap = r["kappa_delta"] / p0
    d2 = p1 * p1 - c * c * p0 * p0 - 2 * c * a * p0 * phi_cap
    n = math.sqrt(max(d2, 0.0)) / (a * alpha)
    print(f"{r['t']:.4f} {r['q_meas_rad']:.6f} {r['psi']:.6f} {r['qd_meas_rad_s']:.6f} {phi_cap:.6f} {n:.6f} {phi_cap / (alpha * n) if n else float('nan'):.6f}")
