//! The time base: a 64-bit microsecond clock from TIM2 (32-bit, 1 MHz) and the 1 kHz control
//! tick from SysTick.
//!
//! The clock is read from a free-running hardware counter rather than counted in the tick
//! interrupt, so it stays right when ticks are late or merged (a busy interrupt on the real
//! chip; a descheduled emulator under QEMU, which delivers one SysTick for several periods).
//! TIM2's input clock is 84 MHz on the real board (APB1 × 2) and 1 GHz in QEMU's timer model
//! (measured: 5.95 M counts/s at prescaler 167), hence the two prescalers. SysTick runs from
//! the 168 MHz core clock in both (QEMU clocks netduinoplus2's SysTick at 168 MHz regardless
//! of its stub RCC; measured: 5 × 168 M cycles in 4.98 s).

use core::cell::Cell;

use cortex_m::peripheral::{syst::SystClkSource, SYST};
use critical_section::Mutex;
use stm32f4::stm32f405 as pac;

/// Core clock, Hz (PLL on the real board; QEMU's fixed SYSCLK).
pub const CORE_HZ: u32 = 168_000_000;
/// Core cycles per control tick.
const RELOAD: u32 = CORE_HZ / joint_fw::TICK_HZ - 1;

/// TIM2 prescaler for 1 µs counts.
#[cfg(feature = "qemu")]
const TIM2_PSC: u32 = 1_000 - 1;
#[cfg(not(feature = "qemu"))]
const TIM2_PSC: u32 = 84 - 1;

/// (last 32-bit reading, wraps so far).
static CLOCK: Mutex<Cell<(u32, u32)>> = Mutex::new(Cell::new((0, 0)));

/// Starts the microsecond clock (TIM2) and SysTick at [`joint_fw::TICK_HZ`] with its
/// interrupt enabled. SysTick keeps running after the handle goes.
pub fn start(mut syst: SYST, dp: &pac::Peripherals) {
    // Enabled with the errata delay: a prescaler write right after the enable can be lost.
    crate::rcc::enable_apb1(crate::rcc::TIM2);
    let t = &dp.TIM2;
    t.psc().write(|w| unsafe { w.bits(TIM2_PSC) });
    t.arr().write(|w| unsafe { w.bits(u32::MAX) });
    t.egr().write(|w| unsafe { w.bits(1) }); // UG: load the prescaler, count from 0
    t.cr1().write(|w| unsafe { w.bits(1) }); // CEN
    syst.set_clock_source(SystClkSource::Core);
    syst.set_reload(RELOAD);
    syst.clear_current();
    syst.enable_interrupt();
    syst.enable_counter();
}

/// Microseconds since start. The 32-bit counter wraps every 71 minutes; reading it at least
/// once per wrap (every tick does) extends it to 64 bits.
pub fn now_us() -> u64 {
    critical_section::with(|cs| {
        // SAFETY: reading TIM2's counter has no side effects.
        let c = unsafe { (*pac::TIM2::ptr()).cnt().read().bits() };
        let cell = CLOCK.borrow(cs);
        let (last, mut wraps) = cell.get();
        if c < last {
            wraps += 1;
        }
        cell.set((c, wraps));
        ((wraps as u64) << 32) | c as u64
    })
}
