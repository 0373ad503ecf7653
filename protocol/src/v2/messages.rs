//! Every v2 message, one enum per direction. Postcard encodes an enum by its variant index, so
//! variants are only ever appended, never reordered.

use heapless::Vec;
use serde::{Deserialize, Serialize};

use super::MAX_BOARDS;

/// A message from the host to one board or (address 0) to all.
///
/// Every request addressed to one board gets exactly one [`Response`]; a broadcast gets none,
/// except [`Request::Sync`], which every board it names answers in its slot.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub enum Request {
    /// Who are you? → [`Response::Identity`].
    Identify,
    /// Full state → [`Response::State`].
    GetState,
    /// Drive the H-bridge at `duty` (±[`super::DUTY_FULL_SCALE`]; clamped to the configured
    /// limit) → [`Response::Ack`], or [`Response::Nack`] while a fault is latched.
    SetDuty {
        /// Signed duty, units of 0.1 %.
        duty: i16,
    },
    /// Preset the 32-bit position (zero the encoder with 0) → [`Response::Ack`].
    SetPosition {
        /// New position, encoder counts.
        counts: i32,
    },
    /// Replace the configuration → [`Response::Ack`] (and clear [`Faults::UNCONFIGURED`]), or
    /// [`Response::Nack`] with [`NackReason::InvalidConfig`] (the old one stays, and so does
    /// the latch).
    Configure(Config),
    /// Current configuration → [`Response::Config`].
    GetConfig,
    /// Clear latched faults (watchdog, emergency stop, over-current, driver; not
    /// [`Faults::UNCONFIGURED`]) → [`Response::Ack`].
    ClearFaults,
    /// Duty 0 now and latch [`Faults::ESTOP`]. Usually broadcast (no reply).
    EmergencyStop,
    /// One command per board and a state reply from each, in address order. Counts as a valid
    /// command for the watchdog of every board it names.
    Sync(Sync),
}

/// Number of [`Request`] variants: tags `0..REQUEST_TAGS` are known, a higher one is a request
/// of a newer protocol ([`super::FrameError::UnknownRequest`]). Raise it with every appended
/// variant (a test checks it).
pub const REQUEST_TAGS: u32 = 9;

/// Sync cycle: `duties[i]` is the duty for the board with address `i + 1`. That board answers
/// with [`Response::Sync`] in slot `i`: one reply delay ([`Config::reply_delay_us`]) after it
/// hears the reply of slot `i - 1` end, or at the latest one reply delay plus `i` slots
/// ([`Config::sync_slot_us`]) after the end of this frame, so a missing board costs one slot,
/// not a collision.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct Sync {
    /// Per-address duties, units of 0.1 %.
    pub duties: Vec<i16, MAX_BOARDS>,
}

/// A message from a board to the host.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub enum Response {
    /// Answer to [`Request::Identify`].
    Identity(Identity),
    /// Answer to [`Request::GetState`].
    State(State),
    /// The request was carried out; the faults after it.
    Ack {
        /// Fault bits after the request.
        faults: Faults,
    },
    /// The request was refused.
    Nack {
        /// Why.
        reason: NackReason,
        /// Fault bits now.
        faults: Faults,
    },
    /// Answer to [`Request::GetConfig`].
    Config(Config),
    /// Answer to [`Request::Sync`], in the board's slot.
    Sync(SyncState),
}

/// Why a board refused a request.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub enum NackReason {
    /// A latched fault holds the duty at 0 until [`Request::ClearFaults`].
    FaultLatched,
    /// A [`Config`] field is out of range (see [`Config::validate`]).
    InvalidConfig,
    /// The board runs the legacy protocol (cannot happen on a v2 bus; kept for completeness).
    WrongMode,
    /// The request's tag is unknown to this firmware (a newer host: protocol version
    /// mismatch). Sent to a request addressed to the board, never to a broadcast.
    Unsupported,
}

/// Who a board is.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct Identity {
    /// Firmware version (major, minor, patch).
    pub firmware: [u8; 3],
    /// [`super::PROTOCOL_VERSION`] of the firmware.
    pub protocol: u8,
    /// Unique board id (from the MCU's unique id).
    pub board_id: u32,
    /// Bus address the board answers to.
    pub address: u8,
    /// Milliseconds since reset.
    pub uptime_ms: u32,
    /// Why the board last reset.
    pub reset_cause: ResetCause,
}

/// Why a board last reset (from the MCU's reset flags).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub enum ResetCause {
    /// Power on or brown-out.
    PowerOn,
    /// The reset pin.
    Pin,
    /// The MCU's independent watchdog (the firmware hung).
    Watchdog,
    /// A software reset (e.g. after a panic).
    Software,
    /// No flag was set (e.g. under QEMU).
    Unknown,
}

/// Everything a board knows about its joint.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct State {
    /// Encoder count extended to 32 bits, counts.
    pub position: i32,
    /// Velocity estimate, counts per second.
    pub velocity: i32,
    /// Duty applied now (after limits and faults), units of 0.1 %.
    pub duty: i16,
    /// Current-sense ADC, raw 12-bit.
    pub adc: u16,
    /// Fault and status bits.
    pub faults: Faults,
    /// Frames dropped and faults seen since reset.
    pub errors: ErrorCounters,
}

/// The compact state a board sends in its sync slot.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct SyncState {
    /// Encoder count extended to 32 bits, counts.
    pub position: i32,
    /// Fault and status bits.
    pub faults: Faults,
}

/// Board configuration. [`Config::default`] is what a board starts with.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct Config {
    /// Watchdog period, ms (1..=10000): no valid command for this long → duty 0 and
    /// [`Faults::WATCHDOG`] latched. It cannot be switched off.
    pub watchdog_ms: u16,
    /// Largest |duty| the board applies, units of 0.1 % (0..=[`super::DUTY_FULL_SCALE`]).
    pub duty_limit: i16,
    /// Soft limits, counts: the board never drives below `position_min` or above
    /// `position_max` when `limits_enabled` (it still drives back out).
    pub position_min: i32,
    /// See `position_min`.
    pub position_max: i32,
    /// Whether the soft limits apply.
    pub limits_enabled: bool,
    /// Swap the sign of duty and encoder (motor wired the other way).
    pub invert: bool,
    /// Length of one sync reply slot, µs (0 = derive from the baud rate).
    pub sync_slot_us: u16,
    /// Over-current trip level on the current-sense ADC (raw; 0 = off).
    pub adc_trip: u16,
    /// The joint has a spring-applied holding brake on the board's brake output. The board
    /// releases it only while it drives the joint (a non-zero applied duty, nothing latched)
    /// and engages it on every stop. `false` (no brake): the output is never energised.
    pub brake: bool,
    /// Least time, µs, from the end of a request (its last stop bit) to the board's first reply
    /// byte, so that a slow RS-485 adapter has turned its driver off before the board talks
    /// (Dynamixel's return delay time). Never less than one character time at the board's
    /// baud rate (10 bits): 0 gives exactly that. Also the gap a sync reply leaves after the
    /// reply of the board before it.
    pub reply_delay_us: u16,
}

impl Default for Config {
    fn default() -> Self {
        Config {
            watchdog_ms: super::DEFAULT_WATCHDOG_MS,
            duty_limit: super::DUTY_FULL_SCALE,
            position_min: i32::MIN,
            position_max: i32::MAX,
            limits_enabled: false,
            invert: false,
            sync_slot_us: 0,
            adc_trip: 0,
            brake: false,
            reply_delay_us: 0,
        }
    }
}

impl Config {
    /// Whether every field is in range; a board refuses an invalid config whole.
    pub fn validate(&self) -> Result<(), NackReason> {
        let ok = (1..=10_000).contains(&self.watchdog_ms)
            && (0..=super::DUTY_FULL_SCALE).contains(&self.duty_limit)
            && self.position_min < self.position_max;
        if ok {
            Ok(())
        } else {
            Err(NackReason::InvalidConfig)
        }
    }
}

/// Fault and status bits. Latched bits ([`Faults::LATCHED`]) hold the duty at 0: the faults
/// ([`Faults::CLEARABLE`]) until [`Request::ClearFaults`], [`Faults::UNCONFIGURED`] until a
/// valid [`Request::Configure`]; status bits report a condition while it lasts.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub struct Faults(pub u8);

impl Faults {
    /// Latched: the watchdog expired.
    pub const WATCHDOG: Faults = Faults(0x01);
    /// Latched: emergency stop received.
    pub const ESTOP: Faults = Faults(0x02);
    /// Latched: the current-sense ADC exceeded [`Config::adc_trip`].
    pub const OVERCURRENT: Faults = Faults(0x04);
    /// Latched: the H-bridge driver reported a fault.
    pub const DRIVER: Faults = Faults(0x08);
    /// Status: at or below the lower soft limit (no drive further down).
    pub const AT_MIN_LIMIT: Faults = Faults(0x10);
    /// Status: at or above the upper soft limit (no drive further up).
    pub const AT_MAX_LIMIT: Faults = Faults(0x20);
    /// Status: the commanded duty was clamped to [`Config::duty_limit`].
    pub const DUTY_CLAMPED: Faults = Faults(0x40);
    /// Latched: the board has not been configured since it reset (set at boot, cleared only
    /// by an accepted [`Request::Configure`], not by [`Request::ClearFaults`]). A board seen
    /// with it in the middle of a run has reset; [`Identity::reset_cause`] says why.
    pub const UNCONFIGURED: Faults = Faults(0x80);
    /// The bits that latch (hold the duty at 0).
    pub const LATCHED: Faults = Faults(0x8F);
    /// The latched bits [`Request::ClearFaults`] clears (all but [`Faults::UNCONFIGURED`]).
    pub const CLEARABLE: Faults = Faults(0x0F);
    /// No bit set.
    pub const NONE: Faults = Faults(0);
    /// Every bit with the name reports and logs give it, in bit order.
    pub const NAMES: [(Faults, &'static str); 8] = [
        (Faults::WATCHDOG, "watchdog"),
        (Faults::ESTOP, "estop"),
        (Faults::OVERCURRENT, "overcurrent"),
        (Faults::DRIVER, "driver"),
        (Faults::AT_MIN_LIMIT, "min-limit"),
        (Faults::AT_MAX_LIMIT, "max-limit"),
        (Faults::DUTY_CLAMPED, "clamped"),
        (Faults::UNCONFIGURED, "unconfigured"),
    ];

    /// The names of the bits set, in bit order.
    pub fn names(self) -> impl Iterator<Item = &'static str> {
        Self::NAMES
            .iter()
            .filter(move |(b, _)| self.contains(*b))
            .map(|(_, n)| *n)
    }

    /// Whether every bit of `other` is set.
    pub const fn contains(self, other: Faults) -> bool {
        self.0 & other.0 == other.0
    }
    /// Whether any latched bit is set.
    pub const fn latched(self) -> bool {
        self.0 & Self::LATCHED.0 != 0
    }
    /// Sets the bits of `other`.
    pub fn insert(&mut self, other: Faults) {
        self.0 |= other.0;
    }
    /// Clears the bits of `other`.
    pub fn remove(&mut self, other: Faults) {
        self.0 &= !other.0;
    }
}

impl core::ops::BitOr for Faults {
    type Output = Faults;
    fn bitor(self, rhs: Faults) -> Faults {
        Faults(self.0 | rhs.0)
    }
}

/// Counts of what a receiver dropped or tripped on, saturating. One counter per
/// [`super::FrameError`] kind, plus watchdog trips.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct ErrorCounters {
    /// Frames whose COBS encoding was invalid.
    pub cobs: u32,
    /// Frames too short or too long.
    pub length: u32,
    /// Frames whose CRC did not match.
    pub crc: u32,
    /// Frames of another protocol version, or with an impossible header.
    pub header: u32,
    /// Frames whose message did not decode (unknown tag, bad varint, trailing bytes). An
    /// unknown request addressed to the board is counted here too, although it is answered.
    pub message: u32,
    /// Times the watchdog expired.
    pub watchdog_trips: u32,
}

impl ErrorCounters {
    /// Counts one dropped frame.
    pub fn record(&mut self, e: &super::FrameError) {
        use super::FrameError::*;
        let c = match e {
            Cobs => &mut self.cobs,
            TooShort | TooLong => &mut self.length,
            Crc => &mut self.crc,
            Version(_) | Header(_) => &mut self.header,
            Message | UnknownRequest { .. } => &mut self.message,
        };
        *c = c.saturating_add(1);
    }
    /// Total frames dropped (watchdog trips not included).
    pub fn dropped(&self) -> u32 {
        self.cobs
            .saturating_add(self.length)
            .saturating_add(self.crc)
            .saturating_add(self.header)
            .saturating_add(self.message)
    }
}
