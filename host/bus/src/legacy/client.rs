//! The legacy client: read encoder (high then low), write PWM, preset encoder, read ADC.
//!
//! The PIC protocol has no framing, checksum or timeout, so the host supplies what it lacks:
//! every read has a deadline derived from the baud rate (the reference PC waited 500 ms), a
//! reply of more than one byte is reported as garbage, and a board that stays silent, or that
//! lost a byte and now takes commands for data, is recovered: its PWM is set to 0 and every
//! parser on the bus is brought back to "waiting for a command" (see [`LegacyClient::recover`]).

use std::time::Duration;

use protocol::legacy::{self as codec, MAX_LINK};
use serde::Serialize;

use super::unwrap::Unwrapper;
use crate::timing::{wire_time, Timing};
use crate::transport::{RxBuffer, Transport};
use crate::{BusError, BusResult, BusStats};

/// One position read.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
pub struct LinkReading {
    /// The link (1..=15).
    pub link: u8,
    /// The 16-bit count read (high byte from op 0, low byte from op 1).
    pub raw: u16,
    /// The count unwrapped into a continuous position (counts from the reset value 0x8000).
    pub position: i64,
    /// When the board latched the count, on the transport's clock: op 0's byte received, one
    /// byte time after it was sent. A cycle reads its links one after another, so each link's
    /// count is of its own moment.
    pub at: Duration,
}

/// What one read-then-write cycle over several links did.
#[derive(Debug)]
pub struct LegacyCycle {
    /// Per link in the order asked: the reading, or why it failed (that link was then
    /// stopped and resynchronised).
    pub readings: Vec<(u8, BusResult<LinkReading>)>,
    /// Length of the cycle on the transport's clock.
    pub duration: Duration,
}

/// Host side of the legacy bus, generic over the transport.
pub struct LegacyClient<T: Transport> {
    t: T,
    timing: Timing,
    read_timeout: Duration,
    rx: RxBuffer,
    stats: BusStats,
    unwrap: [Unwrapper; MAX_LINK as usize + 1],
}

impl<T: Transport> LegacyClient<T> {
    /// A client on `t`, with timeouts derived from its baud rate and latency.
    pub fn new(t: T) -> Self {
        let timing = Timing::for_baud(t.baud(), t.latency());
        let read_timeout = timing.deadline(1, 1, Duration::ZERO);
        LegacyClient {
            t,
            timing,
            read_timeout,
            rx: RxBuffer::default(),
            stats: BusStats::default(),
            unwrap: Default::default(),
        }
    }

    /// Sets the timeout of each one-byte read (command out, reply back).
    pub fn with_read_timeout(mut self, timeout: Duration) -> Self {
        self.read_timeout = timeout;
        self
    }

    /// The timeout of each one-byte read.
    pub fn read_timeout(&self) -> Duration {
        self.read_timeout
    }
    /// Statistics so far.
    pub fn stats(&self) -> &BusStats {
        &self.stats
    }
    /// The transport.
    pub fn transport(&self) -> &T {
        &self.t
    }
    /// The transport, mutably (e.g. to wait on its clock).
    pub fn transport_mut(&mut self) -> &mut T {
        &mut self.t
    }
    /// The timing the client derived.
    pub fn timing(&self) -> &Timing {
        &self.timing
    }

    fn check_link(&self, link: u8) -> BusResult<()> {
        if (1..=MAX_LINK).contains(&link) {
            Ok(())
        } else {
            Err(BusError::BadArgument {
                port: self.t.port().to_string(),
                link,
                reason: format!("legacy links are 1..={MAX_LINK}"),
            })
        }
    }

    fn send(&mut self, bytes: &[u8]) -> BusResult<()> {
        self.stats.requests += 1;
        self.stats.bytes_out += bytes.len() as u64;
        self.t.send(bytes)
    }

    /// Sends one read command and waits for its one-byte reply. At the end of a transaction
    /// (`last`), a further byte arriving back to back (within 1.25 byte times) is garbage: a
    /// board answering for another, or a wrong baud rate. (After the high byte of a position
    /// read such a byte would be taken for the low byte, and the real low byte then shows up
    /// as the extra one.)
    fn read_byte(&mut self, link: u8, cmd: u8, what: &'static str, last: bool) -> BusResult<u8> {
        if self.rx.pending() > 0 {
            self.stats.unexpected += 1;
        }
        self.rx.clear(&mut self.t)?;
        self.send(&[cmd])?;
        let deadline = self.t.now() + self.read_timeout;
        let Some(b) = self.rx.next(&mut self.t, deadline)? else {
            self.stats.timeouts += 1;
            return Err(BusError::Timeout {
                port: self.t.port().to_string(),
                link,
                what,
                timeout: self.read_timeout,
            });
        };
        self.stats.bytes_in += 1;
        let mut extra = 0;
        if last {
            let quiet = self.t.now() + wire_time(5, self.timing.baud) / 4;
            while self.rx.next(&mut self.t, quiet)?.is_some() {
                extra += 1;
            }
        }
        let line_errors = self.t.take_line_errors();
        if extra > 0 || line_errors > 0 {
            self.stats.bytes_in += extra;
            if line_errors > 0 {
                self.stats.collisions += 1;
            } else {
                self.stats.unexpected += 1;
            }
            return Err(BusError::Garbled {
                port: self.t.port().to_string(),
                link,
                what,
                detail: format!(
                    "{} bytes answered a one-byte read, {line_errors} with framing errors",
                    extra + 1
                ),
            });
        }
        self.stats.replies += 1;
        Ok(b)
    }

    /// The 16-bit count of `link`: op 0 (high byte, the board latches all 16 bits), then op 1
    /// (low byte from the latch). Not retried here: the caller's cycle recovers a failed link.
    pub fn read_raw(&mut self, link: u8) -> BusResult<u16> {
        self.check_link(link)?;
        let [hi_cmd, lo_cmd] = codec::encode_read_encoder(link);
        let hi = self.read_byte(link, hi_cmd, "read encoder high byte", false)?;
        let lo = self.read_byte(link, lo_cmd, "read encoder low byte", true)?;
        Ok(u16::from_be_bytes([hi, lo]))
    }

    /// Reads `link`'s count and unwraps it into a continuous position.
    pub fn read_encoder(&mut self, link: u8) -> BusResult<LinkReading> {
        let at = self.t.now() + wire_time(1, self.timing.baud);
        let raw = self.read_raw(link)?;
        let position = self.unwrap[link as usize].update(raw);
        Ok(LinkReading {
            link,
            raw,
            position,
            at,
        })
    }

    /// Writes a PWM command, clamped to ±900 as the reference PC does (no reply).
    pub fn write_pwm(&mut self, link: u8, value: i32) -> BusResult<()> {
        self.check_link(link)?;
        self.send(&codec::encode_pwm(link, value))
    }

    /// Presets `link`'s counter to `value` (no reply).
    pub fn preset_encoder(&mut self, link: u8, value: u16) -> BusResult<()> {
        self.check_link(link)?;
        self.send(&codec::encode_preset(link, value))?;
        self.unwrap[link as usize].preset(value, value as i64 - codec::ENCODER_RESET as i64);
        Ok(())
    }

    /// Zeroes `link`: presets the counter to its reset value 0x8000, i.e. position 0.
    pub fn zero(&mut self, link: u8) -> BusResult<()> {
        self.preset_encoder(link, codec::ENCODER_RESET)
    }

    /// ADRESH of `link` (current sense, top 8 bits of the 10-bit conversion).
    pub fn read_adc(&mut self, link: u8) -> BusResult<u8> {
        self.check_link(link)?;
        self.read_byte(link, codec::encode_read_adc(link), "read ADC", true)
    }

    /// Recovers `link` after a timeout or garbage: brings every parser back to "command"
    /// ([`codec::RESYNC`]), sets the link's PWM to 0, lets the line go quiet and drops what arrived,
    /// and rebases the link's unwrapper (the counter may have been preset by data taken for a
    /// command, so the next read continues from the last known position).
    pub fn recover(&mut self, link: u8) -> BusResult<()> {
        self.check_link(link)?;
        self.stats.resyncs += 1;
        self.send(&codec::RESYNC)?;
        self.send(&codec::encode_pwm(link, 0))?;
        let quiet =
            self.t.now() + wire_time(codec::RESYNC.len() + 3, self.timing.baud) + self.read_timeout;
        self.t.wait_until(quiet);
        self.rx.clear(&mut self.t)?;
        self.t.take_line_errors();
        self.unwrap[link as usize].rebase();
        Ok(())
    }

    /// Which links 1..=`max_link` answer an encoder read (one timeout per absent link).
    pub fn scan(&mut self, max_link: u8) -> BusResult<Vec<LinkReading>> {
        let mut found = Vec::new();
        for link in 1..=max_link.min(MAX_LINK) {
            match self.read_encoder(link) {
                Ok(r) => found.push(r),
                Err(e) if e.is_transient() => self.recover(link)?,
                Err(e) => return Err(e),
            }
        }
        Ok(found)
    }

    /// One control cycle as the reference ran it: read every link's encoder, then write its
    /// PWM. A link that fails is stopped (PWM 0) and resynchronised at once, and the cycle
    /// goes on with the others, so one silent board costs one timeout, not the bus.
    pub fn cycle(&mut self, commands: &[(u8, i32)]) -> BusResult<LegacyCycle> {
        let t0 = self.t.now();
        let mut readings = Vec::with_capacity(commands.len());
        for &(link, pwm) in commands {
            match self.read_encoder(link) {
                Ok(r) => {
                    self.write_pwm(link, pwm)?;
                    readings.push((link, Ok(r)));
                }
                Err(e) if e.is_transient() => {
                    self.recover(link)?;
                    readings.push((link, Err(e)));
                }
                Err(e) => return Err(e),
            }
        }
        let duration = self.t.now() - t0;
        self.stats.cycle(duration);
        Ok(LegacyCycle { readings, duration })
    }

    /// PWM 0 on every link in `links`, twice (idempotent; a byte lost the first time still
    /// stops the joint), each time after a resynchronisation so no parser is mid-command.
    pub fn stop(&mut self, links: &[u8]) -> BusResult<()> {
        for _ in 0..2 {
            self.send(&codec::RESYNC)?;
            for &l in links {
                self.write_pwm(l, 0)?;
            }
        }
        Ok(())
    }
}
