//! What the host counts on a bus: enough to tell noise (CRC errors), a dead board (timeouts)
//! and a wiring or address problem (collisions) apart at a glance.

use serde::Serialize;
use std::time::Duration;

/// Counters of one client; all saturate rather than wrap.
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct BusStats {
    /// Sync cycles (v2) or read+write cycles (legacy) run.
    pub cycles: u64,
    /// Requests sent (retries included).
    pub requests: u64,
    /// Valid replies received.
    pub replies: u64,
    /// Replies that did not arrive before their deadline.
    pub timeouts: u64,
    /// Reads sent again after a timeout or a garbled reply.
    pub retries: u64,
    /// Frames dropped for a CRC mismatch.
    pub crc_errors: u64,
    /// Frames dropped for invalid COBS or a bad length.
    pub framing_errors: u64,
    /// Frames dropped for a bad header (version, direction) or an undecodable message.
    pub message_errors: u64,
    /// Evidence of two boards talking at once: UART framing errors in a reply window, a
    /// second reply to one request, a reply from a board whose slot had passed.
    pub collisions: u64,
    /// Valid frames the host did not expect (wrong address or reply type).
    pub unexpected: u64,
    /// Requests a board refused (Nack).
    pub refused: u64,
    /// Legacy links recovered after a timeout (PWM to 0 and resynchronised).
    pub resyncs: u64,
    /// Bytes written.
    pub bytes_out: u64,
    /// Bytes read.
    pub bytes_in: u64,
    /// Duration of the last cycle (transport clock: virtual time on the mock bus).
    #[serde(serialize_with = "as_micros")]
    pub last_cycle: Duration,
    /// Longest cycle so far.
    #[serde(serialize_with = "as_micros")]
    pub max_cycle: Duration,
}

fn as_micros<S: serde::Serializer>(d: &Duration, s: S) -> Result<S::Ok, S::Error> {
    s.serialize_f64(d.as_secs_f64() * 1e6)
}

impl BusStats {
    /// Records one finished cycle of length `d`.
    pub fn cycle(&mut self, d: Duration) {
        self.cycles = self.cycles.saturating_add(1);
        self.last_cycle = d;
        self.max_cycle = self.max_cycle.max(d);
    }

    /// Frames or bytes lost to errors of any kind.
    pub fn errors(&self) -> u64 {
        self.timeouts
            .saturating_add(self.crc_errors)
            .saturating_add(self.framing_errors)
            .saturating_add(self.message_errors)
            .saturating_add(self.collisions)
    }
}

impl std::fmt::Display for BusStats {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "cycles {} requests {} replies {} timeouts {} retries {} crc {} framing {} message {} collisions {} unexpected {} refused {} resyncs {}",
            self.cycles,
            self.requests,
            self.replies,
            self.timeouts,
            self.retries,
            self.crc_errors,
            self.framing_errors,
            self.message_errors,
            self.collisions,
            self.unexpected,
            self.refused,
            self.resyncs
        )
    }
}
