//! Several boards on one simulated wire: the hub that plays the shared pair, and a raw host.

use std::io::{Read, Write};
use std::net::{Shutdown, SocketAddr, TcpListener, TcpStream};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use super::board::connect;
use super::*;

/// The shared wire: the host's bytes reach every board, every board's bytes reach the host.
/// (On the reference wiring the boards do not hear one another's replies.)
///
/// Not [`crate::hub::Hub`]: that one serves in-process hosts and spaces its writes to a board
/// by a millisecond (for QEMU's serial FIFO), which would swamp the sub-millisecond latencies
/// measured here; this one is a TCP endpoint for the host's own transports and forwards
/// every byte at once.
struct Hub {
    addr: SocketAddr,
    stop: Arc<AtomicBool>,
    streams: Arc<Mutex<Vec<TcpStream>>>,
    threads: Vec<JoinHandle<()>>,
}

impl Hub {
    fn start(board_ports: &[u16]) -> Result<Hub> {
        let listener = TcpListener::bind("127.0.0.1:0")
            .map_err(|e| GpsimError(format!("hub: cannot listen: {e}")))?;
        let addr = listener.local_addr().unwrap();
        listener.set_nonblocking(true).unwrap();
        let stop = Arc::new(AtomicBool::new(false));
        let streams: Arc<Mutex<Vec<TcpStream>>> = Arc::default();
        let host: Arc<Mutex<Option<TcpStream>>> = Arc::default();
        let mut boards = Vec::new();
        for &port in board_ports {
            let s = connect(port)
                .map_err(|e| GpsimError(format!("hub: board UART port {port}: {e}")))?;
            s.set_read_timeout(None).unwrap();
            streams.lock().unwrap().push(s.try_clone().unwrap());
            boards.push(s);
        }
        let mut threads = Vec::new();

        // Board -> host: each board's replies go to the current host connection.
        for mut b in boards.iter().map(|b| b.try_clone().unwrap()) {
            let host = host.clone();
            threads.push(std::thread::spawn(move || {
                let mut buf = [0u8; 64];
                while let Ok(n) = b.read(&mut buf) {
                    if n == 0 {
                        break;
                    }
                    if let Some(h) = host.lock().unwrap().as_mut() {
                        let _ = h.write_all(&buf[..n]);
                    }
                }
            }));
        }

        // Host connections: accept, then copy the host's bytes to every board.
        let (stop2, streams2, host2) = (stop.clone(), streams.clone(), host.clone());
        threads.push(std::thread::spawn(move || {
            let mut reader: Option<TcpStream> = None;
            while !stop2.load(Ordering::Relaxed) {
                if let Ok((s, _)) = listener.accept() {
                    s.set_nonblocking(false).unwrap();
                    s.set_nodelay(true).unwrap();
                    s.set_read_timeout(Some(Duration::from_millis(20))).unwrap();
                    streams2.lock().unwrap().push(s.try_clone().unwrap());
                    *host2.lock().unwrap() = Some(s.try_clone().unwrap());
                    reader = Some(s);
                }
                let Some(r) = reader.as_mut() else {
                    std::thread::sleep(Duration::from_millis(5));
                    continue;
                };
                let mut buf = [0u8; 256];
                match r.read(&mut buf) {
                    Ok(0) => reader = None,
                    Ok(n) => {
                        for b in boards.iter_mut() {
                            let _ = b.write_all(&buf[..n]);
                        }
                    }
                    Err(e)
                        if matches!(
                            e.kind(),
                            std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut
                        ) => {}
                    Err(_) => reader = None,
                }
            }
        }));
        Ok(Hub {
            addr,
            stop,
            streams,
            threads,
        })
    }
}

impl Drop for Hub {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        for s in self.streams.lock().unwrap().iter() {
            let _ = s.shutdown(Shutdown::Both);
        }
        for t in self.threads.drain(..) {
            let _ = t.join();
        }
    }
}

/// Several simulated boards on one bus behind a hub.
pub struct LegacyBus {
    // The hub drops first (its threads hold the boards' UART sockets), then the boards.
    hub: Hub,
    boards: Vec<GpsimBoard>,
}

impl LegacyBus {
    /// Starts the boards for `links` (each 1..=6) in real-time mode and the hub.
    pub fn start(links: &[u8]) -> Result<LegacyBus> {
        Self::start_with(links, BoardOptions::default())
    }

    /// The same with explicit options.
    pub fn start_with(links: &[u8], options: BoardOptions) -> Result<LegacyBus> {
        let boards = links
            .iter()
            .map(|&l| GpsimBoard::start(l, options))
            .collect::<Result<Vec<_>>>()?;
        let ports: Vec<u16> = boards.iter().map(|b| b.uart_port).collect();
        let hub = Hub::start(&ports)?;
        Ok(LegacyBus { hub, boards })
    }

    /// The address the host connects to (`TcpTransport::connect(&addr.to_string(), ...)`).
    pub fn host_addr(&self) -> SocketAddr {
        self.hub.addr
    }

    /// The board for `link`; panics if the bus has none (a test bug, not a bus fault).
    pub fn board(&mut self, link: u8) -> &mut GpsimBoard {
        self.boards
            .iter_mut()
            .find(|b| b.link == link)
            .unwrap_or_else(|| panic!("no simulated board for link {link} on this bus"))
    }

    /// All boards.
    pub fn boards(&mut self) -> &mut [GpsimBoard] {
        &mut self.boards
    }

    /// One line per board: simulated cycles and UART counters, for failure messages.
    pub fn diagnostics(&mut self) -> String {
        let mut out = String::new();
        for b in &mut self.boards {
            let cycles = b.cycles().map(|c| c.to_string()).unwrap_or_else(|e| e.0);
            let stats = b
                .uart_stats()
                .map(|(f, t, r)| format!("framing_errors={f} to_pic={t} from_pic={r}"))
                .unwrap_or_else(|e| e.0);
            out.push_str(&format!("board {}: cycles={cycles} {stats}\n", b.link));
        }
        out
    }

    /// A raw byte connection to the bus as the host sees it.
    pub fn raw_host(&self) -> Result<RawHost> {
        let s = connect(self.hub.addr.port())
            .map_err(|e| GpsimError(format!("hub {}: {e}", self.hub.addr)))?;
        Ok(RawHost { stream: s })
    }
}

/// The wire as the host sees it, byte for byte: for checks below any client (that a byte
/// is NOT answered, that a partial transaction is dropped after a gap).
pub struct RawHost {
    stream: TcpStream,
}

impl RawHost {
    /// Sends bytes as they are.
    pub fn send(&mut self, bytes: &[u8]) -> Result<()> {
        self.stream
            .write_all(bytes)
            .map_err(|e| GpsimError(format!("raw host: send: {e}")))
    }

    /// Collects what arrives until `n` bytes are in or `within` has passed.
    pub fn recv(&mut self, n: usize, within: Duration) -> Result<Vec<u8>> {
        let deadline = Instant::now() + within;
        let mut got = Vec::new();
        let mut buf = [0u8; 64];
        while got.len() < n {
            let left = deadline.saturating_duration_since(Instant::now());
            if left.is_zero() {
                break;
            }
            self.stream.set_read_timeout(Some(left)).unwrap();
            match self.stream.read(&mut buf) {
                Ok(0) => return err("raw host: hub closed the connection"),
                Ok(k) => got.extend_from_slice(&buf[..k]),
                Err(e)
                    if matches!(
                        e.kind(),
                        std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut
                    ) =>
                {
                    break
                }
                Err(e) => return err(format!("raw host: recv: {e}")),
            }
        }
        Ok(got)
    }

    /// One transaction: send `bytes`, wait up to `within` for `reply_len` bytes.
    pub fn transact(
        &mut self,
        bytes: &[u8],
        reply_len: usize,
        within: Duration,
    ) -> Result<Vec<u8>> {
        self.send(bytes)?;
        self.recv(reply_len, within)
    }
}
