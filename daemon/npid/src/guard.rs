//! Guards: typed trip reasons checked every step (ARCHITECTURE.md section 8).

use crate::units::deg;

#[derive(Debug, Clone, Copy, PartialEq)]
pub enum TripReason {
    /// |q - q_c| exceeded q_abs_guard_deg.
    Position,
    /// |zeta| exceeded zeta_abs_max: the Nussbaum gain is leaving its useful region.
    Zeta,
    /// |present current| exceeded current_abs_max_raw.
    Current,
    /// |qd_f| exceeded velocity_abs_max_rad_s.
    Velocity,
}

/// What tripped, with the offending value and the limit, in the units of the limit's key.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Trip {
    pub reason: TripReason,
    pub value: f64,
    pub limit: f64,
}

impl std::fmt::Display for Trip {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let what = match self.reason {
            TripReason::Position => "|q - q_c| (deg) > q_abs_guard_deg",
            TripReason::Zeta => "|zeta| > zeta_abs_max",
            TripReason::Current => "|present current| (raw) > current_abs_max_raw",
            TripReason::Velocity => "|qd| (rad/s) > velocity_abs_max_rad_s",
        };
        write!(f, "{what}: {} > {}", self.value, self.limit)
    }
}

/// None disables a guard.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct GuardParams {
    pub q_abs_guard_deg: Option<f64>,
    pub zeta_abs_max: Option<f64>,
    pub current_abs_max_raw: Option<f64>,
    pub velocity_abs_max_rad_s: Option<f64>,
}

impl GuardParams {
    /// The first guard that trips, in the order position, velocity, current, zeta.
    #[inline]
    pub fn check(
        &self,
        q_minus_centre: f64,
        qd: f64,
        present_current_raw: Option<f64>,
        zeta: f64,
    ) -> Option<Trip> {
        let over = |reason, value: f64, limit: Option<f64>| match limit {
            Some(l) if value.abs() > l => Some(Trip { reason, value: value.abs(), limit: l }),
            _ => None,
        };
        over(TripReason::Position, deg(q_minus_centre), self.q_abs_guard_deg)
            .or_else(|| over(TripReason::Velocity, qd, self.velocity_abs_max_rad_s))
            .or_else(|| {
                present_current_raw
                    .and_then(|i| over(TripReason::Current, i, self.current_abs_max_raw))
            })
            .or_else(|| over(TripReason::Zeta, zeta, self.zeta_abs_max))
    }
}
