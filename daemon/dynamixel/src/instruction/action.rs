//! Action (0x05): no parameters; applies the instruction registered by Reg Write. Without one,
//! the device answers Instruction Error.
