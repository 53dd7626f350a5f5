//! Reference generators. All return q_ref relative to a centre q_c chosen by the caller
//! (npid.md B.3: "lock" = q measured at t = 0) plus its derivatives.

use crate::error::{finite, Signal, StepError};
use crate::units::{smoothstep, smoothstep_slope};
use std::f64::consts::PI;

/// One reference sample: position, velocity, acceleration (rad, rad/s, rad/s^2).
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct RefSample {
    pub q_ref: f64,
    pub qd_ref: f64,
    pub qdd_ref: f64,
}

/// How a step moves from one target to the next.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum StepShape {
    /// Jump at the segment start (qd_ref = 0).
    Hard,
    /// 3s^2 - 2s^3 over `ramp_sec` (the companion's "smoothstep").
    Smoothstep,
}

/// A sequence of step targets (offsets from the centre, rad). Segment i starts at
/// `start_sec + i * segment_sec` and moves from target i-1 (the centre for i = 0) to target i;
/// the last target is held. A single step is a one-element sequence.
#[derive(Debug, Clone, PartialEq)]
pub struct StepSequence {
    pub start_sec: f64,
    pub segment_sec: f64,
    pub ramp_sec: f64,
    pub shape: StepShape,
    /// Allocated once at construction; never touched per step.
    pub targets_rad: Vec<f64>,
}

impl StepSequence {
    fn sample(&self, t: f64) -> RefSample {
        if t < self.start_sec || self.targets_rad.is_empty() {
            return RefSample::default();
        }
        let since = t - self.start_sec;
        let last = self.targets_rad.len() - 1;
        let i = if self.segment_sec > 0.0 {
            ((since / self.segment_sec) as usize).min(last)
        } else {
            last
        };
        let from = if i == 0 { 0.0 } else { self.targets_rad[i - 1] };
        let to = self.targets_rad[i];
        let tau = since - i as f64 * self.segment_sec;
        match self.shape {
            StepShape::Hard => RefSample { q_ref: to, ..Default::default() },
            StepShape::Smoothstep if self.ramp_sec <= 0.0 => {
                RefSample { q_ref: to, ..Default::default() }
            }
            StepShape::Smoothstep => {
                let x = tau / self.ramp_sec;
                let d = to - from;
                let qdd = if (0.0..=1.0).contains(&x) {
                    d * (6.0 - 12.0 * x) / (self.ramp_sec * self.ramp_sec)
                } else {
                    0.0
                };
                RefSample {
                    q_ref: from + d * smoothstep(x),
                    qd_ref: d * smoothstep_slope(x) / self.ramp_sec,
                    qdd_ref: qdd,
                }
            }
        }
    }
}

/// Setpoint supplied from outside (IPC, a client). Validated on `set`, so a bad value is
/// refused with a typed error instead of reaching the loop.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct ExternalSetpoint {
    current: RefSample,
}

impl ExternalSetpoint {
    /// Offsets from the centre (rad, rad/s).
    pub fn set(&mut self, q_ref: f64, qd_ref: f64) -> Result<(), StepError> {
        let q_ref = finite(Signal::Setpoint, q_ref)?;
        let qd_ref = finite(Signal::SetpointVelocity, qd_ref)?;
        self.current = RefSample { q_ref, qd_ref, qdd_ref: 0.0 };
        Ok(())
    }
}

#[derive(Debug, Clone, PartialEq)]
pub enum Reference {
    /// npid.md B.3: s = min(1, t / soft_start_sec); q_ref = s A sin(w t);
    /// qd_ref = s A w cos(w t). The ramp's own derivative s' A sin(w t) is dropped, as in the
    /// published runs (the logs match this form, not the exact derivative).
    Sine {
        amplitude_rad: f64,
        frequency_hz: f64,
        soft_start_sec: f64,
    },
    Steps(StepSequence),
    /// Hold the centre.
    Hold,
    External(ExternalSetpoint),
}

impl Reference {
    /// Offset from the centre at time t (s since the run started).
    pub fn sample(&self, t: f64) -> RefSample {
        match self {
            Reference::Sine { amplitude_rad, frequency_hz, soft_start_sec } => {
                let s = if *soft_start_sec > 0.0 { (t / soft_start_sec).min(1.0) } else { 1.0 };
                let w = 2.0 * PI * frequency_hz;
                let (sin, cos) = (w * t).sin_cos();
                RefSample {
                    q_ref: s * amplitude_rad * sin,
                    qd_ref: s * amplitude_rad * w * cos,
                    qdd_ref: -s * amplitude_rad * w * w * sin,
                }
            }
            Reference::Steps(seq) => seq.sample(t),
            Reference::Hold => RefSample::default(),
            Reference::External(x) => x.current,
        }
    }

    /// The commanded motion span (max - min of q_ref) over a run of `duration` s, for the span
    /// ratio metric.
    pub fn nominal_span(&self, duration: f64) -> f64 {
        match self {
            Reference::Sine { amplitude_rad, .. } => 2.0 * amplitude_rad,
            Reference::Steps(seq) => {
                let (mut lo, mut hi) = (0.0f64, 0.0f64);
                for (i, &x) in seq.targets_rad.iter().enumerate() {
                    if seq.start_sec + i as f64 * seq.segment_sec <= duration {
                        lo = lo.min(x);
                        hi = hi.max(x);
                    }
                }
                hi - lo
            }
            Reference::Hold | Reference::External(_) => 0.0,
        }
    }
}
