//! Fault injection on the simulated wire: what real RS-485 buses do to bytes.

use std::time::Duration;

/// Faults that hit every byte on the wire (line noise). Applied once per transmitted byte,
/// so every receiver sees the same corrupted byte, as on one twisted pair.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct LineFaults {
    /// Probability that each of the 10 bits of a byte (start, 8 data, stop) flips. A flipped
    /// data bit changes the byte; a flipped start or stop bit is a UART framing error.
    pub bit_error_rate: f64,
    /// Probability that a byte is lost altogether (no receiver sees it).
    pub drop_rate: f64,
}

/// Faults of one simulated board.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct BoardFaults {
    /// The board hears everything but never transmits (dead transmitter, cut TX wire).
    pub silent: bool,
    /// Extra delay before each reply (a slow or overloaded board). Long enough, it pushes
    /// the reply into the next board's slot: a collision.
    pub reply_delay: Duration,
}

/// Ground truth the wire counts, for tests to compare with what the host reports.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct WireCounters {
    /// Bytes the host put on the wire.
    pub host_bytes: u64,
    /// Bytes the boards put on the wire.
    pub board_bytes: u64,
    /// Bytes lost ([`LineFaults::drop_rate`]).
    pub dropped: u64,
    /// Bytes with at least one flipped bit.
    pub corrupted: u64,
    /// Bytes garbled because another talker overlapped them.
    pub collided_bytes: u64,
    /// Distinct collisions: overlaps of two talkers, counted once each.
    pub collisions: u64,
    /// Bytes a silent board would have sent.
    pub suppressed: u64,
}
