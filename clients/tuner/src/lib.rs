//! `npid-tuner`: tuning campaigns for the NPID controller and its baselines on the virtual-time
//! twin, stored in Optuna's journal format so Optuna, optuna-dashboard and Python workers can
//! read and share them.

pub mod archive;
pub mod cli;
pub mod confirm;
pub mod journal;
pub mod live;
pub mod outcome;
pub mod plot;
pub mod pyjson;
pub mod redis;
pub mod runner;
pub mod sampler;
pub mod space;
pub mod study;
pub mod twin;
