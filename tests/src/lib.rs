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

/// Holds the other system tests of this test binary off while one runs. Each starts up to six
/// emulated boards paced to real time, and two sets at once on a 2-core machine starve each
/// other's timing. Taking turns here, rather than by `--test-threads=1`, lets the system tests
/// build and run in the workspace's one `cargo test`, with the features the rest of the
/// workspace resolves (a separate `cargo test -p system-tests` resolves its own and rebuilds
/// most dependencies). Test binaries themselves already run one after another.
pub fn one_at_a_time() -> std::sync::MutexGuard<'static, ()> {
    static TURN: std::sync::Mutex<()> = std::sync::Mutex::new(());
    // a test that panicked while holding its turn is over; the next one may go
    TURN.lock().unwrap_or_else(|poisoned| poisoned.into_inner())
}
