//! The transmit queue: one reply at a time, released only when the board may speak.
//!
//! The bus is half-duplex and the host is the only master, so a board holds at most one reply
//! (to the last request it heard) and releases it byte by byte from [`TxQueue::poll`]. A reply
//! to a request addressed to the board may start at once; a sync reply waits for its slot
//! (PROTOCOL.md "Sync slots"): until the reply of the board in the previous slot has been heard
//! or, at the latest, until a deadline, so a missing board costs one slot and never a collision.

use heapless::Vec;

/// Bytes a queued reply may hold: one v2 wire frame (the legacy protocol replies with 1 byte).
pub const TX_CAPACITY: usize = protocol::v2::MAX_FRAME_LEN;

/// When the queued reply may start.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Release {
    /// Nothing queued.
    Idle,
    /// From this time on (µs).
    At(u64),
    /// When the reply of board `prev` has been heard, or at `deadline_us`, whichever is first.
    AfterBoard {
        /// Address of the board in the previous slot.
        prev: u8,
        /// Time-slot fallback.
        deadline_us: u64,
    },
    /// Bytes are on their way out (the line driver is enabled).
    Sending,
}

/// The board's single reply buffer.
#[derive(Debug, Clone)]
pub struct TxQueue {
    buf: Vec<u8, TX_CAPACITY>,
    sent: usize,
    release: Release,
}

impl Default for TxQueue {
    fn default() -> Self {
        Self::new()
    }
}

impl TxQueue {
    /// Empty.
    pub const fn new() -> Self {
        TxQueue {
            buf: Vec::new(),
            sent: 0,
            release: Release::Idle,
        }
    }

    /// Queues `bytes` (replacing anything not yet started), released per `release`.
    /// Bytes beyond [`TX_CAPACITY`] are impossible for valid frames and dropped.
    pub fn queue(&mut self, bytes: &[u8], release: Release) {
        if self.release == Release::Sending {
            // A reply is already on the wire; the host will not talk over it, so nothing new
            // can be asked of us before it ends. Keep the one in flight.
            return;
        }
        self.buf.clear();
        let n = bytes.len().min(TX_CAPACITY);
        let _ = self.buf.extend_from_slice(&bytes[..n]);
        self.sent = 0;
        self.release = if n == 0 { Release::Idle } else { release };
    }

    /// Drops a reply that has not started (the host has moved on to another request).
    pub fn cancel_pending(&mut self) {
        if self.release != Release::Sending {
            self.buf.clear();
            self.release = Release::Idle;
        }
    }

    /// The reply of board `from` was heard: a reply waiting for it may start at `at_us` (the
    /// board adds its reply delay to the end of that reply).
    pub fn heard_reply_from(&mut self, from: u8, at_us: u64) {
        if let Release::AfterBoard { prev, .. } = self.release {
            if prev == from {
                self.release = Release::At(at_us);
            }
        }
    }

    /// The next byte to transmit, if the board may transmit at `now_us`.
    pub fn poll(&mut self, now_us: u64) -> Option<u8> {
        let go = match self.release {
            Release::Idle => false,
            Release::Sending => true,
            Release::At(t) => now_us >= t,
            Release::AfterBoard { deadline_us, .. } => now_us >= deadline_us,
        };
        if !go {
            return None;
        }
        self.release = Release::Sending;
        let b = self.buf.get(self.sent).copied();
        self.sent += 1;
        if self.sent >= self.buf.len() {
            self.buf.clear();
            self.sent = 0;
            self.release = Release::Idle;
        }
        b
    }

    /// The earliest time [`TxQueue::poll`] may return a byte (`None`: nothing queued).
    /// While waiting for the previous board this is the slot deadline; it moves earlier if
    /// that board's reply is heard first.
    pub fn ready_at(&self) -> Option<u64> {
        match self.release {
            Release::Idle => None,
            Release::Sending => Some(0),
            Release::At(t) => Some(t),
            Release::AfterBoard { deadline_us, .. } => Some(deadline_us),
        }
    }

    /// Whether bytes are being transmitted (the RS-485 driver must be enabled).
    pub fn sending(&self) -> bool {
        self.release == Release::Sending
    }

    /// The release state.
    pub fn release(&self) -> Release {
        self.release
    }
}
