//! Errors of the bus layer. Every error names the port, and the link (board address) when one
//! is involved, because at the bench "timeout" alone says nothing about which cable to check.

use std::time::Duration;

/// Why a bus operation failed.
#[derive(Debug, thiserror::Error)]
pub enum BusError {
    /// The port could not be opened (no such device, permission, connection refused...).
    #[error("port {port}: cannot open: {reason}")]
    Open {
        /// The port as given by the user.
        port: String,
        /// What the OS said.
        reason: String,
    },
    /// The baud rate is not one the port or the protocol can run at.
    #[error("port {port}: bad baud rate {baud}: {reason}")]
    Baud {
        /// The port.
        port: String,
        /// The rate asked for.
        baud: u32,
        /// Why it was refused.
        reason: String,
    },
    /// Reading or writing failed at the OS level (cable pulled, connection reset...).
    #[error("port {port}: I/O error: {source}")]
    Io {
        /// The port.
        port: String,
        /// The OS error.
        #[source]
        source: std::io::Error,
    },
    /// A board did not answer before the deadline.
    #[error("port {port}: link {link}: no reply to {what} within {timeout:?} (board off, unplugged, wrong address or wrong baud rate?)")]
    Timeout {
        /// The port.
        port: String,
        /// The board address / legacy link.
        link: u8,
        /// The request that went unanswered.
        what: &'static str,
        /// How long the host waited.
        timeout: Duration,
    },
    /// A board answered with bytes that are not a valid reply.
    #[error("port {port}: link {link}: garbled reply to {what}: {detail} (wrong baud rate or protocol, noise, or two boards on one address?)")]
    Garbled {
        /// The port.
        port: String,
        /// The board address / legacy link.
        link: u8,
        /// The request.
        what: &'static str,
        /// What was wrong with it.
        detail: String,
    },
    /// A board refused the request.
    #[error("port {port}: link {link}: {what} refused: {reason}")]
    Refused {
        /// The port.
        port: String,
        /// The board address.
        link: u8,
        /// The request.
        what: &'static str,
        /// Why (the board's reason and fault bits).
        reason: String,
    },
    /// A board answered that it does not know the request (`Nack(Unsupported)`): its firmware
    /// speaks an older protocol than this host.
    #[error("port {port}: board {link} does not support request {what}: protocol version mismatch? (update the board's firmware, or use a host of its version)")]
    Unsupported {
        /// The port.
        port: String,
        /// The board address.
        link: u8,
        /// The request.
        what: &'static str,
    },
    /// A caller passed an argument no board can take (link out of range, duty too large...).
    #[error("port {port}: link {link}: {reason}")]
    BadArgument {
        /// The port.
        port: String,
        /// The link the argument was for.
        link: u8,
        /// What was wrong.
        reason: String,
    },
}

impl BusError {
    /// Whether retrying the same read may succeed (lost or corrupted reply).
    pub fn is_transient(&self) -> bool {
        matches!(self, BusError::Timeout { .. } | BusError::Garbled { .. })
    }
}

/// Result of a bus operation.
pub type BusResult<T> = Result<T, BusError>;
