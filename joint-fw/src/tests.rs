//! Board-level tests: a board on a simulated joint, driven with real wire frames.

mod brake;
mod faults;
mod legacy_mode;
mod reply_delay;
mod requests;
mod sync_slots;
mod unconfigured;
mod unsupported;
mod watchdog_feed;

use heapless::Vec;
use protocol::legacy;
use protocol::v2::{
    decode_frame, encode_frame, Address, Config, Faults, Frame, NackReason, Request, ResetCause,
    Response, Sync, SyncState,
};

use crate::board::{legacy_pwm_to_duty, BoardInfo};
use crate::hw::Brake;
use crate::sim::{MotorParams, SimJoint};
use crate::tx::Release;
use crate::{Board, Settings};

const INFO: BoardInfo = BoardInfo {
    board_id: 0xC0FFEE,
    reset_cause: ResetCause::Unknown,
};

/// A v2 board as at power-up: [`Faults::UNCONFIGURED`] latched.
fn fresh_board(addr: u8) -> Board<SimJoint> {
    Board::new(
        SimJoint::new(MotorParams::default(), 12_345),
        Settings::v2(addr),
        INFO,
        0,
    )
}

/// A v2 board a host has configured (default [`Config`]) at time 0, as every host does first.
fn board(addr: u8) -> Board<SimJoint> {
    let mut b = fresh_board(addr);
    let r = reply(
        &mut b,
        Address::Board(addr),
        Request::Configure(Config::default()),
        0,
    );
    assert_eq!(
        r,
        Some(Response::Ack {
            faults: Faults::NONE
        })
    );
    b
}

fn wire(to: Address, msg: Request) -> protocol::v2::WireFrame {
    encode_frame(&Frame::Request { to, msg }).unwrap()
}

fn send(b: &mut Board<SimJoint>, bytes: &[u8], now: u64) {
    for &x in bytes {
        b.on_rx_byte(x, now);
    }
}

/// Everything the board transmits by `now` plus its reply delay (all bytes it releases then):
/// the reply to a request that ended at `now`.
fn drain(b: &mut Board<SimJoint>, now: u64) -> std::vec::Vec<u8> {
    let at = now + b.reply_delay_us();
    let mut out = std::vec::Vec::new();
    while let Some(x) = b.poll_tx(at) {
        out.push(x);
    }
    out
}

fn reply(b: &mut Board<SimJoint>, to: Address, msg: Request, now: u64) -> Option<Response> {
    send(b, &wire(to, msg), now);
    let bytes = drain(b, now);
    if bytes.is_empty() {
        return None;
    }
    match decode_frame(&bytes).expect("board sent a malformed frame") {
        Frame::Response { from, msg } => {
            assert_eq!(from, b.settings().address);
            Some(msg)
        }
        f => panic!("board sent a request {f:?}"),
    }
}

fn sync(duties: &[i16]) -> Request {
    Request::Sync(Sync {
        duties: Vec::from_slice(duties).unwrap(),
    })
}

/// Runs ticks at 1 kHz from `from` for `ms` milliseconds; returns the end time.
fn run(b: &mut Board<SimJoint>, from: u64, ms: u64) -> u64 {
    let mut t = from;
    for _ in 0..ms {
        t += 1000;
        b.tick(t);
    }
    t
}

/// Six boards on one simulated wire: every byte a board sends is heard by the others.
struct Bus {
    boards: std::vec::Vec<Board<SimJoint>>,
}

impl Bus {
    fn new(n: u8) -> Self {
        Bus {
            boards: (1..=n).map(board).collect(),
        }
    }
    /// Host sends `bytes` at `t0`; then runs the wire in 1 µs steps with `byte_us` per byte,
    /// returning (time, sender, byte) of every board byte until `t_end`.
    fn exchange(
        &mut self,
        bytes: &[u8],
        t0: u64,
        byte_us: u64,
        t_end: u64,
        skip: Option<u8>,
    ) -> std::vec::Vec<(u64, u8, u8)> {
        for b in &mut self.boards {
            send(b, bytes, t0);
        }
        let mut out = std::vec::Vec::new();
        let mut t = t0;
        let mut busy_until = t0;
        while t < t_end {
            if t >= busy_until {
                let mut talkers = std::vec::Vec::new();
                for (i, b) in self.boards.iter_mut().enumerate() {
                    let addr = b.settings().address;
                    if Some(addr) == skip {
                        // A dead board: whatever it would say never reaches the wire.
                        while b.poll_tx(t).is_some() {}
                        continue;
                    }
                    if let Some(x) = b.poll_tx(t) {
                        talkers.push((i, x));
                    }
                }
                assert!(talkers.len() <= 1, "collision at {t} µs: {talkers:?}");
                if let Some(&(i, x)) = talkers.first() {
                    let from = self.boards[i].settings().address;
                    out.push((t, from, x));
                    busy_until = t + byte_us;
                    // The byte is heard when its stop bit ends.
                    for (j, b) in self.boards.iter_mut().enumerate() {
                        if j != i {
                            b.on_rx_byte(x, t + byte_us);
                        }
                    }
                }
            }
            t += 1;
        }
        out
    }
}

fn frames_by_sender(bytes: &[(u64, u8, u8)]) -> std::vec::Vec<(u8, u64, u64, Response)> {
    let mut out = std::vec::Vec::new();
    let mut cur: std::vec::Vec<u8> = std::vec::Vec::new();
    let mut start = 0;
    for &(t, from, x) in bytes {
        if cur.is_empty() {
            start = t;
        }
        cur.push(x);
        if x == 0 {
            let Frame::Response { from: f, msg } = decode_frame(&cur).unwrap() else {
                panic!()
            };
            assert_eq!(f, from);
            out.push((from, start, t, msg));
            cur.clear();
        }
    }
    assert!(cur.is_empty(), "unterminated reply");
    out
}

fn legacy_board(link: u8, shared: bool) -> Board<SimJoint> {
    Board::new(
        SimJoint::new(MotorParams::default(), 999),
        Settings::legacy(link, shared),
        INFO,
        0,
    )
}
