//! NPID controller (see issue 3).
