//! What the board does when the firmware itself fails: a panic or a HardFault.
//!
//! The bridge is forced off first (TIM1's main output enable cleared, then its four pins
//! taken from the timer and driven low as plain GPIO, so all four gates are off even if TIM1's
//! registers are what went wrong), the brake engaged and the RS-485 driver released. Only then
//! is the failure logged, and the MCU reset with `SCB::sys_reset`. A reset, not a halt: a
//! halted core keeps whatever the peripherals were last told, and the joint would stay dead
//! on the bus; after the reset the board comes back unconfigured (the bus-side settings are
//! lost), so it does not drive again until the host has seen the reset and configured it.
//!
//! Before resetting, the handler leaves a reset record in the last 32 bytes of SRAM
//! (`memory.x`), which the start-up code does not clear: the next boot reports the reset as a
//! software one and logs what it was (a panic and its line, or a fault and its PC). On the
//! real chip RCC_CSR's SFTRSTF says the same; QEMU's RCC is not emulated, and the record is
//! what lets the QEMU build report the cause too.

use core::sync::atomic::{AtomicBool, Ordering};

use crate::gpio::{self, Mode, GPIOA, GPIOB};

/// What failed.
#[derive(Clone, Copy, PartialEq, Eq, defmt::Format)]
pub enum Failure {
    /// A panic; the detail is its line number (0 if unknown).
    Panic,
    /// A HardFault (or a configurable fault escalated to it); the detail is the faulting PC.
    HardFault,
}

/// The record a failure leaves for the next boot.
#[derive(Clone, Copy, defmt::Format)]
pub struct ResetRecord {
    /// What failed.
    pub failure: Failure,
    /// Its detail (see [`Failure`]).
    pub detail: u32,
}

const MAGIC: u32 = 0x5AFE_0000;

extern "C" {
    /// Four words at the end of SRAM (`memory.x`), outside every output section.
    static mut _reset_record: [u32; 4];
}

fn record_ptr() -> *mut u32 {
    // Only the address is taken; the words are accessed with volatile reads and writes.
    core::ptr::addr_of_mut!(_reset_record) as *mut u32
}

/// Takes the record of the last failure (if the last reset followed one) and clears it, so a
/// later reset of another kind is not mistaken for it. SRAM powers up random: only a record
/// whose words check out counts.
pub fn take_reset_record() -> Option<ResetRecord> {
    let p = record_ptr();
    // SAFETY: the record's words are ours (see `_reset_record`); nothing else runs yet.
    let (kind, detail, check) = unsafe {
        let r = (
            p.read_volatile(),
            p.add(1).read_volatile(),
            p.add(2).read_volatile(),
        );
        p.write_volatile(0);
        p.add(2).write_volatile(0);
        r
    };
    if check != !(kind ^ detail) {
        return None;
    }
    let failure = match kind {
        k if k == MAGIC | 1 => Failure::Panic,
        k if k == MAGIC | 2 => Failure::HardFault,
        _ => return None,
    };
    Some(ResetRecord { failure, detail })
}

fn write_record(f: Failure, detail: u32) {
    let kind = MAGIC
        | match f {
            Failure::Panic => 1,
            Failure::HardFault => 2,
        };
    let p = record_ptr();
    // SAFETY: as in `take_reset_record`; interrupts are masked.
    unsafe {
        p.write_volatile(kind);
        p.add(1).write_volatile(detail);
        p.add(2).write_volatile(!(kind ^ detail));
    }
}

/// The brake output: PA10, high = brake released. A spring-applied brake, energised to release
/// through a low-side MOSFET whose gate has a pull-down: at reset (pin floating) and whenever
/// the pin is low the brake holds the joint. In the real build the pin is TIM1_CH3 in forced
/// output mode ([`crate::drivers::Tim1Brake`]), so whatever stops the bridge in hardware (the
/// break input, a debugger halt, MOE cleared) also drops the pin to its idle level, low:
/// braked without the firmware. Until TIM1 takes it, and in the failure path, it is a GPIO.
pub const BRAKE: (u32, u32) = (GPIOA, 10);
/// The RS-485 driver enable (PB8, high = driving the bus).
pub const DE: (u32, u32) = (GPIOB, 8);

/// First thing at boot, before the clocks: the RS-485 driver off and the brake engaged, as
/// driven outputs rather than the floating inputs the reset leaves, so neither depends on
/// the pull resistors once the firmware runs.
pub fn boot_pins() {
    crate::rcc::enable_ahb1(crate::rcc::GPIOA | crate::rcc::GPIOB);
    for (port, pin) in [DE, BRAKE] {
        gpio::write(port, pin, false);
        gpio::set_mode(port, pin, Mode::Output);
    }
}

/// TIM1_BDTR's main output enable.
const BDTR_MOE: u32 = 1 << 15;

/// Forces everything that moves the joint or holds the bus to its safe state, without relying
/// on any driver object (the board may be mid-update inside a critical section).
pub fn force_safe() {
    // SAFETY: TIM1 is the bridge's; clearing MOE puts all four outputs to their idle (off)
    // level at once. Under QEMU TIM1 is an unimplemented device and the write is ignored.
    unsafe {
        let t = &*stm32f4::stm32f405::TIM1::ptr();
        t.bdtr().modify(|r, w| w.bits(r.bits() & !BDTR_MOE));
    }
    // Belt and braces: the four gate pins (all gates off) and the brake (engaged) taken from
    // TIM1 as GPIO outputs driven low.
    for (port, pin) in [(GPIOA, 8), (GPIOA, 9), (GPIOB, 13), (GPIOB, 14), BRAKE] {
        gpio::write(port, pin, false);
        gpio::set_mode(port, pin, Mode::Output);
    }
    gpio::write(DE.0, DE.1, false);
}

/// Set by the first failure; a failure inside the failure path (e.g. in the logger) skips
/// the log and goes straight to the reset.
static FAILING: AtomicBool = AtomicBool::new(false);

/// Bridge off, brake on, record, log (`log`, once), reset.
pub fn fail(failure: Failure, detail: u32, log: impl FnOnce()) -> ! {
    cortex_m::interrupt::disable();
    force_safe();
    write_record(failure, detail);
    if !FAILING.swap(true, Ordering::Relaxed) {
        log();
        // Give an attached probe a few polls to read the log out of the RTT buffer, which
        // the next boot clears. The bridge is already off; the IWDG (34 ms at the least) is
        // not fed here and would reset the board anyway.
        #[cfg(not(feature = "qemu"))]
        cortex_m::asm::delay(crate::time::CORE_HZ / 1000 * 20);
    }
    cortex_m::peripheral::SCB::sys_reset()
}

/// On a debugger halt, stop TIM1's counter (which disables its outputs, as if MOE were
/// cleared: with OSSI = 1 they go to their idle level, all gates off and the brake engaged)
/// and the IWDG (so a
/// breakpoint does not reset the board). DBGMCU is outside the emulated PPB of QEMU, where
/// an access faults: real board only. DBGMCU keeps its bits across a system reset, so they
/// are set again at every boot rather than assumed.
#[cfg(not(feature = "qemu"))]
pub fn freeze_on_debug_halt() {
    const DBGMCU_APB1_FZ: *mut u32 = 0xE004_2008 as *mut u32;
    const DBGMCU_APB2_FZ: *mut u32 = 0xE004_200C as *mut u32;
    const DBG_IWDG_STOP: u32 = 1 << 12;
    const DBG_TIM1_STOP: u32 = 1 << 0;
    // SAFETY: DBGMCU's freeze registers, read-modify-written once at boot.
    unsafe {
        DBGMCU_APB1_FZ.write_volatile(DBGMCU_APB1_FZ.read_volatile() | DBG_IWDG_STOP);
        DBGMCU_APB2_FZ.write_volatile(DBGMCU_APB2_FZ.read_volatile() | DBG_TIM1_STOP);
    }
}

#[panic_handler]
fn panic(info: &core::panic::PanicInfo) -> ! {
    let line = info.location().map_or(0, |l| l.line());
    fail(Failure::Panic, line, || {
        defmt::error!(
            "panic: {}; bridge off, brake on, resetting",
            defmt::Display2Format(info)
        )
    })
}

#[cortex_m_rt::exception]
unsafe fn HardFault(ef: &cortex_m_rt::ExceptionFrame) -> ! {
    let pc = ef.pc();
    fail(Failure::HardFault, pc, || {
        defmt::error!(
            "HardFault at pc {=u32:#010x}; bridge off, brake on, resetting",
            pc
        )
    })
}
