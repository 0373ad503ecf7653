//! Frame encoding and the streaming decoder.
//!
//! The frame layer is written here rather than taken from postcard's own COBS/CRC helpers
//! because the body carries the one-byte multi-drop header and the receiver must tell COBS,
//! length, CRC, header and message errors apart for its counters; COBS itself is the `cobs`
//! crate and the CRC the `crc` crate.

use crc::{Crc, CRC_16_IBM_3740};
use heapless::Vec;

use super::{
    header, parse_header, Address, Request, Response, BODY_OVERHEAD, MAX_BODY_LEN, MAX_FRAME_LEN,
    MAX_MESSAGE_LEN,
};

/// The CRC of every v2 body: CRC-16/IBM-3740 (poly 0x1021, init 0xFFFF, no reflection).
pub(crate) const CRC: Crc<u16> = Crc::<u16>::new(&CRC_16_IBM_3740);

/// A decoded v2 frame.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Frame {
    /// From the host to `to` (one board or broadcast).
    Request {
        /// Destination.
        to: Address,
        /// The message.
        msg: Request,
    },
    /// From board `from` to the host.
    Response {
        /// Source board address (1..=15).
        from: u8,
        /// The message.
        msg: Response,
    },
}

/// Why a frame was dropped. Every kind is counted by [`super::ErrorCounters::record`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub enum FrameError {
    /// The COBS encoding was invalid (e.g. a zero where a code byte promised data).
    Cobs,
    /// Fewer bytes than a header, a message tag and a CRC.
    TooShort,
    /// More bytes than [`MAX_FRAME_LEN`] before an end marker; skipped to the next marker.
    TooLong,
    /// The CRC did not match.
    Crc,
    /// Another protocol version in the header.
    Version(u8),
    /// An impossible header (a board sending from address 0).
    Header(u8),
    /// The message did not decode: unknown tag, bad varint, or trailing bytes.
    Message,
    /// A request whose tag this protocol does not know (at or above [`super::REQUEST_TAGS`]),
    /// with a valid header and CRC: sent by a newer host. A board answers it with
    /// [`super::NackReason::Unsupported`] when it is addressed to it, never when broadcast.
    UnknownRequest {
        /// Whom the request was for.
        to: Address,
        /// Its tag.
        tag: u32,
    },
}

/// Why a frame could not be encoded.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub enum EncodeError {
    /// Address outside 1..=15 (or broadcast from a board).
    BadAddress(u8),
    /// The message is larger than [`MAX_MESSAGE_LEN`] (cannot happen for valid messages).
    TooLong,
}

/// An encoded frame, ready for the wire (includes the trailing 0x00).
pub type WireFrame = Vec<u8, MAX_FRAME_LEN>;

/// Encodes `frame` into wire bytes: `COBS(header ‖ postcard ‖ crc16-le) 0x00`.
pub fn encode_frame(frame: &Frame) -> Result<WireFrame, EncodeError> {
    let mut body = [0u8; MAX_BODY_LEN];
    let (h, used) = match frame {
        Frame::Request { to, msg } => (
            header(false, *to)?,
            postcard::to_slice(msg, &mut body[1..1 + MAX_MESSAGE_LEN])
                .map_err(|_| EncodeError::TooLong)?
                .len(),
        ),
        Frame::Response { from, msg } => (
            header(true, Address::Board(*from))?,
            postcard::to_slice(msg, &mut body[1..1 + MAX_MESSAGE_LEN])
                .map_err(|_| EncodeError::TooLong)?
                .len(),
        ),
    };
    body[0] = h;
    let n = 1 + used;
    let crc = CRC.checksum(&body[..n]);
    body[n..n + 2].copy_from_slice(&crc.to_le_bytes());
    let body = &body[..n + 2];

    let mut out = [0u8; MAX_FRAME_LEN];
    let len = cobs::encode(body, &mut out[..MAX_FRAME_LEN - 1]);
    out[len] = 0;
    // Cannot fail: MAX_FRAME_LEN bounds the COBS encoding of MAX_BODY_LEN bytes plus the marker.
    Vec::from_slice(&out[..=len]).map_err(|_| EncodeError::TooLong)
}

/// Checks and decodes one COBS-decoded body (header, message, CRC).
fn decode_body(body: &[u8]) -> Result<Frame, FrameError> {
    if body.len() < BODY_OVERHEAD + 1 {
        return Err(FrameError::TooShort);
    }
    let (data, crc) = body.split_at(body.len() - 2);
    if CRC.checksum(data) != u16::from_le_bytes([crc[0], crc[1]]) {
        return Err(FrameError::Crc);
    }
    let (from_board, addr) = parse_header(data[0])?;
    let payload = &data[1..];
    if from_board {
        let (msg, rest) =
            postcard::take_from_bytes::<Response>(payload).map_err(|_| FrameError::Message)?;
        if !rest.is_empty() {
            return Err(FrameError::Message);
        }
        Ok(Frame::Response {
            from: addr.raw(),
            msg,
        })
    } else {
        let (msg, rest) = postcard::take_from_bytes::<Request>(payload)
            .map_err(|_| request_error(addr, payload))?;
        if !rest.is_empty() {
            return Err(FrameError::Message);
        }
        Ok(Frame::Request { to: addr, msg })
    }
}

/// Why a request payload did not decode: an unknown tag (the enum tag is the payload's first
/// varint) is told apart from a malformed known request.
fn request_error(to: Address, payload: &[u8]) -> FrameError {
    match postcard::take_from_bytes::<u32>(payload) {
        Ok((tag, _)) if tag >= super::REQUEST_TAGS => FrameError::UnknownRequest { to, tag },
        _ => FrameError::Message,
    }
}

/// Decodes one whole wire frame (with or without its trailing 0x00). For byte streams use
/// [`Decoder`].
pub fn decode_frame(wire: &[u8]) -> Result<Frame, FrameError> {
    let mut d = Decoder::new();
    let mut last = None;
    for &b in wire.iter().chain(if wire.last() == Some(&0) {
        &[][..]
    } else {
        &[0][..]
    }) {
        if let Some(r) = d.feed(b) {
            last = Some(r);
            break;
        }
    }
    last.unwrap_or(Err(FrameError::TooShort))
}

/// Streaming decoder, fed one byte at a time (as a UART interrupt delivers them).
///
/// It yields a result at every 0x00 end marker that closes a non-empty frame: the checked
/// [`Frame`] or why it was dropped. Bytes beyond [`MAX_FRAME_LEN`] are skipped up to the next
/// marker, so garbage, truncated frames and back-to-back frames all resynchronise at the next
/// 0x00. Empty frames (repeated markers, idle line) yield nothing.
#[derive(Debug)]
pub struct Decoder {
    cobs: cobs::DecoderState,
    body: Vec<u8, MAX_BODY_LEN>,
    wire_len: usize,
    overflow: bool,
    cobs_error: bool,
}

impl Default for Decoder {
    fn default() -> Self {
        Self::new()
    }
}

impl Decoder {
    /// A decoder waiting for the first byte of a frame.
    pub const fn new() -> Self {
        Decoder {
            cobs: cobs::DecoderState::Idle,
            body: Vec::new(),
            wire_len: 0,
            overflow: false,
            cobs_error: false,
        }
    }

    /// Whether the decoder is between frames (nothing buffered).
    pub fn is_idle(&self) -> bool {
        self.wire_len == 0
    }

    /// Drops whatever is buffered (e.g. after a line break or a timeout).
    pub fn reset(&mut self) {
        *self = Decoder::new();
    }

    /// Feeds one byte; returns a result when `byte` ends a non-empty frame.
    pub fn feed(&mut self, byte: u8) -> Option<Result<Frame, FrameError>> {
        if byte == 0 {
            if self.wire_len == 0 {
                return None;
            }
            let result = if self.overflow {
                Err(FrameError::TooLong)
            } else if self.cobs_error {
                Err(FrameError::Cobs)
            } else {
                match self.cobs.feed(0) {
                    Ok(cobs::DecodeResult::DataComplete) => decode_body(&self.body),
                    _ => Err(FrameError::Cobs),
                }
            };
            self.reset();
            return Some(result);
        }
        self.wire_len += 1;
        if self.wire_len > MAX_FRAME_LEN - 1 {
            self.overflow = true;
        }
        if self.overflow || self.cobs_error {
            return None;
        }
        match self.cobs.feed(byte) {
            Ok(cobs::DecodeResult::DataContinue(b)) => {
                if self.body.push(b).is_err() {
                    self.overflow = true;
                }
            }
            Ok(_) => {}
            Err(_) => self.cobs_error = true,
        }
        None
    }
}
