//! The v2 client: scan/identify, read state, set duty, configure, clear faults, emergency
//! stop; the sync cycle is in `sync.rs`.
//!
//! Reads (identify, state, config) are retried a bounded number of times after a timeout or
//! a garbled reply. Commands are not: a lost `Ack` does not say whether the command was
//! carried out, so the caller decides (read the state back, or send the next cycle's
//! command). The emergency stop is the exception: it is idempotent, so it is sent three times.

use std::time::Duration;

use protocol::v2::{
    encode_frame, Address, Config, Decoder, Faults, Frame, FrameError, Identity, NackReason,
    Request, Response, State, MAX_ADDRESS,
};

use super::replies::{max_reply_len, reply_matches};
use crate::timing::{wire_time, Timing};
use crate::transport::{RxBuffer, Transport};
use crate::{BusError, BusResult, BusStats};

/// Host side of a v2 bus.
pub struct V2Client<T: Transport> {
    pub(super) t: T,
    pub(super) timing: Timing,
    pub(super) rx: RxBuffer,
    pub(super) decoder: Decoder,
    pub(super) stats: BusStats,
    /// The sync reply slot the boards use (`Config::sync_slot_us`, or derived from the baud).
    pub(super) slot: Duration,
    /// Whether `slot` was set explicitly (else it follows the reply delay).
    slot_explicit: bool,
    /// The boards' reply delay (`Config::reply_delay_us`): the least time before a reply starts.
    pub(super) reply_delay: Duration,
}

/// What one receive attempt produced.
pub(super) enum Rx {
    /// A valid frame.
    Frame(Frame),
    /// A frame that was dropped; `framing` = UART framing errors while it arrived.
    Bad(FrameError, u64),
    /// Nothing before the deadline.
    Timeout,
}

impl<T: Transport> V2Client<T> {
    /// A client on `t`, with deadlines derived from its baud rate and latency.
    pub fn new(t: T) -> Self {
        let timing = Timing::for_baud(t.baud(), t.latency());
        V2Client {
            slot: timing.sync_slot(),
            slot_explicit: false,
            reply_delay: timing.reply_delay(0),
            t,
            timing,
            rx: RxBuffer::default(),
            decoder: Decoder::new(),
            stats: BusStats::default(),
        }
    }

    /// Replaces the timing (margin, turnaround, latency, retries).
    pub fn with_timing(mut self, timing: Timing) -> Self {
        self.timing = timing;
        self
    }

    /// Sets the sync slot (when the boards are configured with a non-zero `sync_slot_us`).
    pub fn with_sync_slot(mut self, slot: Duration) -> Self {
        self.slot = slot;
        self.slot_explicit = true;
        self
    }

    /// Waits for boards configured with `reply_delay_us` (0 = one character time): every
    /// deadline allows for it, and a derived sync slot grows with it.
    pub fn with_reply_delay(mut self, reply_delay_us: u16) -> Self {
        self.reply_delay = self.timing.reply_delay(reply_delay_us);
        if !self.slot_explicit {
            self.slot = self.timing.sync_slot_with(self.reply_delay);
        }
        self
    }

    /// Statistics so far.
    pub fn stats(&self) -> &BusStats {
        &self.stats
    }
    /// The timing in use.
    pub fn timing(&self) -> &Timing {
        &self.timing
    }
    /// The transport.
    pub fn transport(&self) -> &T {
        &self.t
    }
    /// The transport, mutably (e.g. to wait on its clock).
    pub fn transport_mut(&mut self) -> &mut T {
        &mut self.t
    }

    pub(super) fn port(&self) -> String {
        self.t.port().to_string()
    }

    fn check_address(&self, addr: u8) -> BusResult<()> {
        if (1..=MAX_ADDRESS).contains(&addr) {
            Ok(())
        } else {
            Err(BusError::BadArgument {
                port: self.port(),
                link: addr,
                reason: format!("board addresses are 1..={MAX_ADDRESS}"),
            })
        }
    }

    /// Drops stale input, sends `msg` to `to`; returns the frame's length on the wire.
    pub(super) fn send(&mut self, to: Address, msg: Request) -> BusResult<usize> {
        if self.rx.pending() > 0 {
            self.stats.unexpected += 1;
        }
        self.rx.clear(&mut self.t)?;
        self.decoder.reset();
        self.t.take_line_errors();
        let wire =
            encode_frame(&Frame::Request { to, msg }).map_err(|e| BusError::BadArgument {
                port: self.port(),
                link: to.raw(),
                reason: format!("cannot encode: {e:?}"),
            })?;
        self.stats.requests += 1;
        self.stats.bytes_out += wire.len() as u64;
        self.t.send(&wire)?;
        Ok(wire.len())
    }

    /// Receives the next frame before `deadline`, counting what is dropped.
    pub(super) fn receive(&mut self, deadline: Duration) -> BusResult<Rx> {
        while let Some(b) = self.rx.next(&mut self.t, deadline)? {
            self.stats.bytes_in += 1;
            if let Some(result) = self.decoder.feed(b) {
                let framing = self.t.take_line_errors();
                return Ok(match result {
                    Ok(f) => Rx::Frame(f),
                    Err(e) => {
                        self.count_error(&e, framing);
                        Rx::Bad(e, framing)
                    }
                });
            }
        }
        Ok(Rx::Timeout)
    }

    /// Counts a dropped frame; two or more framing errors inside one frame are taken as two
    /// talkers at once (a line-noise bit error gives an isolated one).
    fn count_error(&mut self, e: &FrameError, framing: u64) {
        match e {
            FrameError::Crc => self.stats.crc_errors += 1,
            FrameError::Cobs | FrameError::TooShort | FrameError::TooLong => {
                self.stats.framing_errors += 1
            }
            FrameError::Version(_)
            | FrameError::Header(_)
            | FrameError::Message
            | FrameError::UnknownRequest { .. } => self.stats.message_errors += 1,
        }
        if framing >= 2 {
            self.stats.collisions += 1;
        }
    }

    /// One request to one board and its reply, no retry.
    fn transact(&mut self, addr: u8, msg: Request, what: &'static str) -> BusResult<Response> {
        self.check_address(addr)?;
        let reply_len = max_reply_len(&msg);
        let out = self.send(Address::Board(addr), msg.clone())?;
        // From when the request was handed to the port, as the legacy client does: a clock
        // read before the send would count whatever delayed the send (a paced mock port
        // running its boards up to the wall clock, a preempted host) against the reply.
        let timeout = self.timing.deadline(out, reply_len, self.reply_delay);
        let deadline = self.t.now() + timeout;
        loop {
            match self.receive(deadline)? {
                Rx::Timeout => {
                    self.stats.timeouts += 1;
                    return Err(BusError::Timeout {
                        port: self.port(),
                        link: addr,
                        what,
                        timeout,
                    });
                }
                Rx::Bad(e, framing) => {
                    return Err(BusError::Garbled {
                        port: self.port(),
                        link: addr,
                        what,
                        detail: format!("frame dropped ({e:?}, {framing} UART framing errors)"),
                    })
                }
                Rx::Frame(Frame::Response { from, msg: reply })
                    if from == addr && reply_matches(&msg, &reply) =>
                {
                    self.stats.replies += 1;
                    self.finish_unicast(addr)?;
                    if let Response::Nack {
                        reason: NackReason::Unsupported,
                        ..
                    } = reply
                    {
                        // Not transient: asking again gets the same answer.
                        self.stats.refused += 1;
                        return Err(BusError::Unsupported {
                            port: self.port(),
                            link: addr,
                            what,
                        });
                    }
                    return Ok(reply);
                }
                Rx::Frame(_) => self.stats.unexpected += 1,
            }
        }
    }

    /// After the awaited reply, a second frame within a byte time or two is another board
    /// answering on the same address: a collision (reported, the first reply is kept).
    fn finish_unicast(&mut self, addr: u8) -> BusResult<()> {
        if self.rx.pending() > 0 {
            self.stats.collisions += 1;
            return Err(BusError::Garbled {
                port: self.port(),
                link: addr,
                what: "reply",
                detail: "more bytes after the reply: two boards on one address?".into(),
            });
        }
        Ok(())
    }

    /// A read: [`Self::transact`] retried up to `read_retries` times after a timeout or a
    /// garbled reply.
    fn read(&mut self, addr: u8, msg: Request, what: &'static str) -> BusResult<Response> {
        let mut attempt = 0;
        loop {
            match self.transact(addr, msg.clone(), what) {
                Err(e) if e.is_transient() && attempt < self.timing.read_retries => {
                    attempt += 1;
                    self.stats.retries += 1;
                    // Let a late or overlapping reply finish before asking again.
                    let settle = self.t.now() + wire_time(max_reply_len(&msg), self.timing.baud);
                    self.t.wait_until(settle);
                }
                r => return r,
            }
        }
    }

    fn unexpected(&self, addr: u8, what: &'static str, got: &Response) -> BusError {
        BusError::Garbled {
            port: self.port(),
            link: addr,
            what,
            detail: format!("unexpected reply {got:?}"),
        }
    }

    fn ack(&mut self, addr: u8, what: &'static str, r: Response) -> BusResult<Faults> {
        match r {
            Response::Ack { faults } => Ok(faults),
            Response::Nack { reason, faults } => {
                self.stats.refused += 1;
                Err(BusError::Refused {
                    port: self.port(),
                    link: addr,
                    what,
                    reason: format!("{reason:?} (faults {:#04x})", faults.0),
                })
            }
            other => Err(self.unexpected(addr, what, &other)),
        }
    }

    /// Who is at `addr`.
    pub fn identify(&mut self, addr: u8) -> BusResult<Identity> {
        match self.read(addr, Request::Identify, "Identify")? {
            Response::Identity(id) => Ok(id),
            other => Err(self.unexpected(addr, "Identify", &other)),
        }
    }

    /// Every board that answers `Identify` at addresses 1..=`max_addr` (one timeout and its
    /// retries per empty address). A garbled answer is an error naming the address.
    pub fn scan(&mut self, max_addr: u8) -> BusResult<Vec<Identity>> {
        let mut found = Vec::new();
        for addr in 1..=max_addr.min(MAX_ADDRESS) {
            match self.identify(addr) {
                Ok(id) => found.push(id),
                Err(BusError::Timeout { .. }) => {}
                Err(e) => return Err(e),
            }
        }
        Ok(found)
    }

    /// The full state of `addr`.
    pub fn state(&mut self, addr: u8) -> BusResult<State> {
        match self.read(addr, Request::GetState, "GetState")? {
            Response::State(s) => Ok(s),
            other => Err(self.unexpected(addr, "GetState", &other)),
        }
    }

    /// The configuration of `addr`.
    pub fn config(&mut self, addr: u8) -> BusResult<Config> {
        match self.read(addr, Request::GetConfig, "GetConfig")? {
            Response::Config(c) => Ok(c),
            other => Err(self.unexpected(addr, "GetConfig", &other)),
        }
    }

    /// Drives `addr` at `duty` (±1000). Not retried (see the module doc).
    pub fn set_duty(&mut self, addr: u8, duty: i16) -> BusResult<Faults> {
        let r = self.transact(addr, Request::SetDuty { duty }, "SetDuty")?;
        self.ack(addr, "SetDuty", r)
    }

    /// Presets the 32-bit position of `addr` (0 zeroes it).
    pub fn set_position(&mut self, addr: u8, counts: i32) -> BusResult<Faults> {
        let r = self.transact(addr, Request::SetPosition { counts }, "SetPosition")?;
        self.ack(addr, "SetPosition", r)
    }

    /// Replaces the configuration of `addr`; a refused config leaves the old one.
    pub fn configure(&mut self, addr: u8, config: Config) -> BusResult<Faults> {
        let r = self.transact(addr, Request::Configure(config), "Configure")?;
        self.ack(addr, "Configure", r)
    }

    /// Sets the watchdog of `addr` to `ms`, keeping the rest of its configuration: the first
    /// thing a host does, so that if it dies the joint stops within `ms`.
    pub fn arm_watchdog(&mut self, addr: u8, ms: u16) -> BusResult<Faults> {
        let mut c = self.config(addr)?;
        c.watchdog_ms = ms;
        self.configure(addr, c)
    }

    /// Clears the latched faults of `addr`.
    pub fn clear_faults(&mut self, addr: u8) -> BusResult<Faults> {
        let r = self.transact(addr, Request::ClearFaults, "ClearFaults")?;
        self.ack(addr, "ClearFaults", r)
    }

    /// Broadcast emergency stop: every board sets duty 0 and latches the fault. Sent three
    /// times (idempotent, and unanswered, so repetition is the only protection against a
    /// corrupted frame); returns once the last copy has left the wire.
    pub fn estop(&mut self) -> BusResult<()> {
        let mut bytes = 0;
        for _ in 0..3 {
            bytes += self.send(Address::Broadcast, Request::EmergencyStop)?;
        }
        let done = self.t.now() + wire_time(bytes, self.timing.baud);
        self.t.wait_until(done);
        Ok(())
    }
}
