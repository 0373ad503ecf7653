//! Deadlines derived from the baud rate and the number of bytes a transaction moves.
//!
//! A request's deadline is its wire time (bytes × 10 bits / baud for 8N1), times a margin for
//! baud-rate error and inter-byte gaps, plus the board's turnaround and the latency of the
//! transport (USB-serial adapters buffer for up to their latency timer, TCP and QEMU add
//! scheduling delays; the in-process mock bus runs in virtual time and adds none). The
//! reference PC waited 500 ms for every read; this is usually tens of µs on the mock bus and a
//! few ms on a real port, and every part is configurable.

use std::time::Duration;

/// Time of `bytes` bytes on the wire at `baud` (8N1: 10 bits a byte).
pub fn wire_time(bytes: usize, baud: u32) -> Duration {
    Duration::from_nanos(bytes as u64 * protocol::v2::byte_time_ns(baud.max(1)))
}

/// How deadlines are computed. [`Timing::for_baud`] gives the defaults.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Timing {
    /// Baud rate the deadlines are computed for.
    pub baud: u32,
    /// Factor on the wire time (baud-rate error, gaps between bytes). Default 1.5.
    pub margin: f64,
    /// Time a board may take to start its reply after the request ends. Default 200 µs.
    pub turnaround: Duration,
    /// Latency the transport adds in each direction together (USB latency timer, TCP, OS).
    pub latency: Duration,
    /// Retries of a read (idempotent request) after a timeout or a garbled reply. Default 2.
    pub read_retries: u32,
}

impl Timing {
    /// Defaults for `baud` with a transport latency of `latency`.
    pub fn for_baud(baud: u32, latency: Duration) -> Self {
        Timing {
            baud,
            margin: 1.5,
            turnaround: Duration::from_micros(200),
            latency,
            read_retries: 2,
        }
    }

    /// Deadline (from the moment the request is handed to the transport) of a transaction
    /// that sends `out` bytes and expects `back` bytes, with `extra` board-side time (e.g.
    /// the sync slots before the last board's).
    pub fn deadline(&self, out: usize, back: usize, extra: Duration) -> Duration {
        let wire = wire_time(out + back, self.baud).as_secs_f64() * self.margin;
        Duration::from_secs_f64(wire) + self.turnaround + extra + self.latency
    }

    /// The v2 sync slot a board uses when `sync_slot_us` is 0: a 12-byte reply, the board's
    /// reply delay `reply_delay` and 20 µs (PROTOCOL.md, "Sync slots").
    pub fn sync_slot_with(&self, reply_delay: Duration) -> Duration {
        wire_time(12, self.baud) + reply_delay + Duration::from_micros(20)
    }

    /// [`Timing::sync_slot_with`] the default reply delay ([`Timing::reply_delay`]).
    pub fn sync_slot(&self) -> Duration {
        self.sync_slot_with(self.reply_delay(0))
    }

    /// The reply delay of a v2 board configured with `reply_delay_us` (0 = the default): never
    /// less than one character time at the baud rate, rounded up to the µs as the board does.
    pub fn reply_delay(&self, reply_delay_us: u16) -> Duration {
        let char_us = protocol::v2::byte_time_ns(self.baud.max(1)).div_ceil(1000);
        Duration::from_micros(char_us.max(reply_delay_us as u64))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn wire_time_is_ten_bits_per_byte() {
        // 115200 baud: 86.8 µs a byte, 42 bytes (one legacy cycle) 3.65 ms.
        assert_eq!(wire_time(1, 115_200), Duration::from_nanos(86_805));
        assert_eq!(wire_time(42, 115_200).as_micros(), 3_645);
        assert_eq!(wire_time(10, 1_000_000), Duration::from_micros(100));
    }

    #[test]
    fn deadline_is_far_tighter_than_the_reference_500ms_on_a_fast_transport() {
        let t = Timing::for_baud(115_200, Duration::ZERO);
        // A legacy encoder byte: 1 out, 1 back.
        let d = t.deadline(1, 1, Duration::ZERO);
        assert!(d > wire_time(2, 115_200) + t.turnaround);
        assert!(d < Duration::from_millis(1), "{d:?}");
    }
}
