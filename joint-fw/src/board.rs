//! The board: a v2 multi-drop slave (or a legacy PIC board) around one joint.
//!
//! Three entry points, all taking the time in microseconds since reset:
//! - [`Board::on_rx_byte`] for every byte heard on the bus (the UART receive interrupt),
//! - [`Board::tick`], the control tick (≥ 1 kHz, [`TICK_HZ`]): samples the encoder, estimates
//!   velocity, runs the watchdog and the limits and writes the H-bridge,
//! - [`Board::poll_tx`], which hands out the next reply byte only when the board may speak
//!   (addressed, or its sync slot has come; see [`crate::tx`]).
//!
//! Behaviour follows `protocol/PROTOCOL.md` "Board behaviour".

use protocol::legacy::{BoardEvent, BoardParser};
use protocol::v2::{
    encode_frame, Address, Config, Decoder, ErrorCounters, Faults, Frame, FrameError, Identity,
    NackReason, Request, ResetCause, Response, State, SyncState, PROTOCOL_VERSION,
};

use crate::extend::Extender;
use crate::hw::JointHardware;
use crate::settings::{Mode, Settings};
use crate::tx::{Release, TxQueue};
use crate::velocity::VelocityEstimator;

/// Control-tick rate the binaries run [`Board::tick`] at.
pub const TICK_HZ: u32 = 1_000;

/// Firmware version reported by `Identify` (this crate's version).
pub const FIRMWARE_VERSION: [u8; 3] = [
    parse_u8(env!("CARGO_PKG_VERSION_MAJOR")),
    parse_u8(env!("CARGO_PKG_VERSION_MINOR")),
    parse_u8(env!("CARGO_PKG_VERSION_PATCH")),
];

const fn parse_u8(s: &str) -> u8 {
    let b = s.as_bytes();
    let mut i = 0;
    let mut v: u32 = 0;
    while i < b.len() {
        v = v * 10 + (b[i] - b'0') as u32;
        i += 1;
    }
    if v > 255 {
        255
    } else {
        v as u8
    }
}

/// Bytes of the longest sync reply (`Response::Sync` with a 5-byte position varint, framed).
pub const SYNC_REPLY_MAX_BYTES: u32 = 12;

/// Extra time per slot on top of the reply's wire time (PROTOCOL.md: + 20 µs), for the
/// turn-around of the line drivers.
pub const SLOT_GUARD_US: u64 = 20;

/// Legacy PWM magnitude that is 100 % duty: the PIC's 10-bit CCP1 duty against
/// PR2 = 0xC7 (4 × 200 = 800 counts per period, docs/reference.md §2). Commands up to the host's
/// clamp of 900 saturate at full duty, as they did on the PIC.
pub const LEGACY_PWM_FULL: i32 = 800;

/// Inter-byte gap (µs) after which a legacy board abandons a half-received transaction
/// ([`BoardParser::resync`]): 2 ms is over 20 byte times at 115200 baud, far longer than any
/// host leaves between the bytes of one command, and far shorter than its 500 ms timeout.
pub const LEGACY_RESYNC_GAP_US: u64 = 2_000;

/// Identity facts known at start-up (from the MCU).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct BoardInfo {
    /// Unique id (e.g. a hash of the STM32's 96-bit UID).
    pub board_id: u32,
    /// Why the MCU last reset.
    pub reset_cause: ResetCause,
}

/// Silence (µs) after which a v2 board drops a partly received frame and counts it as a
/// length error, so a truncated frame costs only itself: the next frame is decoded on its own
/// even without a leading 0x00. 5 ms is far longer than any pause inside a frame a host
/// sends in one write (USB-serial adapters add about 1 ms), and far shorter than a cycle.
/// [`Board::set_rx_resync_gap_us`] changes it (the QEMU build uses a longer one: an emulator
/// sharing a loaded host can stall between two bytes of one frame).
pub const RX_RESYNC_GAP_US: u64 = 5_000;

enum Protocol {
    V2 {
        decoder: Decoder,
        last_rx_us: u64,
    },
    Legacy {
        parser: BoardParser,
        /// The 16 bits latched by op 0 for op 1 (the two halves never tear).
        latch: u16,
        shared_pair: bool,
        last_rx_us: u64,
    },
}

/// One joint board. `J` is its hardware ([`crate::hw::Parts`] on the MCU,
/// [`crate::sim::SimJoint`] under QEMU and on the host's mock bus).
pub struct Board<J: JointHardware> {
    hw: J,
    settings: Settings,
    info: BoardInfo,
    cfg: Config,
    proto: Protocol,
    tx: TxQueue,
    ext: Extender,
    /// position = offset + sign × extended count (sign = −1 with `invert`).
    offset: i32,
    position: i32,
    velocity: VelocityEstimator,
    commanded: i16,
    applied: i16,
    /// The brake output as last written ([`Board::brake_released`]).
    brake_released: bool,
    adc: u16,
    faults: Faults,
    errors: ErrorCounters,
    /// Time of the last motion command to this board ([`feeds_watchdog`]); `None` until the
    /// first one after reset or a trip (the watchdog is armed by the first command).
    last_feed_us: Option<u64>,
    rx_gap_us: u64,
    /// `now_us` at construction: uptime counts from here (the mock bus resets a board in the
    /// middle of its shared clock).
    boot_us: u64,
}

impl<J: JointHardware> Board<J> {
    /// A board with default [`Config`], duty 0, brake engaged and, in v2 mode,
    /// [`Faults::UNCONFIGURED`] latched until a host configures it. In legacy mode the
    /// position starts at [`protocol::legacy::ENCODER_RESET`] (0x8000), like a PIC board after
    /// reset.
    pub fn new(mut hw: J, settings: Settings, info: BoardInfo, now_us: u64) -> Self {
        hw.advance_to(now_us);
        hw.set_duty(0);
        // Power-up: braked until the first drive (the coil may have been left energised by
        // firmware that reset while driving).
        hw.set_brake_released(false);
        let raw = hw.count();
        let (proto, position) = match settings.mode {
            Mode::V2 => (
                Protocol::V2 {
                    decoder: Decoder::new(),
                    last_rx_us: now_us,
                },
                0,
            ),
            Mode::Legacy { shared_pair } => {
                let p = BoardParser::new(settings.address);
                (
                    Protocol::Legacy {
                        parser: if shared_pair { p.hearing_replies() } else { p },
                        latch: 0,
                        shared_pair,
                        last_rx_us: now_us,
                    },
                    protocol::legacy::ENCODER_RESET as i32,
                )
            }
        };
        Board {
            hw,
            settings,
            info,
            cfg: Config::default(),
            proto,
            tx: TxQueue::new(),
            ext: Extender::new(raw),
            offset: position,
            position,
            velocity: VelocityEstimator::new(),
            commanded: 0,
            applied: 0,
            brake_released: false,
            adc: 0,
            // A v2 board does not drive until a host has configured it, so a board that reset
            // in the middle of a run (its configuration and limits lost) stays stopped and
            // says so in every reply. The PIC protocol has no Configure: no latch.
            faults: match settings.mode {
                Mode::V2 => Faults::UNCONFIGURED,
                Mode::Legacy { .. } => Faults::NONE,
            },
            errors: ErrorCounters::default(),
            last_feed_us: None,
            rx_gap_us: match settings.mode {
                Mode::V2 => RX_RESYNC_GAP_US,
                Mode::Legacy { .. } => LEGACY_RESYNC_GAP_US,
            },
            boot_us: now_us,
        }
    }

    /// Sets the silence after which a partly received v2 frame is dropped, or a legacy board
    /// stops waiting for the rest of a transaction (defaults [`RX_RESYNC_GAP_US`] and
    /// [`LEGACY_RESYNC_GAP_US`]).
    pub fn set_rx_resync_gap_us(&mut self, gap_us: u64) {
        self.rx_gap_us = gap_us;
    }

    // ----- accessors -------------------------------------------------------------------

    /// The hardware (e.g. to read the simulated rotor).
    pub fn hardware(&self) -> &J {
        &self.hw
    }
    /// The hardware, mutably (e.g. to load the simulated joint).
    pub fn hardware_mut(&mut self) -> &mut J {
        &mut self.hw
    }
    /// Address, mode, baud rate.
    pub fn settings(&self) -> &Settings {
        &self.settings
    }
    /// The bus configuration in force.
    pub fn config(&self) -> &Config {
        &self.cfg
    }
    /// Position at the last sample, counts (32-bit).
    pub fn position(&self) -> i32 {
        self.position
    }
    /// Velocity estimate, counts/s.
    pub fn velocity(&self) -> i32 {
        self.velocity.velocity()
    }
    /// Duty applied now (after limits and faults, before inversion).
    pub fn applied_duty(&self) -> i16 {
        self.applied
    }
    /// Whether the brake output is energised (brake released). Only while the board drives
    /// the joint: a non-zero applied duty with no fault latched, on a joint configured with a
    /// brake ([`Config::brake`]). Engaged at construction (power-up, reset) and at once on a
    /// stop (duty 0, a soft limit holding the duty at 0), a fault, the watchdog or an
    /// emergency stop: the same call that writes duty 0 to the bridge engages it.
    pub fn brake_released(&self) -> bool {
        self.brake_released
    }
    /// Fault and status bits.
    pub fn faults(&self) -> Faults {
        self.faults
    }
    /// Dropped frames and watchdog trips.
    pub fn errors(&self) -> &ErrorCounters {
        &self.errors
    }

    /// Length of one sync reply slot (µs): `sync_slot_us`, or with 0 the wire time of a
    /// 12-byte reply at the board's baud rate plus the reply delay plus 20 µs (PROTOCOL.md
    /// "Sync slots"): a chained reply starts one reply delay after the one before it ends, so
    /// the slot holds both and the deadline of the next slot never cuts into it.
    pub fn slot_us(&self) -> u64 {
        if self.cfg.sync_slot_us != 0 {
            self.cfg.sync_slot_us as u64
        } else {
            let ns = protocol::v2::byte_time_ns(self.settings.baud) * SYNC_REPLY_MAX_BYTES as u64;
            ns.div_ceil(1000) + self.reply_delay_us() + SLOT_GUARD_US
        }
    }

    /// Least time (µs) from the end of a request, or of the previous board's sync reply, to
    /// this board's first reply byte: [`Config::reply_delay_us`], and never less than one
    /// character time at the board's baud rate, so that a slow RS-485 adapter (or the board
    /// before) has turned its driver off. Legacy mode keeps the PIC board's timing: 0.
    pub fn reply_delay_us(&self) -> u64 {
        match self.settings.mode {
            Mode::V2 => {
                let char_us = protocol::v2::byte_time_ns(self.settings.baud).div_ceil(1000);
                char_us.max(self.cfg.reply_delay_us as u64)
            }
            Mode::Legacy { .. } => 0,
        }
    }

    // ----- transmit side ---------------------------------------------------------------

    /// The next byte to transmit, or `None` if the board must stay silent at `now_us`.
    /// Call whenever the UART can take a byte; a board with a reply waiting for its slot
    /// returns `None` until the slot comes.
    pub fn poll_tx(&mut self, now_us: u64) -> Option<u8> {
        let b = self.tx.poll(now_us)?;
        if let Protocol::Legacy {
            parser,
            shared_pair: true,
            ..
        } = &mut self.proto
        {
            // On a shared pair every board skips every reply byte; the receiver is off while
            // this board drives the line, so it accounts for its own reply here.
            parser.feed(b);
        }
        Some(b)
    }

    /// Earliest time [`Board::poll_tx`] may return a byte (`None`: nothing to send). For event
    /// loops (the mock bus) and for arming a timer on the MCU.
    pub fn tx_ready_at(&self) -> Option<u64> {
        self.tx.ready_at()
    }

    /// Whether a reply is being transmitted: the RS-485 driver-enable pin must be high while
    /// this is true and until the UART's last stop bit has left (transmission complete).
    pub fn driver_enable(&self) -> bool {
        self.tx.sending()
    }

    /// When the queued reply may start (for tests and diagnostics).
    pub fn tx_release(&self) -> Release {
        self.tx.release()
    }

    // ----- receive side ----------------------------------------------------------------

    /// One byte heard on the bus at `now_us` (from the host or another board).
    pub fn on_rx_byte(&mut self, byte: u8, now_us: u64) {
        match &mut self.proto {
            Protocol::V2 {
                decoder,
                last_rx_us,
            } => {
                if !decoder.is_idle() && now_us.saturating_sub(*last_rx_us) > self.rx_gap_us {
                    decoder.reset();
                    self.errors.record(&FrameError::TooShort);
                }
                *last_rx_us = now_us;
                match decoder.feed(byte) {
                    None => {}
                    Some(Err(e)) => {
                        self.errors.record(&e);
                        if let FrameError::UnknownRequest { to, .. } = e {
                            self.on_unknown_request(to, now_us);
                        }
                    }
                    Some(Ok(frame)) => self.on_frame(frame, now_us),
                }
            }
            Protocol::Legacy {
                parser, last_rx_us, ..
            } => {
                if !parser.at_command() && now_us.saturating_sub(*last_rx_us) > self.rx_gap_us {
                    parser.resync();
                }
                *last_rx_us = now_us;
                if let Some(ev) = parser.feed(byte) {
                    self.on_legacy(ev, now_us);
                }
            }
        }
    }

    fn on_frame(&mut self, frame: Frame, now_us: u64) {
        let own = self.settings.address;
        match frame {
            Frame::Response { from, .. } => {
                let at = now_us + self.reply_delay_us();
                self.tx.heard_reply_from(from, at)
            }
            Frame::Request { to, msg } => {
                // Any new request means the host has moved on: a reply not yet started is
                // stale (it will not be asked for again, and must not collide with the next).
                self.tx.cancel_pending();
                if !to.includes(own) {
                    return;
                }
                if let Request::Sync(sync) = &msg {
                    let slot = own as usize - 1;
                    let Some(&duty) = sync.duties.get(slot) else {
                        return; // not named: not fed, no reply
                    };
                    self.feed(now_us);
                    if !self.faults.latched() {
                        self.commanded = duty;
                    }
                    self.sample(now_us);
                    self.update_output();
                    let reply = Response::Sync(SyncState {
                        position: self.position,
                        faults: self.faults,
                    });
                    let start = now_us + self.reply_delay_us();
                    let release = if slot == 0 {
                        Release::At(start)
                    } else {
                        Release::AfterBoard {
                            prev: own - 1,
                            deadline_us: start + slot as u64 * self.slot_us(),
                        }
                    };
                    self.queue_reply(&reply, release);
                    return;
                }
                if feeds_watchdog(&msg) || (restarts_watchdog(&msg) && self.last_feed_us.is_some())
                {
                    self.feed(now_us);
                }
                let reply = self.execute(msg, now_us);
                if to == Address::Board(own) {
                    let at = now_us + self.reply_delay_us();
                    self.queue_reply(&reply, Release::At(at));
                }
            }
        }
    }

    /// A request of a newer protocol: the host has moved on (a pending reply is stale, as for
    /// any request), and if it asked this board alone it learns at once that the board cannot
    /// do it, instead of waiting for a timeout. Broadcasts stay unanswered. It sets no motion,
    /// so it does not feed the watchdog.
    fn on_unknown_request(&mut self, to: Address, now_us: u64) {
        self.tx.cancel_pending();
        if to == Address::Board(self.settings.address) {
            let reply = Response::Nack {
                reason: NackReason::Unsupported,
                faults: self.faults,
            };
            let at = now_us + self.reply_delay_us();
            self.queue_reply(&reply, Release::At(at));
        }
    }

    /// Carries out a request addressed to this board (or broadcast) and returns the reply.
    fn execute(&mut self, msg: Request, now_us: u64) -> Response {
        let ack = |s: &Self| Response::Ack { faults: s.faults };
        match msg {
            Request::Identify => Response::Identity(Identity {
                firmware: FIRMWARE_VERSION,
                protocol: PROTOCOL_VERSION,
                board_id: self.info.board_id,
                address: self.settings.address,
                uptime_ms: (now_us.saturating_sub(self.boot_us) / 1000) as u32,
                reset_cause: self.info.reset_cause,
            }),
            Request::GetState => {
                self.sample(now_us);
                Response::State(State {
                    position: self.position,
                    velocity: self.velocity.velocity(),
                    duty: self.applied,
                    adc: self.adc,
                    faults: self.faults,
                    errors: self.errors,
                })
            }
            Request::SetDuty { duty } => {
                if self.faults.latched() {
                    return Response::Nack {
                        reason: NackReason::FaultLatched,
                        faults: self.faults,
                    };
                }
                self.commanded = duty;
                self.sample(now_us);
                self.update_output();
                ack(self)
            }
            Request::SetPosition { counts } => {
                self.sample(now_us);
                self.offset = counts.wrapping_sub(self.sign().wrapping_mul(self.ext.count()));
                self.position = counts;
                self.velocity.reset();
                self.update_output();
                ack(self)
            }
            Request::Configure(c) => {
                if c.validate().is_err() {
                    return Response::Nack {
                        reason: NackReason::InvalidConfig,
                        faults: self.faults,
                    };
                }
                self.sample(now_us);
                self.cfg = c;
                self.faults.remove(Faults::UNCONFIGURED);
                // Keep the position continuous when the direction is inverted.
                self.offset = self
                    .position
                    .wrapping_sub(self.sign().wrapping_mul(self.ext.count()));
                self.update_output();
                ack(self)
            }
            Request::GetConfig => Response::Config(self.cfg),
            Request::ClearFaults => {
                self.faults.remove(Faults::CLEARABLE);
                // A stale command must not resume by itself after a stop.
                self.commanded = 0;
                self.update_output();
                ack(self)
            }
            Request::EmergencyStop => {
                self.latch(Faults::ESTOP);
                ack(self)
            }
            // Handled in `on_frame`; unreachable here but answered sensibly.
            Request::Sync(_) => ack(self),
        }
    }

    fn queue_reply(&mut self, msg: &Response, release: Release) {
        let frame = Frame::Response {
            from: self.settings.address,
            msg: msg.clone(),
        };
        // Cannot fail: the address was checked at start-up and every response fits.
        if let Ok(wire) = encode_frame(&frame) {
            self.tx.queue(&wire, release);
        }
    }

    fn on_legacy(&mut self, ev: BoardEvent, now_us: u64) {
        // As in v2, only the commands feed the watchdog, not the reads.
        if matches!(ev, BoardEvent::SetPwm(_) | BoardEvent::PresetEncoder(_)) {
            self.feed(now_us);
        }
        match ev {
            BoardEvent::ReadEncoderHigh => {
                self.sample(now_us);
                let v = self.position as u16;
                if let Protocol::Legacy { latch, .. } = &mut self.proto {
                    *latch = v;
                }
                self.tx.queue(&[(v >> 8) as u8], Release::At(now_us));
            }
            BoardEvent::ReadEncoderLow => {
                let v = match &self.proto {
                    Protocol::Legacy { latch, .. } => *latch,
                    Protocol::V2 { .. } => 0,
                };
                self.tx.queue(&[v as u8], Release::At(now_us));
            }
            BoardEvent::ReadAdc => {
                self.sample(now_us);
                // ADRESH of the PIC's left-justified 10-bit result: the top 8 of our 12 bits.
                self.tx.queue(&[(self.adc >> 4) as u8], Release::At(now_us));
            }
            BoardEvent::SetPwm(v) => {
                self.commanded = legacy_pwm_to_duty(v);
                self.sample(now_us);
                self.update_output();
            }
            BoardEvent::PresetEncoder(v) => {
                self.sample(now_us);
                self.offset = (v as i32).wrapping_sub(self.sign().wrapping_mul(self.ext.count()));
                self.position = v as i32;
                self.velocity.reset();
            }
        }
    }

    // ----- control tick ----------------------------------------------------------------

    /// The control tick: call at [`TICK_HZ`] (or faster). Samples the encoder and the ADC,
    /// updates the velocity estimate, trips the watchdog (so a joint stops within the
    /// watchdog period plus one tick), latches over-current and driver faults, and writes
    /// the duty after limits.
    pub fn tick(&mut self, now_us: u64) {
        self.sample(now_us);
        self.velocity.update(now_us, self.position);
        if self.cfg.adc_trip != 0 && self.adc >= self.cfg.adc_trip {
            self.latch(Faults::OVERCURRENT);
        }
        if self.hw.driver_fault() {
            self.latch(Faults::DRIVER);
        }
        if let Some(fed) = self.last_feed_us {
            let period = self.cfg.watchdog_ms as u64 * 1000;
            if now_us.saturating_sub(fed) >= period {
                self.errors.watchdog_trips = self.errors.watchdog_trips.saturating_add(1);
                self.last_feed_us = None; // re-armed by the next command
                match self.settings.mode {
                    Mode::V2 => self.latch(Faults::WATCHDOG),
                    // The PIC protocol cannot clear faults: stop, and let the next PWM command
                    // drive again (the bit shows in the counters only).
                    Mode::Legacy { .. } => self.commanded = 0,
                }
            }
        }
        self.update_output();
    }

    fn feed(&mut self, now_us: u64) {
        self.last_feed_us = Some(now_us);
    }

    fn latch(&mut self, f: Faults) {
        self.faults.insert(f);
        self.commanded = 0;
        self.update_output();
    }

    fn sign(&self) -> i32 {
        if self.cfg.invert {
            -1
        } else {
            1
        }
    }

    /// Reads encoder and ADC at `now_us`.
    fn sample(&mut self, now_us: u64) {
        self.hw.advance_to(now_us);
        let ext = self.ext.update(self.hw.count());
        self.position = self.offset.wrapping_add(self.sign().wrapping_mul(ext));
        self.adc = self.hw.read();
    }

    /// Applies faults, the duty limit and the soft limits to the commanded duty and writes
    /// the bridge.
    fn update_output(&mut self) {
        self.faults
            .remove(Faults::AT_MIN_LIMIT | Faults::AT_MAX_LIMIT | Faults::DUTY_CLAMPED);
        let mut d = if self.faults.latched() {
            0
        } else {
            self.commanded
        };
        let limit = self.cfg.duty_limit;
        if d > limit || d < -limit {
            d = if d > 0 { limit } else { -limit };
            self.faults.insert(Faults::DUTY_CLAMPED);
        }
        if self.cfg.limits_enabled {
            if self.position <= self.cfg.position_min {
                self.faults.insert(Faults::AT_MIN_LIMIT);
                d = d.max(0);
            }
            if self.position >= self.cfg.position_max {
                self.faults.insert(Faults::AT_MAX_LIMIT);
                d = d.min(0);
            }
        }
        self.applied = d;
        self.hw.set_duty(if self.cfg.invert {
            d.saturating_neg()
        } else {
            d
        });
        // Written every time, like the duty, so the pin is refreshed at the tick rate.
        self.brake_released = self.cfg.brake && d != 0 && !self.faults.latched();
        self.hw.set_brake_released(self.brake_released);
    }
}

/// Whether `msg` feeds (and arms) the watchdog: only requests that set motion, so that a
/// monitor polling `GetState` (or a scan, or a configuration tool) can never keep a stale duty
/// alive after the host that commanded it stopped. A `Sync` feeds the boards it names
/// (handled with the sync itself). Configure and EmergencyStop neither feed nor disarm it.
pub fn feeds_watchdog(msg: &Request) -> bool {
    matches!(
        msg,
        Request::SetDuty { .. } | Request::SetPosition { .. } | Request::Sync(_)
    )
}

/// Whether `msg` restarts an armed watchdog's period without arming a disarmed one:
/// `ClearFaults`. A host's start-up clears faults right before its first sync, so a watchdog
/// armed by an earlier `SetPosition` must not run out in between; but an operator clearing a
/// tripped board (`vservo bus clear`) must not arm it either, or it trips again one period
/// later and the board is latched once more before anything drives it. It zeroes the duty, so
/// it can never keep a duty alive.
pub fn restarts_watchdog(msg: &Request) -> bool {
    matches!(msg, Request::ClearFaults)
}

/// The duty (‰) of a legacy PWM value: magnitude over [`LEGACY_PWM_FULL`], saturating.
pub fn legacy_pwm_to_duty(v: i16) -> i16 {
    let d = (v as i32 * 1000 / LEGACY_PWM_FULL).clamp(-1000, 1000);
    d as i16
}
