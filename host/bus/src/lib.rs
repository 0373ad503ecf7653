//! Bus layer: transports (serial, TCP, in-process), the v2 client, the legacy (PIC)
//! compatibility client and the mock bus of simulated boards.
//!
//! Knows bytes and boards, not images or control laws. Both clients are generic over
//! [`Transport`], so the same code runs against a serial port, QEMU over TCP, and the
//! virtual-time [`mock::MockBus`] of the closed-loop simulator.

mod error;
pub mod legacy;
pub mod mock;
mod open;
mod stats;
pub mod timing;
pub mod transport;
pub mod v2;

pub use error::{BusError, BusResult};
pub use legacy::{LegacyClient, LinkReading};
pub use mock::{MockBus, MockProtocol};
pub use open::{open_port, OpenOptions};
pub use stats::BusStats;
pub use timing::Timing;
pub use transport::{PortSpec, Transport};
pub use v2::{SyncReport, V2Client};
