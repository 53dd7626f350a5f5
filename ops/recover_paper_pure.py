#!/usr/bin/env python3
"""Recover the unpublished parameters of the direct-baseline run ("paper-pure") from its log,
../shared/data/companion/data/best_results/raw/nussbaum_compare_pure_300.csv (stdlib only).

Each parameter comes from an exact relation of npid.md part B between logged columns; the script
prints the estimate and the residual of the relation, so a wrong structural assumption shows up
as a large residual. Run from the repo root: python3 ops/recover_paper_pure.py
"""
import csv, math, statistics, sys

LOG = sys.argv[1] if len(sys.argv) > 1 else "../shared/data/companion/data/best_results/raw/nussbaum_compare_pure_300.csv"
R = [{k: float(v) for k, v in r.items()} for r in csv.DictReader(open(LOG))]
DT = 1 / 24
LSB = 0.229 * 2 * math.pi / 60
col = lambda name: [r[name] for r in R]


def lstsq(rows, ys):
    """Normal equations for 1 or 2 unknowns."""
    n = len(rows[0])
    A = [[sum(r[i] * r[j] for r in rows) for j in range(n)] for i in range(n)]
    b = [sum(r[i] * y for r, y in zip(rows, ys)) for i in range(n)]
    if n == 1:
        return [b[0] / A[0][0]]
    det = A[0][0] * A[1][1] - A[0][1] * A[1][0]
    return [(b[0] * A[1][1] - b[1] * A[0][1]) / det, (A[0][0] * b[1] - A[1][0] * b[0]) / det]


out = {}
qdf = col("qd_meas_rad_s")
# 1. qd_lpf_alpha (B.2): the register velocities (qd_f,k - (1-a) qd_f,k-1)/a are integer LSBs.
#    Scan a coarse grid for the most integral recovery, then refine by least squares with the
#    integers fixed: qd_f,k - qd_f,k-1 = a (n_k LSB - qd_f,k-1).
def integrality(a):
    prev, s = 0.0, 0.0
    for x in qdf:
        n = (x - (1 - a) * prev) / a / LSB
        s += (n - round(n)) ** 2
        prev = x
    return s
a0 = min((0.02 + i * 1e-4 for i in range(3000)), key=integrality)
prev, rows, ys, ns = 0.0, [], [], []
for x in qdf:
    n = round((x - (1 - a0) * prev) / a0 / LSB)
    ns.append(n)
    rows.append([n * LSB - prev]); ys.append(x - prev); prev = x
a = lstsq(rows, ys)[0]
prev, worst = 0.0, 0.0
for x, n in zip(qdf, ns):
    worst = max(worst, abs((x - (1 - a) * prev) / a / LSB - n)); prev = x
out["qd_lpf_alpha"] = a
print(f"qd_lpf_alpha = {a:.10f}  (max |LSB - integer| = {worst:.2e}, {sum(1 for n in ns if n)} nonzero LSB rows)")

# 2. predict_horizon_sec (B.4): q_ref - q - e = h qd_f.
rows = [[r["qd_meas_rad_s"]] for r in R]
ys = [r["q_ref_rad"] - r["q_meas_rad"] - r["e_rad"] for r in R]
h = lstsq(rows, ys)[0]
res = max(abs(y - h * x[0]) for x, y in zip(rows, ys))
out["predict_horizon_sec"] = h
print(f"predict_horizon_sec = {h:.10f}  (max residual {res:.2e} rad)")

# 3. e_dot clamp and integral clamp (B.4, B.5): only bounds if never reached.
ed = max(abs(x) for x in col("e_dot_rad_s")); ei = max(abs(x) for x in col("e_int"))
clamped_edot = sum(1 for r in R if abs((r["qd_ref_rad_s"] - r["qd_meas_rad_s"]) - r["e_dot_rad_s"]) > 1e-8)
print(f"max|e_dot| = {ed:.4f} (rows where e_dot != qd_ref - qd_f: {clamped_edot}); max|e_int| = {ei:.4f}")
prev, clamped_int = 0.0, 0
for r in R:
    if abs(prev + r["e_rad"] * DT - r["e_int"]) > 1e-8:
        clamped_int += 1
    prev = r["e_int"]
print(f"rows where e_int != e_int_prev + e dt: {clamped_int}")

# 4. gamma_link (B.6): psi - e_dot = 2 g e + g^2 e_int, two coefficients, one g.
rows = [[r["e_rad"], r["e_int"]] for r in R]
ys = [r["psi"] - r["e_dot_rad_s"] for r in R]
c1, c2 = lstsq(rows, ys)
g = c1 / 2
res = max(abs(y - 2 * g * x[0] - g * g * x[1]) for x, y in zip(rows, ys))
out["gamma_link"] = g
print(f"gamma_link = {g:.10f}  (2g = {c1:.10f}, sqrt(g^2 coef) = {math.sqrt(c2):.10f}, max residual {res:.2e})")

# 5. max_control and saturation (B.11). If any row were clamped, several would sit at the same
#    max |u|; a single largest row means none saturates and max |u| is only a LOWER bound on
#    max_control (so no row is treated as saturated below).
umax = max(abs(x) for x in col("u_cmd"))
at_max = sum(abs(r["u_cmd"]) >= umax - 1e-10 for r in R)
sat = [False] * len(R)
out["max_control_lower_bound"] = umax
print(f"max_control > {umax:.10f}  ({at_max} row(s) at max |u| of {len(R)}: not saturated, not identifiable)")

# 6. k_delta (B.8, B.11 without tail or feedforward): u = -N (k + kappa) psi when unsaturated.
rows, ys = [], []
for r, s in zip(R, sat):
    if not s and abs(r["psi"]) > 1e-3:
        rows.append([-r["nussbaum_n"] * r["psi"]])
        ys.append(r["u_cmd"] + r["nussbaum_n"] * r["kappa_delta"] * r["psi"])
k = lstsq(rows, ys)[0]
res = max(abs(y - k * x[0]) for x, y in zip(rows, ys))
out["k_delta"] = k
print(f"k_delta = {k:.10f}  (max residual of u {res:.2e}: no tail, no feedforward)")

# 7. zeta law (13): zeta_dot = psi v, no leak, frozen when saturated.
worst = 0.0
for r, s in zip(R, sat):
    v = (k + r["kappa_delta"]) * r["psi"]
    worst = max(worst, abs(r["zeta_dot"] - (0.0 if s else r["psi"] * v)))
print(f"direct zeta law: max |zeta_dot - Psi v| = {worst:.2e}; zeta0 = {R[0]['zeta']:.10f}")
out["zeta0"] = R[0]["zeta"]

# 8. alpha, gamma_adapt, sigma_mod with the identified vector NN term (daemon/npid/src/rbf.rs,
#    PhiForm::DeployedVector): x = [e, e_dot, q_ref - e, Psi], centres rotated one node per input.
#    With u = psi_hat / (G alpha): u_k = c u_(k-1) + dt Psi^2 phi_k (unsaturated rows),
#    c = 1 - dt G sigma; kappa_k = (alpha^2 G) u_(k-1).phi_k and psi_hat_norm_k = (alpha G) ||u_k||.
#    For each c the two scales are linear least squares; c by golden section on the total SSE.
#    (The earlier scalar model Phi = kappa / psi_hat_prev held only to ~1e-3 and is superseded.)
NODES, WIDTH, CMIN, CMAX = 11, 1.4631904539, -3.2, 3.2
CEN = [CMIN + (CMAX - CMIN) * j / (NODES - 1) for j in range(NODES)]
PHI = []
for r in R:
    x = [r["e_rad"], r["e_dot_rad_s"], r["q_ref_rad"] - r["e_rad"], r["psi"]]
    PHI.append([math.exp(-sum((x[d] - CEN[(i - d) % NODES]) ** 2 for d in range(4)) / (2 * WIDTH ** 2)) for i in range(NODES)])


def nn_fit(c):
    u, s, nrm = [0.0] * NODES, [], []
    for r, p, sa in zip(R, PHI, sat):
        s.append(sum(a * b for a, b in zip(u, p)))
        if not sa:
            g = DT * r["psi"] ** 2
            u = [c * a + g * b for a, b in zip(u, p)]
        nrm.append(math.sqrt(sum(a * a for a in u)))
    kap, nor = col("kappa_delta"), col("psi_hat_norm")
    A = sum(x * y for x, y in zip(s, kap)) / sum(x * x for x in s)
    B = sum(x * y for x, y in zip(nrm, nor)) / sum(x * x for x in nrm)
    rk = [A * x - y for x, y in zip(s, kap)]
    rn = [B * x - y for x, y in zip(nrm, nor)]
    return sum(v * v for v in rk + rn), A, B, max(map(abs, rk)), max(map(abs, rn))


lo, hi, gr = 0.9, 1.0, (math.sqrt(5) - 1) / 2
for _ in range(60):
    m1, m2 = hi - gr * (hi - lo), lo + gr * (hi - lo)
    if nn_fit(m1)[0] < nn_fit(m2)[0]:
        hi = m2
    else:
        lo = m1
c = (lo + hi) / 2
_, A, B, dk, dn = nn_fit(c)
alpha = A / B
G = B / alpha
out["alpha"], out["gamma_adapt"], out["sigma_mod"] = alpha, G, (1 - c) / (DT * G)
print(f"alpha = {alpha:.10f}, gamma_adapt = {G:.10f}, sigma_mod = {out['sigma_mod']:.10f}"
      f"  (max |kappa dev| {dk:.2e}, max |psi_hat_norm dev| {dn:.2e})")

# 9. Current chain (B.13): current_from_u = T u; goal = clamp(slew(bias + sign T u)).
T = statistics.median(r["current_from_u_raw"] / r["u_cmd"] for r in R if abs(r["u_cmd"]) > 1e-4)
out["torque_to_current"] = T
steps = [abs(R[i]["goal_current_raw"] - R[i - 1]["goal_current_raw"]) for i in range(1, len(R))]
smax = max(steps)
print(f"torque_to_current = {T:.6f}; max |goal step| = {smax:.3f} raw (slew * dt, 3-decimal print)")
gmax = max(abs(x) for x in col("goal_current_raw"))
print(f"max |goal_current_raw| = {gmax:.3f}")
for sign in (-1, 1):
    bias = statistics.median(r["goal_current_raw"] - sign * r["current_from_u_raw"] for i, r in enumerate(R) if i > 0 and steps[i - 1] < smax * 0.5)
    print(f"command_sign {sign:+d}: median bias {bias:.6f}")

# 10. Reference: the log's q_ref against the headline reference form.
A = math.radians(10); w = 2 * math.pi * 0.05; qc = R[0]["q_meas_rad"]
ref = max(abs(r["q_ref_rad"] - (qc + min(1, r["t"] / 6.0) * A * math.sin(w * r["t"]))) for r in R)
print(f"reference 10 deg / 0.05 Hz / soft start 6 s, lock: max |q_ref dev| = {ref:.2e}")
for k_, v in out.items():
    print(f"RESULT {k_} = {v!r}")
