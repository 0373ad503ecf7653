//! The host side of bus protocol v2 (the new boards), generic over the transport.

mod client;
mod replies;
mod sync;

pub use client::V2Client;
pub use replies::max_reply_len;
pub use sync::SyncReport;
