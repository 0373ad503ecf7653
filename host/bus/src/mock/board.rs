//! What the simulated wire needs from a simulated board.

use protocol::v2::ResetCause;

use super::joint::JointHandle;

/// A simulated board on the mock wire. Times are nanoseconds of virtual time.
///
/// The wire calls [`SimBoard::on_byte`] when a byte finishes arriving, then
/// [`SimBoard::run_until`] at that time and at every [`SimBoard::next_wake`], and sends
/// whatever bytes the board hands back, back to back from that instant.
pub trait SimBoard: Send {
    /// Bus address (v2) or link (legacy).
    fn address(&self) -> u8;
    /// Whether the board hears the other boards' bytes (v2 boards must, to follow the sync
    /// slots; legacy boards on the reference wiring hear only the host).
    fn hears_other_boards(&self) -> bool {
        true
    }
    /// A byte heard on the wire, complete at `t_ns`; `framing_error` is the UART's flag.
    fn on_byte(&mut self, t_ns: u64, byte: u8, framing_error: bool);
    /// When the board next needs to run (a pending reply, a slot deadline, its tick).
    fn next_wake(&self) -> Option<u64>;
    /// Runs the board up to `t_ns` and appends the bytes it starts transmitting then.
    fn run_until(&mut self, t_ns: u64, tx: &mut Vec<u8>);
    /// The joint it drives.
    fn joint(&self) -> &JointHandle;
    /// The board resets at `t_ns` (brown-out, watchdog, a crash...): it forgets everything
    /// and starts again as at power-up, reporting `cause`. The joint keeps turning by itself.
    fn reset(&mut self, t_ns: u64, cause: ResetCause);
}
