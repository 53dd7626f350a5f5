//! Property tests of the deployment layer, the front end and input validation.

mod common;
use npid::deploy::{DeployParams, DeployState};
use npid::tracking::{TrackingParams, TrackingState};
use npid::{Joint, Measurement, StepError};
use proptest::prelude::*;

fn deploy(slew: f64, max: f64, sign: f64, bias: f64) -> DeployParams {
    DeployParams {
        torque_to_current: 210.0,
        control_output_scale: 1.0,
        current_bias_raw: bias,
        command_sign: sign,
        max_current_raw: max,
        max_current_slew: slew,
    }
}

proptest! {
    #[test]
    fn slew_never_exceeds_limit_and_clamp_holds(
        slew in 0.1f64..1000.0, max in 1.0f64..2047.0, sign in prop::sample::select(vec![-1.0, 1.0]),
        bias in -5.0f64..5.0, rate in 1.0f64..1000.0,
        us in prop::collection::vec(-10.0f64..10.0, 1..200),
    ) {
        let d = deploy(slew, max, sign, bias);
        let dt = 1.0 / rate;
        let mut st = DeployState::default();
        let mut prev = 0.0;
        for u in us {
            let c = d.step(&mut st, u, dt);
            // The clamp can only pull the goal back toward zero, so the move is still bounded.
            prop_assert!((c.goal_current_raw - prev).abs() <= slew * dt * (1.0 + 1e-12) + 1e-12);
            prop_assert!(c.goal_current_raw.abs() <= max);
            prop_assert!(c.register().abs() as f64 <= max.ceil());
            prev = c.goal_current_raw;
        }
    }

    #[test]
    fn integral_clamp_and_e_dot_clamp_hold(
        lim in 0.01f64..10.0, edmax in 0.01f64..10.0,
        xs in prop::collection::vec((-5.0f64..5.0, -50.0f64..50.0, -5.0f64..5.0, -50.0f64..50.0), 1..200),
    ) {
        let p = TrackingParams { qd_lpf_alpha: 0.3, predict_horizon_sec: 0.01, max_abs_e_dot: edmax, integral_limit: lim, disable_anti_windup: false, freeze_integral_on_saturation: false, gamma_link: 1.2 };
        let mut st = TrackingState::default();
        for (q, qd, qr, qdr) in xs {
            let e = p.step(&mut st, q, qd, qr, qdr, 1.0 / 24.0);
            prop_assert!(e.e_int.abs() <= lim);
            prop_assert!(e.e_dot.abs() <= edmax);
        }
    }

    #[test]
    fn u_cmd_never_exceeds_max_control(q in 1.5f64..3.5, qd in -10.0f64..10.0, steps in 1usize..50) {
        let cfg = common::config("headline.toml");
        let max_control = cfg.npid.max_control;
        let mut joint = Joint::new(cfg.to_params());
        for k in 0..steps {
            let m = Measurement { t: k as f64 / 24.0, q: q + 0.01 * k as f64, qd_raw: qd, present_current_raw: None };
            if let Ok(s) = joint.step(&m) {
                prop_assert!(s.law.u_cmd.abs() <= max_control);
                prop_assert!(s.current.goal_current_raw.abs() <= 39.0);
            } else {
                joint.clear_trip();
            }
        }
    }

    #[test]
    fn non_finite_input_is_a_typed_error(which in 0usize..4, bad in prop::sample::select(vec![f64::NAN, f64::INFINITY, f64::NEG_INFINITY])) {
        let cfg = common::config("headline.toml");
        let mut joint = Joint::new(cfg.to_params());
        let ok = Measurement { t: 0.0, q: 2.44, qd_raw: 0.0, present_current_raw: Some(0.0) };
        joint.step(&ok).unwrap();
        let mut m = Measurement { t: 1.0 / 24.0, ..ok };
        match which {
            0 => m.t = bad,
            1 => m.q = bad,
            2 => m.qd_raw = bad,
            _ => m.present_current_raw = Some(bad),
        }
        let before = joint.clone();
        let r = joint.step(&m);
        prop_assert!(matches!(r, Err(StepError::NonFinite { .. })), "{:?}", r);
        // A refused input leaves the state untouched.
        prop_assert_eq!(joint, before);
    }
}

#[test]
fn guards_trip_with_typed_reasons_and_latch() {
    use npid::guard::TripReason;
    let mut cfg = common::config("headline.toml");
    cfg.guard.zeta_abs_max = Some(20.0);
    let mut joint = Joint::new(cfg.to_params());
    joint.step(&Measurement { t: 0.0, q: 2.44, qd_raw: 0.0, present_current_raw: None }).unwrap();
    // 36 deg away from the locked centre: the 35 deg q guard trips.
    let s = joint
        .step(&Measurement {
            t: 1.0 / 24.0,
            q: 2.44 + 36f64.to_radians(),
            qd_raw: 0.0,
            present_current_raw: None,
        })
        .unwrap();
    let trip = s.trip.expect("q guard");
    assert_eq!(trip.reason, TripReason::Position);
    assert!((trip.value - 36.0).abs() < 1e-9 && trip.limit == 35.0);
    assert_eq!(s.goal_register(), None, "safe state: no goal current is written");
    assert!(matches!(
        joint.step(&Measurement { t: 0.1, q: 2.44, qd_raw: 0.0, present_current_raw: None }),
        Err(StepError::Tripped(_))
    ));
    joint.clear_trip();
    assert!(joint
        .step(&Measurement { t: 0.2, q: 2.44, qd_raw: 0.0, present_current_raw: None })
        .is_ok());
    // Time running backwards is refused.
    assert!(matches!(
        joint.step(&Measurement { t: 0.1, q: 2.44, qd_raw: 0.0, present_current_raw: None }),
        Err(StepError::TimeBackwards { .. })
    ));
}
