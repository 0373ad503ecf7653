//! The byte codec of the original PIC18F1220 joint boards (docs/reference.md §2), kept byte for byte.
//!
//! Every transaction starts with a command byte `cmd = (link << 4) | op`:
//!
//! | op | meaning | bytes after `cmd` | reply |
//! |---|---|---|---|
//! | 0 | read encoder high byte (latches all 16 bits) | none | bits 15..8 |
//! | 1 | read encoder low byte (from the latch) | none | bits 7..0 |
//! | 2 | write PWM | `mag >> 2`, `(mag & 3) \| dir` | none |
//! | 3 | preset encoder | `value >> 8`, `value & 0xFF` | none |
//! | 4 | read ADC | none | ADRESH |
//!
//! There is no framing, checksum or timeout, and data bytes are not marked (a PWM `hi` of 0x64
//! looks like "link 6, op 4"), so every board follows the framing of every command on the bus
//! ([`BoardParser`]).

/// The host clamps |PWM| to this before encoding (so `hi` ≤ 0xE1).
pub const PWM_CLAMP: i16 = 900;
/// The direction bit in the second PWM byte: set for a positive command.
pub const PWM_DIR_POSITIVE: u8 = 0x04;
/// The encoder count after reset.
pub const ENCODER_RESET: u16 = 0x8000;
/// The baud rate of the legacy bus (the PIC runs at 117647 baud, 2.1 % off).
pub const BAUD: u32 = 115_200;
/// Links are 4 bits; the reference arm uses 1..=6.
pub const MAX_LINK: u8 = 15;
/// Bytes on the wire per joint per read+write cycle: 2 read commands, 2 replies, 3 PWM bytes.
pub const CYCLE_BYTES_PER_JOINT: usize = 7;

/// What a host sends to bring every board's parser back to a command boundary, on either
/// wiring (PROTOCOL.md, "Legacy"): two zeros complete a half-received PWM or preset with data
/// `00 00` (PWM 0, preset 0x0000) or read as reads of link 0, where no board lives; the last
/// byte, op 5 of link 0, is ignored at a command boundary and skipped as the reply that a
/// shared-pair parser ([`BoardParser::hearing_replies`]) may still wait for after such a read.
/// Three zeros would leave that parser waiting for a reply, and it would take the first byte
/// of the next command for it.
pub const RESYNC: [u8; 3] = [0x00, 0x00, 0x05];

/// The operation in the low nibble of a command byte.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u8)]
pub enum Op {
    /// Read encoder bits 15..8 and latch the low byte.
    ReadEncoderHigh = 0,
    /// Read encoder bits 7..0 from the latch.
    ReadEncoderLow = 1,
    /// Write PWM: two data bytes follow.
    WritePwm = 2,
    /// Preset the encoder: two data bytes follow.
    WriteEncoder = 3,
    /// Read the ADC (ADRESH, left-justified).
    ReadAdc = 4,
}

impl Op {
    /// The op of a low nibble; `None` for 5..=15 (the reference boards ignore those).
    pub const fn from_nibble(n: u8) -> Option<Op> {
        match n & 0x0F {
            0 => Some(Op::ReadEncoderHigh),
            1 => Some(Op::ReadEncoderLow),
            2 => Some(Op::WritePwm),
            3 => Some(Op::WriteEncoder),
            4 => Some(Op::ReadAdc),
            _ => None,
        }
    }
    /// Data bytes that follow the command byte.
    pub const fn data_bytes(self) -> usize {
        match self {
            Op::WritePwm | Op::WriteEncoder => 2,
            _ => 0,
        }
    }
    /// Whether the addressed board answers with one byte.
    pub const fn has_reply(self) -> bool {
        matches!(self, Op::ReadEncoderHigh | Op::ReadEncoderLow | Op::ReadAdc)
    }
}

/// The command byte `(link << 4) | op`. `link` must be 0..=15.
pub const fn command(link: u8, op: Op) -> u8 {
    ((link & 0x0F) << 4) | op as u8
}

/// Clamps a signed PWM command to ±[`PWM_CLAMP`], as the reference PC does.
pub const fn clamp_pwm(value: i32) -> i16 {
    if value > PWM_CLAMP as i32 {
        PWM_CLAMP
    } else if value < -(PWM_CLAMP as i32) {
        -PWM_CLAMP
    } else {
        value as i16
    }
}

/// The three bytes of "write PWM": `cmd`, `mag >> 2`, `(mag & 3) | dir`, after clamping.
/// `dir` is [`PWM_DIR_POSITIVE`] for a positive command, 0 for zero or negative.
pub const fn encode_pwm(link: u8, value: i32) -> [u8; 3] {
    let v = clamp_pwm(value);
    let mag = v.unsigned_abs();
    let dir = if v > 0 { PWM_DIR_POSITIVE } else { 0 };
    [
        command(link, Op::WritePwm),
        (mag >> 2) as u8,
        ((mag & 3) as u8) | dir,
    ]
}

/// The signed PWM value the two data bytes of "write PWM" carry (board side).
pub const fn decode_pwm(hi: u8, lo: u8) -> i16 {
    let mag = ((hi as i16) << 2) | (lo & 3) as i16;
    if lo & PWM_DIR_POSITIVE != 0 {
        mag
    } else {
        -mag
    }
}

/// The two single-byte transactions of a position read: op 0, then op 1.
pub const fn encode_read_encoder(link: u8) -> [u8; 2] {
    [
        command(link, Op::ReadEncoderHigh),
        command(link, Op::ReadEncoderLow),
    ]
}

/// The three bytes of "preset encoder": `cmd`, `value >> 8`, `value & 0xFF`.
pub const fn encode_preset(link: u8, value: u16) -> [u8; 3] {
    [
        command(link, Op::WriteEncoder),
        (value >> 8) as u8,
        (value & 0xFF) as u8,
    ]
}

/// The one byte of "read ADC".
pub const fn encode_read_adc(link: u8) -> u8 {
    command(link, Op::ReadAdc)
}

/// What a board must do for a command addressed to it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum BoardEvent {
    /// Latch the 16-bit count and send bits 15..8.
    ReadEncoderHigh,
    /// Send bits 7..0 of the latched count.
    ReadEncoderLow,
    /// Set the PWM (signed, ±[`PWM_CLAMP`] or as received).
    SetPwm(i16),
    /// Preset the encoder count.
    PresetEncoder(u16),
    /// Send ADRESH.
    ReadAdc,
}

/// Board-side parser of the legacy bus: follows the framing of every command on the bus,
/// whatever its link, skips the data bytes of ops 2 and 3, and reports only the commands
/// addressed to `link`.
///
/// Wiring: on the reference bus the host's transmit pair reaches every board and the boards'
/// transmitters reach only the host, so a board hears commands and data, never replies; that is
/// [`BoardParser::new`]. Where boards share one half-duplex pair and hear every reply (their
/// own echo included), [`BoardParser::hearing_replies`] makes the parser skip the one reply
/// byte that follows every read command (ops 0, 1, 4): the host only sends the next command
/// after the reply arrived, so the parser stays in step with the bus.
#[derive(Debug, Clone)]
pub struct BoardParser {
    link: u8,
    hears_replies: bool,
    state: ParseState,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum ParseState {
    Command,
    /// First data byte of a command for `mine`.
    Data1 {
        op: Op,
        mine: bool,
    },
    /// Second data byte; the first was `first`.
    Data2 {
        op: Op,
        mine: bool,
        first: u8,
    },
    /// The reply byte of a read (only when the board hears replies).
    Reply,
}

impl BoardParser {
    /// A parser for the board at `link` (0..=15) on the reference wiring (replies not heard).
    pub const fn new(link: u8) -> Self {
        BoardParser {
            link: link & 0x0F,
            hears_replies: false,
            state: ParseState::Command,
        }
    }

    /// The same on a shared half-duplex pair: every reply byte, its own included, is heard
    /// and skipped.
    pub const fn hearing_replies(mut self) -> Self {
        self.hears_replies = true;
        self
    }

    /// The link this parser answers to.
    pub const fn link(&self) -> u8 {
        self.link
    }

    /// Whether the parser is waiting for a command byte (not in the middle of a transaction).
    pub const fn at_command(&self) -> bool {
        matches!(self.state, ParseState::Command)
    }

    /// Back to waiting for a command byte: call after an inter-byte gap of a few byte times
    /// (a wire-compatible improvement: a lost byte then costs one transaction, not the framing).
    pub fn resync(&mut self) {
        self.state = ParseState::Command;
    }

    /// Feeds one byte from the wire; returns an event when a command for this link completes.
    pub fn feed(&mut self, byte: u8) -> Option<BoardEvent> {
        match self.state {
            ParseState::Reply => {
                self.state = ParseState::Command;
                None
            }
            ParseState::Command => {
                let mine = byte >> 4 == self.link;
                let op = Op::from_nibble(byte)?;
                match op {
                    Op::WritePwm | Op::WriteEncoder => {
                        self.state = ParseState::Data1 { op, mine };
                        None
                    }
                    Op::ReadEncoderHigh | Op::ReadEncoderLow | Op::ReadAdc => {
                        if self.hears_replies {
                            self.state = ParseState::Reply;
                        }
                        // The addressed board replies; the caller sends the byte.
                        mine.then_some(match op {
                            Op::ReadEncoderHigh => BoardEvent::ReadEncoderHigh,
                            Op::ReadEncoderLow => BoardEvent::ReadEncoderLow,
                            _ => BoardEvent::ReadAdc,
                        })
                    }
                }
            }
            ParseState::Data1 { op, mine } => {
                self.state = ParseState::Data2 {
                    op,
                    mine,
                    first: byte,
                };
                None
            }
            ParseState::Data2 { op, mine, first } => {
                self.state = ParseState::Command;
                if !mine {
                    return None;
                }
                Some(match op {
                    Op::WritePwm => BoardEvent::SetPwm(decode_pwm(first, byte)),
                    _ => BoardEvent::PresetEncoder(u16::from_be_bytes([first, byte])),
                })
            }
        }
    }
}
