//! Peripheral clock enables, with the F40x errata workaround applied after each.
//!
//! ES0182 (STM32F40x/41x errata) "Delay after an RCC peripheral clock enabling": the first
//! access to a peripheral may be lost if it follows its clock enable too closely (2 AHB cycles
//! for AHB peripherals, 1 + AHB/APB prescaler cycles for APB ones). A prescaler or mode
//! register written in that window keeps its reset value, for example TIM2's prescaler, and
//! the microsecond clock would then run 84 times too fast. Every enable here reads the enable
//! register back (the read completes only after the write has reached the RCC) and issues a
//! DSB, so no caller can touch a peripheral too early.

// The qemu build enables only what it uses (no TIM1, TIM3, ADC).
#![cfg_attr(feature = "qemu", allow(dead_code))]

use stm32f4::stm32f405 as pac;

/// RCC_AHB1ENR: GPIOA.
pub const GPIOA: u32 = 1 << 0;
/// RCC_AHB1ENR: GPIOB.
pub const GPIOB: u32 = 1 << 1;
/// RCC_APB1ENR: TIM2.
pub const TIM2: u32 = 1 << 0;
/// RCC_APB1ENR: TIM3.
pub const TIM3: u32 = 1 << 1;
/// RCC_APB2ENR: TIM1.
pub const TIM1: u32 = 1 << 0;
/// RCC_APB2ENR: USART1.
pub const USART1: u32 = 1 << 4;
/// RCC_APB2ENR: ADC1.
pub const ADC1: u32 = 1 << 8;

fn rcc() -> &'static pac::rcc::RegisterBlock {
    // SAFETY: the enable registers are only read-modify-written here, from thread mode during
    // set-up or with interrupts masked (the panic and fault paths), never concurrently.
    unsafe { &*pac::RCC::ptr() }
}

/// Waits until the clock enable has taken effect (the errata workaround).
fn settle(read_back: u32) {
    core::hint::black_box(read_back);
    cortex_m::asm::dsb();
}

/// Enables AHB1 peripheral clocks (`bits` of RCC_AHB1ENR).
pub fn enable_ahb1(bits: u32) {
    let r = rcc();
    r.ahb1enr()
        .modify(|v, w| unsafe { w.bits(v.bits() | bits) });
    settle(r.ahb1enr().read().bits());
}

/// Enables APB1 peripheral clocks (`bits` of RCC_APB1ENR).
pub fn enable_apb1(bits: u32) {
    let r = rcc();
    r.apb1enr()
        .modify(|v, w| unsafe { w.bits(v.bits() | bits) });
    settle(r.apb1enr().read().bits());
}

/// Enables APB2 peripheral clocks (`bits` of RCC_APB2ENR).
pub fn enable_apb2(bits: u32) {
    let r = rcc();
    r.apb2enr()
        .modify(|v, w| unsafe { w.bits(v.bits() | bits) });
    settle(r.apb2enr().read().bits());
}
