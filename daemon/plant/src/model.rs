//! The output joint driven by motor current in current-control mode ([`Joint`]).
//!
//! State: motor-side angle `theta` and speed `omega` (both at output scale, i.e. already divided
//! by the gear ratio), the output angle `q` (separated from `theta` by the backlash), and the
//! current-loop state.
//!
//! Per internal step `h` (at most `integration_step_s`; `advance(dt)` uses equal sub-steps):
//!
//! 1. Current: the commanded current passes a dead band (`sign(I)*max(|I| - db, 0)`) and an exact
//!    first-order lag (`current_lag_s`). The supply rail bounds what the loop can deliver at speed
//!    `w` to `I_stall*(1 - w/w_nl)` upwards and `-I_stall*(1 + w/w_nl)` downwards (back-EMF
//!    reaching the rail; `rail_*` params). When that bound is active it is treated implicitly
//!    (it acts as a damping `k_t*I_stall/w_nl`), so it is stable for any inertia. With torque off
//!    the motor current and torque are zero and the joint coasts.
//! 2. Torque: `tau = k_t*I + tau_g(q) - b*w - f(w)`, gravity `tau_g = -m*g*l*sin(q - q_down)`,
//!    friction `f = sign(w)*(tau_c + (tau_s - tau_c)*exp(-(w/v_s)^2))` (Stribeck).
//! 3. Stick-slip (Karnopp-style, discrete): a joint at rest (`w == 0` exactly) stays at rest while
//!    `|k_t*I + tau_g| <= tau_b`; otherwise it breaks away in the direction of the applied torque.
//!    The breakaway level `tau_b` is `tau_s`, or with frictional ageing (`static_friction_rise_s`
//!    = T > 0) `tau_c + (tau_s - tau_c)*(1 - exp(-t_rest/T))` after `t_rest` at rest; the
//!    Stribeck peak of the motion that follows is that `tau_b` (so a short rest gives a small
//!    slip and a long one a violent breakaway). A joint placed at rest starts fully aged.
//!    A moving joint is integrated semi-implicitly (viscous and rail damping implicit, Coulomb and
//!    Stribeck explicit); if the step would carry the speed through zero it stops at zero instead,
//!    so friction never reverses the motion and there is no chattering around zero speed.
//! 4. Position: `theta += h*w_new` (symplectic Euler).
//! 5. Backlash (dead zone of width `backlash_rad` in the transmission): without gravity the output
//!    is a play operator of `theta` (it stays where it is until the motor side has crossed the gap,
//!    held by friction); with a gravity load it rests on the flank towards which gravity pulls
//!    (`q = theta + sign(tau_g)*backlash/2`), so it drops across the gap where gravity changes sign.
//!
//! Measurements (output encoder): Present Position = round(q*4096/(2*pi) + noise) (multi-turn,
//! no offset) and Present Velocity = round(q_dot/0.229 rpm + noise), Gaussian noise from a
//! ChaCha8 stream seeded at construction. Everything is deterministic for a given seed and call
//! sequence. `advance` does not allocate.
//!
//! Run-to-run variation: with `friction_spread_rel` > 0 the first draw of the seed's stream
//! scales static and Coulomb friction by exp(s*z) for the whole run (a hardware run does not
//! repeat its friction exactly); the start position is drawn by the caller
//! ([`JointParams::drawn_start_offset_deg`]).

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::params::{JointParams, RangeError};

// The register units live in one place, the protocol crate.
pub use dynamixel::units::{
    RAD_PER_TICK, TICKS_PER_REV, VELOCITY_RAD_S_PER_LSB as VELOCITY_LSB_RAD_S,
};

/// Standard normal sample (Box-Muller, one value per call, deterministic).
fn gauss(rng: &mut ChaCha8Rng) -> f64 {
    let u1: f64 = 1.0 - rng.random::<f64>(); // (0, 1]
    let u2: f64 = rng.random::<f64>();
    (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
}

/// The simulated joint. See the module docs for the model.
#[derive(Debug, Clone)]
pub struct Joint {
    p: JointParams,
    inertia: f64,
    rng: ChaCha8Rng,
    /// Commanded current (from the device), A.
    i_cmd: f64,
    enabled: bool,
    /// Current-loop state after dead band and lag, A.
    i_loop: f64,
    /// Actual motor current after the rail bound, A.
    i_actual: f64,
    /// Motor side angle and speed at output scale.
    theta: f64,
    omega: f64,
    /// Output angle and speed.
    q: f64,
    q_dot: f64,
    /// Flank the output rests on under gravity (+1 / -1).
    flank: f64,
    /// Frictional ageing: exp(-t_rest/T), 1 right after a stop, 0 when fully aged. Kept as a
    /// product of per-step factors so a step costs a multiply, not an exp.
    unaged: f64,
    /// Stribeck peak of the current motion: the breakaway level it started with, N*m.
    tau_peak: f64,
    elapsed_s: f64,
}

impl Joint {
    /// A joint at rest at `initial_position_rad` (output angle), torque on, zero current command.
    ///
    /// # Panics
    /// If `params` does not pass [`JointParams::validate`] (use [`Joint::try_new`] to get the
    /// error instead).
    pub fn new(params: JointParams, seed: u64, initial_position_rad: f64) -> Joint {
        match Joint::try_new(params, seed, initial_position_rad) {
            Ok(j) => j,
            Err(e) => panic!("invalid JointParams: {e}"),
        }
    }

    /// As [`Joint::new`], returning the range error of invalid parameters.
    pub fn try_new(
        params: JointParams,
        seed: u64,
        initial_position_rad: f64,
    ) -> Result<Joint, RangeError> {
        params.validate()?;
        let inertia = params.total_inertia_kg_m2();
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let mut params = params;
        if params.friction_spread_rel > 0.0 {
            // Drawn before any noise, so the friction of a run depends on the seed alone.
            let z = gauss(&mut rng);
            let k = (params.friction_spread_rel * z).exp();
            params.coulomb_friction_n_m *= k;
            params.static_friction_n_m *= k;
        }
        let mut j = Joint {
            tau_peak: 0.0,
            p: params,
            inertia,
            rng,
            i_cmd: 0.0,
            enabled: true,
            i_loop: 0.0,
            i_actual: 0.0,
            theta: 0.0,
            omega: 0.0,
            q: 0.0,
            q_dot: 0.0,
            flank: -1.0,
            unaged: 0.0,
            elapsed_s: 0.0,
        };
        j.tau_peak = j.p.static_friction_n_m;
        j.set_position(initial_position_rad);
        Ok(j)
    }

    /// This run's parameters: static and Coulomb friction include the seed's spread draw.
    pub fn params(&self) -> &JointParams {
        &self.p
    }

    /// The motor current commanded by the device's current loop, A (Goal Current after the
    /// device's own clamping). Non-finite values are taken as 0.
    pub fn set_current_command(&mut self, amps: f64) {
        self.i_cmd = if amps.is_finite() { amps } else { 0.0 };
    }

    pub fn current_command_a(&self) -> f64 {
        self.i_cmd
    }

    /// Torque enable / watchdog: off = the motor produces no torque (current 0 at once) and the
    /// joint coasts under friction and gravity. On again, the current rises through the lag.
    pub fn set_output_enabled(&mut self, on: bool) {
        self.enabled = on;
        if !on {
            self.i_loop = 0.0;
            self.i_actual = 0.0;
        }
    }

    pub fn output_enabled(&self) -> bool {
        self.enabled
    }

    /// Advances the simulation by `dt_s` seconds in equal sub-steps of at most
    /// `integration_step_s`. Non-positive or non-finite `dt_s` does nothing.
    pub fn advance(&mut self, dt_s: f64) {
        if !(dt_s > 0.0 && dt_s.is_finite()) {
            return;
        }
        let step = self.p.integration_step_s;
        // The small slack keeps e.g. 1 ms / 0.5 ms at exactly two steps despite rounding.
        let n = ((dt_s / step) * (1.0 - 1e-12)).ceil().max(1.0);
        let h = dt_s / n;
        let lag_keep =
            if self.p.current_lag_s > 0.0 { (-h / self.p.current_lag_s).exp() } else { 0.0 };
        let rise = self.p.static_friction_rise_s;
        let age_keep = if rise > 0.0 { (-h / rise).exp() } else { 0.0 };
        let steps = n as u64;
        for _ in 0..steps {
            self.step(h, lag_keep, age_keep);
        }
        self.elapsed_s += dt_s;
    }

    fn gravity_torque(&self, angle: f64) -> f64 {
        if self.p.gravity_torque_n_m == 0.0 {
            0.0
        } else {
            -self.p.gravity_torque_n_m * (angle - self.p.gravity_down_angle_rad).sin()
        }
    }

    fn step(&mut self, h: f64, lag_keep: f64, age_keep: f64) {
        let p = &self.p;
        // 1. current loop
        let (tau_m0, c_rail, rail) = if self.enabled {
            let db = p.current_deadband_a;
            let target = self.i_cmd.signum() * (self.i_cmd.abs() - db).max(0.0);
            self.i_loop = target + (self.i_loop - target) * lag_keep;
            let w = self.omega;
            let i_s = p.rail_stall_current_a;
            let w_nl = p.rail_no_load_speed_rad_s;
            let kt = p.torque_constant_n_m_per_a;
            let hi = i_s * (1.0 - w / w_nl);
            let lo = -i_s * (1.0 + w / w_nl);
            if self.i_loop > hi {
                (kt * i_s, kt * i_s / w_nl, 1.0)
            } else if self.i_loop < lo {
                (-kt * i_s, kt * i_s / w_nl, -1.0)
            } else {
                (kt * self.i_loop, 0.0, 0.0)
            }
        } else {
            (0.0, 0.0, 0.0)
        };
        // 2./3. torque balance with stick-slip. Motor torque is tau_m0 - c_rail*w_new.
        let tau0 = tau_m0 + self.gravity_torque(self.q);
        let j = self.inertia;
        let b = p.viscous_friction_n_m_s_per_rad;
        let tau_s = p.static_friction_n_m;
        let w = self.omega;
        let w_new = if w == 0.0 {
            // With no ageing age_keep is 0, so unaged is 0 and tau_b is tau_s.
            self.unaged *= age_keep;
            let tau_b = tau_s - (tau_s - p.coulomb_friction_n_m) * self.unaged;
            if tau0.abs() <= tau_b {
                0.0
            } else {
                let s = tau0.signum();
                self.tau_peak = tau_b;
                h * (tau0 - s * tau_b) / (j + h * (b + c_rail))
            }
        } else {
            let s = w.signum();
            let x = w / p.stribeck_velocity_rad_s;
            let tau_p = self.tau_peak;
            let f = p.coulomb_friction_n_m + (tau_p - p.coulomb_friction_n_m) * (-x * x).exp();
            let cand = (j * w + h * (tau0 - s * f)) / (j + h * (b + c_rail));
            if cand * s > 0.0 {
                cand
            } else {
                0.0
            }
        };
        if w_new != 0.0 {
            self.unaged = 1.0;
        }
        self.omega = w_new;
        self.i_actual = if rail > 0.0 {
            p.rail_stall_current_a * (1.0 - w_new / p.rail_no_load_speed_rad_s)
        } else if rail < 0.0 {
            -p.rail_stall_current_a * (1.0 + w_new / p.rail_no_load_speed_rad_s)
        } else if self.enabled {
            self.i_loop
        } else {
            0.0
        };
        // 4. position
        self.theta += h * w_new;
        // 5. backlash
        let half = 0.5 * p.backlash_rad;
        if p.gravity_torque_n_m > 0.0 {
            let tg = self.gravity_torque(self.theta);
            if tg > 0.0 {
                self.flank = 1.0;
            } else if tg < 0.0 {
                self.flank = -1.0;
            }
            self.q = self.theta + self.flank * half;
            self.q_dot = w_new;
        } else if self.q < self.theta - half {
            self.q = self.theta - half;
            self.q_dot = w_new;
        } else if self.q > self.theta + half {
            self.q = self.theta + half;
            self.q_dot = w_new;
        } else {
            self.q_dot = 0.0;
        }
    }

    fn gauss(&mut self) -> f64 {
        gauss(&mut self.rng)
    }

    /// Present Position: output angle in ticks (4096/rev, multi-turn, q = ticks*2*pi/4096 with
    /// no offset), rounded, with seeded noise. Saturates at the i32 range.
    pub fn position_ticks(&mut self) -> i32 {
        let noise = if self.p.position_noise_ticks > 0.0 {
            self.p.position_noise_ticks * self.gauss()
        } else {
            0.0
        };
        (self.q / RAD_PER_TICK + noise).round() as i32
    }

    /// Present Velocity: output speed in 0.229 rpm LSB, rounded, with seeded noise.
    pub fn velocity_lsb(&mut self) -> i32 {
        let noise = if self.p.velocity_noise_lsb > 0.0 {
            self.p.velocity_noise_lsb * self.gauss()
        } else {
            0.0
        };
        (self.q_dot / VELOCITY_LSB_RAD_S + noise).round() as i32
    }

    /// The actual motor current after dead band, lag and the rail bound, A (0 with torque off).
    pub fn present_current_a(&self) -> f64 {
        self.i_actual
    }

    /// Output angle, rad (noise-free, unquantised).
    pub fn true_position_rad(&self) -> f64 {
        self.q
    }

    /// Output speed, rad/s (0 while the motor side crosses the backlash gap).
    pub fn true_velocity_rad_s(&self) -> f64 {
        self.q_dot
    }

    /// Motor-side angle at output scale, rad (differs from the output by at most backlash/2).
    pub fn motor_side_position_rad(&self) -> f64 {
        self.theta
    }

    /// Motor-side speed at output scale, rad/s.
    pub fn motor_side_velocity_rad_s(&self) -> f64 {
        self.omega
    }

    /// True while the joint is held by static friction (speed exactly zero).
    pub fn is_sticking(&self) -> bool {
        self.omega == 0.0
    }

    /// Simulated time advanced so far, s.
    pub fn elapsed_s(&self) -> f64 {
        self.elapsed_s
    }

    /// Reset: puts the output at `rad`, at rest (the motor side is placed in the middle of the
    /// backlash gap, or on the gravity flank when there is a gravity load). The current-loop
    /// state, the command and the noise stream are kept. Non-finite `rad` is ignored.
    pub fn set_position(&mut self, rad: f64) {
        if !rad.is_finite() {
            return;
        }
        let half = 0.5 * self.p.backlash_rad;
        let offset = if self.p.gravity_torque_n_m > 0.0 {
            let tg = self.gravity_torque(rad);
            if tg > 0.0 {
                self.flank = 1.0;
            } else if tg < 0.0 {
                self.flank = -1.0;
            }
            self.flank * half
        } else {
            0.0
        };
        self.theta = rad - offset;
        self.q = rad;
        self.omega = 0.0;
        self.q_dot = 0.0;
        // Placed at rest: fully aged stiction.
        self.unaged = 0.0;
        self.tau_peak = self.p.static_friction_n_m;
    }
}
