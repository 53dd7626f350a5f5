//! Equations against hand-computed values.

mod common;
use npid::deploy::{DeployParams, DeployState};
use npid::law::{Feedforward, Forcing, NpidParams, NpidState};
use npid::pid::PidParams;
use npid::rbf::{phi_rotated, PhiForm, RbfParams, RegressorInput, MAX_RBF_NODES};
use npid::reference::{Reference, StepSequence, StepShape};
use npid::tracking::{TrackingParams, TrackingState};
use npid::units::smoothstep;
use std::f64::consts::PI;

fn close(a: f64, b: f64, tol: f64) {
    assert!((a - b).abs() <= tol, "{a} vs {b} (tol {tol})");
}

fn tracking() -> TrackingParams {
    TrackingParams {
        qd_lpf_alpha: 0.5,
        predict_horizon_sec: 0.1,
        max_abs_e_dot: 1.0,
        integral_limit: 0.2,
        disable_anti_windup: false,
        freeze_integral_on_saturation: false,
        gamma_link: 2.0,
    }
}

#[test]
fn tracking_front_end() {
    let p = tracking();
    let mut st = TrackingState::default();
    // qd_f = 0.5*0 + 0.5*2 = 1; e = 1.0 - (0.5 + 0.1*1) = 0.4; e_dot = clamp(3 - 1) = 1;
    // e_int = 0.4*0.25 = 0.1; Psi = 1 + 2*2*0.4 + 4*0.1 = 3.0; psi_dot = 3/0.25 = 12.
    let e = p.step(&mut st, 0.5, 2.0, 1.0, 3.0, 0.25);
    close(e.qd_f, 1.0, 1e-15);
    close(e.e, 0.4, 1e-15);
    close(e.e_dot, 1.0, 1e-15);
    close(e.e_int, 0.1, 1e-15);
    close(e.psi, 3.0, 1e-14);
    close(e.psi_dot, 12.0, 1e-13);
    // Second step: e_int would be 0.2 + ... > 0.2, clamped; without anti-windup it is not.
    let e2 = p.step(&mut st, 0.5, 2.0, 1.5, 0.0, 0.25);
    close(e2.qd_f, 1.5, 1e-15);
    close(e2.e, 1.5 - 0.65, 1e-15);
    close(e2.e_dot, -1.0, 1e-15);
    close(e2.e_int, 0.2, 1e-15);
    let mut st2 = TrackingState::default();
    let free = TrackingParams { disable_anti_windup: true, ..p };
    free.step(&mut st2, 0.5, 2.0, 1.0, 3.0, 0.25);
    close(free.step(&mut st2, 0.5, 2.0, 1.5, 0.0, 0.25).e_int, 0.1 + 0.85 * 0.25, 1e-15);
}

fn npid() -> NpidParams {
    let c = common::config("headline.toml");
    match c.to_params().law {
        npid::Law::Npid(p) => p,
        _ => unreachable!(),
    }
}

#[test]
fn nussbaum_and_tail() {
    // N(zeta0) as logged on the first row of the headline log.
    close(NpidParams::nussbaum(0.8856929670), 0.4963644172, 1e-10);
    close(NpidParams::nussbaum(PI / 2.0), 0.0, 1e-15);
    let p = npid();
    // Thresholds 1.5 and 4.0 deg: midpoint 2.75 deg -> 0.5; below -> 0; above -> 1.
    close(p.tail_activation((2.75f64).to_radians()), 0.5, 1e-12);
    close(p.tail_activation(-(2.75f64).to_radians()), 0.5, 1e-12);
    close(p.tail_activation((1.0f64).to_radians()), 0.0, 0.0);
    close(p.tail_activation((5.0f64).to_radians()), 1.0, 0.0);
    // x = 0.25: 3/16 - 2/64 = 0.15625
    close(smoothstep(0.25), 0.15625, 1e-15);
}

#[test]
fn law_step_by_hand() {
    // Headline parameters, psi_hat = 0 so kappa = 0; Psi = 0.01, e = e_dot = 0, qd_ref = 0.1.
    let p = npid();
    let mut st = NpidState::new(&p);
    let err = npid::tracking::Errors { psi: 0.01, ..Default::default() };
    let x = RegressorInput { psi: 0.01, q: 2.44, ..Default::default() };
    let out = p.step(&mut st, &err, &x, 0.1, 1.0 / 24.0, &Forcing::NONE);
    let n = 0.4963644172;
    let v = 0.1336345470 * 0.01;
    let u_fric = 0.0089323247 * (0.1f64 / 1.2725305725).tanh();
    close(out.kappa_delta, 0.0, 0.0);
    close(out.nussbaum_n, n, 1e-10);
    close(out.u_fric, u_fric, 1e-15);
    close(out.u_cmd, -n * v + u_fric, 1e-12);
    assert!(!out.saturated);
    // zeta0 < zeta_soft: no leak; zeta += dt Psi v.
    close(out.zeta_dot, 0.01 * v, 1e-15);
    close(out.zeta, 0.8856929670 + 0.01 * v / 24.0, 1e-15);
    // psi_hat = dt gamma_adapt alpha Psi^2 phi (from 0), phi the deployed regressor.
    let mut buf = [0.0; MAX_RBF_NODES];
    let phi = PhiForm::DeployedVector.phi(&p.rbf, &x, &mut buf);
    let g = 8.7187500403 / 24.0 * 7.1072835468 * 1e-4;
    assert_eq!(out.rbf_nodes, 11);
    for (w, ph) in out.psi_hat().iter().zip(phi) {
        close(*w, g * ph, 1e-18);
    }
    let n2: f64 = phi.iter().map(|v| v * v).sum();
    close(out.psi_hat_norm, g * n2.sqrt(), 1e-16);
    // Next step: kappa = alpha psi_hat . phi = alpha g ||phi||^2 (same input).
    let out2 = p.step(&mut st, &err, &x, 0.1, 1.0 / 24.0, &Forcing::NONE);
    close(out2.kappa_delta, 7.1072835468 * g * n2, 1e-16);

    // Saturated: both adaptations frozen, u clamped to max_control.
    let mut st = NpidState::new(&p);
    let err = npid::tracking::Errors { psi: 5.0, ..Default::default() };
    let out = p.step(&mut st, &err, &x, 0.0, 1.0 / 24.0, &Forcing::NONE);
    assert!(out.saturated);
    close(out.u_cmd, -0.0632, 0.0);
    close(out.zeta, p.zeta0, 0.0);
    close(out.psi_hat_norm, 0.0, 0.0);
    // ... unless the companion switches say otherwise.
    let q = NpidParams {
        disable_freeze_zeta_on_saturation: true,
        disable_freeze_nn_on_saturation: true,
        ..p
    };
    let mut st = NpidState::new(&q);
    let out = q.step(&mut st, &err, &x, 0.0, 1.0 / 24.0, &Forcing::NONE);
    assert!(out.zeta > q.zeta0 && out.psi_hat_norm > 0.0);

    // One-sided leak above zeta_soft with Psi = 0: zeta_dot = -zeta_leak (zeta - zeta_soft).
    let mut st = NpidState { zeta: 1.5, ..NpidState::new(&p) };
    let out =
        p.step(&mut st, &npid::tracking::Errors::default(), &x, 0.0, 1.0 / 24.0, &Forcing::NONE);
    close(out.zeta_dot, -0.0237735451 * (1.5 - 0.9891853160), 1e-15);
}

#[test]
fn direct_baseline_is_a_configuration() {
    let p = NpidParams {
        zeta_leak: 0.0,
        tail_kd: 0.0,
        feedforward: Feedforward { fric_coulomb: 0.0, fric_vel_scale: 1.0 },
        ..npid()
    };
    assert!(p.is_direct_baseline() && !npid().is_direct_baseline());
    // eq. (13): zeta_dot = (k + kappa) Psi^2 even far above zeta_soft.
    let mut st = NpidState { zeta: 1.5, ..NpidState::new(&p) };
    let err = npid::tracking::Errors { psi: 0.02, e_dot: 0.3, e: 0.1, ..Default::default() };
    let out = p.step(&mut st, &err, &RegressorInput::default(), 0.5, 1.0 / 24.0, &Forcing::NONE);
    close(out.zeta_dot, p.k_delta * 0.02 * 0.02, 1e-15);
    close(out.u_cmd, -NpidParams::nussbaum(1.5) * p.k_delta * 0.02, 1e-15);
}

#[test]
fn part_a_vector_form() {
    let p = NpidParams { phi_form: PhiForm::PaperA, ..npid() };
    let rbf = p.rbf;
    let mut st = NpidState::new(&p);
    let err = npid::tracking::Errors { psi: 0.3, ..Default::default() };
    let x = RegressorInput { psi: 0.3, q: 0.2, qd: -0.1, ..Default::default() };
    let dt = 0.01;
    let o1 = p.step(&mut st, &err, &x, 0.0, dt, &Forcing::NONE);
    close(o1.kappa_delta, 0.0, 0.0);
    // psi_hat_1 = -dt Gamma alpha Psi^2 phi; kappa_2 = -alpha psi_hat_1 . phi = dt Gamma alpha^2 Psi^2 |phi|^2
    // (stored with the opposite sign, which changes neither kappa nor the norm).
    let mut buf = [0.0; MAX_RBF_NODES];
    let phi = PhiForm::PaperA.phi(&rbf, &x, &mut buf);
    let phi2: f64 = phi.iter().map(|v| v * v).sum();
    // node 5 is centred at 0: exp(-(0.09 + 0.04 + 0.01) / (2 w^2))
    close(phi[5], (-0.14 / (2.0 * 1.4631904539f64.powi(2))).exp(), 1e-15);
    let o2 = p.step(&mut st, &err, &x, 0.0, dt, &Forcing::NONE);
    let expect = dt * p.gamma_adapt * p.alpha * p.alpha * 0.09 * phi2;
    close(o2.kappa_delta, expect, 1e-12 * expect.abs());
    close(o1.psi_hat_norm, dt * p.gamma_adapt * p.alpha * 0.09 * phi2.sqrt(), 1e-15);
}

#[test]
fn deployed_regressor_by_hand() {
    let rbf = RbfParams {
        rbf_nodes: 11,
        rbf_width: 1.4631904539,
        rbf_center_min: -3.2,
        rbf_center_max: 3.2,
    };
    close(rbf.centre(0), -3.2, 1e-15);
    close(rbf.centre(5), 0.0, 1e-15);
    close(rbf.centre(10), 3.2, 1e-15);
    let x = RegressorInput { e: 0.1, e_dot: -0.2, q_pred: 2.44, psi: 0.05, q: 9.0, qd: 9.0 };
    let mut buf = [0.0; MAX_RBF_NODES];
    let phi = PhiForm::DeployedVector.phi(&rbf, &x, &mut buf).to_vec();
    assert_eq!(phi.len(), 11);
    let w2 = 1.4631904539f64.powi(2);
    let c = |j: usize| -3.2 + 0.64 * j as f64;
    // Node i uses centres c[i], c[i-1], c[i-2], c[i-3] (mod 11) for e, e_dot, q_pred, Psi.
    for i in [0usize, 1, 5, 10] {
        let cs = [c(i), c((i + 10) % 11), c((i + 9) % 11), c((i + 8) % 11)];
        let d2: f64 = [0.1, -0.2, 2.44, 0.05].iter().zip(cs).map(|(a, b)| (a - b) * (a - b)).sum();
        close(phi[i], (-d2 / (2.0 * w2)).exp(), 1e-14);
    }
    // q and qd do not enter; part A's form uses them and differs.
    let y = RegressorInput { q: -1.0, qd: 0.5, ..x };
    assert_eq!(PhiForm::DeployedVector.phi(&rbf, &y, &mut buf), &phi[..]);
    let a = PhiForm::PaperA.phi(&rbf, &x, &mut buf).to_vec();
    assert!(a.iter().zip(&phi).any(|(u, v)| (u - v).abs() > 1e-3));
    // Rotation 0 is the diagonal layout; the deployed one is rotation 1.
    let mut b2 = [0.0; MAX_RBF_NODES];
    assert_eq!(phi_rotated(&rbf, &[0.1, -0.2, 2.44, 0.05], 1, &mut b2), &phi[..]);
    let d = phi_rotated(&rbf, &[0.1, -0.2, 2.44, 0.05], 0, &mut b2);
    close(d[5], (-(0.01 + 0.04 + 2.44f64.powi(2) + 0.0025) / (2.0 * w2)).exp(), 1e-15);
    // A one-node RBF sits at the midpoint.
    let one = RbfParams { rbf_nodes: 1, ..rbf };
    close(
        PhiForm::DeployedVector.phi(&one, &x, &mut buf)[0],
        (-(0.01 + 0.04 + 2.44f64.powi(2) + 0.0025) / (2.0 * w2)).exp(),
        1e-15,
    );
    // Up to MAX_RBF_NODES nodes, each in (0, 1].
    let big = RbfParams { rbf_nodes: MAX_RBF_NODES, ..rbf };
    let v = PhiForm::DeployedVector.phi(&big, &x, &mut buf);
    assert!(v.len() == MAX_RBF_NODES && v.iter().all(|p| *p > 0.0 && *p <= 1.0));
}

#[test]
fn deployment_chain() {
    let d = DeployParams {
        torque_to_current: 210.0,
        control_output_scale: 1.0,
        current_bias_raw: -0.5,
        command_sign: -1.0,
        max_current_raw: 39.0,
        max_current_slew: 24.0,
    };
    let mut st = DeployState::default();
    // u = 0.01: current_from_u = 2.1, target = -0.5 - 2.1 = -2.6; slew 24/24 = 1 per step.
    let c = d.step(&mut st, 0.01, 1.0 / 24.0);
    close(c.current_from_u_raw, 2.1, 1e-12);
    close(c.target_raw, -2.6, 1e-12);
    close(c.goal_current_raw, -1.0, 1e-12);
    close(d.step(&mut st, 0.01, 1.0 / 24.0).goal_current_raw, -2.0, 1e-12);
    // The state is the unrounded goal: -2.6 is reached, and the register rounds to -3.
    let c = d.step(&mut st, 0.01, 1.0 / 24.0);
    close(c.goal_current_raw, -2.6, 1e-12);
    assert_eq!(c.register(), -3);
    // Clamp at max_current_raw however long the slew runs.
    for _ in 0..100 {
        d.step(&mut st, -1.0, 1.0 / 24.0);
    }
    close(st.goal, 39.0, 0.0);
}

#[test]
fn reference_generators() {
    let a = 10f64.to_radians();
    let r = Reference::Sine { amplitude_rad: a, frequency_hz: 0.05, soft_start_sec: 6.0 };
    let w = 2.0 * PI * 0.05;
    let s = r.sample(3.0);
    close(s.q_ref, 0.5 * a * (w * 3.0).sin(), 1e-15);
    close(s.qd_ref, 0.5 * a * w * (w * 3.0).cos(), 1e-15);
    close(r.sample(10.0).q_ref, a * (w * 10.0).sin(), 1e-15);
    // Smoothstep step sequence: +40 deg from 1 s over 2 s, then 0 at 5 s.
    let seq = Reference::Steps(StepSequence {
        start_sec: 1.0,
        segment_sec: 4.0,
        ramp_sec: 2.0,
        shape: StepShape::Smoothstep,
        targets_rad: vec![40f64.to_radians(), 0.0],
    });
    close(seq.sample(0.5).q_ref, 0.0, 0.0);
    close(seq.sample(2.0).q_ref, 20f64.to_radians(), 1e-15);
    close(seq.sample(2.0).qd_ref, 40f64.to_radians() * 1.5 / 2.0, 1e-15);
    close(seq.sample(4.0).q_ref, 40f64.to_radians(), 1e-15);
    close(seq.sample(6.0).q_ref, 20f64.to_radians(), 1e-15);
    close(seq.sample(100.0).q_ref, 0.0, 1e-15);
    let hard = Reference::Steps(StepSequence {
        start_sec: 1.0,
        segment_sec: 0.0,
        ramp_sec: 0.0,
        shape: StepShape::Hard,
        targets_rad: vec![0.3],
    });
    close(hard.sample(0.99).q_ref, 0.0, 0.0);
    close(hard.sample(1.0).q_ref, 0.3, 0.0);
    let mut ext = npid::reference::ExternalSetpoint::default();
    ext.set(0.1, 0.2).unwrap();
    assert!(ext.set(f64::NAN, 0.0).is_err() && ext.set(0.0, f64::INFINITY).is_err());
    close(Reference::External(ext).sample(5.0).q_ref, 0.1, 0.0);
}

#[test]
fn matched_pid_equals_frozen_npid() {
    // With psi_hat = 0, zeta held at zeta0 and no tail/feedforward, the NPID's u equals the
    // matched PID's on the same errors.
    let n = NpidParams {
        tail_kd: 0.0,
        feedforward: Feedforward { fric_coulomb: 0.0, fric_vel_scale: 1.0 },
        ..npid()
    };
    let t = TrackingParams { gamma_link: 1.1824623105, ..tracking() };
    let pid = PidParams::matched(&n, &t, None);
    let mut ts = TrackingState::default();
    let err = t.step(&mut ts, 0.1, 0.0, 0.11, 0.01, 1.0 / 24.0);
    let mut st = NpidState::new(&n);
    let a = n.step(&mut st, &err, &RegressorInput::default(), 0.01, 1.0 / 24.0, &Forcing::NONE);
    let b = pid.step(&err, 0.01);
    close(a.u_cmd, b.u_cmd, 1e-15);
    assert!(a.u_cmd != 0.0);
}

/// B.5: the direct baseline's conditional integration. On a saturated step e_int keeps the
/// previous step's value (also on the first saturated step after unsaturated ones) and Psi is
/// formed from the held value; unsaturated steps integrate e dt. With the switch off (the
/// headline's behaviour) e_int integrates through saturation. The published window never
/// saturates, so this is the only check of the rule.
#[test]
fn conditional_integration_holds_e_int_on_saturated_steps() {
    let cfg = common::config("paper-pure.toml");
    assert!(cfg.tracking.freeze_integral_on_saturation);
    assert_eq!(cfg.npid.max_control, 0.0516605063);
    let run = |freeze: bool| {
        let mut params = cfg.to_params();
        params.tracking.freeze_integral_on_saturation = freeze;
        let mut j = npid::Joint::new(params);
        let dt = 1.0 / 24.0;
        let q_c = 140f64.to_radians();
        // At the centre for 2 s (small errors), then held 12 deg off (saturates), then back.
        (0..120)
            .map(|k| {
                let off = if (48..84).contains(&k) { -12f64.to_radians() } else { 0.0 };
                let m = npid::Measurement {
                    t: k as f64 * dt,
                    q: q_c + off,
                    qd_raw: 0.0,
                    present_current_raw: None,
                };
                j.step(&m).unwrap()
            })
            .collect::<Vec<_>>()
    };
    let frozen = run(true);
    let g = cfg.npid.gamma_link;
    let dt = 1.0 / 24.0;
    let (mut held, mut integrated) = (0, 0);
    for w in frozen.windows(2) {
        let (a, b) = (&w[0], &w[1]);
        let e = &b.errors;
        if b.law.saturated {
            assert_eq!(e.e_int, a.errors.e_int, "t = {}: held", b.t);
            held += 1;
        } else {
            close(e.e_int, (a.errors.e_int + e.e * dt).clamp(-1.6504936083, 1.6504936083), 1e-15);
            integrated += 1;
        }
        close(e.psi, e.e_dot + 2.0 * g * e.e + g * g * e.e_int, 1e-14);
        close(e.psi_dot, (e.psi - a.errors.psi) / dt, 1e-9);
        assert!(b.law.u_cmd.abs() <= 0.0516605063);
    }
    assert!(held >= 10 && integrated >= 10, "held {held}, integrated {integrated}");
    let first_sat = frozen.iter().position(|s| s.law.saturated).unwrap();
    assert!(!frozen[first_sat - 1].law.saturated);
    assert_eq!(frozen[first_sat].errors.e_int, frozen[first_sat - 1].errors.e_int);
    // Switch off: the same saturated steps integrate.
    let free = run(false);
    let k = free.iter().position(|s| s.law.saturated).unwrap();
    assert_eq!(k, first_sat, "identical up to the first saturation");
    let e = &free[k].errors;
    close(e.e_int, free[k - 1].errors.e_int + e.e * dt, 1e-15);
    assert!(e.e_int != free[k - 1].errors.e_int);
}
