//! One joint's controller: reference, tracking front end, law (NPID or PID variant), deployment
//! layer and guards. The law is an enum so every variant shares the front end, the deployment
//! layer and the guards. A step does no I/O, reads no clock and never allocates.

use crate::deploy::{Current, DeployParams, DeployState};
use crate::error::{finite, Signal, StepError};
use crate::guard::{GuardParams, Trip};
use crate::law::{Forcing, LawOutput, NpidParams, NpidState};
use crate::pid::PidParams;
use crate::rbf::RegressorInput;
use crate::reference::{RefSample, Reference};
use crate::tracking::{Errors, TrackingParams, TrackingState};

#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Law {
    Npid(NpidParams),
    /// Matched PID, or PID + velocity-reference feedforward when its `feedforward` is set.
    Pid(PidParams),
}

impl Law {
    pub fn max_control(&self) -> f64 {
        match self {
            Law::Npid(p) => p.max_control,
            Law::Pid(p) => p.max_control,
        }
    }
}

/// Where the reference is centred.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Centre {
    /// q measured at the first step (the companion's sine_center_mode = "lock").
    Lock,
    /// A fixed absolute angle (rad).
    Fixed(f64),
}

#[derive(Debug, Clone, PartialEq)]
pub struct ControllerParams {
    /// Loop rate (Hz); every integrator uses dt = 1/rate, as the logs do.
    pub rate: f64,
    pub reference: Reference,
    pub centre: Centre,
    pub tracking: TrackingParams,
    pub law: Law,
    pub deploy: DeployParams,
    pub guard: GuardParams,
}

/// One step's measurement. `qd_raw` is the Present Velocity register in rad/s (unfiltered).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Measurement {
    pub t: f64,
    pub q: f64,
    pub qd_raw: f64,
    pub present_current_raw: Option<f64>,
}

/// Everything one step computed (absolute reference, rad).
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Sample {
    pub t: f64,
    pub q: f64,
    pub qd_raw: f64,
    pub reference: RefSample,
    pub errors: Errors,
    pub law: LawOutput,
    pub current: Current,
    pub present_current_raw: Option<f64>,
    /// Set when a guard tripped at this step; the joint is latched until [`Joint::clear_trip`].
    pub trip: Option<Trip>,
}

impl Sample {
    /// The Goal Current register value to write, or None for the safe state after a trip.
    pub fn goal_register(&self) -> Option<i32> {
        match self.trip {
            Some(_) => None,
            None => Some(self.current.register()),
        }
    }
}

#[derive(Debug, Clone, PartialEq)]
pub struct Joint {
    params: ControllerParams,
    dt: f64,
    tracking: TrackingState,
    npid: Option<NpidState>,
    deploy: DeployState,
    q_c: Option<f64>,
    t_prev: Option<f64>,
    tripped: Option<Trip>,
}

impl Joint {
    pub fn new(params: ControllerParams) -> Self {
        let npid = match &params.law {
            Law::Npid(p) => Some(NpidState::new(p)),
            Law::Pid(_) => None,
        };
        Joint {
            dt: 1.0 / params.rate,
            params,
            tracking: TrackingState::default(),
            npid,
            deploy: DeployState::default(),
            q_c: None,
            t_prev: None,
            tripped: None,
        }
    }

    pub fn params(&self) -> &ControllerParams {
        &self.params
    }

    /// The reference, e.g. to feed an external setpoint.
    pub fn reference_mut(&mut self) -> &mut Reference {
        &mut self.params.reference
    }

    pub fn centre(&self) -> Option<f64> {
        self.q_c
    }

    pub fn zeta(&self) -> Option<f64> {
        self.npid.map(|s| s.zeta)
    }

    pub fn tripped(&self) -> Option<Trip> {
        self.tripped
    }

    pub fn clear_trip(&mut self) {
        self.tripped = None;
    }

    #[inline]
    pub fn step(&mut self, m: &Measurement) -> Result<Sample, StepError> {
        self.step_forced(m, &Forcing::NONE)
    }

    /// A step with some internals taken from outside (log replay); see [`Forcing`].
    pub fn step_forced(&mut self, m: &Measurement, f: &Forcing) -> Result<Sample, StepError> {
        if let Some(trip) = self.tripped {
            return Err(StepError::Tripped(trip));
        }
        let t = finite(Signal::Time, m.t)?;
        let q = finite(Signal::Position, m.q)?;
        let qd_raw = finite(Signal::Velocity, m.qd_raw)?;
        if let Some(i) = m.present_current_raw {
            finite(Signal::PresentCurrent, i)?;
        }
        for v in [f.kappa_delta, f.zeta, f.psi_hat_norm, f.goal_current_raw].into_iter().flatten() {
            finite(Signal::Forced, v)?;
        }
        if let Some(t_prev) = self.t_prev {
            if t < t_prev {
                return Err(StepError::TimeBackwards { t, t_prev });
            }
        }
        let q_c = *self.q_c.get_or_insert(match self.params.centre {
            Centre::Lock => q,
            Centre::Fixed(c) => c,
        });
        let r = self.params.reference.sample(t);
        let reference = RefSample { q_ref: q_c + r.q_ref, ..r };
        finite(Signal::Setpoint, reference.q_ref)?;
        finite(Signal::SetpointVelocity, reference.qd_ref)?;

        let dt = self.dt;
        let (e_int_prev, psi_prev) = (self.tracking.e_int, self.tracking.psi);
        let mut errors = self.params.tracking.step(
            &mut self.tracking,
            q,
            qd_raw,
            reference.q_ref,
            reference.qd_ref,
            dt,
        );
        let law = match (&self.params.law, self.npid.as_mut()) {
            (Law::Npid(p), Some(st)) => {
                let x = RegressorInput {
                    psi: errors.psi,
                    q,
                    qd: errors.qd_f,
                    e: errors.e,
                    e_dot: errors.e_dot,
                    q_pred: errors.q_pred,
                };
                p.step(st, &errors, &x, reference.qd_ref, dt, f)
            }
            (Law::Pid(p), _) => p.step(&errors, reference.qd_ref),
            (Law::Npid(_), None) => unreachable!("NPID state is created with the joint"),
        };
        if law.saturated && self.params.tracking.freeze_integral_on_saturation {
            self.params.tracking.hold_integral(
                &mut self.tracking,
                &mut errors,
                e_int_prev,
                psi_prev,
                dt,
            );
        }
        let mut current = self.params.deploy.step(&mut self.deploy, law.u_cmd, dt);
        if let Some(g) = f.goal_current_raw {
            self.deploy.goal = g;
            current.goal_current_raw = g;
        }
        let trip = self.params.guard.check(
            q - q_c,
            errors.qd_f,
            m.present_current_raw,
            self.npid.map_or(0.0, |s| s.zeta),
        );
        self.tripped = trip;
        self.t_prev = Some(t);
        Ok(Sample {
            t,
            q,
            qd_raw,
            reference,
            errors,
            law,
            current,
            present_current_raw: m.present_current_raw,
            trip,
        })
    }
}
