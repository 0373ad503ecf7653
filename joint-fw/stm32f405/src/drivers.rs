//! Real-board drivers behind the board core's traits: TIM1 complementary PWM into the
//! H-bridge, TIM3 as the quadrature counter, ADC1 for current sense, and the clock tree.
//! Not used by the `qemu` build (QEMU emulates none of TIM1's outputs, TIM3's encoder mode or
//! the RCC), which runs the same core on `joint_fw::sim::SimJoint` instead.
//!
//! Pins (LQFP64): TIM1_CH1 PA8 / CH1N PB13 = half-bridge A, TIM1_CH2 PA9 / CH2N PB14 =
//! half-bridge B (AF1); TIM3_CH1 PA6 / CH2 PA7 = encoder A/B (AF2); ADC1_IN0 PA0 = current
//! sense amplifier; PB12 = gate-driver nFAULT (active low, pull-up).

use core::convert::Infallible;

use embedded_hal::pwm::{ErrorType, SetDutyCycle};
use joint_fw::{CurrentSense, Encoder, HBridge};
use stm32f4::stm32f405 as pac;

use crate::gpio::{self, Mode, GPIOA, GPIOB};

/// PWM frequency: 20 kHz, above hearing and well above the motor's electrical pole.
pub const PWM_HZ: u32 = 20_000;
/// TIM1 counts per PWM period at 168 MHz.
const PWM_TOP: u16 = (crate::time::CORE_HZ / PWM_HZ - 1) as u16;
/// Dead time between the complementary outputs: 17 / 168 MHz ≈ 100 ns.
const DEAD_TIME: u32 = 17;

/// HSE 8 MHz → PLL → 168 MHz core, APB1 42 MHz, APB2 84 MHz; flash 5 wait states.
/// Returns the APB2 clock (USART1's).
pub fn init_clocks(dp: &pac::Peripherals) -> u32 {
    let rcc = &dp.RCC;
    dp.FLASH.acr().write(|w| unsafe { w.bits(0x0000_0705) }); // LATENCY=5, PRFTEN, ICEN
    rcc.cr()
        .modify(|r, w| unsafe { w.bits(r.bits() | (1 << 16)) }); // HSEON
    while rcc.cr().read().bits() & (1 << 17) == 0 {} // HSERDY
                                                     // PLLM=8, PLLN=336, PLLP=2 (00), PLLSRC=HSE, PLLQ=7 (48 MHz for USB).
    rcc.pllcfgr()
        .write(|w| unsafe { w.bits(8 | (336 << 6) | (1 << 22) | (7 << 24)) });
    rcc.cr()
        .modify(|r, w| unsafe { w.bits(r.bits() | (1 << 24)) }); // PLLON
    while rcc.cr().read().bits() & (1 << 25) == 0 {} // PLLRDY
                                                     // HPRE=1, PPRE1=4 (101), PPRE2=2 (100), SW=PLL.
    rcc.cfgr()
        .write(|w| unsafe { w.bits((0b101 << 10) | (0b100 << 13) | 0b10) });
    while (rcc.cfgr().read().bits() >> 2) & 0b11 != 0b10 {} // SWS = PLL
    84_000_000
}

/// Clock enables for every peripheral the real build uses.
pub fn enable_peripherals(dp: &pac::Peripherals) {
    let rcc = &dp.RCC;
    rcc.ahb1enr()
        .modify(|r, w| unsafe { w.bits(r.bits() | 0b11) }); // GPIOA, GPIOB
    rcc.apb1enr()
        .modify(|r, w| unsafe { w.bits(r.bits() | (1 << 1)) }); // TIM3
    rcc.apb2enr()
        .modify(|r, w| unsafe { w.bits(r.bits() | 1 | (1 << 8)) }); // TIM1, ADC1
}

fn tim1() -> &'static pac::tim1::RegisterBlock {
    // SAFETY: TIM1 belongs to the bridge after `Tim1Bridge::new`; CCR writes are single words.
    unsafe { &*pac::TIM1::ptr() }
}

/// One TIM1 channel as an embedded-hal PWM output (duty in timer counts).
pub struct Tim1Channel(u8);

impl ErrorType for Tim1Channel {
    type Error = Infallible;
}

impl SetDutyCycle for Tim1Channel {
    fn max_duty_cycle(&self) -> u16 {
        PWM_TOP
    }
    fn set_duty_cycle(&mut self, duty: u16) -> Result<(), Infallible> {
        tim1()
            .ccr(self.0 as usize)
            .write(|w| unsafe { w.bits(duty.min(PWM_TOP) as u32) });
        Ok(())
    }
}

/// A full H-bridge on TIM1: two complementary channel pairs with dead time, driven
/// sign-magnitude with synchronous rectification: for a positive duty half-bridge A switches
/// and B's low side stays on; for a negative duty the other way round.
pub struct Tim1Bridge {
    a: Tim1Channel,
    b: Tim1Channel,
}

impl Tim1Bridge {
    /// Configures TIM1 (20 kHz edge-aligned PWM, CH1/CH1N/CH2/CH2N, 100 ns dead time) and
    /// the pins; the outputs start at 0 % (both low sides on: braking, not driving).
    pub fn new() -> Self {
        for (port, pin) in [(GPIOA, 8), (GPIOA, 9), (GPIOB, 13), (GPIOB, 14)] {
            gpio::set_mode(port, pin, Mode::Alt(1));
        }
        gpio::set_mode(GPIOB, 12, Mode::InputPullUp);
        let t = tim1();
        t.arr().write(|w| unsafe { w.bits(PWM_TOP as u32) });
        t.psc().write(|w| unsafe { w.bits(0) });
        // OC1M = OC2M = PWM mode 1 (110), preload enabled.
        t.ccmr1_output()
            .write(|w| unsafe { w.bits((0b110 << 4) | (1 << 3) | (0b110 << 12) | (1 << 11)) });
        t.ccr1().write(|w| unsafe { w.bits(0) });
        t.ccr2().write(|w| unsafe { w.bits(0) });
        // CC1E, CC1NE, CC2E, CC2NE.
        t.ccer()
            .write(|w| unsafe { w.bits((1 << 0) | (1 << 2) | (1 << 4) | (1 << 6)) });
        // MOE, OSSR, dead time.
        t.bdtr()
            .write(|w| unsafe { w.bits((1 << 15) | (1 << 11) | DEAD_TIME) });
        t.egr().write(|w| unsafe { w.bits(1) }); // UG: load the preloads
        t.cr1().write(|w| unsafe { w.bits((1 << 7) | 1) }); // ARPE, CEN
        Tim1Bridge {
            a: Tim1Channel(0),
            b: Tim1Channel(1),
        }
    }
}

impl HBridge for Tim1Bridge {
    fn set_duty(&mut self, duty: i16) {
        let full = protocol::v2::DUTY_FULL_SCALE as u16;
        let mag = duty.unsigned_abs().min(full);
        let (on, off) = if duty >= 0 {
            (&mut self.a, &mut self.b)
        } else {
            (&mut self.b, &mut self.a)
        };
        let _ = off.set_duty_cycle(0);
        let _ = on.set_duty_cycle_fraction(mag, full);
    }
    fn driver_fault(&mut self) -> bool {
        !gpio::read(GPIOB, 12)
    }
}

/// TIM3 in encoder mode 3 (counts on both edges of both channels: 4 counts per line).
pub struct Tim3Encoder;

impl Tim3Encoder {
    /// Configures TIM3 and its pins; the counter starts wherever it is.
    pub fn new() -> Self {
        gpio::set_mode(GPIOA, 6, Mode::Alt(2));
        gpio::set_mode(GPIOA, 7, Mode::Alt(2));
        // SAFETY: TIM3 is owned by the encoder.
        let t = unsafe { &*pac::TIM3::ptr() };
        // CC1S = CC2S = 01 (TI1, TI2), input filter 0b0011 (8 samples at f_CK_INT).
        t.ccmr1_input()
            .write(|w| unsafe { w.bits(1 | (0b0011 << 4) | (1 << 8) | (0b0011 << 12)) });
        t.ccer().write(|w| unsafe { w.bits(0) }); // both non-inverted
        t.smcr().write(|w| unsafe { w.bits(0b011) }); // SMS = encoder mode 3
        t.arr().write(|w| unsafe { w.bits(0xFFFF) });
        t.cr1().write(|w| unsafe { w.bits(1) });
        Tim3Encoder
    }
}

impl Encoder for Tim3Encoder {
    fn count(&mut self) -> u16 {
        // SAFETY: reading CNT has no side effects.
        unsafe { (*pac::TIM3::ptr()).cnt().read().bits() as u16 }
    }
}

/// ADC1 channel 0, one software-triggered conversion per tick: `read` returns the last result
/// and starts the next, so the tick never waits for the converter.
pub struct AdcCurrent;

impl AdcCurrent {
    /// Configures ADC1 (12-bit, 84-cycle sampling on IN0) and starts the first conversion.
    pub fn new() -> Self {
        gpio::set_mode(GPIOA, 0, Mode::Analog);
        // SAFETY: ADC1 is owned by this driver.
        let a = unsafe { &*pac::ADC1::ptr() };
        a.smpr2().write(|w| unsafe { w.bits(0b100) }); // SMP0 = 84 cycles
        a.sqr1().write(|w| unsafe { w.bits(0) }); // one conversion
        a.sqr3().write(|w| unsafe { w.bits(0) }); // channel 0
        a.cr2().write(|w| unsafe { w.bits(1) }); // ADON
        a.cr2()
            .modify(|r, w| unsafe { w.bits(r.bits() | (1 << 30)) }); // SWSTART
        AdcCurrent
    }
}

impl CurrentSense for AdcCurrent {
    fn read(&mut self) -> u16 {
        // SAFETY: ADC1 is owned by this driver.
        let a = unsafe { &*pac::ADC1::ptr() };
        let v = a.dr().read().bits() as u16 & 0x0FFF;
        a.cr2()
            .modify(|r, w| unsafe { w.bits(r.bits() | (1 << 30)) });
        v
    }
}
