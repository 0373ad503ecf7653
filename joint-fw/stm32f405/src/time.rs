//! The time base: SysTick at 1 kHz from the 168 MHz core clock, extended to a 64-bit
//! microsecond clock by reading the down-counter between interrupts.
//!
//! Under QEMU the SysTick runs from the machine's fixed 168 MHz system clock (QEMU's RCC is a
//! stub, but netduinoplus2 clocks SysTick at SYSCLK = 168 MHz in wall-clock time; measured: 5 × 168 M
//! cycles took 4.98 s), so the same reload gives 1 kHz in both builds.

use core::cell::Cell;

use cortex_m::peripheral::{syst::SystClkSource, SCB, SYST};
use critical_section::Mutex;

/// Core clock, Hz (PLL on the real board; QEMU's fixed SYSCLK).
pub const CORE_HZ: u32 = 168_000_000;
/// Core cycles per control tick.
const RELOAD: u32 = CORE_HZ / joint_fw::TICK_HZ - 1;
const CYCLES_PER_US: u32 = CORE_HZ / 1_000_000;

static MILLIS: Mutex<Cell<u64>> = Mutex::new(Cell::new(0));

/// Starts SysTick at [`joint_fw::TICK_HZ`] with its interrupt enabled.
/// SysTick keeps running after the handle goes; time is read via `SYST::get_current`.
pub fn start(mut syst: SYST) {
    syst.set_clock_source(SystClkSource::Core);
    syst.set_reload(RELOAD);
    syst.clear_current();
    syst.enable_interrupt();
    syst.enable_counter();
}

/// Called first in the SysTick handler.
pub fn on_systick() {
    critical_section::with(|cs| {
        let m = MILLIS.borrow(cs);
        m.set(m.get() + 1);
    });
}

/// Microseconds since start. Safe against a SysTick wrap between the two reads: if the
/// interrupt is pending, the wrap has happened and the counter is read again.
pub fn now_us() -> u64 {
    critical_section::with(|cs| {
        let mut ms = MILLIS.borrow(cs).get();
        let mut val = SYST::get_current();
        if SCB::is_pendst_pending() {
            ms += 1;
            val = SYST::get_current();
        }
        ms * 1000 + ((RELOAD - val.min(RELOAD)) / CYCLES_PER_US) as u64
    })
}
