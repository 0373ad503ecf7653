//! Test-only (`qemu` feature): a byte sequence on the bus that makes one board panic, so the
//! system tests can check the panic path end to end (bridge off, reset, the board reports a
//! software reset and comes back unconfigured).
//!
//! The sequence is `0x00`, [`TRIGGER`], the board's address, `0x00`: between two frame
//! delimiters, so the board core sees one malformed frame (counted, never answered), and far
//! longer than any chance match of a real frame's bytes. The real-board build has no such
//! path: nothing received can make it panic on purpose.

use core::cell::Cell;

use critical_section::Mutex;

/// The text between the leading delimiter and the address byte.
pub const TRIGGER: &[u8] = b"joint-fw-qemu-test-panic@";

/// Bytes of `0x00 TRIGGER address 0x00` matched so far.
static MATCHED: Mutex<Cell<usize>> = Mutex::new(Cell::new(0));

/// Feeds one received byte; panics when the whole sequence for `address` has arrived.
pub fn on_rx_byte(byte: u8, address: u8) {
    let expected = |i: usize| -> u8 {
        match i {
            0 => 0,
            i if i <= TRIGGER.len() => TRIGGER[i - 1],
            i if i == TRIGGER.len() + 1 => address,
            _ => 0,
        }
    };
    let done = critical_section::with(|cs| {
        let m = MATCHED.borrow(cs);
        let mut i = m.get();
        if byte != expected(i) {
            // A delimiter can always start the sequence afresh.
            i = 0;
        }
        if byte == expected(i) {
            i += 1;
        }
        let done = i == TRIGGER.len() + 3;
        m.set(if done { 0 } else { i });
        done
    });
    if done {
        panic!("test panic requested over the bus (qemu build)");
    }
}
