//! Bus protocol v2.
//!
//! A frame on the wire is `COBS(body) 0x00`, with `body = header ‖ postcard(message) ‖ crc16`:
//! - `header` (1 byte) = `VVV D AAAA`: protocol version ([`PROTOCOL_VERSION`], 3 bits),
//!   direction (`D` = 1 from a board), address (4 bits; 0 = broadcast, only from the host).
//! - `message`: a [`Request`] (from the host) or a [`Response`] (from a board), postcard-encoded
//!   (varints, enum tag = variant index). New variants are only ever appended.
//! - `crc16`: CRC-16/IBM-3740 (poly 0x1021, init 0xFFFF) over header and message,
//!   little-endian. Its Hamming distance of 4 over these lengths means every 1-, 2- and 3-bit
//!   error in a body is detected.
//!
//! Anything malformed (COBS, length, CRC, version, header, unknown tag, trailing bytes) is
//! dropped by the [`Decoder`] with a typed [`FrameError`] that the receiver counts in its
//! [`ErrorCounters`]; a board never answers it.

mod frame;
mod messages;

pub use frame::{decode_frame, encode_frame, Decoder, EncodeError, Frame, FrameError, WireFrame};
pub use messages::*;

/// The protocol version carried in every header (3 bits).
pub const PROTOCOL_VERSION: u8 = 2;

/// Highest board address. Addresses are 1..=[`MAX_ADDRESS`]; 0 is broadcast.
pub const MAX_ADDRESS: u8 = 15;

/// Most boards one [`Sync`] frame can command (one per address).
pub const MAX_BOARDS: usize = MAX_ADDRESS as usize;

/// Full-scale duty: `duty = ±DUTY_FULL_SCALE` is ±100 % (units of 0.1 %).
pub const DUTY_FULL_SCALE: i16 = 1000;

/// Largest postcard message (bytes). [`Request::Sync`] with [`MAX_BOARDS`] duties and
/// [`Response::State`] with every counter at `u32::MAX` both fit; a test checks every variant.
pub const MAX_MESSAGE_LEN: usize = 64;

/// Bytes of a body besides the message: header and CRC.
pub const BODY_OVERHEAD: usize = 1 + 2;

/// Largest body (header, message, CRC) before COBS.
pub const MAX_BODY_LEN: usize = MAX_MESSAGE_LEN + BODY_OVERHEAD;

/// Largest frame on the wire: COBS adds one byte per started 254 bytes, plus the 0x00 end
/// marker. Receivers drop anything longer without buffering it.
pub const MAX_FRAME_LEN: usize = MAX_BODY_LEN + MAX_BODY_LEN.div_ceil(254) + 1;

/// Default watchdog period: no valid command for this long → duty 0 and a latched fault.
pub const DEFAULT_WATCHDOG_MS: u16 = 100;

/// Bits on the wire per byte (8N1: start, 8 data, stop).
pub const BITS_PER_BYTE: u32 = 10;

/// Time one byte takes on the wire, in nanoseconds, at `baud`.
pub const fn byte_time_ns(baud: u32) -> u64 {
    (BITS_PER_BYTE as u64 * 1_000_000_000) / baud as u64
}

/// Addressing of a frame: who sends it and to whom.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub enum Address {
    /// From the host to every board (address 0).
    Broadcast,
    /// From the host to one board, or (in a [`Frame::Response`]) from that board.
    Board(u8),
}

impl Address {
    /// The 4-bit address field: 0 for broadcast.
    pub const fn raw(self) -> u8 {
        match self {
            Address::Broadcast => 0,
            Address::Board(a) => a,
        }
    }

    /// Whether a board with address `own` must act on a request sent to `self`.
    pub const fn includes(self, own: u8) -> bool {
        match self {
            Address::Broadcast => true,
            Address::Board(a) => a == own,
        }
    }
}

/// Direction bit of the header.
const HEADER_FROM_BOARD: u8 = 0x10;

/// Builds the header byte. Board addresses outside 1..=[`MAX_ADDRESS`] are an encode error.
pub(crate) fn header(from_board: bool, addr: Address) -> Result<u8, EncodeError> {
    let a = addr.raw();
    let valid = match addr {
        Address::Broadcast => !from_board,
        Address::Board(a) => (1..=MAX_ADDRESS).contains(&a),
    };
    if !valid {
        return Err(EncodeError::BadAddress(a));
    }
    Ok((PROTOCOL_VERSION << 5) | if from_board { HEADER_FROM_BOARD } else { 0 } | a)
}

/// Parses a header byte into (from_board, address).
pub(crate) fn parse_header(h: u8) -> Result<(bool, Address), FrameError> {
    let version = h >> 5;
    if version != PROTOCOL_VERSION {
        return Err(FrameError::Version(version));
    }
    let from_board = h & HEADER_FROM_BOARD != 0;
    let a = h & 0x0F;
    match (from_board, a) {
        (true, 0) => Err(FrameError::Header(h)),
        (false, 0) => Ok((false, Address::Broadcast)),
        (fb, a) => Ok((fb, Address::Board(a))),
    }
}
