//! `npidd`: the real-time NPID control daemon (ARCHITECTURE.md §2, §4).
//!
//! The binary (`src/main.rs`) is built on this library. [`rt`] holds the pieces of the control
//! cycle that must be real-time safe: the SCHED_FIFO thread ([`rt::thread`]), the absolute-deadline
//! periodic timer ([`rt::clock`]), the preallocated timing histograms and their lock-free hand-off
//! to a non-RT thread ([`rt::stats`]), and the non-blocking SPSC rings between the RT thread and the
//! IPC thread ([`rt::ring`]). Nothing on the RT thread's cycle path allocates, locks, logs or does
//! file I/O; `tests/rt_alloc.rs` proves the allocation part.
//!
//! [`config`] is the daemon config; [`cycle`] is one bus cycle for every joint; [`trip_file`]
//! persists trips; [`exit`] lists the exit codes.

pub mod config;
pub mod cycle;
pub mod exit;
pub mod ipc_loop;
pub mod link;
pub mod messages;
pub mod notify;
pub mod plan;
pub mod prefix_lock;
pub mod rt;
pub mod rt_loop;
pub mod trip_file;
