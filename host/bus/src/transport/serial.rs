//! A serial port (RS-485 adapter, USB-serial, or a pty) through the `serialport` crate.

use std::io::{Read, Write};
use std::time::{Duration, Instant};

use super::{check_baud, Transport};
use crate::{BusError, BusResult};

/// A serial port at a fixed baud rate, 8N1, no flow control.
pub struct SerialTransport {
    port: Box<dyn serialport::SerialPort>,
    name: String,
    baud: u32,
    epoch: Instant,
    latency: Duration,
}

impl SerialTransport {
    /// Default latency allowance: a USB-serial adapter's latency timer is up to 16 ms.
    pub const DEFAULT_LATENCY: Duration = Duration::from_millis(20);

    /// Opens `path` at `baud`.
    pub fn open(path: &str, baud: u32) -> BusResult<Self> {
        check_baud(path, baud)?;
        if !std::path::Path::new(path).exists() {
            return Err(BusError::Open {
                port: path.to_string(),
                reason: "no such device (not plugged in? see `ls /dev/ttyUSB* /dev/ttyACM*`)"
                    .into(),
            });
        }
        let port = serialport::new(path, baud)
            .data_bits(serialport::DataBits::Eight)
            .parity(serialport::Parity::None)
            .stop_bits(serialport::StopBits::One)
            .flow_control(serialport::FlowControl::None)
            .timeout(Duration::from_millis(10))
            .open()
            .map_err(|e| match e.kind {
                serialport::ErrorKind::InvalidInput => BusError::Baud {
                    port: path.to_string(),
                    baud,
                    reason: e.description.clone(),
                },
                _ => BusError::Open {
                    port: path.to_string(),
                    reason: e.description.clone(),
                },
            })?;
        Ok(SerialTransport {
            port,
            name: path.to_string(),
            baud,
            epoch: Instant::now(),
            latency: Self::DEFAULT_LATENCY,
        })
    }

    /// Changes the latency allowance (a pty or a native UART needs far less than USB).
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

impl Transport for SerialTransport {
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
        self.port.write_all(bytes).map_err(|e| self.io(e))?;
        self.port.flush().map_err(|e| self.io(e))
    }
    fn recv(&mut self, buf: &mut [u8], deadline: Duration) -> BusResult<usize> {
        loop {
            let now = self.now();
            if now >= deadline {
                return Ok(0);
            }
            let wait = (deadline - now).max(Duration::from_micros(100));
            self.port.set_timeout(wait).map_err(|e| self.io(e.into()))?;
            match self.port.read(buf) {
                Ok(0) => continue,
                Ok(n) => return Ok(n),
                Err(e)
                    if matches!(
                        e.kind(),
                        std::io::ErrorKind::TimedOut
                            | std::io::ErrorKind::WouldBlock
                            | std::io::ErrorKind::Interrupted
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
        self.port
            .clear(serialport::ClearBuffer::Input)
            .map_err(|e| self.io(e.into()))
    }
}
