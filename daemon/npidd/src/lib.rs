//! npidd: the real-time NPID control daemon.

pub mod config;
pub mod cycle;
pub mod exit;
pub mod trip_file;
