//! The mock bus: simulated boards on one simulated multi-drop wire, in virtual time.
//!
//! [`MockBus`] is a cheap, cloneable handle: the client talks to it through a [`MockPort`]
//! (a [`crate::Transport`]), while a test or the closed-loop simulator reaches into the
//! same bus to inject faults or couple each [`JointHandle`] to its own dynamics. v2 boards run
//! the firmware's board core (`joint_fw`); legacy boards are a model of the PIC board.

mod board;
mod faults;
mod fw;
mod joint;
mod pic;
mod plant;
mod serve;
mod wire;

pub use board::SimBoard;
pub use faults::{BoardFaults, LineFaults, WireCounters};
pub use fw::FwBoard;
pub use joint::{JointHandle, JointState, SimHardware};
pub use pic::PicBoard;
pub use plant::CoupledPlant;
pub use serve::{serve_stream, ServeStats};
pub use wire::{RxByte, Wire};

use std::sync::{Arc, Mutex, MutexGuard};
use std::time::Duration;

use crate::transport::MockPort;

/// Which protocol the simulated boards speak.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
pub enum MockProtocol {
    /// Bus protocol v2 (the new boards).
    V2,
    /// The PIC byte protocol.
    Legacy,
}

/// A handle on one simulated bus.
#[derive(Clone)]
pub struct MockBus {
    wire: Arc<Mutex<Wire>>,
    baud: u32,
    protocol: MockProtocol,
    addresses: Arc<Vec<u8>>,
}

impl MockBus {
    /// A bus at `baud` carrying `boards`; `seed` drives the line faults.
    pub fn new(
        protocol: MockProtocol,
        baud: u32,
        boards: Vec<Box<dyn SimBoard>>,
        seed: u64,
    ) -> Self {
        let addresses = boards.iter().map(|b| b.address()).collect();
        MockBus {
            wire: Arc::new(Mutex::new(Wire::new(baud, boards, seed))),
            baud,
            protocol,
            addresses: Arc::new(addresses),
        }
    }

    /// `n` v2 boards (the firmware's board core) at addresses 1..=n, default motors.
    pub fn v2(n: u8, baud: u32) -> Self {
        let boards = (1..=n)
            .map(|a| {
                let settings = joint_fw::Settings {
                    baud,
                    ..joint_fw::Settings::v2(a)
                };
                Box::new(FwBoard::new(settings, Self::joint_for(a), 0)) as _
            })
            .collect();
        MockBus::new(MockProtocol::V2, baud, boards, 1)
    }

    /// `n` legacy boards at links 1..=n: the firmware's board core in legacy mode on the
    /// reference wiring (boards hear only the host), default motors.
    pub fn legacy(n: u8, baud: u32) -> Self {
        Self::legacy_wired(n, baud, false)
    }

    /// The same on one shared half-duplex pair: every board also hears the others' replies.
    pub fn legacy_shared_pair(n: u8, baud: u32) -> Self {
        Self::legacy_wired(n, baud, true)
    }

    fn legacy_wired(n: u8, baud: u32, shared_pair: bool) -> Self {
        let boards = (1..=n)
            .map(|l| {
                let settings = joint_fw::Settings {
                    baud,
                    ..joint_fw::Settings::legacy(l, shared_pair)
                };
                Box::new(FwBoard::new(settings, Self::joint_for(l), 0)) as _
            })
            .collect();
        MockBus::new(MockProtocol::Legacy, baud, boards, 1)
    }

    /// One board of the firmware's board core per `(address, counts_per_rev)` (v2, or legacy on
    /// the reference wiring), each with a default motor whose encoder counts `counts_per_rev` per
    /// motor turn: what `port = "mock"` simulates for an arm configuration, so that the host's
    /// scaling of counts to joint angles holds for the simulated boards too.
    pub fn for_joints(protocol: MockProtocol, baud: u32, joints: &[(u8, u32)]) -> Self {
        let boards = joints
            .iter()
            .map(|&(a, counts_per_rev)| {
                let mode = match protocol {
                    MockProtocol::V2 => joint_fw::Settings::v2(a),
                    MockProtocol::Legacy => joint_fw::Settings::legacy(a, false),
                };
                let settings = joint_fw::Settings { baud, ..mode };
                let motor = joint_fw::MotorParams {
                    counts_per_rev,
                    ..joint_fw::MotorParams::default()
                };
                let joint = JointHandle::new(motor, (a as u16).wrapping_mul(0x2F1B));
                Box::new(FwBoard::new(settings, joint, 0)) as _
            })
            .collect();
        MockBus::new(protocol, baud, boards, 1)
    }

    /// `n` models of the original PIC board at links 1..=n (no watchdog, no resync on a
    /// gap: a lost byte leaves a board out of step until the host recovers it).
    pub fn pic(n: u8, baud: u32) -> Self {
        let boards = (1..=n)
            .map(|l| Box::new(PicBoard::new(l, Self::joint_for(l))) as _)
            .collect();
        MockBus::new(MockProtocol::Legacy, baud, boards, 1)
    }

    /// A default joint whose counter starts at a different value per address (a real
    /// counter starts anywhere; the board core extends it from there).
    fn joint_for(address: u8) -> JointHandle {
        JointHandle::new(
            joint_fw::MotorParams::default(),
            (address as u16).wrapping_mul(0x2F1B),
        )
    }

    /// Replaces the seed of the line faults (each seed replays exactly).
    pub fn with_seed(self, seed: u64) -> Self {
        self.lock().reseed(seed);
        self
    }

    /// A client-side port in virtual time (tests, simulator, benchmarks).
    pub fn port(&self) -> MockPort {
        MockPort::new(self.clone(), false)
    }

    /// A port paced to wall-clock time (interactive use of `--port mock`).
    pub fn paced_port(&self) -> MockPort {
        MockPort::new(self.clone(), true)
    }

    /// Baud rate of the wire.
    pub fn baud(&self) -> u32 {
        self.baud
    }
    /// Protocol of the boards.
    pub fn protocol(&self) -> MockProtocol {
        self.protocol
    }
    /// Address of each board, in the order given.
    pub fn addresses(&self) -> &[u8] {
        &self.addresses
    }

    /// Locks the wire (to run it, or to read its counters).
    pub fn lock(&self) -> MutexGuard<'_, Wire> {
        self.wire.lock().unwrap_or_else(|e| e.into_inner())
    }

    /// Virtual time now.
    pub fn now(&self) -> Duration {
        Duration::from_nanos(self.lock().now())
    }

    /// Runs the bus (boards, motors, watchdogs) until `t` of virtual time.
    pub fn advance_to(&self, t: Duration) {
        self.lock().advance_to(t.as_nanos() as u64);
    }

    fn index(&self, address: u8) -> Option<usize> {
        self.addresses.iter().position(|&a| a == address)
    }

    /// The joint of the (first) board at `address`.
    pub fn joint(&self, address: u8) -> Option<JointHandle> {
        let i = self.index(address)?;
        Some(self.lock().boards()[i].joint().clone())
    }

    /// Couples a mechanical model to the boards (a whole simulated arm driving their
    /// encoders): the wire advances it with virtual time from now on.
    pub fn attach_plant(&self, plant: Box<dyn CoupledPlant>) {
        self.lock().attach_plant(plant);
    }

    /// Line faults (bit errors, lost bytes) from now on.
    pub fn set_line_faults(&self, f: LineFaults) {
        self.lock().set_line_faults(f);
    }

    /// Makes every board at `address` silent (or talkative again).
    pub fn set_silent(&self, address: u8, silent: bool) {
        self.with_faults(address, |f| f.silent = silent);
    }

    /// Resets every board at `address` now (a brown-out: power-on reset), as at power-up: a v2
    /// board forgets its configuration, latches `UNCONFIGURED` and reports the cause.
    pub fn reset(&self, address: u8) {
        self.reset_with_cause(address, protocol::v2::ResetCause::PowerOn);
    }

    /// [`MockBus::reset`] with another reset cause (the MCU's watchdog, a software reset...).
    pub fn reset_with_cause(&self, address: u8, cause: protocol::v2::ResetCause) {
        let mut w = self.lock();
        for (i, &a) in self.addresses.iter().enumerate() {
            if a == address {
                w.reset_board(i, cause);
            }
        }
    }

    /// Delays every reply of the boards at `address` by `delay`.
    pub fn set_reply_delay(&self, address: u8, delay: Duration) {
        self.with_faults(address, |f| f.reply_delay = delay);
    }

    fn with_faults(&self, address: u8, f: impl Fn(&mut BoardFaults)) {
        let mut w = self.lock();
        for (i, &a) in self.addresses.iter().enumerate() {
            if a == address {
                f(w.board_faults_mut(i));
            }
        }
    }

    /// Ground truth of what happened on the wire.
    pub fn counters(&self) -> WireCounters {
        self.lock().counters()
    }
}
