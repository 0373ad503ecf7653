//! Serving a mock bus to another program over a byte stream (TCP or a pty), paced to the wall
//! clock: bytes from the client are put on the simulated wire when they arrive, and the
//! boards' replies are written back when their last bit would have left the wire.

use std::io::{ErrorKind, Read, Write};
use std::net::TcpStream;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use super::MockBus;

/// A byte stream whose reads wait at most a given time.
pub trait TimedStream {
    /// Reads what is there, waiting at most `timeout`; `Ok(0)` on timeout, an error of kind
    /// `UnexpectedEof` when the other end closed.
    fn read_for(&mut self, buf: &mut [u8], timeout: Duration) -> std::io::Result<usize>;
    /// Writes all of `bytes`.
    fn write_bytes(&mut self, bytes: &[u8]) -> std::io::Result<()>;
}

fn timeout_ok(r: std::io::Result<usize>) -> std::io::Result<usize> {
    match r {
        Err(e)
            if matches!(
                e.kind(),
                ErrorKind::WouldBlock | ErrorKind::TimedOut | ErrorKind::Interrupted
            ) =>
        {
            Ok(0)
        }
        r => r,
    }
}

impl TimedStream for TcpStream {
    fn read_for(&mut self, buf: &mut [u8], timeout: Duration) -> std::io::Result<usize> {
        // Not `set_read_timeout`: Linux rounds a socket timeout up to a scheduler tick, which
        // made every sync cycle through this server cost 5 ms and more at any baud rate.
        if !crate::transport::tcp::wait_readable(self, timeout)? {
            return Ok(0);
        }
        match self.read(buf) {
            Ok(0) => Err(std::io::Error::new(
                ErrorKind::UnexpectedEof,
                "client closed the connection",
            )),
            r => timeout_ok(r),
        }
    }
    fn write_bytes(&mut self, bytes: &[u8]) -> std::io::Result<()> {
        self.write_all(bytes)
    }
}

impl TimedStream for serialport::TTYPort {
    fn read_for(&mut self, buf: &mut [u8], timeout: Duration) -> std::io::Result<usize> {
        use serialport::SerialPort;
        self.set_timeout(timeout.max(Duration::from_micros(1)))?;
        timeout_ok(self.read(buf))
    }
    fn write_bytes(&mut self, bytes: &[u8]) -> std::io::Result<()> {
        self.write_all(bytes)
    }
}

/// What one serving session moved.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct ServeStats {
    /// Bytes from the client onto the wire.
    pub bytes_in: u64,
    /// Bytes from the boards to the client.
    pub bytes_out: u64,
}

/// Serves `bus` on `stream` until `stop` is set or the client goes away (`Ok`), or the
/// stream fails (`Err`). Virtual time follows the wall clock from the call on.
pub fn serve_stream<S: TimedStream>(
    bus: &MockBus,
    stream: &mut S,
    stop: &AtomicBool,
) -> std::io::Result<ServeStats> {
    let wall0 = Instant::now();
    let virt0 = bus.now();
    let mut stats = ServeStats::default();
    // Whatever the boards said to a previous client is not for this one.
    bus.lock().host_discard();
    let mut buf = [0u8; 512];
    let mut out = Vec::new();
    while !stop.load(Ordering::Relaxed) {
        // Sleep in the read until input arrives or the wire's next event is due (replies are
        // forwarded within ~50 µs of their virtual time), at most 5 ms.
        let wait = {
            let w = bus.lock();
            let now = w.now();
            w.next_event()
                .map(|t| Duration::from_nanos(t.saturating_sub(now)))
                .unwrap_or(Duration::from_millis(5))
                .clamp(Duration::from_micros(50), Duration::from_millis(5))
        };
        let n = match stream.read_for(&mut buf, wait) {
            Ok(n) => n,
            Err(e) if e.kind() == ErrorKind::UnexpectedEof => break,
            Err(e) => return Err(e),
        };
        let t = (virt0 + wall0.elapsed()).as_nanos() as u64;
        let mut w = bus.lock();
        w.advance_to(t);
        if n > 0 {
            stats.bytes_in += n as u64;
            w.host_send(&buf[..n]);
        }
        out.clear();
        while let Some(rx) = w.host_take() {
            out.push(rx.byte);
        }
        drop(w);
        if !out.is_empty() {
            stats.bytes_out += out.len() as u64;
            stream.write_bytes(&out)?;
        }
    }
    Ok(stats)
}
