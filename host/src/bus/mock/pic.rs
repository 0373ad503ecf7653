//! A faithful model of an original PIC18F1220 joint board on the legacy bus (thesis-facts §2).
//!
//! It follows the framing of every command with [`protocol::legacy::BoardParser`], answers
//! reads addressed to its link after a turnaround, latches all 16 bits on op 0 and answers
//! op 1 from the latch. PWM: CCPR1L:DC1B hold the 10-bit magnitude, PR2 = 0xC7 makes full duty
//! 800 counts, so magnitudes 800..900 saturate at 100 %. The encoder is the PIC's 16-bit
//! software counter (INT0 on encoder A), reset to 0x8000 and presettable. ADRESH is the top
//! byte of the left-justified 10-bit conversion of AN0 (current sense).
//!
//! Like the real board it has no watchdog and no timeout: a lost byte leaves its parser out
//! of step until the host resynchronises it (see the legacy client).

use protocol::legacy::{BoardEvent, BoardParser, ENCODER_RESET};

use super::board::{JointHandle, SimBoard};

/// PWM magnitude of 100 % duty: (PR2 + 1) × 4 with PR2 = 0xC7.
pub const PIC_FULL_DUTY: i32 = 800;

/// One simulated PIC board.
pub struct PicBoard {
    parser: BoardParser,
    joint: JointHandle,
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
        joint.lock().joint.preset_count(ENCODER_RESET);
        PicBoard {
            parser: BoardParser::new(link),
            joint,
            latch: 0,
            pending: None,
            turnaround_ns: Self::TURNAROUND_NS,
        }
    }

    /// Duty (±1000) of a signed 10-bit PWM value.
    pub fn duty_of_pwm(pwm: i16) -> i16 {
        let mag = (pwm.unsigned_abs() as i32).min(PIC_FULL_DUTY);
        (mag * 1000 / PIC_FULL_DUTY * pwm.signum() as i32) as i16
    }
}

impl SimBoard for PicBoard {
    fn address(&self) -> u8 {
        self.parser.link()
    }

    fn on_byte(&mut self, t_ns: u64, byte: u8, _framing_error: bool) {
        // The reference firmware reads RCREG without looking at FERR: a garbled byte is
        // taken as it is.
        let mut s = self.joint.lock();
        s.joint.advance_to(t_ns / 1000);
        let reply = match self.parser.feed(byte) {
            None => None,
            Some(BoardEvent::ReadEncoderHigh) => {
                self.latch = s.joint.count();
                Some((self.latch >> 8) as u8)
            }
            Some(BoardEvent::ReadEncoderLow) => Some((self.latch & 0xFF) as u8),
            Some(BoardEvent::ReadAdc) => Some((s.joint.current() >> 4) as u8),
            Some(BoardEvent::SetPwm(v)) => {
                drop(s);
                self.joint.apply(v as i32, Self::duty_of_pwm(v));
                None
            }
            Some(BoardEvent::PresetEncoder(v)) => {
                s.joint.preset_count(v);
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
        self.joint.lock().joint.advance_to(t_ns / 1000);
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
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn pwm_saturates_at_800_counts() {
        assert_eq!(PicBoard::duty_of_pwm(400), 500);
        assert_eq!(PicBoard::duty_of_pwm(-800), -1000);
        assert_eq!(PicBoard::duty_of_pwm(900), 1000);
        assert_eq!(PicBoard::duty_of_pwm(0), 0);
    }
}
