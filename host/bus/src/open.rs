//! Opening a `--port` argument: a serial device, `tcp://HOST:PORT`, or `mock`.

use super::mock::{MockBus, MockProtocol};
use super::transport::{check_baud, PortSpec, SerialTransport, TcpTransport, Transport};
use super::BusResult;
use std::time::Duration;

/// How to open a port.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct OpenOptions {
    /// Baud rate.
    pub baud: u32,
    /// Protocol of the boards (what `mock` simulates).
    pub protocol: MockProtocol,
    /// Boards on a `mock` bus (addresses / links 1..=n).
    pub mock_boards: u8,
    /// Latency allowance of a serial or TCP transport (None: the transport's default), from
    /// which the clients derive their reply deadlines.
    pub latency: Option<Duration>,
}

/// Opens `port`. A `mock` port is an in-process mock bus paced to the wall clock.
pub fn open_port(port: &str, opts: &OpenOptions) -> BusResult<Box<dyn Transport>> {
    check_baud(port, opts.baud)?;
    Ok(match PortSpec::parse(port)? {
        PortSpec::Serial(path) => {
            let t = SerialTransport::open(&path, opts.baud)?;
            Box::new(match opts.latency {
                Some(l) => t.with_latency(l),
                None => t,
            })
        }
        PortSpec::Tcp(addr) => {
            let t = TcpTransport::connect(&addr, opts.baud)?;
            Box::new(match opts.latency {
                Some(l) => t.with_latency(l),
                None => t,
            })
        }
        PortSpec::Mock => {
            let bus = match opts.protocol {
                MockProtocol::Legacy => MockBus::legacy(opts.mock_boards, opts.baud),
                MockProtocol::V2 => MockBus::v2(opts.mock_boards, opts.baud),
            };
            Box::new(bus.paced_port())
        }
    })
}
