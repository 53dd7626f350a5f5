//! Reg Write (0x04): the layout of Write; the device holds the data (Registered Instruction = 1)
//! until an Action (0x05) applies it.

pub use super::write::Write as RegWrite;
