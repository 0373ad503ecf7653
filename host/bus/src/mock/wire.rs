//! The simulated multi-drop wire: a discrete-event simulation in virtual time.
//!
//! Every byte occupies the line for 10 bit times at the bus baud rate. What the host sends
//! reaches every board; what a board sends reaches the host and every other board (they must
//! hear the previous sync slot end). Two talkers overlapping garble each other's bytes for
//! every receiver (the line carries the AND of both, 0 being the dominant level) with a UART
//! framing error: a collision. Line faults (bit flips, lost bytes) hit each byte once, so all
//! receivers see the same corruption, as on one twisted pair.
//!
//! Nothing here sleeps: time jumps from one event (a byte ends, a board wakes) to the next,
//! so a test of ten thousand sync cycles takes milliseconds and replays exactly from its seed.

use std::collections::VecDeque;

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use super::board::SimBoard;
use super::faults::{BoardFaults, LineFaults, WireCounters};
use super::plant::CoupledPlant;

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Talker {
    Host,
    Board(usize),
}

#[derive(Debug, Clone, Copy)]
struct Tx {
    start: u64,
    end: u64,
    from: Talker,
    byte: u8,
    collided: bool,
}

/// A byte as the host's UART receives it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct RxByte {
    /// When its stop bit ended, ns of virtual time.
    pub t_ns: u64,
    /// The byte (garbled if it collided or a bit flipped).
    pub byte: u8,
    /// UART framing error.
    pub framing_error: bool,
}

/// The wire and the boards on it.
pub struct Wire {
    byte_ns: u64,
    now: u64,
    in_flight: Vec<Tx>,
    host_free: u64,
    board_free: Vec<u64>,
    boards: Vec<Box<dyn SimBoard>>,
    board_faults: Vec<BoardFaults>,
    /// When each board last ran (to skip a wake it already handled at this instant).
    ran_at: Vec<u64>,
    line: LineFaults,
    rng: ChaCha8Rng,
    host_rx: VecDeque<RxByte>,
    counters: WireCounters,
    scratch: Vec<u8>,
    /// The model that drives the boards' encoders, if one is attached.
    plant: Option<Box<dyn CoupledPlant>>,
}

impl Wire {
    /// An idle wire at `baud` with `boards`, line faults drawn from `seed`.
    pub fn new(baud: u32, boards: Vec<Box<dyn SimBoard>>, seed: u64) -> Self {
        let n = boards.len();
        Wire {
            byte_ns: protocol::v2::byte_time_ns(baud),
            now: 0,
            in_flight: Vec::new(),
            host_free: 0,
            board_free: vec![0; n],
            boards,
            board_faults: vec![BoardFaults::default(); n],
            ran_at: vec![u64::MAX; n],
            line: LineFaults::default(),
            rng: ChaCha8Rng::seed_from_u64(seed),
            host_rx: VecDeque::new(),
            counters: WireCounters::default(),
            scratch: Vec::new(),
            plant: None,
        }
    }

    /// Virtual time now, ns.
    pub fn now(&self) -> u64 {
        self.now
    }
    /// Time of one byte, ns.
    pub fn byte_ns(&self) -> u64 {
        self.byte_ns
    }
    /// The boards, in the order given.
    pub fn boards(&self) -> &[Box<dyn SimBoard>] {
        &self.boards
    }
    /// Resets board `i` (index in the order given) now, as at power-up, reporting `cause`.
    pub fn reset_board(&mut self, i: usize, cause: protocol::v2::ResetCause) {
        let now = self.now;
        self.boards[i].reset(now, cause);
        self.ran_at[i] = u64::MAX;
    }
    /// Restarts the fault generator from `seed`.
    pub fn reseed(&mut self, seed: u64) {
        self.rng = ChaCha8Rng::seed_from_u64(seed);
    }
    /// Line faults from now on.
    pub fn set_line_faults(&mut self, f: LineFaults) {
        self.line = f;
    }
    /// Faults of board `i` (index in the order given).
    pub fn board_faults_mut(&mut self, i: usize) -> &mut BoardFaults {
        &mut self.board_faults[i]
    }
    /// Ground-truth counters.
    pub fn counters(&self) -> WireCounters {
        self.counters
    }
    /// Couples `plant` to the boards: from now on it is advanced before time moves on.
    pub fn attach_plant(&mut self, mut plant: Box<dyn CoupledPlant>) {
        plant.advance_to(self.now);
        self.plant = Some(plant);
    }

    /// Moves virtual time to `t_ns`, advancing the coupled plant first (the boards then see
    /// the encoders as they are at `t_ns`).
    fn move_to(&mut self, t_ns: u64) {
        if t_ns > self.now {
            if let Some(p) = self.plant.as_mut() {
                p.advance_to(t_ns);
            }
            self.now = t_ns;
        }
    }

    /// The host starts sending `bytes` at `now` (after anything it is still sending).
    pub fn host_send(&mut self, bytes: &[u8]) {
        self.counters.host_bytes += bytes.len() as u64;
        let start = self.now.max(self.host_free);
        self.host_free = self.schedule(Talker::Host, start, bytes);
    }

    /// The next byte the host's UART received, if any has arrived by now.
    pub fn host_take(&mut self) -> Option<RxByte> {
        self.host_rx.pop_front()
    }

    /// Drops what the host received and did not read.
    pub fn host_discard(&mut self) {
        self.host_rx.clear();
    }

    /// Whether the host has unread bytes.
    pub fn host_has_rx(&self) -> bool {
        !self.host_rx.is_empty()
    }

    /// When the next event (a byte ending, a board waking) is due, if any is pending.
    pub fn next_event(&self) -> Option<u64> {
        let tx = self.in_flight.iter().map(|t| t.end).min();
        let wake = self.boards.iter().filter_map(|b| b.next_wake()).min();
        match (tx, wake) {
            (Some(a), Some(b)) => Some(a.min(b)),
            (a, b) => a.or(b),
        }
    }

    /// Runs until `t_ns`.
    pub fn advance_to(&mut self, t_ns: u64) {
        while self.step(t_ns) {}
        self.finish_at(t_ns);
    }

    /// Runs until a byte reaches the host or `deadline_ns` passes; returns whether one did.
    pub fn advance_until_rx(&mut self, deadline_ns: u64) -> bool {
        while self.host_rx.is_empty() {
            if !self.step(deadline_ns) {
                self.finish_at(deadline_ns);
                break;
            }
        }
        !self.host_rx.is_empty()
    }

    fn finish_at(&mut self, t_ns: u64) {
        if t_ns > self.now {
            self.move_to(t_ns);
            for i in 0..self.boards.len() {
                self.run_board(i);
            }
        }
    }

    fn schedule(&mut self, from: Talker, mut start: u64, bytes: &[u8]) -> u64 {
        for &byte in bytes {
            let end = start + self.byte_ns;
            self.in_flight.push(Tx {
                start,
                end,
                from,
                byte,
                collided: false,
            });
            start = end;
        }
        start
    }

    fn run_board(&mut self, i: usize) {
        let mut tx = std::mem::take(&mut self.scratch);
        tx.clear();
        self.ran_at[i] = self.now;
        self.boards[i].run_until(self.now, &mut tx);
        if !tx.is_empty() {
            let f = self.board_faults[i];
            if f.silent {
                self.counters.suppressed += tx.len() as u64;
            } else {
                self.counters.board_bytes += tx.len() as u64;
                let start = (self.now + f.reply_delay.as_nanos() as u64).max(self.board_free[i]);
                self.board_free[i] = self.schedule(Talker::Board(i), start, &tx);
            }
        }
        self.scratch = tx;
    }

    /// Processes the next event at or before `limit`; false if there is none.
    fn step(&mut self, limit: u64) -> bool {
        let next_tx = self
            .in_flight
            .iter()
            .enumerate()
            .min_by_key(|(_, t)| t.end)
            .map(|(i, t)| (i, t.end));
        let next_wake = self
            .boards
            .iter()
            .enumerate()
            .filter_map(|(i, b)| {
                let w = b.next_wake()?.max(self.now);
                // Already run at this instant and still due: nothing new can happen before
                // the next byte or microsecond.
                let w = if w == self.now && self.ran_at[i] == self.now {
                    self.now + 1000
                } else {
                    w
                };
                Some((i, w))
            })
            .min_by_key(|&(_, w)| w);
        match (next_tx, next_wake) {
            (Some((i, end)), w) if end <= limit && w.is_none_or(|(_, w)| end <= w) => {
                self.move_to(end);
                self.complete(i);
                true
            }
            (_, Some((b, w))) if w <= limit => {
                self.move_to(w);
                self.run_board(b);
                true
            }
            _ => false,
        }
    }

    fn complete(&mut self, i: usize) {
        let mut tx = self.in_flight.swap_remove(i);
        let mut byte = tx.byte;
        let mut framing_error = false;
        for other in self.in_flight.iter_mut() {
            if other.from != tx.from && other.start < tx.end && other.end > tx.start {
                if !tx.collided && !other.collided {
                    self.counters.collisions += 1;
                }
                other.collided = true;
                tx.collided = true;
                byte &= other.byte;
            }
        }
        if tx.collided {
            framing_error = true;
            self.counters.collided_bytes += 1;
        }
        if self.line.drop_rate > 0.0 && self.rng.random_bool(self.line.drop_rate.min(1.0)) {
            self.counters.dropped += 1;
            return;
        }
        if self.line.bit_error_rate > 0.0 {
            let mut hit = false;
            for bit in 0..10 {
                if self.rng.random_bool(self.line.bit_error_rate.min(1.0)) {
                    hit = true;
                    match bit {
                        // Start or stop bit: the UART flags a framing error; a lost start bit
                        // also shifts the byte, modelled as a random one.
                        0 => {
                            framing_error = true;
                            byte = self.rng.random();
                        }
                        9 => framing_error = true,
                        b => byte ^= 1 << (b - 1),
                    }
                }
            }
            if hit {
                self.counters.corrupted += 1;
            }
        }
        let t_ns = self.now;
        if let Talker::Board(_) = tx.from {
            self.host_rx.push_back(RxByte {
                t_ns,
                byte,
                framing_error,
            });
        }
        for j in 0..self.boards.len() {
            let hears = match tx.from {
                Talker::Host => true,
                Talker::Board(k) => k != j && self.boards[j].hears_other_boards(),
            };
            if hears {
                self.boards[j].on_byte(t_ns, byte, framing_error);
                self.run_board(j);
            }
        }
    }
}
