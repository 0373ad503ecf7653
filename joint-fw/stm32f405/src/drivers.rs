//! Real-board drivers behind the board core's traits: TIM1 complementary PWM into the
//! H-bridge, TIM3 as the quadrature counter, ADC1 for current sense, and the clock tree.
//! Not used by the `qemu` build (QEMU emulates none of TIM1's outputs, TIM3's encoder mode or
//! the RCC), which runs the same core on `joint_fw::sim::SimJoint` instead.
//!
//! Pins (LQFP64): TIM1_CH1 PA8 / CH1N PB13 = half-bridge A, TIM1_CH2 PA9 / CH2N PB14 =
//! half-bridge B (AF1); TIM3_CH1 PA6 / CH2 PA7 = encoder A/B (AF2); ADC1_IN0 PA0 = current
//! sense amplifier; PB12 = gate-driver nFAULT (active low, pull-up) as TIM1_BKIN (AF1), so a
//! driver fault stops the bridge in hardware within the PWM cycle.

use core::convert::Infallible;

use embedded_hal::pwm::{ErrorType, SetDutyCycle};
use joint_fw::{CurrentSense, Encoder, HBridge};
use stm32f4::stm32f405 as pac;

use crate::gpio::{self, Mode, GPIOA, GPIOB};
use crate::rcc;
use crate::safety::BRAKE;

/// TIM1_CCMR2 OC3M: forced inactive (the brake output low: engaged).
const OC3M_FORCE_INACTIVE: u32 = 0b100 << 4;
/// TIM1_CCMR2 OC3M: forced active (the brake output high: released).
const OC3M_FORCE_ACTIVE: u32 = 0b101 << 4;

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

/// Clock enables for every peripheral the real build uses (each with the errata delay).
pub fn enable_peripherals() {
    rcc::enable_ahb1(rcc::GPIOA | rcc::GPIOB);
    rcc::enable_apb1(rcc::TIM3);
    rcc::enable_apb2(rcc::TIM1 | rcc::ADC1);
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

/// TIM1_BDTR bits.
const BDTR_MOE: u32 = 1 << 15;
/// Off-state selection in run mode: disabled channels drive their inactive level.
const BDTR_OSSR: u32 = 1 << 11;
/// Off-state selection in idle mode: with MOE = 0 the outputs drive their idle level (OISx,
/// OISxN = 0 here: low, all four gates off) rather than float.
const BDTR_OSSI: u32 = 1 << 10;
/// Break enable; BKP (bit 13) stays 0: the break input is active low, like nFAULT.
const BDTR_BKE: u32 = 1 << 12;
/// LOCK level 1: dead time, BKE/BKP/AOE and the idle levels cannot be changed again until
/// reset, so no stray write can disable the break or the dead time. AOE stays 0: after a
/// break only software sets MOE again.
const BDTR_LOCK1: u32 = 0b01 << 8;
/// TIM1_SR break interrupt flag.
const SR_BIF: u32 = 1 << 7;

impl Tim1Bridge {
    /// Configures TIM1 (20 kHz edge-aligned PWM, CH1/CH1N/CH2/CH2N, 100 ns dead time, break
    /// input from the gate driver's nFAULT) and the pins; the outputs start at 0 % (both low
    /// sides on: braking, not driving). The timer is set up with MOE = 0 (outputs at their
    /// idle level, all gates off) before the pins are handed to it, and MOE is set last; if
    /// nFAULT is already low, the break keeps MOE at 0 and the first tick latches the fault.
    pub fn new() -> Self {
        let t = tim1();
        t.arr().write(|w| unsafe { w.bits(PWM_TOP as u32) });
        t.psc().write(|w| unsafe { w.bits(0) });
        // OC1M = OC2M = PWM mode 1 (110), preload enabled.
        t.ccmr1_output()
            .write(|w| unsafe { w.bits((0b110 << 4) | (1 << 3) | (0b110 << 12) | (1 << 11)) });
        t.ccr1().write(|w| unsafe { w.bits(0) });
        t.ccr2().write(|w| unsafe { w.bits(0) });
        // CH3 is the brake output ([`Tim1Brake`]): forced inactive (low, engaged) for now.
        t.ccmr2_output()
            .write(|w| unsafe { w.bits(OC3M_FORCE_INACTIVE) });
        // Idle levels OIS1, OIS1N, OIS2, OIS2N, OIS3 = 0 (low: gates off, brake engaged),
        // written before LOCK.
        t.cr2().write(|w| unsafe { w.bits(0) });
        // CC1E, CC1NE, CC2E, CC2NE, CC3E, all active high.
        t.ccer()
            .write(|w| unsafe { w.bits((1 << 0) | (1 << 2) | (1 << 4) | (1 << 6) | (1 << 8)) });
        t.bdtr().write(|w| unsafe {
            w.bits(BDTR_OSSR | BDTR_OSSI | BDTR_BKE | BDTR_LOCK1 | DEAD_TIME)
        });
        t.egr().write(|w| unsafe { w.bits(1) }); // UG: load the preloads
        t.cr1().write(|w| unsafe { w.bits((1 << 7) | 1) }); // ARPE, CEN
        for (port, pin) in [(GPIOA, 8), (GPIOA, 9), (GPIOB, 13), (GPIOB, 14), BRAKE] {
            gpio::set_mode(port, pin, Mode::Alt(1));
        }
        // nFAULT is open drain: the pull-up holds it inactive when the driver is healthy.
        gpio::set_mode(GPIOB, 12, Mode::AltPullUp(1));
        t.sr().write(|w| unsafe { w.bits(!SR_BIF) }); // a glitch while the pin was set up
        t.bdtr()
            .modify(|r, w| unsafe { w.bits(r.bits() | BDTR_MOE) });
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
        // After a break the outputs stay off until software sets MOE. The core commands a
        // non-zero duty only once its driver fault has been cleared by the host; the bridge
        // re-arms then, and not while the break flag says the fault is still there.
        let t = tim1();
        if duty != 0 && t.bdtr().read().bits() & BDTR_MOE == 0 && t.sr().read().bits() & SR_BIF == 0
        {
            t.bdtr()
                .modify(|r, w| unsafe { w.bits(r.bits() | BDTR_MOE) });
        }
    }

    /// The break flag: set by hardware when nFAULT went low, which has already cleared MOE
    /// and put the four outputs to their idle level (off) without the firmware. Cleared here
    /// so a later fault is seen again; the hardware keeps it set while nFAULT is still low,
    /// so the core re-latches the fault after every clear until the driver recovers.
    fn driver_fault(&mut self) -> bool {
        let t = tim1();
        if t.sr().read().bits() & SR_BIF == 0 {
            return false;
        }
        t.sr().write(|w| unsafe { w.bits(!SR_BIF) }); // rc_w0: zeros clear, ones keep
        true
    }
}

/// The brake output on TIM1_CH3 (PA10), set up by [`Tim1Bridge::new`] (so it must be built
/// after the bridge): a forced output level rather than PWM, high = released, driven from
/// the board core's brake output. Being a TIM1 output it shares the bridge's
/// hardware shutdown: a break (nFAULT low), a debugger halt or MOE cleared puts it to its
/// idle level, low, and the brake engages with no firmware involved.
pub struct Tim1Brake;

impl joint_fw::Brake for Tim1Brake {
    fn set_brake_released(&mut self, released: bool) {
        let mode = if released {
            OC3M_FORCE_ACTIVE
        } else {
            OC3M_FORCE_INACTIVE
        };
        // CCMR2 holds only CH3 here; a whole-register write is atomic.
        tim1().ccmr2_output().write(|w| unsafe { w.bits(mode) });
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

/// ADC clock limit of the F405 (datasheet: f_ADC at most 36 MHz at VDDA 2.4–3.6 V).
const ADC_CLOCK_MAX_HZ: u32 = 36_000_000;
/// ADC power-up time after ADON before the first conversion (datasheet t_STAB, 3 µs max).
const ADC_STAB_US: u32 = 3;
/// Conversions in a row that must all be over the trip before the core sees an over-current.
///
/// One conversion per 1 ms tick samples the current at an arbitrary point of the 20 kHz PWM
/// period, and a conversion that lands on a switching edge (ringing on the shunt, the
/// recovery spike of the body diode) reads far above the real current. Such a spike does not
/// repeat on the next tick, a real over-current does: reporting the least of the last three
/// conversions trips on three in a row over the threshold and never on one spike. The 2 ms
/// it adds is harmless: a short circuit is the gate driver's to catch (nFAULT → TIM1 break,
/// within the PWM cycle), the ADC trip guards the motor against sustained overload, whose
/// thermal time constant is seconds.
pub const OVERCURRENT_SAMPLES: usize = 3;

/// The ADC prescaler code (ADC_CCR ADCPRE) and divider for the APB2 clock `pclk2`: the
/// smallest of /2, /4, /6, /8 that keeps the ADC clock within [`ADC_CLOCK_MAX_HZ`]
/// (84 MHz → /4 = 21 MHz). `None` if even /8 is too fast (APB2 above 288 MHz: impossible).
pub const fn adc_prescaler(pclk2: u32) -> Option<(u32, u32)> {
    let mut code = 0;
    while code < 4 {
        let div = 2 * (code + 1);
        if pclk2 / div <= ADC_CLOCK_MAX_HZ {
            return Some((code, div));
        }
        code += 1;
    }
    None
}

/// ADC1 channel 0, one software-triggered conversion per tick: `read` takes the last result
/// and starts the next, so the tick never waits for the converter, and returns the least of
/// the last [`OVERCURRENT_SAMPLES`] results (see there).
pub struct AdcCurrent {
    last: [u16; OVERCURRENT_SAMPLES],
    next: usize,
}

impl AdcCurrent {
    /// Configures ADC1 (12-bit, 84-cycle sampling on IN0, clock from `pclk2` within the
    /// 36 MHz limit), waits out its power-up time and starts the first conversion.
    pub fn new(pclk2: u32) -> Self {
        gpio::set_mode(GPIOA, 0, Mode::Analog);
        // SAFETY: ADC1 and the ADC common registers are owned by this driver.
        let a = unsafe { &*pac::ADC1::ptr() };
        let common = unsafe { &*pac::ADC_COMMON::ptr() };
        let (code, _) = adc_prescaler(pclk2).unwrap_or((3, 8));
        common
            .ccr()
            .modify(|r, w| unsafe { w.bits((r.bits() & !(0b11 << 16)) | (code << 16)) });
        a.smpr2().write(|w| unsafe { w.bits(0b100) }); // SMP0 = 84 cycles (4 µs at 21 MHz)
        a.sqr1().write(|w| unsafe { w.bits(0) }); // one conversion
        a.sqr3().write(|w| unsafe { w.bits(0) }); // channel 0
        a.cr2().write(|w| unsafe { w.bits(1) }); // ADON
                                                 // A conversion started before t_STAB reads garbage.
        cortex_m::asm::delay(crate::time::CORE_HZ / 1_000_000 * ADC_STAB_US + 1);
        a.cr2()
            .modify(|r, w| unsafe { w.bits(r.bits() | (1 << 30)) }); // SWSTART
        AdcCurrent {
            last: [0; OVERCURRENT_SAMPLES],
            next: 0,
        }
    }
}

impl CurrentSense for AdcCurrent {
    fn read(&mut self) -> u16 {
        // SAFETY: ADC1 is owned by this driver.
        let a = unsafe { &*pac::ADC1::ptr() };
        let v = a.dr().read().bits() as u16 & 0x0FFF;
        a.cr2()
            .modify(|r, w| unsafe { w.bits(r.bits() | (1 << 30)) });
        self.last[self.next] = v;
        self.next = (self.next + 1) % OVERCURRENT_SAMPLES;
        self.last.iter().copied().min().unwrap_or(v)
    }
}

const _: () = assert!(matches!(adc_prescaler(84_000_000), Some((1, 4))));
