//! The independent watchdog: resets the MCU when the firmware stops running its control tick.
//!
//! Started at boot, once the configuration word is known to be valid, and fed from the main
//! loop only when a control tick has completed since the last feed ([`crate::main`]). So it
//! is fed only while both the 1 kHz SysTick handler (which runs `Board::tick`) and the main
//! loop are alive: a handler stuck in a loop, interrupts masked for good, a hung tick or a
//! main loop that never returns from a critical section all stop the feeding, and the board
//! resets with the bridge off (the reset puts TIM1's pins back to floating inputs, held off by
//! the gate driver's pull-downs) and the brake engaged.
//!
//! Period: prescaler /4 and reload 400 on the ~32 kHz LSI, 50 ms nominally. The LSI varies
//! from 17 to 47 kHz between parts (datasheet), so the real period is 34–94 ms: always far
//! above the 1 ms between feeds (no legitimate path blocks the tick that long; the longest
//! critical section is a few microseconds), and about the bus watchdog's default 100 ms, so
//! a hung board stops its motor no later than a silent host would have it stopped.
//!
//! QEMU's netduinoplus2 does not emulate the IWDG (an unimplemented device: writes ignored,
//! reads 0), so under QEMU this code runs and does nothing; the bench checklist in
//! `joint-fw/README.md` says how to check it on a real board.

use stm32f4::stm32f405 as pac;

/// IWDG_PR value: divide the LSI by 4.
const PR_DIV4: u16 = 0;
/// IWDG_RLR value: 400 counts of LSI/4.
const RELOAD: u16 = 400 - 1;
/// Nominal period, ms (at the typical 32 kHz LSI).
pub const PERIOD_MS: u32 = 50;

const KEY_START: u16 = 0xCCCC;
const KEY_UNLOCK: u16 = 0x5555;
const KEY_FEED: u16 = 0xAAAA;

fn iwdg() -> &'static pac::iwdg::RegisterBlock {
    // SAFETY: the IWDG is only written here: once at boot, then by the main loop.
    unsafe { &*pac::IWDG::ptr() }
}

/// Starts the watchdog (it cannot be stopped again until the next reset).
pub fn start() {
    let w = iwdg();
    w.kr().write(|k| unsafe { k.bits(KEY_START) }); // also starts the LSI
    w.kr().write(|k| unsafe { k.bits(KEY_UNLOCK) });
    w.pr().write(|p| unsafe { p.bits(PR_DIV4) });
    w.rlr().write(|r| unsafe { r.bits(RELOAD) });
    // PVU/RVU clear once the values have crossed into the LSI domain (a few LSI cycles). Bounded:
    // if they never clear, the watchdog runs with its reset values (/4, 4095: ~512 ms), which
    // is still a watchdog, so boot goes on rather than hang here.
    for _ in 0..100_000 {
        if w.sr().read().bits() & 0b11 == 0 {
            break;
        }
    }
    feed();
}

/// Reloads the counter.
pub fn feed() {
    iwdg().kr().write(|k| unsafe { k.bits(KEY_FEED) });
}
