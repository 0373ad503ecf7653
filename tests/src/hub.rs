//! The multi-drop hub: plays the RS-485 pair between the host and several boards.
//!
//! - What the host sends reaches every board.
//! - What a board sends reaches the host and, as on a real half-duplex pair, every other board
//!   (v2 boards chain their sync replies on hearing the previous one), unless the hub models the
//!   legacy reference wiring where boards hear only the host ([`Wiring::HostOnly`]).
//! - A board that starts transmitting while another board's frame is still open (its end
//!   marker not yet sent) collides with it: the hub records a [`Collision`] and forwards the
//!   bytes anyway, garbled as they would be on the wire, so a test sees both.
//!
//! A board port is any byte stream ([`BoardPort`]): the QEMU launcher uses FIFOs
//! (`-serial pipe:`), because QEMU 7.2's TCP socket chardev feeding the STM32 USART model drops
//! a byte now and then when small segments arrive back to back (measured with one board: up to
//! 20 of 300 bursts of four 1–3 byte writes lost a byte over TCP, none of 900 over a FIFO). On
//! a real wire bytes are not lost that way, and the legacy protocol cannot recover from a lost
//! byte. Writes to a board are made by one writer thread per board, merging whatever is queued
//! into one write and leaving at least [`WRITE_SPACING`] between writes.
//!
//! Every byte goes into a time-stamped [`WireEvent`] log with its sender, which the wire itself
//! would not tell, so a test can check that a board never transmits outside its slot or to a
//! frame not addressed to it. No call blocks without a bound: receives take a timeout, and the
//! reader threads end when the board's connection closes.

use std::io::{self, Read, Write};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc::{self, Receiver, RecvTimeoutError, Sender};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

/// Who put bytes on the wire.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Source {
    /// The host.
    Host,
    /// Board port `i` (the order the ports were given in).
    Board(usize),
}

/// Bytes that appeared on the wire, in one piece as one sender wrote them.
#[derive(Debug, Clone)]
pub struct WireEvent {
    /// When the hub saw them.
    pub at: Instant,
    /// Who sent them.
    pub from: Source,
    /// The bytes.
    pub bytes: Vec<u8>,
}

/// Two boards transmitting at once.
#[derive(Debug, Clone)]
pub struct Collision {
    /// When.
    pub at: Instant,
    /// The board whose frame was still open.
    pub open: usize,
    /// The board that started talking over it.
    pub intruder: usize,
}

/// How the frames of a protocol end, for collision detection.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Framing {
    /// v2: a frame is open from its first byte to its 0x00 end marker.
    Cobs,
    /// Legacy: every reply is one byte; a frame is never left open.
    Bytes,
}

/// Who hears a board's transmission.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Wiring {
    /// One half-duplex pair: the host and every other board (a board's own receiver is off
    /// while it drives the line).
    SharedPair,
    /// The legacy reference wiring: boards' transmitters reach only the host.
    HostOnly,
}

/// Least time between two writes to one board's serial connection.
pub const WRITE_SPACING: Duration = Duration::from_millis(1);

/// How often a non-blocking reader polls its port.
const READ_POLL: Duration = Duration::from_micros(300);

struct Shared {
    writers: Vec<Sender<Vec<u8>>>,
    log: Vec<WireEvent>,
    collisions: Vec<Collision>,
    /// Board whose frame is open (first byte sent, end marker not yet).
    open: Option<usize>,
    framing: Framing,
    wiring: Wiring,
}

/// A board's bytes as received by the host.
#[derive(Debug, Clone)]
pub struct Received {
    /// When the hub forwarded them.
    pub at: Instant,
    /// Board port index.
    pub board: usize,
    /// The bytes.
    pub bytes: Vec<u8>,
}

/// One board's serial connection: what the board transmits is read from `rx` (which may be
/// non-blocking: `WouldBlock` is polled again), what it receives is written to `tx`.
pub struct BoardPort {
    /// The board's transmit side.
    pub rx: Box<dyn Read + Send>,
    /// The board's receive side.
    pub tx: Box<dyn Write + Send>,
}

/// The host's side of the wire, transmit only (see [`Hub::host_tx`]).
#[derive(Clone)]
pub struct HostTx {
    shared: Arc<Mutex<Shared>>,
}

impl HostTx {
    /// The host transmits `bytes`: every board receives them.
    pub fn send(&self, bytes: &[u8]) -> io::Result<()> {
        let mut s = self.shared.lock().expect("hub lock");
        s.log.push(WireEvent {
            at: Instant::now(),
            from: Source::Host,
            bytes: bytes.to_vec(),
        });
        for (i, w) in s.writers.iter().enumerate() {
            w.send(bytes.to_vec()).map_err(|_| {
                io::Error::new(
                    io::ErrorKind::BrokenPipe,
                    format!("hub: board port {i} is closed"),
                )
            })?;
        }
        Ok(())
    }
}

/// The hub. Dropping it stops its threads (readers end at their next poll or at end of file).
pub struct Hub {
    shared: Arc<Mutex<Shared>>,
    host_rx: Receiver<Received>,
    threads: Vec<JoinHandle<()>>,
    stop: Arc<AtomicBool>,
}

impl Hub {
    /// Starts a hub over the boards' serial connections, in port order.
    pub fn new(boards: Vec<BoardPort>, framing: Framing, wiring: Wiring) -> io::Result<Hub> {
        let mut writers = Vec::new();
        let mut threads = Vec::new();
        let mut readers = Vec::new();
        for (i, port) in boards.into_iter().enumerate() {
            let (tx, rx) = mpsc::channel();
            writers.push(tx);
            let w = port.tx;
            threads.push(
                std::thread::Builder::new()
                    .name(format!("hub-write{i}"))
                    .spawn(move || write_board(w, rx))?,
            );
            readers.push(port.rx);
        }
        let shared = Arc::new(Mutex::new(Shared {
            writers,
            log: Vec::new(),
            collisions: Vec::new(),
            open: None,
            framing,
            wiring,
        }));
        let stop = Arc::new(AtomicBool::new(false));
        let (tx, host_rx) = mpsc::channel();
        for (i, r) in readers.into_iter().enumerate() {
            let shared = Arc::clone(&shared);
            let tx = tx.clone();
            let stop = Arc::clone(&stop);
            // Detached: a blocking reader ends when its board's process ends.
            std::thread::Builder::new()
                .name(format!("hub-board{i}"))
                .spawn(move || read_board(i, r, shared, tx, stop))?;
        }
        Ok(Hub {
            shared,
            host_rx,
            threads,
            stop,
        })
    }

    /// The host transmits `bytes`: every board receives them.
    pub fn send(&self, bytes: &[u8]) -> io::Result<()> {
        self.host_tx().send(bytes)
    }

    /// The host's transmitter alone, to send from another thread than the one receiving
    /// (the hub's receiver stays on one thread).
    pub fn host_tx(&self) -> HostTx {
        HostTx {
            shared: Arc::clone(&self.shared),
        }
    }

    /// The next bytes any board sent, waiting at most `timeout`.
    pub fn recv(&self, timeout: Duration) -> Option<Received> {
        match self.host_rx.recv_timeout(timeout) {
            Ok(r) => Some(r),
            Err(RecvTimeoutError::Timeout) | Err(RecvTimeoutError::Disconnected) => None,
        }
    }

    /// Everything the boards send during `period` (e.g. to check for silence).
    pub fn collect(&self, period: Duration) -> Vec<Received> {
        let end = Instant::now() + period;
        let mut out = Vec::new();
        while let Some(left) = end.checked_duration_since(Instant::now()) {
            match self.recv(left) {
                Some(r) => out.push(r),
                None => break,
            }
        }
        out
    }

    /// Drops whatever the host has not read yet.
    pub fn drain(&self) {
        while self.host_rx.try_recv().is_ok() {}
    }

    /// Every collision so far.
    pub fn collisions(&self) -> Vec<Collision> {
        self.shared.lock().expect("hub lock").collisions.clone()
    }

    /// The wire log so far.
    pub fn log(&self) -> Vec<WireEvent> {
        self.shared.lock().expect("hub lock").log.clone()
    }
}

impl Drop for Hub {
    fn drop(&mut self) {
        // Closing the channels ends the writers; the flag ends polling readers.
        self.stop.store(true, Ordering::Relaxed);
        self.shared.lock().expect("hub lock").writers.clear();
        for t in self.threads.drain(..) {
            let _ = t.join();
        }
    }
}

fn read_board(
    i: usize,
    mut s: Box<dyn Read + Send>,
    shared: Arc<Mutex<Shared>>,
    tx: Sender<Received>,
    stop: Arc<AtomicBool>,
) {
    let mut buf = [0u8; 256];
    loop {
        if stop.load(Ordering::Relaxed) {
            return;
        }
        let n = match s.read(&mut buf) {
            Ok(0) => return, // the board's process ended
            Ok(n) => n,
            Err(e) if e.kind() == io::ErrorKind::WouldBlock => {
                std::thread::sleep(READ_POLL);
                continue;
            }
            Err(e) if e.kind() == io::ErrorKind::Interrupted => continue,
            Err(_) => return,
        };
        let bytes = buf[..n].to_vec();
        let at = Instant::now();
        {
            let mut sh = shared.lock().expect("hub lock");
            if let Some(open) = sh.open {
                if open != i {
                    sh.collisions.push(Collision {
                        at,
                        open,
                        intruder: i,
                    });
                }
            }
            sh.open = match sh.framing {
                Framing::Cobs if bytes.last() != Some(&0) => Some(i),
                _ => None,
            };
            sh.log.push(WireEvent {
                at,
                from: Source::Board(i),
                bytes: bytes.clone(),
            });
            if sh.wiring == Wiring::SharedPair {
                for (j, w) in sh.writers.iter().enumerate() {
                    if j != i {
                        // A board that died cannot hear; its own reader reports the end.
                        let _ = w.send(bytes.clone());
                    }
                }
            }
            // Hand the bytes to the host under the same lock that forwarded them, so the host
            // receives them in wire order. Sent after the lock, a reader descheduled for a
            // millisecond let the next board (which had already heard these bytes and
            // answered) reach the host first: a sync reply order of 2, 1, 3, ... in CI.
            // The channel is unbounded, so the send does not block.
            if tx
                .send(Received {
                    at,
                    board: i,
                    bytes,
                })
                .is_err()
            {
                return;
            }
        }
    }
}

/// One board's writer: merges everything queued into one write, then waits [`WRITE_SPACING`].
fn write_board(mut s: Box<dyn Write + Send>, rx: Receiver<Vec<u8>>) {
    while let Ok(mut buf) = rx.recv() {
        while let Ok(more) = rx.try_recv() {
            buf.extend_from_slice(&more);
        }
        if s.write_all(&buf).and_then(|_| s.flush()).is_err() {
            return; // the board's process ended
        }
        std::thread::sleep(WRITE_SPACING);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::io::{pipe, PipeReader, PipeWriter};

    /// A fake board: what the hub sends it arrives on `heard`, what it says goes to `say`.
    struct Fake {
        heard: PipeReader,
        say: PipeWriter,
    }

    fn hub(n: usize, wiring: Wiring) -> (Hub, Vec<Fake>) {
        let mut ports = Vec::new();
        let mut fakes = Vec::new();
        for _ in 0..n {
            let (to_hub_r, to_hub_w) = pipe().unwrap();
            let (to_board_r, to_board_w) = pipe().unwrap();
            ports.push(BoardPort {
                rx: Box::new(to_hub_r),
                tx: Box::new(to_board_w),
            });
            fakes.push(Fake {
                heard: to_board_r,
                say: to_hub_w,
            });
        }
        (Hub::new(ports, Framing::Cobs, wiring).unwrap(), fakes)
    }

    fn read_n(r: &mut PipeReader, n: usize) -> Vec<u8> {
        let mut v = vec![0; n];
        r.read_exact(&mut v).unwrap();
        v
    }

    #[test]
    fn host_reaches_all_and_boards_reach_host_and_each_other() {
        let (hub, mut f) = hub(3, Wiring::SharedPair);
        hub.send(&[1, 2, 0]).unwrap();
        for b in &mut f {
            assert_eq!(read_n(&mut b.heard, 3), [1, 2, 0]);
        }
        f[1].say.write_all(&[7, 7, 0]).unwrap();
        let r = hub.recv(Duration::from_secs(5)).unwrap();
        assert_eq!((r.board, r.bytes.as_slice()), (1, &[7u8, 7, 0][..]));
        assert_eq!(read_n(&mut f[0].heard, 3), [7, 7, 0]);
        assert_eq!(read_n(&mut f[2].heard, 3), [7, 7, 0]);
        assert!(hub.collisions().is_empty());
        let log = hub.log();
        assert_eq!(log[0].from, Source::Host);
        assert_eq!(log[1].from, Source::Board(1));
    }

    #[test]
    fn a_board_talking_over_an_open_frame_is_a_collision() {
        let (hub, mut f) = hub(2, Wiring::SharedPair);
        f[0].say.write_all(&[5, 6]).unwrap(); // no end marker yet
        hub.recv(Duration::from_secs(5)).unwrap();
        f[1].say.write_all(&[9, 0]).unwrap();
        hub.recv(Duration::from_secs(5)).unwrap();
        let c = hub.collisions();
        assert_eq!(c.len(), 1);
        assert_eq!((c[0].open, c[0].intruder), (0, 1));
        // A board finishing its own frame is not a collision.
        f[0].say.write_all(&[0]).unwrap();
        hub.recv(Duration::from_secs(5)).unwrap();
        f[1].say.write_all(&[3, 0]).unwrap();
        hub.recv(Duration::from_secs(5)).unwrap();
        assert_eq!(hub.collisions().len(), 1);
    }

    #[test]
    fn reference_wiring_keeps_replies_from_other_boards() {
        let (hub, mut f) = hub(2, Wiring::HostOnly);
        f[0].say.write_all(&[4, 0]).unwrap();
        assert!(hub.recv(Duration::from_secs(5)).is_some());
        hub.send(&[8, 0]).unwrap();
        // Board 1 hears the host's bytes and nothing of board 0's reply before them.
        assert_eq!(read_n(&mut f[1].heard, 2), [8, 0]);
    }
}
