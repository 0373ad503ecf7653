//! Pin set-up (the only GPIO code the firmware needs). The PAC gives each port its own type,
//! so this works on the port's base address with the common register layout of RM0090 §8.4.
//! QEMU does not emulate GPIO; the writes are ignored there.
// The qemu build sets up only the bus pins.
#![cfg_attr(feature = "qemu", allow(dead_code))]

/// GPIOA base address.
pub const GPIOA: u32 = 0x4002_0000;
/// GPIOB base address.
pub const GPIOB: u32 = 0x4002_0400;

const MODER: u32 = 0x00;
const OSPEEDR: u32 = 0x08;
const PUPDR: u32 = 0x0C;
const BSRR: u32 = 0x18;
const AFRL: u32 = 0x20;

/// Pin mode.
#[derive(Clone, Copy)]
pub enum Mode {
    /// Push-pull output.
    Output,
    /// Alternate function n (0..=15), very high speed.
    Alt(u8),
    /// Alternate function n with the pull-up on (an input that must not float: a bus
    /// receiver output or an open-drain fault line).
    AltPullUp(u8),
    /// Analog (ADC input).
    Analog,
}

fn modify(addr: u32, mask: u32, bits: u32) {
    // SAFETY: `addr` is a GPIO register of an enabled port; set-up runs before interrupts.
    unsafe {
        let p = addr as *mut u32;
        p.write_volatile((p.read_volatile() & !mask) | bits);
    }
}

/// Sets the mode of pin `n` of the port at `base`.
pub fn set_mode(base: u32, n: u32, mode: Mode) {
    let two = 3u32 << (2 * n);
    let (moder, pupd) = match mode {
        Mode::Output => (1, 0),
        Mode::Alt(_) => (2, 0),
        Mode::AltPullUp(_) => (2, 1),
        Mode::Analog => (3, 0),
    };
    if let Mode::Alt(a) | Mode::AltPullUp(a) = mode {
        let reg = base + AFRL + 4 * (n / 8);
        let sh = 4 * (n % 8);
        modify(reg, 0xF << sh, (a as u32) << sh);
        modify(base + OSPEEDR, two, two);
    }
    modify(base + PUPDR, two, pupd << (2 * n));
    modify(base + MODER, two, moder << (2 * n));
}

/// Drives pin `n` high or low (atomic, via BSRR).
pub fn write(base: u32, n: u32, high: bool) {
    let bit = if high { 1 << n } else { 1 << (n + 16) };
    // SAFETY: BSRR writes are atomic and touch only pin `n`.
    unsafe { ((base + BSRR) as *mut u32).write_volatile(bit) }
}
