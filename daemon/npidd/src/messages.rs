//! What crosses between the RT thread and the IPC thread (lock-free rings only).

use crate::plan::RunPlan;

/// IPC -> RT. Plans are built on the IPC thread; the RT thread sends the one it replaces back
/// for freeing, so it never frees on its own.
pub enum RtCommand {
    Status { request_id: u64 },
    Arm { request_id: u64 },
    Disarm { request_id: u64 },
    Start { request_id: u64, plan: Box<RunPlan> },
    Stop { request_id: u64 },
    ClearTrip { request_id: u64 },
}

/// RT -> IPC: one joint's state sample.
#[derive(Debug, Clone, Copy)]
pub struct StateMsg {
    pub joint: u8,
    pub state: ipc::State,
}

/// IPC -> RT: an external setpoint for one joint.
#[derive(Debug, Clone, Copy)]
pub struct SetpointMsg {
    pub joint: u8,
    pub setpoint: ipc::Setpoint,
}
