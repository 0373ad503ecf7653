//! The RS-485 bus on USART1: interrupt-driven receive into the board core's streaming decoder,
//! interrupt-driven transmit from its reply queue, and the transceiver's driver-enable pin.
//!
//! The F405's USARTs have no hardware driver-enable output (the F0/F3/F7 ones do), so DE
//! (PB8) is a GPIO: set before the first byte of a reply is written, cleared in the
//! transmission-complete interrupt after the last stop bit has left. The receiver's RE is wired
//! to DE (inverted), so the board does not hear its own reply; the core accounts for that.
//!
//! Pins: PB6 = USART1_TX (AF7), PB7 = USART1_RX (AF7), PB8 = DE/RE. Under QEMU USART1 is the
//! first `-serial` of netduinoplus2 and the baud rate is ignored.

use stm32f4::stm32f405 as pac;

use crate::gpio;

const SR_RXNE: u16 = 1 << 5;
const SR_TC: u16 = 1 << 6;
const SR_TXE: u16 = 1 << 7;
const SR_ERRORS: u16 = 0x0F; // PE, FE, NF, ORE
const CR1_UE: u16 = 1 << 13;
const CR1_TXEIE: u16 = 1 << 7;
const CR1_TCIE: u16 = 1 << 6;
const CR1_RXNEIE: u16 = 1 << 5;
const CR1_TE: u16 = 1 << 3;
const CR1_RE: u16 = 1 << 2;
const DE_PIN: u32 = crate::safety::DE.1;

fn usart() -> &'static pac::usart1::RegisterBlock {
    // SAFETY: USART1 is owned by this module after `init`; accesses are single-word and made
    // with interrupts masked (inside the board's critical section) or from its own handler.
    unsafe { &*pac::USART1::ptr() }
}

/// Configures USART1 at `baud` (APB2 clock `pclk_hz`), pins and the interrupt.
pub fn init(baud: u32, pclk_hz: u32) {
    crate::rcc::enable_apb2(crate::rcc::USART1);
    // PB6, PB7 alternate function 7. RX with the pull-up: while this board drives the bus its
    // own receiver is disabled (/RE tied to DE) and RO floats; a floating RX would read noise
    // as start bits and framing errors. DE (PB8) is already a low output (`safety::boot_pins`).
    gpio::set_mode(gpio::GPIOB, 6, gpio::Mode::Alt(7));
    gpio::set_mode(gpio::GPIOB, 7, gpio::Mode::AltPullUp(7));
    gpio::write(gpio::GPIOB, DE_PIN, false);
    let u = usart();
    u.brr()
        .write(|w| unsafe { w.bits(((pclk_hz + baud / 2) / baud).min(0xFFFF) as u16) });
    u.cr1()
        .write(|w| unsafe { w.bits(CR1_UE | CR1_TE | CR1_RE | CR1_RXNEIE) });
    // SAFETY: the handler is defined in main.rs; unmasking cannot break a critical section.
    unsafe { cortex_m::peripheral::NVIC::unmask(pac::Interrupt::USART1) };
}

/// What the USART interrupt found.
pub enum Event {
    /// A received byte.
    Rx(u8),
    /// The transmitter can take a byte.
    TxEmpty,
    /// The last byte has left the wire.
    TxComplete,
    /// Nothing for us (spurious or an error flag already cleared).
    None,
}

/// Reads the status and returns the most urgent event (the handler loops until `None`).
pub fn poll() -> Event {
    let u = usart();
    let sr = u.sr().read().bits();
    let cr1 = u.cr1().read().bits();
    if sr & (SR_RXNE | SR_ERRORS) != 0 {
        // Reading DR after SR clears RXNE and the error flags; a byte with a framing or
        // overrun error still goes to the decoder, whose CRC check drops the frame.
        let b = u.dr().read().bits() as u8;
        if sr & SR_RXNE != 0 {
            return Event::Rx(b);
        }
    }
    if cr1 & CR1_TXEIE != 0 && sr & SR_TXE != 0 {
        return Event::TxEmpty;
    }
    if cr1 & CR1_TCIE != 0 && sr & SR_TC != 0 {
        return Event::TxComplete;
    }
    Event::None
}

/// Whether a reply is being sent (DE is high).
pub fn transmitting() -> bool {
    usart().cr1().read().bits() & (CR1_TXEIE | CR1_TCIE) != 0
}

/// Enables the driver and the transmit interrupt; the handler then pulls bytes.
/// The interrupt is also pended by hand: QEMU's USART model raises its interrupt only for
/// received bytes, never for TXE, and on the real chip an extra pass of the handler finds
/// TXE set and does the same work.
pub fn start_tx() {
    gpio::write(gpio::GPIOB, DE_PIN, true);
    usart()
        .cr1()
        .modify(|r, w| unsafe { w.bits((r.bits() & !CR1_TCIE) | CR1_TXEIE) });
    cortex_m::peripheral::NVIC::pend(pac::Interrupt::USART1);
}

/// Writes one byte (TXE was set).
pub fn write(b: u8) {
    usart().dr().write(|w| unsafe { w.bits(b as u16) });
}

/// No more bytes: wait for transmission complete before releasing the line.
pub fn finish_tx() {
    usart()
        .cr1()
        .modify(|r, w| unsafe { w.bits((r.bits() & !CR1_TXEIE) | CR1_TCIE) });
}

/// The last stop bit has left: release the line.
pub fn release_line() {
    usart()
        .cr1()
        .modify(|r, w| unsafe { w.bits(r.bits() & !(CR1_TXEIE | CR1_TCIE)) });
    gpio::write(gpio::GPIOB, DE_PIN, false);
}
