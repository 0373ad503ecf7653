//! A faithful model of an original PIC18F1220 joint board on the legacy bus (docs/reference.md §2).
//!
//! It follows the framing of every command with [`protocol::legacy::BoardParser`], answers
//! reads addressed to its link after a turnaround, latches all 16 bits on op 0 and answers
//! op 1 from the latch. PWM: CCPR1L:DC1B hold the 10-bit magnitude, PR2 = 0xC7 makes full duty
//! 800 counts, so magnitudes 800..900 saturate at 100 %. The encoder is the PIC's 16-bit
//! software counter (INT0 on encoder A), reset to 0x8000 and presettable. ADRESH is the top
//! byte of the left-justified 10-bit conversion of AN0 (current sense).
//!
//! The board core's own legacy mode ([`super::fw::FwBoard`]) is what a new board does in
//! place of a PIC; this model is the original, without the new board's improvements (gap
//! resynchronisation, watchdog), for testing the host against the worst case.
//!
//! Like the original firmware it has no watchdog and no timeout (the firmware in
//! `legacy-pic-asm/` adds a 100 ms command watchdog, on by default): a lost byte leaves its
//! parser out of step until the host resynchronises it (see the legacy client).

use joint_fw::board::legacy_pwm_to_duty;
use joint_fw::{CurrentSense, Encoder, HBridge, JointHardware};
use protocol::legacy::{BoardEvent, BoardParser, ENCODER_RESET};
use protocol::v2::ResetCause;

use super::board::SimBoard;
use super::joint::{JointHandle, SimHardware};

/// One simulated PIC board.
pub struct PicBoard {
    parser: BoardParser,
    joint: JointHandle,
    hw: SimHardware,
    /// Software counter = hardware count + offset (presettable, reset to 0x8000).
    offset: u16,
    latch: u16,
    pending: Option<(u64, u8)>,
    turnaround_ns: u64,
}

impl PicBoard {
    /// Time from the end of a read command to the start of the reply: the main loop polls the
    /// "command received" flag set by the receive interrupt, a few tens of instructions at
    /// 2 MIPS.
    pub const TURNAROUND_NS: u64 = 20_000;

    /// A board at `link` driving `joint`, encoder reset to 0x8000.
    pub fn new(link: u8, joint: JointHandle) -> Self {
        let mut hw = joint.hardware();
        let offset = ENCODER_RESET.wrapping_sub(hw.count());
        hw.set_duty(0);
        PicBoard {
            parser: BoardParser::new(link),
            joint,
            hw,
            offset,
            latch: 0,
            pending: None,
            turnaround_ns: Self::TURNAROUND_NS,
        }
    }

    fn count(&mut self) -> u16 {
        self.hw.count().wrapping_add(self.offset)
    }
}

impl SimBoard for PicBoard {
    fn address(&self) -> u8 {
        self.parser.link()
    }

    fn hears_other_boards(&self) -> bool {
        false
    }

    fn on_byte(&mut self, t_ns: u64, byte: u8, _framing_error: bool) {
        // The reference firmware reads RCREG without looking at FERR: a garbled byte is
        // taken as it is.
        self.hw.advance_to(t_ns / 1000);
        let reply = match self.parser.feed(byte) {
            None => None,
            Some(BoardEvent::ReadEncoderHigh) => {
                self.latch = self.count();
                Some((self.latch >> 8) as u8)
            }
            Some(BoardEvent::ReadEncoderLow) => Some((self.latch & 0xFF) as u8),
            // 12-bit current sense to ADRESH (top 8 of 10 bits, left-justified).
            Some(BoardEvent::ReadAdc) => Some((self.hw.read() >> 4) as u8),
            Some(BoardEvent::SetPwm(v)) => {
                self.hw.set_duty(legacy_pwm_to_duty(v));
                None
            }
            Some(BoardEvent::PresetEncoder(v)) => {
                self.offset = v.wrapping_sub(self.hw.count());
                None
            }
        };
        if let Some(b) = reply {
            self.pending = Some((t_ns + self.turnaround_ns, b));
        }
    }

    fn next_wake(&self) -> Option<u64> {
        self.pending.map(|(t, _)| t)
    }

    fn run_until(&mut self, t_ns: u64, tx: &mut Vec<u8>) {
        self.hw.advance_to(t_ns / 1000);
        if let Some((t, b)) = self.pending {
            if t <= t_ns {
                tx.push(b);
                self.pending = None;
            }
        }
    }

    fn joint(&self) -> &JointHandle {
        &self.joint
    }

    fn reset(&mut self, t_ns: u64, _cause: ResetCause) {
        // The PIC cannot tell why it reset: it just starts again (encoder at 0x8000, PWM 0).
        self.hw.advance_to(t_ns / 1000);
        let turnaround_ns = self.turnaround_ns;
        *self = PicBoard {
            turnaround_ns,
            ..PicBoard::new(self.parser.link(), self.joint.clone())
        };
    }
}
