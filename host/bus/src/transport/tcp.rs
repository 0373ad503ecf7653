//! A TCP byte stream standing in for the wire: QEMU's `-serial tcp:...` and
//! `vservo mock-bus --listen`. Baud rate is nominal (QEMU ignores it); timeouts still use it.

use std::io::{ErrorKind, Read, Write};
use std::net::{TcpStream, ToSocketAddrs};
use std::time::{Duration, Instant};

use super::{check_baud, Transport};
use crate::{BusError, BusResult};

/// A connected TCP stream, no Nagle delay.
pub struct TcpTransport {
    stream: TcpStream,
    name: String,
    baud: u32,
    epoch: Instant,
    latency: Duration,
}

impl TcpTransport {
    /// Default latency allowance: loopback plus a busy emulator's or simulator's scheduling on
    /// a loaded machine (20 ms proved too tight for a real-time mock bus sharing two cores).
    pub const DEFAULT_LATENCY: Duration = Duration::from_millis(50);

    /// Connects to `addr` (`HOST:PORT`) within 2 s.
    pub fn connect(addr: &str, baud: u32) -> BusResult<Self> {
        let name = format!("tcp://{addr}");
        check_baud(&name, baud)?;
        let open_err = |reason: String| BusError::Open {
            port: name.clone(),
            reason,
        };
        let sa = addr
            .to_socket_addrs()
            .map_err(|e| open_err(e.to_string()))?
            .next()
            .ok_or_else(|| open_err("address did not resolve".into()))?;
        let stream = TcpStream::connect_timeout(&sa, Duration::from_secs(2))
            .map_err(|e| open_err(e.to_string()))?;
        stream
            .set_nodelay(true)
            .map_err(|e| open_err(e.to_string()))?;
        Ok(TcpTransport {
            stream,
            name,
            baud,
            epoch: Instant::now(),
            latency: Self::DEFAULT_LATENCY,
        })
    }

    /// Changes the latency allowance.
    pub fn with_latency(mut self, latency: Duration) -> Self {
        self.latency = latency;
        self
    }

    fn io(&self, source: std::io::Error) -> BusError {
        BusError::Io {
            port: self.name.clone(),
            source,
        }
    }
}

impl Transport for TcpTransport {
    fn port(&self) -> &str {
        &self.name
    }
    fn baud(&self) -> u32 {
        self.baud
    }
    fn latency(&self) -> Duration {
        self.latency
    }
    fn now(&self) -> Duration {
        self.epoch.elapsed()
    }
    fn send(&mut self, bytes: &[u8]) -> BusResult<()> {
        self.stream.write_all(bytes).map_err(|e| self.io(e))
    }
    fn recv(&mut self, buf: &mut [u8], deadline: Duration) -> BusResult<usize> {
        loop {
            let now = self.now();
            if now >= deadline {
                return Ok(0);
            }
            if !wait_readable(&self.stream, deadline - now).map_err(|e| self.io(e))? {
                continue;
            }
            match self.stream.read(buf) {
                Ok(0) => {
                    return Err(self.io(std::io::Error::new(
                        ErrorKind::UnexpectedEof,
                        "the other end closed the connection",
                    )))
                }
                Ok(n) => return Ok(n),
                Err(e)
                    if matches!(
                        e.kind(),
                        ErrorKind::WouldBlock | ErrorKind::TimedOut | ErrorKind::Interrupted
                    ) =>
                {
                    continue
                }
                Err(e) => return Err(self.io(e)),
            }
        }
    }
    fn wait_until(&mut self, t: Duration) {
        let now = self.now();
        if t > now {
            std::thread::sleep(t - now);
        }
    }
    fn discard_input(&mut self) -> BusResult<()> {
        self.stream.set_nonblocking(true).map_err(|e| self.io(e))?;
        let mut buf = [0u8; 256];
        let result = loop {
            match self.stream.read(&mut buf) {
                Ok(0) => break Ok(()),
                Ok(_) => continue,
                Err(e) if e.kind() == ErrorKind::WouldBlock => break Ok(()),
                Err(e) => break Err(self.io(e)),
            }
        };
        self.stream.set_nonblocking(false).map_err(|e| self.io(e))?;
        result
    }
}

/// Waits until `stream` has bytes to read (or the peer closed it), for at most `wait`.
///
/// `ppoll` rather than `SO_RCVTIMEO`: Linux rounds a socket timeout up to a scheduler tick
/// (4 ms and more here), which made every quiet wait after a reply cost 4-16 ms; `ppoll`
/// sleeps on a high-resolution timer. The mock bus's TCP server (`bus::mock::serve`) waits the
/// same way, for the same reason.
pub(crate) fn wait_readable(stream: &TcpStream, wait: Duration) -> std::io::Result<bool> {
    use std::os::fd::AsRawFd;
    let mut fd = libc::pollfd {
        fd: stream.as_raw_fd(),
        events: libc::POLLIN,
        revents: 0,
    };
    let ts = libc::timespec {
        tv_sec: wait.as_secs() as libc::time_t,
        tv_nsec: wait.subsec_nanos() as libc::c_long,
    };
    // SAFETY: `fd` and `ts` are valid for the duration of the call; one descriptor is passed,
    // and no signal mask.
    let r = unsafe { libc::ppoll(&mut fd, 1, &ts, std::ptr::null()) };
    match r {
        -1 => {
            let e = std::io::Error::last_os_error();
            if e.kind() == ErrorKind::Interrupted {
                Ok(false)
            } else {
                Err(e)
            }
        }
        0 => Ok(false),
        _ => Ok(true),
    }
}
