//! What the simulated wire needs from a simulated board.

use std::sync::{Arc, Mutex, MutexGuard};

use super::joint::SimJoint;

/// A simulated board on the mock wire. Times are nanoseconds of virtual time.
///
/// The wire calls [`SimBoard::on_byte`] when a byte finishes arriving, then
/// [`SimBoard::run_until`] at that time and at every [`SimBoard::next_wake`], and sends
/// whatever bytes the board hands back, back to back from that instant.
pub trait SimBoard: Send {
    /// Bus address (v2) or link (legacy).
    fn address(&self) -> u8;
    /// A byte heard on the wire, complete at `t_ns`; `framing_error` is the UART's flag.
    fn on_byte(&mut self, t_ns: u64, byte: u8, framing_error: bool);
    /// When the board next needs to run (a pending reply, a slot deadline, its tick).
    fn next_wake(&self) -> Option<u64>;
    /// Runs the board up to `t_ns` and appends the bytes it starts transmitting then.
    fn run_until(&mut self, t_ns: u64, tx: &mut Vec<u8>);
    /// The joint it drives.
    fn joint(&self) -> &JointHandle;
}

/// A simulated joint shared between its board and whoever couples it to a larger model
/// (the closed-loop simulator). Also keeps the history of duties the board applied, so a
/// test can check that no duty the host never sent was ever applied.
#[derive(Debug, Clone, Default)]
pub struct JointHandle(Arc<Mutex<JointState>>);

/// The shared state behind a [`JointHandle`].
#[derive(Debug, Default)]
pub struct JointState {
    /// Motor, encoder and current sense.
    pub joint: SimJoint,
    /// Every distinct duty the board applied, in order (native units of its protocol:
    /// ±1000 for v2, ±900 PWM values for legacy boards).
    pub applied: Vec<i32>,
}

impl JointHandle {
    /// A handle on `joint`.
    pub fn new(joint: SimJoint) -> Self {
        JointHandle(Arc::new(Mutex::new(JointState {
            joint,
            applied: Vec::new(),
        })))
    }
    /// Locks the joint (never poisoned in practice: nothing panics while holding it).
    pub fn lock(&self) -> MutexGuard<'_, JointState> {
        self.0.lock().unwrap_or_else(|e| e.into_inner())
    }
    /// Records a duty the board applies (native units) and sets the motor's (±1000).
    pub fn apply(&self, native: i32, duty: i16) {
        let mut s = self.lock();
        if s.applied.last() != Some(&native) {
            s.applied.push(native);
        }
        s.joint.set_duty(duty);
    }
}
