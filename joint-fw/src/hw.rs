//! The small hardware traits the board core is generic over.
//!
//! The core never touches a register: the STM32F405 binary implements these traits with TIM1
//! (PWM), TIM3/TIM4 (quadrature counter) and the ADC, the `qemu` build and the host's mock bus
//! implement them with [`crate::sim::SimJoint`]. Keeping the traits this small is what lets the
//! same [`crate::Board`] run on the MCU, under QEMU and inside the host's simulator.

use embedded_hal::digital::OutputPin;
use embedded_hal::pwm::SetDutyCycle;
use protocol::v2::DUTY_FULL_SCALE;

/// An H-bridge driven with a signed duty.
pub trait HBridge {
    /// Drive with `duty` in ±[`DUTY_FULL_SCALE`] (±1000 = ±100 %); 0 = no drive.
    /// The core has already applied limits and faults; the bridge only maps it to its outputs.
    fn set_duty(&mut self, duty: i16);

    /// Whether the gate driver reports a fault (over-temperature, under-voltage, short).
    /// Latches [`protocol::v2::Faults::DRIVER`]. Bridges without a fault line keep the default.
    fn driver_fault(&mut self) -> bool {
        false
    }
}

/// A quadrature encoder behind a free-running 16-bit hardware counter (TIM3/TIM4 in encoder
/// mode). The counter wraps; [`crate::extend::Extender`] turns successive readings into a
/// 32-bit position, which is exact as long as the counter moves less than 32768 counts between
/// two readings (at the 1 kHz tick: 32.7 M counts/s, far above any joint).
pub trait Encoder {
    /// The raw counter value now.
    fn count(&mut self) -> u16;
}

/// The current-sense ADC (raw 12-bit, 0..=4095, proportional to |motor current|).
pub trait CurrentSense {
    /// The latest conversion.
    fn read(&mut self) -> u16;
}

/// The joint's holding brake output. Joint brakes are spring-applied: the shaft is held unless
/// the coil is energised, so a dead board, a cut cable or a reset leaves the joint braked. The
/// core releases the brake only while it drives the joint (see [`crate::Board::brake_released`])
/// and calls this on every change of the output and at construction.
pub trait Brake {
    /// Energise the brake coil (`true`: released, the shaft may turn) or not (`false`: engaged).
    fn set_brake_released(&mut self, released: bool);
}

/// A brake coil driver behind a GPIO (through a transistor or relay): high = coil energised =
/// released, so the pin's reset state (low, or floating with a pull-down) is braked.
#[derive(Debug)]
pub struct BrakePin<P>(pub P);

impl<P: OutputPin> Brake for BrakePin<P> {
    fn set_brake_released(&mut self, released: bool) {
        // A GPIO of the MCU cannot fail (Infallible); the spring brakes the joint anyway if an
        // external driver does.
        let _ = if released {
            self.0.set_high()
        } else {
            self.0.set_low()
        };
    }
}

/// For a joint without a brake: the output goes nowhere. Naming it in [`Parts`] makes that a
/// visible choice of the binary, not a default.
#[derive(Debug, Clone, Copy, Default)]
pub struct NoBrake;

impl Brake for NoBrake {
    fn set_brake_released(&mut self, _released: bool) {}
}

/// Everything a board drives and reads for its joint. Implemented for any type that is an
/// [`HBridge`], an [`Encoder`], a [`CurrentSense`] and a [`Brake`] at once (the simulated joint
/// is all of them because they share one rotor), and for [`Parts`] (separate drivers on the
/// real board).
pub trait JointHardware: HBridge + Encoder + CurrentSense + Brake {
    /// Brings simulated hardware up to time `now_us` (integrates the motor). Real hardware
    /// moves by itself: the default does nothing. The core calls it before every sample.
    fn advance_to(&mut self, _now_us: u64) {}
}

/// Separate drivers bundled into one [`JointHardware`].
#[derive(Debug)]
pub struct Parts<H, E, A, B> {
    /// The H-bridge.
    pub bridge: H,
    /// The encoder counter.
    pub encoder: E,
    /// The current-sense ADC.
    pub current: A,
    /// The brake output ([`BrakePin`], or [`NoBrake`] for a joint without one).
    pub brake: B,
}

impl<H: HBridge, E, A, B> HBridge for Parts<H, E, A, B> {
    fn set_duty(&mut self, duty: i16) {
        self.bridge.set_duty(duty)
    }
    fn driver_fault(&mut self) -> bool {
        self.bridge.driver_fault()
    }
}
impl<H, E: Encoder, A, B> Encoder for Parts<H, E, A, B> {
    fn count(&mut self) -> u16 {
        self.encoder.count()
    }
}
impl<H, E, A: CurrentSense, B> CurrentSense for Parts<H, E, A, B> {
    fn read(&mut self) -> u16 {
        self.current.read()
    }
}
impl<H, E, A, B: Brake> Brake for Parts<H, E, A, B> {
    fn set_brake_released(&mut self, released: bool) {
        self.brake.set_brake_released(released)
    }
}
impl<H: HBridge, E: Encoder, A: CurrentSense, B: Brake> JointHardware for Parts<H, E, A, B> {}

/// A sign-magnitude H-bridge from an embedded-hal 1.0 PWM channel and a direction pin
/// (the usual wiring of a PWM/DIR bridge driver; with TIM1's complementary outputs the
/// direction pin selects which half-bridge is switched).
#[derive(Debug)]
pub struct PwmDirBridge<P, D> {
    pwm: P,
    dir: D,
}

impl<P: SetDutyCycle, D: OutputPin> PwmDirBridge<P, D> {
    /// Bridge from a PWM channel and a direction pin (high = positive duty).
    pub fn new(pwm: P, dir: D) -> Self {
        PwmDirBridge { pwm, dir }
    }
    /// The PWM channel and the pin back.
    pub fn release(self) -> (P, D) {
        (self.pwm, self.dir)
    }
}

impl<P: SetDutyCycle, D: OutputPin> HBridge for PwmDirBridge<P, D> {
    fn set_duty(&mut self, duty: i16) {
        let mag = duty.unsigned_abs().min(DUTY_FULL_SCALE as u16);
        // Errors of an on-chip timer or GPIO cannot happen (Infallible); nothing useful to do
        // with one from an external driver inside the control tick either.
        let _ = if duty >= 0 {
            self.dir.set_high()
        } else {
            self.dir.set_low()
        };
        let _ = self
            .pwm
            .set_duty_cycle_fraction(mag, DUTY_FULL_SCALE as u16);
    }
}

/// A monotonic microsecond clock (from reset). The board core takes `now_us` as an argument
/// rather than owning a clock so it can be called from interrupt handlers and the mock bus's
/// event loop alike; the binary implements this for its SysTick-based time base.
pub trait Clock {
    /// Microseconds since reset; never goes backwards.
    fn now_us(&self) -> u64;
}

#[cfg(test)]
mod tests {
    use super::*;
    use core::convert::Infallible;

    struct Pwm(u16, u16);
    impl embedded_hal::pwm::ErrorType for Pwm {
        type Error = Infallible;
    }
    impl SetDutyCycle for Pwm {
        fn max_duty_cycle(&self) -> u16 {
            8399
        }
        fn set_duty_cycle(&mut self, duty: u16) -> Result<(), Infallible> {
            self.0 = duty;
            self.1 += 1;
            Ok(())
        }
    }
    struct Pin(bool);
    impl embedded_hal::digital::ErrorType for Pin {
        type Error = Infallible;
    }
    impl OutputPin for Pin {
        fn set_low(&mut self) -> Result<(), Infallible> {
            self.0 = false;
            Ok(())
        }
        fn set_high(&mut self) -> Result<(), Infallible> {
            self.0 = true;
            Ok(())
        }
    }

    #[test]
    fn pwm_dir_bridge_maps_sign_and_magnitude() {
        let mut b = PwmDirBridge::new(Pwm(0, 0), Pin(false));
        b.set_duty(500);
        assert!(b.dir.0);
        assert_eq!(b.pwm.0, 4199); // half of the timer's 8399 top
        b.set_duty(-1000);
        assert!(!b.dir.0);
        assert_eq!(b.pwm.0, 8399);
        b.set_duty(i16::MIN); // saturates, never overflows
        assert_eq!(b.pwm.0, 8399);
        b.set_duty(0);
        assert_eq!(b.pwm.0, 0);
    }

    #[test]
    fn brake_pin_is_high_only_when_released() {
        let mut b = BrakePin(Pin(true));
        b.set_brake_released(false);
        assert!(!b.0 .0);
        b.set_brake_released(true);
        assert!(b.0 .0);
    }
}
