//! Reboot (0x08): no parameters. The device answers, then restarts: RAM returns to its defaults
//! and a latched hardware error is cleared.
