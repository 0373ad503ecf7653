//! Harnesses for the system tests in `tests/tests/`: a multi-drop hub that plays the wire
//! between the host and several boards, the QEMU launcher for the joint firmware, the host
//! side of a v2 bus, and the gpsim launcher for the legacy PIC boards.
//!
//! Every harness fails loudly (never skips) when a tool it needs is missing; the README's test
//! command installs them.

pub mod gpsim;
pub mod hub;
pub mod qemu;
pub mod v2_host;
