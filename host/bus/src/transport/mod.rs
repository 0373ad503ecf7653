//! Byte transports to a bus: a serial port, a TCP socket (QEMU, `vservo mock-bus`), or the
//! in-process mock bus. Every read has a deadline, so nothing here blocks forever.
//!
//! Time is the transport's own: wall-clock time since the transport was opened for real
//! ports, virtual time for the mock bus (which is why deadlines are passed as instants of
//! [`Transport::now`], never as sleeps).

mod mock;
mod serial;
pub(crate) mod tcp;

pub use mock::MockPort;
pub use serial::SerialTransport;
pub use tcp::TcpTransport;

use std::time::Duration;

use super::{BusError, BusResult};

/// A half-duplex byte pipe to the boards of one bus.
pub trait Transport: Send {
    /// The port name used in every error ("/dev/ttyUSB0", "tcp://127.0.0.1:7000", "mock").
    fn port(&self) -> &str;

    /// Baud rate of the bus (what timeouts are computed from).
    fn baud(&self) -> u32;

    /// Latency the transport itself adds to a round trip (USB latency timer, TCP, OS
    /// scheduling), used for deadlines; zero for the virtual-time mock bus.
    fn latency(&self) -> Duration;

    /// Now, on the transport's clock.
    fn now(&self) -> Duration;

    /// Queues `bytes` for transmission. Returns once they are handed over (a UART may still
    /// be shifting them out).
    fn send(&mut self, bytes: &[u8]) -> BusResult<()>;

    /// Reads up to `buf.len()` bytes that arrive before `deadline` (on [`Transport::now`]'s
    /// clock): returns as soon as at least one byte is there, `Ok(0)` once the deadline
    /// passes with none.
    fn recv(&mut self, buf: &mut [u8], deadline: Duration) -> BusResult<usize>;

    /// Waits until `t` without traffic (a real sleep on a real port, a jump in virtual time on
    /// the mock bus, during which the simulated boards run).
    fn wait_until(&mut self, t: Duration);

    /// Drops whatever was received and not read yet.
    fn discard_input(&mut self) -> BusResult<()>;

    /// UART framing errors (a garbled stop bit, typical of two drivers on the line) seen since
    /// the last call. Ports that cannot report them return 0.
    fn take_line_errors(&mut self) -> u64 {
        0
    }
}

impl<T: Transport + ?Sized> Transport for Box<T> {
    fn port(&self) -> &str {
        (**self).port()
    }
    fn baud(&self) -> u32 {
        (**self).baud()
    }
    fn latency(&self) -> Duration {
        (**self).latency()
    }
    fn now(&self) -> Duration {
        (**self).now()
    }
    fn send(&mut self, bytes: &[u8]) -> BusResult<()> {
        (**self).send(bytes)
    }
    fn recv(&mut self, buf: &mut [u8], deadline: Duration) -> BusResult<usize> {
        (**self).recv(buf, deadline)
    }
    fn wait_until(&mut self, t: Duration) {
        (**self).wait_until(t)
    }
    fn discard_input(&mut self) -> BusResult<()> {
        (**self).discard_input()
    }
    fn take_line_errors(&mut self) -> u64 {
        (**self).take_line_errors()
    }
}

/// Highest baud rate accepted (RS-485 transceivers of the new boards run up to 12 Mbit/s).
pub const MAX_BAUD: u32 = 12_000_000;
/// Lowest baud rate accepted.
pub const MIN_BAUD: u32 = 300;

/// Checks a baud rate before any port is touched, so a typo gives a clear error.
pub fn check_baud(port: &str, baud: u32) -> BusResult<()> {
    if (MIN_BAUD..=MAX_BAUD).contains(&baud) {
        Ok(())
    } else {
        Err(BusError::Baud {
            port: port.to_string(),
            baud,
            reason: format!("must be {MIN_BAUD}..={MAX_BAUD}"),
        })
    }
}

/// Where a `--port` argument points.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum PortSpec {
    /// A serial device path.
    Serial(String),
    /// `tcp://HOST:PORT`.
    Tcp(String),
    /// `mock`: an in-process mock bus.
    Mock,
}

impl PortSpec {
    /// Parses `device | tcp://HOST:PORT | mock`.
    pub fn parse(s: &str) -> BusResult<PortSpec> {
        if s == "mock" {
            Ok(PortSpec::Mock)
        } else if let Some(addr) = s.strip_prefix("tcp://") {
            if addr
                .rsplit_once(':')
                .is_none_or(|(h, p)| h.is_empty() || p.parse::<u16>().is_err())
            {
                return Err(BusError::Open {
                    port: s.to_string(),
                    reason: "expected tcp://HOST:PORT".into(),
                });
            }
            Ok(PortSpec::Tcp(addr.to_string()))
        } else if s.is_empty() || s.contains("://") {
            Err(BusError::Open {
                port: s.to_string(),
                reason: "expected a serial device, tcp://HOST:PORT or mock".into(),
            })
        } else {
            Ok(PortSpec::Serial(s.to_string()))
        }
    }
}

/// Receives into a small buffer so that frame parsers can take one byte at a time without a
/// system call per byte.
#[derive(Debug)]
pub struct RxBuffer {
    buf: [u8; 512],
    pos: usize,
    len: usize,
}

impl Default for RxBuffer {
    fn default() -> Self {
        RxBuffer {
            buf: [0; 512],
            pos: 0,
            len: 0,
        }
    }
}

impl RxBuffer {
    /// The next byte arriving before `deadline`, or `None` once it has passed.
    pub fn next<T: Transport + ?Sized>(
        &mut self,
        t: &mut T,
        deadline: Duration,
    ) -> BusResult<Option<u8>> {
        if self.pos == self.len {
            let n = t.recv(&mut self.buf, deadline)?;
            if n == 0 {
                return Ok(None);
            }
            self.pos = 0;
            self.len = n;
        }
        let b = self.buf[self.pos];
        self.pos += 1;
        Ok(Some(b))
    }

    /// Drops buffered bytes and the transport's input.
    pub fn clear<T: Transport + ?Sized>(&mut self, t: &mut T) -> BusResult<()> {
        self.pos = 0;
        self.len = 0;
        t.discard_input()
    }

    /// Bytes received and not consumed yet.
    pub fn pending(&self) -> usize {
        self.len - self.pos
    }
}
