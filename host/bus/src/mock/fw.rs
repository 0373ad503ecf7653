//! A board running the firmware's board core ([`joint_fw::Board`]) on the mock wire, in v2
//! or legacy mode, with its control tick at [`joint_fw::TICK_HZ`].

use joint_fw::{Board, BoardInfo, Settings};
use protocol::v2::ResetCause;

use super::board::SimBoard;
use super::joint::{JointHandle, SimHardware};

const TICK_US: u64 = 1_000_000 / joint_fw::TICK_HZ as u64;

/// One firmware board.
pub struct FwBoard {
    board: Board<SimHardware>,
    joint: JointHandle,
    next_tick_us: u64,
    turnaround_ns: u64,
    /// A reply is due; its first byte goes out at this time (after the turnaround).
    start_at: Option<u64>,
    /// When the last byte heard finished arriving (ns).
    last_rx_ns: u64,
}

impl FwBoard {
    /// From the end of a request to the earliest first start bit of the reply: the receive
    /// interrupt, decoding the frame, encoding the reply and raising the RS-485 driver
    /// enable on a 168 MHz Cortex-M4 (a few thousand cycles). It runs while the board core's
    /// reply delay counts down, so a reply starts at the later of the two.
    pub const TURNAROUND_NS: u64 = 10_000;

    /// A board with `settings` (address, mode, baud) driving `joint`, powered up at `now_ns`.
    pub fn new(settings: Settings, joint: JointHandle, now_ns: u64) -> Self {
        let now_us = now_ns / 1000;
        FwBoard {
            board: Self::boot(settings, &joint, now_us, ResetCause::PowerOn),
            joint,
            next_tick_us: now_us + TICK_US,
            turnaround_ns: Self::TURNAROUND_NS,
            start_at: None,
            last_rx_ns: now_ns,
        }
    }

    fn boot(
        settings: Settings,
        joint: &JointHandle,
        now_us: u64,
        reset_cause: ResetCause,
    ) -> Board<SimHardware> {
        let info = BoardInfo {
            board_id: 0x5EED_0000 | settings.address as u32,
            reset_cause,
        };
        Board::new(joint.hardware(), settings, info, now_us)
    }

    /// Sets the reply turnaround (0 for an ideal board).
    pub fn with_turnaround(mut self, t: std::time::Duration) -> Self {
        self.turnaround_ns = t.as_nanos() as u64;
        self
    }

    /// The board core (its configuration, faults, counters).
    pub fn board(&self) -> &Board<SimHardware> {
        &self.board
    }
}

impl SimBoard for FwBoard {
    fn address(&self) -> u8 {
        self.board.settings().address
    }

    fn hears_other_boards(&self) -> bool {
        match self.board.settings().mode {
            joint_fw::Mode::V2 => true,
            joint_fw::Mode::Legacy { shared_pair } => shared_pair,
        }
    }

    fn on_byte(&mut self, t_ns: u64, byte: u8, _framing_error: bool) {
        // The firmware's receive path takes every byte; a garbled one fails the frame's CRC.
        self.last_rx_ns = t_ns;
        self.board.on_rx_byte(byte, t_ns / 1000);
    }

    fn next_wake(&self) -> Option<u64> {
        let tick = self.next_tick_us * 1000;
        let tx = match self.start_at {
            Some(t) => Some(t),
            None => self.board.tx_ready_at().map(|us| us * 1000),
        };
        Some(tx.map_or(tick, |t| t.min(tick)))
    }

    fn run_until(&mut self, t_ns: u64, tx: &mut Vec<u8>) {
        let now_us = t_ns / 1000;
        while self.next_tick_us <= now_us {
            self.board.tick(self.next_tick_us);
            self.next_tick_us += TICK_US;
        }
        if self.start_at.is_none()
            && self.board.tx_ready_at().is_some_and(|r| r <= now_us)
            && !self.board.driver_enable()
        {
            self.start_at = Some(t_ns.max(self.last_rx_ns + self.turnaround_ns));
        }
        if self.start_at.is_some_and(|s| s <= t_ns) {
            self.start_at = None;
            // The UART takes bytes back to back once a reply has started.
            while let Some(b) = self.board.poll_tx(now_us) {
                tx.push(b);
                if tx.len() > protocol::v2::MAX_FRAME_LEN {
                    break;
                }
            }
        }
    }

    fn joint(&self) -> &JointHandle {
        &self.joint
    }

    fn reset(&mut self, t_ns: u64, cause: ResetCause) {
        let now_us = t_ns / 1000;
        let settings = *self.board.settings();
        self.board = Self::boot(settings, &self.joint, now_us, cause);
        self.next_tick_us = now_us + TICK_US;
        self.start_at = None;
    }
}
