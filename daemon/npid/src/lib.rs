//! The hardware-aware Nussbaum-function PID controller (NPID) of "Real-Hardware Deployment of a
//! Nussbaum-Function PID Controller on a Current-Controlled Low-Cost Actuator via Hardware-Aware
//! Optuna Tuning" (Sensors 2026, 26(13), 4212), as its published hardware logs show it ran
//! (../shared/reference/npid.md part B), with the paper's part-A forms selectable, matched PID
//! baselines, the deployment layer, guards and run metrics.
//!
//! Pure: no I/O, no clock, no allocation per step; f64; radians and seconds inside.

pub mod config;
pub mod controller;
pub mod deploy;
pub mod error;
pub mod guard;
pub mod law;
pub mod metrics;
pub mod pid;
pub mod rbf;
pub mod reference;
pub mod replay;
pub mod tracking;
pub mod units;

pub use controller::{Centre, ControllerParams, Joint, Law, Measurement, Sample};
pub use error::{Signal, StepError};
pub use law::Forcing;
