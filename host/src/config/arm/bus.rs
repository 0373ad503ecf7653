//! `[bus]`: the port, its baud rate and the protocol the boards speak.

use super::*;

/// `[bus]`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BusConfig {
    /// A serial device (`/dev/ttyUSB0`), `tcp://HOST:PORT` (QEMU boards, `vservo mock-bus`) or
    /// `mock` (the in-process mock bus): whatever [`PortSpec::parse`] accepts.
    pub port: String,
    /// Baud rate.
    pub baud: u32,
    /// What the boards speak.
    pub protocol: Protocol,
    /// v2: the sync reply slot the boards use (µs; default: derived from the baud rate). Boards
    /// behind an emulator or a USB bridge need a long one (QEMU: 65000), so that a board never
    /// answers in its slot before the previous board's reply has reached it.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub sync_slot_us: Option<u16>,
    /// Latency the port adds to each exchange (ms), on top of the wire time, before a reply
    /// counts as missing (default: 20 ms for a serial port, 50 ms for TCP). A USB adapter with a
    /// long latency timer, or emulated boards on a loaded machine, need more.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub latency_ms: Option<f64>,
}
/// The joint boards' protocol.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Protocol {
    /// Bus protocol v2 (the new boards): joints have an `address`; duty in per mille.
    V2,
    /// The PIC byte protocol: joints have a `link`; PWM magnitude with 800 = full duty.
    Legacy,
}
impl Protocol {
    /// What a `mock` port simulates for this protocol.
    pub fn mock(self) -> MockProtocol {
        match self {
            Protocol::V2 => MockProtocol::V2,
            Protocol::Legacy => MockProtocol::Legacy,
        }
    }

    /// Duty command of full (100 %) drive: 1000 (v2, per mille), 800 (legacy: the PIC's
    /// Timer2 period, `joint_fw::board::LEGACY_PWM_FULL`; the PC clamps at 900, which
    /// saturates).
    pub fn duty_full_scale(self) -> i32 {
        match self {
            Protocol::V2 => 1000,
            Protocol::Legacy => 800,
        }
    }
}
