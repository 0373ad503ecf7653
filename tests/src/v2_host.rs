//! The host side of a protocol v2 bus behind the [`Hub`]: frames per board port, split at
//! 0x00, and the request/reply patterns the system tests use. Board `a` sits on hub port
//! `a - 1`. Every wait is bounded.

use std::collections::HashMap;
use std::time::{Duration, Instant};

use heapless::Vec as HVec;
use protocol::v2::SyncState;
use protocol::v2::{decode_frame, encode_frame, Address, Frame, Request, Response, State, Sync};

use crate::hub::{Hub, Received};

/// How long an addressed request may wait for its reply (six emulators on two cores).
pub const REPLY_TIMEOUT: Duration = Duration::from_millis(500);

/// Host-side helper over the hub.
pub struct Host<'a> {
    /// The wire.
    pub hub: &'a Hub,
    partial: HashMap<usize, Vec<u8>>,
}

impl<'a> Host<'a> {
    /// A host on `hub`.
    pub fn new(hub: &'a Hub) -> Self {
        Host {
            hub,
            partial: HashMap::new(),
        }
    }

    /// Sends one request frame.
    pub fn send(&self, to: Address, msg: Request) {
        let w = encode_frame(&Frame::Request { to, msg }).unwrap();
        self.hub.send(&w).expect("hub send");
    }

    /// Collects complete board frames until `want` have arrived or `timeout` passes.
    pub fn frames(&mut self, want: usize, timeout: Duration) -> Vec<(usize, Frame)> {
        let end = Instant::now() + timeout;
        let mut out = Vec::new();
        while out.len() < want {
            let Some(left) = end.checked_duration_since(Instant::now()) else {
                break;
            };
            let Some(r) = self.hub.recv(left) else { break };
            self.split(r, &mut out);
        }
        out
    }

    fn split(&mut self, r: Received, out: &mut Vec<(usize, Frame)>) {
        let acc = self.partial.entry(r.board).or_default();
        for b in r.bytes {
            acc.push(b);
            if b == 0 {
                let f = decode_frame(acc).unwrap_or_else(|e| {
                    panic!(
                        "board port {} sent a malformed frame {acc:02x?}: {e:?}",
                        r.board
                    )
                });
                out.push((r.board, f));
                acc.clear();
            }
        }
    }

    /// Forgets partly received frames and whatever arrives within `period` (late answers to
    /// retries must not be taken for answers to later requests).
    pub fn settle(&mut self, period: Duration) {
        self.hub.collect(period);
        self.partial.clear();
    }

    /// One request to board `addr`, exactly one reply from it; `None` if none came.
    pub fn try_ask(&mut self, addr: u8, msg: Request, timeout: Duration) -> Option<Response> {
        self.send(Address::Board(addr), msg);
        let f = self.frames(1, timeout);
        let (port, Frame::Response { from, msg: r }) = f.into_iter().next()? else {
            panic!("board {addr}: a request frame came back")
        };
        assert_eq!(
            (port, from),
            (addr as usize - 1, addr),
            "wrong board answered"
        );
        Some(r)
    }

    /// One request to board `addr`, exactly one reply from it, or a panic with the wire log.
    pub fn ask(&mut self, addr: u8, msg: Request) -> Response {
        match self.try_ask(addr, msg.clone(), REPLY_TIMEOUT) {
            Some(r) => r,
            None => {
                let log = self.hub.log();
                let tail: Vec<String> = log[log.len().saturating_sub(12)..]
                    .iter()
                    .map(|e| format!("{:?} {:02x?}", e.from, e.bytes))
                    .collect();
                panic!(
                    "board {addr} did not answer {msg:?} within {REPLY_TIMEOUT:?}; wire log tail:\n{}",
                    tail.join("\n")
                )
            }
        }
    }

    /// The state of board `addr`.
    pub fn state(&mut self, addr: u8) -> State {
        match self.ask(addr, Request::GetState) {
            Response::State(s) => s,
            r => panic!("board {addr}: GetState answered {r:?}"),
        }
    }

    /// One sync cycle; the replies that arrive within `timeout`, in arrival order.
    pub fn sync_within(&mut self, duties: &[i16], timeout: Duration) -> Vec<(u8, SyncState)> {
        self.send(
            Address::Broadcast,
            Request::Sync(Sync {
                duties: HVec::from_slice(duties).unwrap(),
            }),
        );
        let f = self.frames(duties.len(), timeout);
        f.into_iter()
            .map(|(port, f)| match f {
                Frame::Response {
                    from,
                    msg: Response::Sync(s),
                } => {
                    assert_eq!(port + 1, from as usize);
                    (from, s)
                }
                f => panic!("sync answered with {f:?}"),
            })
            .collect()
    }

    /// One sync cycle (up to 1.5 s for all replies).
    pub fn sync(&mut self, duties: &[i16]) -> Vec<(u8, SyncState)> {
        self.sync_within(duties, Duration::from_millis(1500))
    }

    /// Asserts that no board says anything for `period`.
    pub fn silence(&mut self, period: Duration, what: &str) {
        let got = self.hub.collect(period);
        assert!(got.is_empty(), "{what}: boards answered {got:?}");
    }

    /// The guests start when the hub connects and need a moment to enable their UART; bytes
    /// before that are lost. Polls each of boards `1..=n` with `Identify` (bounded).
    pub fn wait_ready(&mut self, n: u8) {
        for a in 1..=n {
            self.wait_answering(a, Duration::from_secs(10));
        }
        self.settle(Duration::from_millis(300));
    }

    /// Polls board `a` with `Identify` until it answers (within `limit`, else a panic); the
    /// time it took.
    pub fn wait_answering(&mut self, a: u8, limit: Duration) -> Duration {
        let t0 = Instant::now();
        loop {
            self.send(Address::Board(a), Request::Identify);
            if !self.frames(1, Duration::from_millis(1000)).is_empty() {
                return t0.elapsed();
            }
            assert!(t0.elapsed() < limit, "board {a} never answered Identify");
        }
    }
}
