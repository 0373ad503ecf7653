//! Launches legacy PIC18F1220 boards under gpsim.
//!
//! Each board is one `gpsim` process (gpsim runs one PIC per process) running the real
//! firmware image `legacy-pic-asm/build/joint-link<N>.hex` (via its `.cod`), with the
//! `gpsim-bridge` module (legacy-pic-asm/gpsim-bridge/) attached to its pins: a pin-level
//! UART bridged to TCP, and a control port that injects encoder edges, sets the AN0 voltage
//! and reads registers. [`LegacyBus`] starts several boards and a hub that plays the shared
//! wire: what the host sends reaches every board, what any board sends reaches the host. The
//! host connects to [`LegacyBus::host_addr`] over TCP.
//!
//! The simulation is paced to real time by the bridge (free-running gpsim would run about
//! 30x faster than the wire it models), so wall-clock latencies measured through the hub are
//! those of a 115200 baud bus.
//!
//! Nothing here waits forever: every read has a timeout, and every process is killed when
//! its handle drops (the bridge also exits on its own if this process dies).

mod board;
mod build;
mod bus;

pub use board::{BoardOptions, GpsimBoard, PwmOutput, PwmReadback};
pub use build::{ensure_built, legacy_pic_dir, Artifacts};
pub use bus::{LegacyBus, RawHost};

use std::time::Duration;

/// PIC18F1220 register addresses read back by the tests.
pub mod reg {
    /// PWM duty bits 9..2.
    pub const CCPR1L: u16 = 0xFBE;
    /// CCP1 mode; bits 5..4 are PWM duty bits 1..0.
    pub const CCP1CON: u16 = 0xFBD;
    /// Port B pin levels (RB2 = direction, RB3 = PWM).
    pub const PORTB: u16 = 0xF81;
    /// Port B output latch.
    pub const LATB: u16 = 0xF8A;
}

/// The H-bridge direction pin: RB2 (legacy-pic-asm/joint.asm).
pub const DIR_PIN_BIT: u8 = 2;

/// Instruction cycles per millisecond of a board (Fosc/4 = 2 MHz).
pub const CYCLES_PER_MS: u64 = 2_000;

/// The command watchdog period the images are built with (joint.asm's default
/// `CMD_WATCHDOG_MS`, which `make` and legacy-pic-asm/build.sh use).
pub const CMD_WATCHDOG_MS: u64 = 100;

/// How long a board may take to start (gpsim loads in well under a second).
const START_TIMEOUT: Duration = Duration::from_secs(20);
/// How long a control command may take (edge bursts are delivered in simulated time).
const CONTROL_TIMEOUT: Duration = Duration::from_secs(20);

/// Everything that can go wrong launching or driving a simulated board.
#[derive(Debug)]
pub struct GpsimError(pub String);

impl std::fmt::Display for GpsimError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.0)
    }
}

impl std::error::Error for GpsimError {}

/// Results of this module.
pub type Result<T> = std::result::Result<T, GpsimError>;

fn err<T>(msg: impl Into<String>) -> Result<T> {
    Err(GpsimError(msg.into()))
}
