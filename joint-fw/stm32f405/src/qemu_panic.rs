//! Test-only (`qemu` feature): byte sequences on the bus that make one board fail on purpose,
//! so the system tests can check the failure paths end to end (bridge off, reset, the board
//! reports a software reset and comes back unconfigured).
//!
//! A sequence is `0x00`, its text, the board's address, `0x00`: between two frame delimiters,
//! so the board core sees one malformed frame (counted, never answered), and far longer than
//! any chance match of a real frame's bytes. [`PANIC`] panics; [`FAULT`] executes a permanently
//! undefined instruction, a UsageFault that escalates to HardFault. The real-board build has
//! no such path: nothing received can make it fail on purpose.

use core::cell::Cell;

use critical_section::Mutex;

/// Text of the sequence that panics.
pub const PANIC: &[u8] = b"joint-fw-qemu-test-panic@";
/// Text of the sequence that faults.
pub const FAULT: &[u8] = b"joint-fw-qemu-test-fault@";

/// Bytes matched so far of each sequence.
static MATCHED: Mutex<Cell<[usize; 2]>> = Mutex::new(Cell::new([0; 2]));

/// Advances a match of `0x00 text address 0x00` by `byte`; true when it is complete.
fn step(matched: &mut usize, text: &[u8], address: u8, byte: u8) -> bool {
    let expected = |i: usize| -> u8 {
        match i {
            0 => 0,
            i if i <= text.len() => text[i - 1],
            i if i == text.len() + 1 => address,
            _ => 0,
        }
    };
    if byte != expected(*matched) {
        // A delimiter can always start the sequence afresh.
        *matched = 0;
    }
    if byte == expected(*matched) {
        *matched += 1;
    }
    let done = *matched == text.len() + 3;
    if done {
        *matched = 0;
    }
    done
}

/// Feeds one received byte; fails as asked when a whole sequence for `address` has arrived.
pub fn on_rx_byte(byte: u8, address: u8) {
    let (panic, fault) = critical_section::with(|cs| {
        let cell = MATCHED.borrow(cs);
        let mut m = cell.get();
        let r = (
            step(&mut m[0], PANIC, address, byte),
            step(&mut m[1], FAULT, address, byte),
        );
        cell.set(m);
        r
    });
    if panic {
        panic!("test panic requested over the bus (qemu build)");
    }
    if fault {
        cortex_m::asm::udf();
    }
}
