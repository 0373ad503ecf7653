//! Compatibility mode: the host side of the original PIC boards' byte protocol
//! (docs/reference.md §2), byte for byte through [`protocol::legacy`].

mod client;
mod unwrap;

pub use client::{LegacyClient, LegacyCycle, LinkReading};
pub use unwrap::Unwrapper;
