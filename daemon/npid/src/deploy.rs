//! Deployment layer, eq. (19) / B.13: torque-to-current mapping, command sign, bias, per-step
//! slew limit, clamp; rounding to the integer Goal Current register only at the write.

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DeployParams {
    /// Raw current units per output N*m (210 for the XM430-W350).
    pub torque_to_current: f64,
    /// Companion knob multiplying u before the mapping (1.0 in every published run).
    pub control_output_scale: f64,
    pub current_bias_raw: f64,
    /// +1 or -1.
    pub command_sign: f64,
    /// Clamp |goal| <= max_current_raw.
    pub max_current_raw: f64,
    /// Slew limit in raw units per second; the per-step limit is max_current_slew * dt.
    pub max_current_slew: f64,
}

/// Slew state: the UNROUNDED goal of the previous step (DECISIONS.md: the logs' goal_current_raw).
/// Zero before the first step, which the headline log's first row confirms.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct DeployState {
    pub goal: f64,
}

#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Current {
    /// torque_to_current * control_output_scale * u.
    pub current_from_u_raw: f64,
    /// bias + sign * current_from_u_raw, before slew and clamp.
    pub target_raw: f64,
    /// The unrounded goal after slew and clamp (logged as goal_current_raw).
    pub goal_current_raw: f64,
}

impl Current {
    /// The integer register value, rounded half away from zero.
    #[inline]
    pub fn register(&self) -> i32 {
        self.goal_current_raw.round() as i32
    }
}

impl DeployParams {
    #[inline]
    pub fn step(&self, st: &mut DeployState, u: f64, dt: f64) -> Current {
        let current_from_u_raw = self.torque_to_current * self.control_output_scale * u;
        let target_raw = self.current_bias_raw + self.command_sign * current_from_u_raw;
        let step = self.max_current_slew * dt;
        let goal = (st.goal + (target_raw - st.goal).clamp(-step, step))
            .clamp(-self.max_current_raw, self.max_current_raw);
        st.goal = goal;
        Current { current_from_u_raw, target_raw, goal_current_raw: goal }
    }
}
