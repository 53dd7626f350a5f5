//! Typed errors of a controller step. Configuration errors live in [`crate::config`].

use thiserror::Error;

/// Which input of a step was bad.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Signal {
    Time,
    Position,
    Velocity,
    PresentCurrent,
    Setpoint,
    SetpointVelocity,
    /// A value forced from a log (replay) was not finite.
    Forced,
}

impl std::fmt::Display for Signal {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let s = match self {
            Signal::Time => "time",
            Signal::Position => "position q",
            Signal::Velocity => "velocity qd",
            Signal::PresentCurrent => "present current",
            Signal::Setpoint => "setpoint q_ref",
            Signal::SetpointVelocity => "setpoint qd_ref",
            Signal::Forced => "forced value",
        };
        f.write_str(s)
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Error)]
pub enum StepError {
    /// NaN or infinite input: refused before it can reach an integrator.
    #[error("{signal} is not finite ({value})")]
    NonFinite { signal: Signal, value: f64 },
    /// Time must not run backwards; a repeated stamp is allowed (dt is fixed at 1/rate anyway).
    #[error("time went backwards: {t} s after {t_prev} s")]
    TimeBackwards { t: f64, t_prev: f64 },
    /// The joint tripped a guard earlier and has not been cleared.
    #[error("joint is tripped ({0}); clear it before stepping again")]
    Tripped(crate::guard::Trip),
}

/// Refuse a non-finite value.
#[inline]
pub fn finite(signal: Signal, value: f64) -> Result<f64, StepError> {
    if value.is_finite() {
        Ok(value)
    } else {
        Err(StepError::NonFinite { signal, value })
    }
}
