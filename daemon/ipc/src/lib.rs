//! IPC contract (issue 4).
