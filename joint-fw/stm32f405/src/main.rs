//! Joint board firmware for the STM32F405RG.
//!
//! The board core (`joint_fw::Board`) does everything protocol- and control-related; this
//! binary wires it to the hardware:
//! - USART1 receive interrupt → `Board::on_rx_byte`; transmit interrupt ← `Board::poll_tx`,
//!   with the RS-485 driver enabled only while a reply is on the wire ([`bus`]);
//! - SysTick at 1 kHz → `Board::tick`, with the time from TIM2's microsecond counter
//!   ([`time`]);
//! - the main loop sleeps (WFI) and wakes to start a reply whose sync slot has come, spinning
//!   only when a slot deadline is less than one tick away.
//!
//! Protections of the binary itself ([`safety`], [`iwdg`]): the RS-485 driver off and the
//! brake engaged first thing at boot; the independent watchdog fed only while the control
//! tick and the main loop both run; a panic or HardFault forces the bridge off and the brake
//! on, then resets the MCU, and the next boot reports a software reset; TIM1 stops with its
//! outputs off on a debugger halt and on the gate driver's fault line (TIM1 break input).
//!
//! Real build: TIM1/TIM3/ADC1 drivers ([`drivers`]), defmt over RTT.
//! `--features qemu`: no clock set-up (QEMU's RCC is a stub; the chip runs on its reset
//! clock), the simulated joint `joint_fw::sim::SimJoint`, defmt over semihosting, and a
//! test-only byte sequence that panics on purpose ([`qemu_panic`]).
#![no_std]
#![no_main]

mod bus;
#[cfg(not(feature = "qemu"))]
mod drivers;
mod gpio;
mod identity;
mod iwdg;
#[cfg(feature = "qemu")]
mod qemu_panic;
mod rcc;
mod safety;
mod time;

use core::sync::atomic::{AtomicU32, Ordering};

use core::cell::RefCell;

use cortex_m_rt::{entry, exception};
use critical_section::Mutex;
use joint_fw::{Board, BoardInfo, Mode};
use stm32f4::stm32f405 as pac;
use stm32f4::stm32f405::interrupt;

#[cfg(not(feature = "qemu"))]
use defmt_rtt as _;
#[cfg(feature = "qemu")]
use defmt_semihosting as _;

#[cfg(feature = "qemu")]
type Hardware = joint_fw::SimJoint;
#[cfg(not(feature = "qemu"))]
type Hardware = joint_fw::Parts<
    drivers::Tim1Bridge,
    drivers::Tim3Encoder,
    drivers::AdcCurrent,
    drivers::Tim1Brake,
>;

/// Silence that ends a partly received frame or transaction under QEMU (5 ms for v2 and 2 ms
/// for legacy on a real board, where replies follow commands within a byte time).
#[cfg(feature = "qemu")]
const QEMU_RX_RESYNC_GAP_US: u64 = 200_000;

/// The board, shared by the USART and SysTick handlers and the main loop.
static BOARD: Mutex<RefCell<Option<Board<Hardware>>>> = Mutex::new(RefCell::new(None));

/// Control ticks completed (`Board::tick` returned). The main loop feeds the IWDG only when
/// this has moved since its last feed: proof that the tick and the loop both still run.
static TICKS: AtomicU32 = AtomicU32::new(0);

#[cfg(feature = "qemu")]
fn hardware(_dp: &pac::Peripherals, address: u8) -> (Hardware, u32) {
    // Each board's counter starts somewhere else, like real hardware after power-up.
    let origin = 65_536u32.wrapping_sub(1_000 * address as u32) as u16;
    (
        joint_fw::SimJoint::new(joint_fw::MotorParams::default(), origin),
        16_000_000, // HSI; QEMU ignores the baud-rate divider anyway
    )
}

#[cfg(not(feature = "qemu"))]
fn hardware(dp: &pac::Peripherals, _address: u8) -> (Hardware, u32) {
    let pclk2 = drivers::init_clocks(dp);
    drivers::enable_peripherals();
    (
        joint_fw::Parts {
            bridge: drivers::Tim1Bridge::new(),
            encoder: drivers::Tim3Encoder::new(),
            current: drivers::AdcCurrent::new(pclk2),
            brake: drivers::Tim1Brake,
        },
        pclk2,
    )
}

#[entry]
fn main() -> ! {
    // Before anything else (clocks, PLL): the bus driver off, the brake on.
    safety::boot_pins();
    let cp = cortex_m::Peripherals::take().unwrap_or_else(|| unreachable_peripherals());
    let dp = pac::Peripherals::take().unwrap_or_else(|| unreachable_peripherals());
    let record = safety::take_reset_record();
    let reset_cause = identity::reset_cause(&dp.RCC, record);
    let word = identity::config_word();
    let settings = match identity::settings(word) {
        Ok(s) => s,
        Err(e) => bad_config(word, e),
    };
    // From here on a hang resets the board, including in the clock set-up (a dead crystal).
    iwdg::start();
    #[cfg(not(feature = "qemu"))]
    safety::freeze_on_debug_halt();
    let (hw, pclk2) = hardware(&dp, settings.address);
    let info = BoardInfo {
        board_id: identity::board_id(word),
        reset_cause,
    };
    #[allow(unused_mut)]
    let mut board = Board::new(hw, settings, info, 0);
    // Six emulators on a loaded host can stall for milliseconds between two bytes of one
    // frame; under QEMU only a much longer silence ends a truncated frame.
    #[cfg(feature = "qemu")]
    board.set_rx_resync_gap_us(QEMU_RX_RESYNC_GAP_US);
    critical_section::with(|cs| BOARD.borrow(cs).replace(Some(board)));
    match settings.mode {
        Mode::V2 => defmt::info!(
            "joint-fw: v2 board at address {=u8}, {=u32} baud, config word {=u32:#010x}",
            settings.address,
            settings.baud,
            word
        ),
        Mode::Legacy { shared_pair } => defmt::info!(
            "joint-fw: legacy board at link {=u8} (shared pair: {=bool}), config word {=u32:#010x}",
            settings.address,
            shared_pair,
            word
        ),
    }
    defmt::info!(
        "joint-fw: reset cause {}, IWDG period {=u32} ms",
        reset_cause,
        iwdg::PERIOD_MS
    );
    if let Some(r) = record {
        defmt::warn!("joint-fw: the last reset followed a failure: {}", r);
    }
    time::start(cp.SYST, &dp);
    bus::init(settings.baud, pclk2);

    let mut fed_at_tick = TICKS.load(Ordering::Relaxed);
    loop {
        // The loop runs at least once per tick (SysTick wakes it from WFI).
        let ticks = TICKS.load(Ordering::Relaxed);
        if ticks != fed_at_tick {
            iwdg::feed();
            fed_at_tick = ticks;
        }
        // Start a reply whose time has come; sleep unless a slot deadline is within one tick
        // (interrupts wake the core for everything else).
        let wait = critical_section::with(|cs| {
            let mut b = BOARD.borrow(cs).borrow_mut();
            let b = b.as_mut()?;
            let at = b.tx_ready_at()?;
            if bus::transmitting() {
                return None;
            }
            let now = time::now_us();
            if at <= now {
                bus::start_tx();
                None
            } else {
                Some(at - now)
            }
        });
        match wait {
            Some(d) if d < 1_000_000 / joint_fw::TICK_HZ as u64 => {}
            _ => cortex_m::asm::wfi(),
        }
    }
}

#[interrupt]
fn USART1() {
    critical_section::with(|cs| {
        let mut b = BOARD.borrow(cs).borrow_mut();
        let Some(b) = b.as_mut() else { return };
        loop {
            match bus::poll() {
                bus::Event::Rx(byte) => {
                    let now = time::now_us();
                    #[cfg(feature = "qemu")]
                    qemu_panic::on_rx_byte(byte, b.settings().address);
                    b.on_rx_byte(byte, now);
                    if !bus::transmitting() && b.tx_ready_at().is_some_and(|t| t <= now) {
                        bus::start_tx();
                    }
                }
                bus::Event::TxEmpty => match b.poll_tx(time::now_us()) {
                    Some(x) => bus::write(x),
                    None => bus::finish_tx(),
                },
                bus::Event::TxComplete => {
                    bus::release_line();
                    // Back-to-back frames are impossible (one reply per request), but a reply
                    // queued meanwhile starts now rather than at the next wake-up.
                    if b.tx_ready_at().is_some_and(|t| t <= time::now_us()) {
                        bus::start_tx();
                    }
                }
                bus::Event::None => break,
            }
        }
    });
}

#[exception]
fn SysTick() {
    critical_section::with(|cs| {
        if let Some(b) = BOARD.borrow(cs).borrow_mut().as_mut() {
            let now = time::now_us();
            b.tick(now);
            TICKS.fetch_add(1, Ordering::Relaxed);
            if !bus::transmitting() && b.tx_ready_at().is_some_and(|t| t <= now) {
                bus::start_tx();
            }
        }
    });
}

fn unreachable_peripherals() -> ! {
    defmt::panic!("peripherals taken twice")
}

/// A board whose configuration word is invalid must not join the bus at a guessed address:
/// it reports the word and why, and (real board) stays silent with the bridge off, or
/// (QEMU) exits with a failure code so the test harness names the board. The bridge was
/// never set up (TIM1's pins are still floating inputs, held off by the gate driver's
/// pull-downs), the brake is engaged and the IWDG not started: a deliberate, safe stop,
/// rather than a reset every watchdog period.
fn bad_config(word: u32, e: joint_fw::SettingsError) -> ! {
    let why: &str = match e {
        joint_fw::SettingsError::Erased => "erased",
        joint_fw::SettingsError::Magic(_) => "no 0x4A57 magic",
        joint_fw::SettingsError::Address(_) => "address outside 1..=15",
        joint_fw::SettingsError::Mode(_) => "unknown mode code",
        joint_fw::SettingsError::BaudCode(_) | joint_fw::SettingsError::Baud(_) => {
            "unknown baud code"
        }
    };
    defmt::error!(
        "joint-fw: bad configuration word {=u32:#010x} at 0x080E0000: {=str}; not joining the bus",
        word,
        why
    );
    #[cfg(feature = "qemu")]
    cortex_m_semihosting::debug::exit(cortex_m_semihosting::debug::EXIT_FAILURE);
    loop {
        cortex_m::asm::wfi();
    }
}
