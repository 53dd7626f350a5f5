//! Tests of the joint model and its parameters (`plant::model`, `plant::params`).
//!
//! The cost of `advance(1/24 s)` is printed by `advance_cost_per_control_period`; run it with
//! `cargo test --release -p plant --test model advance_cost -- --nocapture` for real numbers.

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;
use std::time::Instant;

use plant::model::{Joint, RAD_PER_TICK, VELOCITY_LSB_RAD_S};
use plant::params::{JointParams, ParamsError, KEYS};
use proptest::prelude::*;

// ---------------------------------------------------------------- allocation counter

struct Counting;
thread_local! {
    static ALLOCS: Cell<usize> = const { Cell::new(0) };
}
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        let _ = ALLOCS.try_with(|c| c.set(c.get() + 1));
        unsafe { System.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        unsafe { System.dealloc(ptr, layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        let _ = ALLOCS.try_with(|c| c.set(c.get() + 1));
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}
#[global_allocator]
static GLOBAL: Counting = Counting;

fn allocs() -> usize {
    ALLOCS.with(|c| c.get())
}

// ---------------------------------------------------------------- helpers

const MA: f64 = 1e-3;

fn quiet() -> JointParams {
    JointParams { position_noise_ticks: 0.0, velocity_noise_lsb: 0.0, ..JointParams::default() }
}

fn no_backlash() -> JointParams {
    JointParams { backlash_rad: 0.0, ..quiet() }
}

/// Runs `secs` in 1 ms steps, calling `f` after each.
fn run(j: &mut Joint, secs: f64, mut f: impl FnMut(&Joint)) {
    let n = (secs * 1000.0).round() as usize;
    for _ in 0..n {
        j.advance(1e-3);
        f(j);
    }
}

fn config_path() -> std::path::PathBuf {
    std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../config/plant/xm430-w350.toml")
}

fn close(a: f64, b: f64, rel: f64) -> bool {
    (a - b).abs() <= rel * a.abs().max(b.abs()).max(1e-300)
}

// ---------------------------------------------------------------- parameters

#[test]
fn default_params_are_valid_and_physically_sourced() {
    let p = JointParams::default();
    p.validate().unwrap();
    assert!(close(p.torque_constant_n_m_per_a, 4.1 / 2.3, 1e-12));
    assert!(close(p.rail_no_load_speed_rad_s, 46.0 * 2.0 * std::f64::consts::PI / 60.0, 1e-12));
    assert!(close(p.backlash_rad, 0.25f64.to_radians(), 1e-12));
    assert!(p.integration_step_s <= 1e-3);
    assert_eq!(p.gravity_torque_n_m, 0.0);
    assert!(p.static_friction_n_m > p.coulomb_friction_n_m);
}

#[test]
fn config_file_matches_defaults() {
    let file = JointParams::load(config_path()).unwrap();
    let d = JointParams::default();
    let (fr, dr) = (file.ranges(), d.ranges());
    for (a, b) in fr.iter().zip(dr.iter()) {
        assert_eq!(a.0, b.0);
        assert!(close(a.1, b.1, 1e-12) || a.1 == b.1, "{}: file {} default {}", a.0, a.1, b.1);
    }
    // Every key is present in the file (each value commented with its source).
    let text = std::fs::read_to_string(config_path()).unwrap();
    for k in KEYS {
        assert!(
            text.lines().any(|l| l.starts_with(&format!("{k} ="))),
            "{k} missing from the file"
        );
    }
}

#[test]
fn toml_round_trip() {
    let p = JointParams {
        gravity_torque_n_m: 0.37,
        gravity_down_angle_rad: -1.25,
        current_lag_s: 0.0,
        ..JointParams::default()
    };
    let text = p.to_toml_string();
    let back = JointParams::from_toml_str(&text, "round-trip").unwrap();
    assert_eq!(back, p);
    let d = JointParams::default();
    assert_eq!(JointParams::from_toml_str(&d.to_toml_string(), "d").unwrap(), d);
}

#[test]
fn serialised_keys_are_the_key_list() {
    let table: toml::Table = toml::from_str(&JointParams::default().to_toml_string()).unwrap();
    let keys: Vec<&str> = table.keys().map(|k| k.as_str()).collect();
    let mut want: Vec<&str> = KEYS.to_vec();
    want.sort();
    let mut got = keys.clone();
    got.sort();
    assert_eq!(got, want);
    let ranges: Vec<&str> = JointParams::default().ranges().iter().map(|r| r.0).collect();
    assert_eq!(ranges, KEYS.to_vec());
}

#[test]
fn partial_file_takes_defaults_and_integers_are_accepted() {
    let p = JointParams::from_toml_str(
        "gravity_torque_n_m = 1\nviscous_friction_n_m_s_per_rad = 0.02\n",
        "p.toml",
    )
    .unwrap();
    assert_eq!(p.gravity_torque_n_m, 1.0);
    assert_eq!(p.viscous_friction_n_m_s_per_rad, 0.02);
    assert_eq!(p.coulomb_friction_n_m, JointParams::default().coulomb_friction_n_m);
}

#[test]
fn unknown_key_refused_naming_file_and_key() {
    let e = JointParams::from_toml_str(
        "coulomb_friction_n_m = 0.01\nfriction = 0.1\n",
        "plant/bad.toml",
    )
    .unwrap_err();
    assert!(matches!(e, ParamsError::UnknownKey { .. }), "{e:?}");
    assert_eq!(e.key(), Some("friction"));
    let msg = e.to_string();
    assert!(msg.contains("plant/bad.toml") && msg.contains("`friction`"), "{msg}");
    // A section is an unknown key too.
    let e = JointParams::from_toml_str("[joint]\nbacklash_rad = 0.0\n", "s.toml").unwrap_err();
    assert_eq!(e.key(), Some("joint"));
}

#[test]
fn out_of_range_refused_naming_key_and_range() {
    let cases: &[(&str, &str)] = &[
        ("viscous_friction_n_m_s_per_rad = -0.1", "viscous_friction_n_m_s_per_rad"),
        ("integration_step_s = 0.002", "integration_step_s"),
        ("coulomb_friction_n_m = 0.05\nstatic_friction_n_m = 0.04", "static_friction_n_m"),
        ("stribeck_velocity_rad_s = 0.0", "stribeck_velocity_rad_s"),
        ("backlash_rad = nan", "backlash_rad"),
        ("gravity_torque_n_m = inf", "gravity_torque_n_m"),
        ("reflected_inertia_kg_m2 = 0", "reflected_inertia_kg_m2"),
    ];
    for (text, key) in cases {
        let e = JointParams::from_toml_str(text, "range.toml").unwrap_err();
        assert!(matches!(e, ParamsError::OutOfRange { .. }), "{text}: {e:?}");
        assert_eq!(e.key(), Some(*key), "{text}");
        let msg = e.to_string();
        assert!(
            msg.contains("range.toml") && msg.contains(key) && msg.contains("allowed ["),
            "{msg}"
        );
    }
    // The range is printed.
    let e = JointParams::from_toml_str("integration_step_s = 0.002", "r.toml").unwrap_err();
    assert!(e.to_string().contains("[0.00001, 0.001]"), "{e}");
    // validate() itself never clamps.
    let p = JointParams { current_deadband_a: 3.0, ..JointParams::default() };
    let r = p.validate().unwrap_err();
    assert_eq!((r.key, r.value, r.max), ("current_deadband_a", 3.0, 0.5));
    assert!(Joint::try_new(p, 1, 0.0).is_err());
}

#[test]
#[should_panic(expected = "current_lag_s")]
fn new_panics_on_invalid_params() {
    let _ = Joint::new(JointParams { current_lag_s: -1.0, ..JointParams::default() }, 1, 0.0);
}

#[test]
fn non_number_and_bad_syntax_refused() {
    let e = JointParams::from_toml_str("backlash_rad = \"0.25 deg\"", "n.toml").unwrap_err();
    assert!(matches!(e, ParamsError::NotANumber { .. }));
    assert_eq!(e.key(), Some("backlash_rad"));
    assert!(e.to_string().contains("n.toml"));
    let e = JointParams::from_toml_str("backlash_rad = = 1", "syn.toml").unwrap_err();
    assert!(matches!(e, ParamsError::Syntax { .. }));
    assert!(e.to_string().starts_with("syn.toml:"));
}

#[test]
fn load_names_the_missing_file() {
    let e = JointParams::load("/nonexistent/dir/plant.toml").unwrap_err();
    assert!(matches!(e, ParamsError::Io { .. }));
    assert!(e.to_string().contains("/nonexistent/dir/plant.toml"));
}

// ---------------------------------------------------------------- physics

#[test]
fn zero_current_stays_at_rest() {
    let mut j = Joint::new(JointParams::default(), 7, 1.234);
    let mut max_dev: i32 = 0;
    let nominal = (1.234 / RAD_PER_TICK).round() as i32;
    for _ in 0..2000 {
        j.advance(1e-3);
        assert_eq!(j.true_position_rad(), 1.234);
        assert_eq!(j.true_velocity_rad_s(), 0.0);
        assert!(j.is_sticking());
        max_dev = max_dev.max((j.position_ticks() - nominal).abs());
    }
    // 0.2 ticks of noise: reads flicker by at most a tick or two.
    assert!(max_dev <= 2, "{max_dev}");
    assert_eq!(j.present_current_a(), 0.0);
}

#[test]
fn ten_milliamps_held_by_stiction() {
    for sign in [1.0, -1.0] {
        let mut j = Joint::new(quiet(), 1, 0.0);
        j.set_current_command(sign * 10.0 * MA);
        run(&mut j, 2.0, |j| assert!(j.is_sticking()));
        assert_eq!(j.true_position_rad(), 0.0);
        assert_eq!(j.velocity_lsb(), 0);
        assert!(close(j.present_current_a(), sign * (10.0 - 2.69) * MA, 1e-6));
    }
}

#[test]
fn breakaway_just_above_static_friction() {
    let p = no_backlash();
    let i_break = (p.static_friction_n_m / p.torque_constant_n_m_per_a) + p.current_deadband_a;
    let mut j = Joint::new(p.clone(), 1, 0.0);
    j.set_current_command(i_break * 0.99);
    run(&mut j, 1.0, |_| {});
    assert_eq!(j.true_position_rad(), 0.0);
    j.set_current_command(i_break * 1.05);
    run(&mut j, 1.0, |_| {});
    assert!(j.true_position_rad() > 0.0);
}

#[test]
fn hundred_milliamps_accelerate_in_the_positive_direction_bounded_by_no_load_speed() {
    for sign in [1.0, -1.0] {
        let p = quiet();
        let w_nl = p.rail_no_load_speed_rad_s;
        let mut j = Joint::new(p, 3, 0.0);
        j.set_current_command(sign * 100.0 * MA);
        let mut last = 0.0;
        let mut speeds = Vec::new();
        run(&mut j, 3.0, |j| {
            let v = j.true_velocity_rad_s() * sign;
            speeds.push(v);
            assert!(v >= 0.0);
            assert!(v < w_nl, "{v} beyond the no-load speed");
        });
        // Accelerates monotonically (first-order approach), no overshoot beyond 1e-9.
        for v in &speeds {
            assert!(*v >= last - 1e-9);
            last = *v;
        }
        assert!(j.true_position_rad() * sign > 1.0);
        // With these defaults 100 mA would give (k_t*I - tau_c)/b = 9.4 rad/s: the rail bounds it.
        let v = speeds.last().unwrap();
        assert!(*v > 0.9 * w_nl, "steady speed {v}");
        assert!(j.present_current_a().abs() < 100.0 * MA, "current limited by back-EMF");
        assert_eq!(j.velocity_lsb().signum(), sign as i32);
        assert_eq!((j.position_ticks() as f64).signum(), sign);
    }
}

#[test]
fn steady_state_velocity_is_drive_minus_coulomb_over_viscous() {
    for (i_ma, b) in [(30.0, 0.018), (60.0, 0.05), (-45.0, 0.03)] {
        let p = JointParams { viscous_friction_n_m_s_per_rad: b, ..quiet() };
        let mut j = Joint::new(p.clone(), 5, 0.0);
        let i = i_ma * MA;
        j.set_current_command(i);
        run(&mut j, 4.0, |_| {});
        let i_eff = i.signum() * (i.abs() - p.current_deadband_a);
        let want =
            i.signum() * (p.torque_constant_n_m_per_a * i_eff.abs() - p.coulomb_friction_n_m) / b;
        let got = j.true_velocity_rad_s();
        assert!(close(got, want, 0.01), "{i_ma} mA b={b}: got {got} want {want}");
        assert!(close(j.present_current_a(), i_eff, 1e-9));
    }
}

#[test]
fn torque_off_coasts_to_a_stop_monotonically() {
    let mut j = Joint::new(quiet(), 9, 0.0);
    j.set_current_command(50.0 * MA);
    run(&mut j, 1.0, |_| {});
    let v0 = j.true_velocity_rad_s();
    assert!(v0 > 1.0);
    j.set_output_enabled(false);
    assert_eq!(j.present_current_a(), 0.0);
    let inertia = j.params().total_inertia_kg_m2();
    let mut ke = 0.5 * inertia * v0 * v0;
    let mut w = j.motor_side_velocity_rad_s();
    let mut theta = j.motor_side_position_rad();
    let mut stopped_at = None;
    let mut t = 0.0;
    run(&mut j, 2.0, |j| {
        t += 1e-3;
        let wn = j.motor_side_velocity_rad_s();
        let e = 0.5 * inertia * wn * wn;
        assert!(wn >= 0.0 && wn <= w, "speed must fall monotonically");
        assert!(e <= ke);
        assert!(j.motor_side_position_rad() >= theta);
        assert_eq!(j.present_current_a(), 0.0);
        if wn == 0.0 && stopped_at.is_none() {
            stopped_at = Some(t);
        }
        w = wn;
        ke = e;
        theta = j.motor_side_position_rad();
    });
    let t_stop = stopped_at.expect("coasts to a stop");
    // Stopping time below the viscous+Coulomb bound J/b*ln(1 + b*v0/tau_c) (Stribeck only adds).
    let p = j.params();
    let bound = inertia / p.viscous_friction_n_m_s_per_rad
        * (1.0 + p.viscous_friction_n_m_s_per_rad * v0 / p.coulomb_friction_n_m).ln();
    assert!(t_stop <= bound + 2e-3, "{t_stop} vs {bound}");
    assert!(t_stop > 0.5 * bound, "{t_stop} vs {bound}");
    // Even with a command set, no torque while off.
    j.set_current_command(0.5);
    run(&mut j, 0.5, |j| assert!(j.is_sticking()));
    // Torque on again: the current rises through the lag and the joint moves.
    j.set_output_enabled(true);
    j.advance(1e-3);
    let lagged = j.present_current_a();
    assert!(lagged > 0.0 && lagged < 0.5);
}

#[test]
fn current_follows_command_with_first_order_lag() {
    let p = JointParams { current_lag_s: 2e-3, ..no_backlash() };
    let mut j = Joint::new(p.clone(), 1, 0.0);
    j.set_current_command(0.1);
    j.advance(2e-3); // one time constant
    let target = 0.1 - p.current_deadband_a;
    assert!(
        close(j.present_current_a(), target * (1.0 - (-1.0f64).exp()), 1e-9),
        "{}",
        j.present_current_a()
    );
    j.advance(20e-3);
    assert!(close(j.present_current_a(), target, 1e-4));
    // Dead band: a command inside it gives no current.
    j.set_current_command(2.0 * MA);
    j.advance(50e-3);
    assert!(j.present_current_a().abs() < 1e-9);
}

#[test]
fn gravity_pulls_toward_the_configured_down_angle() {
    // (down angle, start) -> expected direction of the first motion
    for (down, start, dir) in
        [(0.0, 0.5, -1.0), (0.0, -0.5, 1.0), (1.0, 0.5, 1.0), (-2.0, 0.0, -1.0), (3.0, 3.5, -1.0)]
    {
        let p = JointParams { gravity_torque_n_m: 0.3, gravity_down_angle_rad: down, ..quiet() };
        let tau_s = p.static_friction_n_m;
        let mut j = Joint::new(p, 2, start);
        j.set_output_enabled(false);
        assert!((j.true_position_rad() - start).abs() < 1e-12);
        j.advance(0.05);
        let moved = j.true_position_rad() - start;
        assert!(moved * dir > 0.0, "down {down} start {start}: moved {moved}");
        // It comes to rest near the bottom, within the band static friction can hold.
        run(&mut j, 20.0, |_| {});
        assert!(j.is_sticking(), "down {down} start {start} did not settle");
        let off = j.true_position_rad() - down;
        assert!((0.3 * off.sin()).abs() <= tau_s + 1e-9, "settled {off} from the bottom");
    }
}

#[test]
fn gravity_energy_never_increases_while_coasting() {
    let p = JointParams { gravity_torque_n_m: 0.3, backlash_rad: 0.0, ..quiet() };
    let (mgl, inertia) = (p.gravity_torque_n_m, p.total_inertia_kg_m2());
    let mut j = Joint::new(p, 2, 1.2);
    j.set_output_enabled(false);
    let energy = |j: &Joint| {
        let w = j.motor_side_velocity_rad_s();
        0.5 * inertia * w * w + mgl * (1.0 - j.true_position_rad().cos())
    };
    let e0 = energy(&j);
    let mut e = e0;
    let mut zero_crossings = 0;
    let mut last_side = 1.0;
    run(&mut j, 10.0, |j| {
        let en = energy(j);
        // Symplectic Euler carries an O(h) energy wobble; friction must dominate it.
        assert!(en <= e + 1e-6 * e0, "energy rose {e} -> {en}");
        e = en.min(e);
        let side = j.true_position_rad().signum();
        if side != last_side && side != 0.0 {
            zero_crossings += 1;
            last_side = side;
        }
    });
    assert!(zero_crossings >= 1, "it swings through the bottom at least once");
    assert!(e < 0.1 * e0);
}

#[test]
fn gravity_below_static_friction_is_held() {
    let p = JointParams { gravity_torque_n_m: 0.03, ..quiet() };
    // 0.03*sin(0.5) = 0.0144 N*m < 0.020 static friction
    let mut j = Joint::new(p, 2, 0.5);
    j.set_output_enabled(false);
    run(&mut j, 2.0, |j| assert!(j.is_sticking()));
    assert_eq!(j.true_position_rad(), 0.5);
}

#[test]
fn backlash_is_a_dead_zone_on_reversal() {
    let p = quiet();
    let b = p.backlash_rad;
    let mut j = Joint::new(p, 4, 0.0);
    j.set_current_command(40.0 * MA);
    run(&mut j, 0.3, |_| {});
    // Moving forward the motor side pushes the output: the output trails by half the gap.
    assert!(close(j.motor_side_position_rad() - j.true_position_rad(), b / 2.0, 1e-9));
    j.set_current_command(-40.0 * MA);
    let mut theta_max = f64::MIN;
    let mut q_max = f64::MIN;
    let mut dead_zone = None;
    run(&mut j, 1.0, |j| {
        let (th, q) = (j.motor_side_position_rad(), j.true_position_rad());
        theta_max = theta_max.max(th);
        q_max = q_max.max(q);
        if dead_zone.is_none() && q < q_max - 1e-12 {
            dead_zone = Some(theta_max - th);
        }
        // While the motor side is inside the gap the output does not move.
        if th < theta_max && theta_max - th < b - 1e-9 {
            assert_eq!(q, q_max);
            assert_eq!(j.true_velocity_rad_s(), 0.0);
        }
    });
    let dz = dead_zone.expect("output reverses eventually");
    // The first output motion comes once the motor side has travelled the whole gap
    // (within one 1 ms sampling step of motor travel).
    assert!(dz >= b && dz < b + 0.01, "dead zone {dz} vs backlash {b}");
    assert!(close(j.true_position_rad() - j.motor_side_position_rad(), b / 2.0, 1e-9));
    // Seen through the encoder: ~2.8 ticks of motor travel with a constant reading.
    assert!(b / RAD_PER_TICK > 2.8);
}

#[test]
fn position_register_quantisation() {
    let mut j = Joint::new(quiet(), 1, 0.0);
    for (rad, ticks) in [
        (0.0, 0),
        (RAD_PER_TICK * 0.49, 0),
        (RAD_PER_TICK * 0.51, 1),
        (-RAD_PER_TICK * 0.51, -1),
        (1.0, 652),
        (std::f64::consts::PI, 2048),
        (10.0 * std::f64::consts::TAU, 40960),
        (-3.0 * std::f64::consts::TAU - 0.2 * RAD_PER_TICK, -12288),
    ] {
        j.set_position(rad);
        assert_eq!(j.position_ticks(), ticks, "{rad} rad");
        assert_eq!(j.true_position_rad(), rad);
    }
    // q = ticks * 2*pi/4096 with no offset
    j.set_position(2.4405634335);
    let t = j.position_ticks();
    assert!((t as f64 * RAD_PER_TICK - 2.4405634335).abs() <= RAD_PER_TICK / 2.0);
}

#[test]
fn velocity_register_quantisation() {
    assert!((VELOCITY_LSB_RAD_S - 0.0239808).abs() < 1e-7);
    let mut j = Joint::new(no_backlash(), 1, 0.0);
    j.set_current_command(20.0 * MA);
    let mut seen = std::collections::BTreeSet::new();
    run(&mut j, 1.5, |j| {
        let mut j = j.clone();
        let v = j.true_velocity_rad_s();
        let lsb = j.velocity_lsb();
        assert_eq!(lsb, (v / VELOCITY_LSB_RAD_S).round() as i32);
        assert!((lsb as f64 * VELOCITY_LSB_RAD_S - v).abs() <= VELOCITY_LSB_RAD_S / 2.0 + 1e-12);
        seen.insert(lsb);
    });
    // It passes through many integer levels on its way up.
    assert!(seen.len() > 20, "{}", seen.len());
}

#[test]
fn measurement_noise_has_the_configured_spread() {
    let p = JointParams {
        position_noise_ticks: 1.0,
        velocity_noise_lsb: 2.0,
        ..JointParams::default()
    };
    let mut j = Joint::new(p, 11, 100.0 * RAD_PER_TICK);
    let n = 20000;
    let (mut sp, mut spp, mut sv, mut svv) = (0.0, 0.0, 0.0, 0.0);
    for _ in 0..n {
        let dp = (j.position_ticks() - 100) as f64;
        let dv = j.velocity_lsb() as f64;
        sp += dp;
        spp += dp * dp;
        sv += dv;
        svv += dv * dv;
    }
    let n = n as f64;
    let (mp, mv) = (sp / n, sv / n);
    let (sdp, sdv) = ((spp / n - mp * mp).sqrt(), (svv / n - mv * mv).sqrt());
    // Rounding adds 1/12 LSB^2 of variance to the Gaussian's.
    assert!(mp.abs() < 0.05 && mv.abs() < 0.1, "means {mp} {mv}");
    assert!(close(sdp, (1.0f64 + 1.0 / 12.0).sqrt(), 0.05), "position std {sdp}");
    assert!(close(sdv, (4.0f64 + 1.0 / 12.0).sqrt(), 0.05), "velocity std {sdv}");
    // The physics is untouched by reading.
    assert_eq!(j.true_position_rad(), 100.0 * RAD_PER_TICK);
}

#[test]
fn deterministic_for_a_seed_and_seeds_differ() {
    let trace = |seed: u64| {
        let mut j = Joint::new(JointParams::default(), seed, 2.44);
        let mut out = Vec::new();
        for k in 0..500 {
            j.set_current_command(if (k / 50) % 2 == 0 { 30.0 * MA } else { -30.0 * MA });
            j.advance(1.0 / 24.0);
            out.push((j.position_ticks(), j.velocity_lsb(), j.true_position_rad().to_bits()));
        }
        out
    };
    let a = trace(42);
    assert_eq!(a, trace(42));
    let b = trace(43);
    assert_ne!(a, b);
    // Only the noise differs, not the physics.
    assert!(a.iter().zip(&b).all(|(x, y)| x.2 == y.2));
    assert!(a.iter().zip(&b).filter(|(x, y)| x.0 != y.0 || x.1 != y.1).count() > 50);
}

#[test]
fn one_long_advance_matches_many_short_ones() {
    let mut a = Joint::new(no_backlash(), 1, 0.0);
    let mut b = a.clone();
    a.set_current_command(50.0 * MA);
    b.set_current_command(50.0 * MA);
    a.advance(0.5);
    for _ in 0..1000 {
        b.advance(0.5e-3);
    }
    assert!((a.true_position_rad() - b.true_position_rad()).abs() < 1e-9);
    assert!((a.elapsed_s() - 0.5).abs() < 1e-12);
    // Ignored inputs.
    a.advance(0.0);
    a.advance(-1.0);
    a.advance(f64::NAN);
    a.set_current_command(f64::NAN);
    assert_eq!(a.current_command_a(), 0.0);
}

#[test]
fn set_position_resets_motion() {
    let mut j = Joint::new(quiet(), 1, 0.0);
    j.set_current_command(80.0 * MA);
    run(&mut j, 0.5, |_| {});
    assert!(j.true_velocity_rad_s() > 0.5);
    j.set_position(-1.0);
    assert_eq!(j.true_position_rad(), -1.0);
    assert_eq!(j.true_velocity_rad_s(), 0.0);
    assert!(j.is_sticking());
}

#[test]
fn advance_does_not_allocate() {
    let mut j =
        Joint::new(JointParams { gravity_torque_n_m: 0.1, ..JointParams::default() }, 1, 0.3);
    j.set_current_command(60.0 * MA);
    j.advance(1e-3);
    let before = allocs();
    for k in 0..200 {
        j.set_current_command(if k % 20 < 10 { 60.0 * MA } else { -60.0 * MA });
        j.advance(1.0 / 24.0);
        let _ = (j.position_ticks(), j.velocity_lsb(), j.present_current_a());
    }
    assert_eq!(allocs() - before, 0);
}

#[test]
fn advance_cost_per_control_period() {
    let mut j =
        Joint::new(JointParams { gravity_torque_n_m: 0.1, ..JointParams::default() }, 1, 0.3);
    let n = 2000;
    let t0 = Instant::now();
    for k in 0..n {
        j.set_current_command(if k % 48 < 24 { 60.0 * MA } else { -60.0 * MA });
        j.advance(1.0 / 24.0);
        std::hint::black_box(j.position_ticks());
    }
    let per = t0.elapsed().as_secs_f64() / n as f64;
    let steps = (1.0 / 24.0 / j.params().integration_step_s).ceil();
    println!(
        "advance(1/24 s): {:.2} us per call ({} sub-steps, {:.1} ns per sub-step; {} build)",
        per * 1e6,
        steps,
        per / steps * 1e9,
        if cfg!(debug_assertions) { "debug" } else { "release" }
    );
    assert!(j.true_position_rad().is_finite());
}

// ---------------------------------------------------------------- property test

/// Valid parameters anywhere in their ranges (biased towards the small end by cubing, with the
/// range ends themselves included).
fn arb_params() -> impl Strategy<Value = JointParams> {
    let frac =
        prop_oneof![1 => Just(0.0), 1 => Just(1.0), 6 => (0.0..1.0f64).prop_map(|x| x * x * x)];
    proptest::collection::vec(frac, KEYS.len()).prop_map(|fr| {
        let mut p = JointParams::default();
        for (i, f) in fr.iter().enumerate() {
            // Ranges are re-read each time: static friction's lower bound is the Coulomb value.
            let (key, _, min, max, _) = p.ranges()[i];
            let v = min + f * (max - min);
            set(&mut p, key, v.clamp(min, max));
        }
        p
    })
}

fn set(p: &mut JointParams, key: &str, v: f64) {
    match key {
        "torque_constant_n_m_per_a" => p.torque_constant_n_m_per_a = v,
        "reflected_inertia_kg_m2" => p.reflected_inertia_kg_m2 = v,
        "link_inertia_kg_m2" => p.link_inertia_kg_m2 = v,
        "coulomb_friction_n_m" => p.coulomb_friction_n_m = v,
        "static_friction_n_m" => p.static_friction_n_m = v,
        "stribeck_velocity_rad_s" => p.stribeck_velocity_rad_s = v,
        "viscous_friction_n_m_s_per_rad" => p.viscous_friction_n_m_s_per_rad = v,
        "current_lag_s" => p.current_lag_s = v,
        "current_deadband_a" => p.current_deadband_a = v,
        "gravity_torque_n_m" => p.gravity_torque_n_m = v,
        "gravity_down_angle_rad" => p.gravity_down_angle_rad = v,
        "backlash_rad" => p.backlash_rad = v,
        "position_noise_ticks" => p.position_noise_ticks = v,
        "velocity_noise_lsb" => p.velocity_noise_lsb = v,
        "integration_step_s" => p.integration_step_s = v,
        "rail_stall_current_a" => p.rail_stall_current_a = v,
        "rail_no_load_speed_rad_s" => p.rail_no_load_speed_rad_s = v,
        "static_friction_rise_s" => p.static_friction_rise_s = v,
        "friction_spread_rel" => p.friction_spread_rel = v,
        "start_spread_deg" => p.start_spread_deg = v,
        _ => unreachable!("{key}"),
    }
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 96, ..ProptestConfig::default() })]

    #[test]
    fn advance_never_produces_nan(
        p in arb_params(),
        seed in any::<u64>(),
        q0 in -100.0..100.0f64,
        cmds in proptest::collection::vec((-10.0..10.0f64, 0.0..0.05f64, proptest::bool::weighted(0.85)), 1..25),
    ) {
        prop_assert!(p.validate().is_ok(), "{:?}", p.validate());
        let mut j = Joint::new(p.clone(), seed, q0);
        for (amps, dt, on) in cmds {
            j.set_current_command(amps);
            j.set_output_enabled(on);
            j.advance(dt);
            let vals = [j.true_position_rad(), j.true_velocity_rad_s(), j.present_current_a(),
                        j.motor_side_position_rad(), j.motor_side_velocity_rad_s()];
            prop_assert!(vals.iter().all(|v| v.is_finite()), "{:?} with {:?}", vals, p);
            // Speed stays physical: far below anything the rail could reach with 10 A of braking.
            prop_assert!(j.motor_side_velocity_rad_s().abs() < 1e4);
            prop_assert!((j.true_position_rad() - j.motor_side_position_rad()).abs() <= p.backlash_rad / 2.0 + 1e-9);
            let _ = (j.position_ticks(), j.velocity_lsb());
        }
    }
}

#[test]
fn frictional_ageing_a_fresh_stop_breaks_away_below_static_friction() {
    // No gravity, no backlash, no dead band: breakaway is at k_t*I = tau_b.
    let base = JointParams { current_deadband_a: 0.0, ..no_backlash() };
    let p = JointParams { static_friction_rise_s: 0.5, ..base.clone() };
    let kt = p.torque_constant_n_m_per_a;
    let (tc, ts) = (p.coulomb_friction_n_m, p.static_friction_n_m);
    // Placed at rest = fully aged: a torque between Coulomb and static is held.
    let mid = 0.5 * (tc + ts) / kt;
    let mut j = Joint::new(p.clone(), 1, 0.0);
    j.set_current_command(mid);
    run(&mut j, 0.5, |j| assert!(j.is_sticking()));
    // Move it, then stop it with zero current: right after the stop the same torque breaks it
    // free again (tau_b has not risen yet), ...
    j.set_current_command(0.2);
    run(&mut j, 0.2, |_| {});
    j.set_current_command(0.0);
    let mut stopped = false;
    for _ in 0..2000 {
        j.advance(1e-3);
        if j.is_sticking() {
            stopped = true;
            break;
        }
    }
    assert!(stopped);
    j.set_current_command(mid);
    j.advance(0.02);
    assert!(!j.is_sticking(), "a fresh stop holds only about Coulomb friction");
    // ... while a joint left at rest for 5 T holds it, and plain stiction (T = 0) always does.
    let mut k = Joint::new(p, 1, 0.0);
    k.set_current_command(0.2);
    run(&mut k, 0.2, |_| {});
    k.set_current_command(0.0);
    run(&mut k, 2.5, |_| {});
    assert!(k.is_sticking());
    k.set_current_command(mid);
    run(&mut k, 0.5, |j| assert!(j.is_sticking()));
    let mut plain = Joint::new(base, 1, 0.0);
    plain.set_current_command(0.2);
    run(&mut plain, 0.2, |_| {});
    plain.set_current_command(0.0);
    run(&mut plain, 0.5, |_| {});
    assert!(plain.is_sticking());
    plain.set_current_command(mid);
    run(&mut plain, 0.5, |j| assert!(j.is_sticking()));
}

#[test]
fn seed_draws_the_run_s_friction_when_a_spread_is_set() {
    let d = JointParams::default();
    // No spread: every seed has the file's friction (and the old noise stream).
    for seed in [1, 2, 3] {
        let j = Joint::new(d.clone(), seed, 0.0);
        assert_eq!(j.params(), &d);
    }
    let p = JointParams { friction_spread_rel: 0.2, ..JointParams::default() };
    let f: Vec<(f64, f64)> = (1..=40)
        .map(|seed| {
            let j = Joint::new(p.clone(), seed, 0.0);
            (j.params().static_friction_n_m, j.params().coulomb_friction_n_m)
        })
        .collect();
    // One factor per run on both: the static/Coulomb ratio is the file's.
    for (s, c) in &f {
        assert!(close(s / c, d.static_friction_n_m / d.coulomb_friction_n_m, 1e-12));
    }
    // Log-normal with sd 0.2: the sample sd of ln(factor) over 40 runs is near it.
    let ln: Vec<f64> = f.iter().map(|(s, _)| (s / d.static_friction_n_m).ln()).collect();
    let m = ln.iter().sum::<f64>() / ln.len() as f64;
    let sd = (ln.iter().map(|x| (x - m).powi(2)).sum::<f64>() / (ln.len() - 1) as f64).sqrt();
    assert!(sd > 0.12 && sd < 0.3 && m.abs() < 0.12, "sd {sd} mean {m}");
    // Deterministic per seed.
    assert_eq!(Joint::new(p.clone(), 5, 0.0).params(), Joint::new(p.clone(), 5, 0.0).params());
}

#[test]
fn seed_draws_the_start_offset_within_the_spread() {
    assert_eq!(JointParams::default().drawn_start_offset_deg(9), 0.0);
    let p = JointParams { start_spread_deg: 3.0, ..JointParams::default() };
    let o: Vec<f64> = (0..200).map(|s| p.drawn_start_offset_deg(s)).collect();
    assert!(o.iter().all(|x| x.abs() <= 3.0));
    assert!(o.iter().any(|x| *x > 2.0) && o.iter().any(|x| *x < -2.0), "uniform over the range");
    assert_eq!(p.drawn_start_offset_deg(7), p.drawn_start_offset_deg(7));
    assert_ne!(p.drawn_start_offset_deg(7), p.drawn_start_offset_deg(8));
}

#[test]
fn spread_keys_are_range_checked_by_name() {
    for (text, key) in [
        ("friction_spread_rel = 1.5\n", "friction_spread_rel"),
        ("start_spread_deg = -1\n", "start_spread_deg"),
    ] {
        let e = JointParams::from_toml_str(text, "w.toml").unwrap_err();
        assert_eq!(e.key(), Some(key), "{e}");
        assert!(e.to_string().contains(key));
    }
    let e = JointParams::from_toml_str("friction_spread = 0.1\n", "w.toml").unwrap_err();
    assert_eq!(e.key(), Some("friction_spread"));
}

/// Prints the model's headline behaviour with the default parameters (no assertions beyond
/// sanity); `cargo test -p plant --test model reference_numbers -- --nocapture`.
#[test]
fn reference_numbers_printed() {
    let p = quiet();
    let kt = p.torque_constant_n_m_per_a;
    let i_break = p.static_friction_n_m / kt + p.current_deadband_a;
    println!("breakaway current {:.2} mA", i_break * 1e3);
    for ma in [10.0, 20.0, 39.0 * 2.69, 100.0, 300.0, 2300.0] {
        let mut j = Joint::new(p.clone(), 1, 0.0);
        j.set_current_command(ma * MA);
        let mut t63 = None;
        let mut t = 0.0;
        run(&mut j, 5.0, |_| {});
        let v_end = j.true_velocity_rad_s();
        let mut j2 = Joint::new(p.clone(), 1, 0.0);
        j2.set_current_command(ma * MA);
        run(&mut j2, 5.0, |j| {
            t += 1e-3;
            if t63.is_none() && j.true_velocity_rad_s() >= 0.632 * v_end && v_end > 0.0 {
                t63 = Some(t);
            }
        });
        println!(
            "{ma:7.1} mA: steady {:.3} rad/s ({:.1} rpm, {} LSB), present current {:.1} mA, 63% rise {:?} s",
            v_end,
            v_end * 60.0 / std::f64::consts::TAU,
            j.velocity_lsb(),
            j.present_current_a() * 1e3,
            t63
        );
        assert!(v_end.is_finite());
    }
    let mut j = Joint::new(p.clone(), 1, 0.0);
    j.set_current_command(50.0 * MA);
    run(&mut j, 1.0, |_| {});
    let v0 = j.true_velocity_rad_s();
    j.set_output_enabled(false);
    let x0 = j.true_position_rad();
    let mut t = 0.0;
    let mut t_stop = f64::NAN;
    run(&mut j, 2.0, |j| {
        t += 1e-3;
        if t_stop.is_nan() && j.is_sticking() {
            t_stop = t;
        }
    });
    println!(
        "torque off at {v0:.3} rad/s: stops after {t_stop:.3} s, coasting {:.4} rad",
        j.true_position_rad() - x0
    );
}
