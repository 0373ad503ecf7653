//! A simulated joint: DC motor, 16-bit encoder counter and current sense.
//!
//! First-order motor: the rotor speed approaches `duty/1000 × max_speed` with time constant
//! `tau` (armature inductance neglected, viscous load), encoder counts are the integer part of
//! the rotor angle, current sense is proportional to |duty − speed/max_speed| (applied voltage
//! minus back-EMF). External mode hands the joint to another model (the arm dynamics of the
//! closed-loop simulator): the motor stops integrating and the angle is set from outside.

/// One joint's motor, encoder and current sense.
#[derive(Debug, Clone)]
pub struct SimJoint {
    t_us: u64,
    /// Rotor angle, encoder counts (continuous).
    position: f64,
    /// Rotor speed, counts/s.
    velocity: f64,
    /// Duty applied by the board, ±1000.
    duty: i16,
    /// Speed at full duty, counts/s.
    pub max_speed: f64,
    /// Mechanical time constant, s.
    pub tau: f64,
    external: bool,
    counter_offset: i64,
}

impl Default for SimJoint {
    fn default() -> Self {
        SimJoint::new(20_000.0, 0.02)
    }
}

impl SimJoint {
    /// A joint at rest, at count 0, with the given motor.
    pub fn new(max_speed: f64, tau: f64) -> Self {
        SimJoint {
            t_us: 0,
            position: 0.0,
            velocity: 0.0,
            duty: 0,
            max_speed,
            tau,
            external: false,
            counter_offset: 0,
        }
    }

    /// Integrates the motor up to `now_us` (exact solution of the first-order lag over the
    /// step, so large steps are as accurate as small ones).
    pub fn advance_to(&mut self, now_us: u64) {
        if now_us <= self.t_us {
            return;
        }
        let dt = (now_us - self.t_us) as f64 * 1e-6;
        self.t_us = now_us;
        if self.external {
            self.position += self.velocity * dt;
            return;
        }
        let target = self.duty as f64 / 1000.0 * self.max_speed;
        let a = (-dt / self.tau).exp();
        let v0 = self.velocity;
        // ∫ v dt with v = target + (v0 - target) e^{-t/tau}
        self.position += target * dt + (v0 - target) * self.tau * (1.0 - a);
        self.velocity = target + (v0 - target) * a;
    }

    /// Sets the applied duty (±1000).
    pub fn set_duty(&mut self, duty: i16) {
        self.duty = duty.clamp(-1000, 1000);
    }
    /// The duty the board applies now, ±1000.
    pub fn duty(&self) -> i16 {
        self.duty
    }
    /// The 16-bit hardware counter.
    pub fn count(&self) -> u16 {
        (self.position.floor() as i64 + self.counter_offset) as u16
    }
    /// Presets the 16-bit counter (the PIC's software counter can be written).
    pub fn preset_count(&mut self, value: u16) {
        self.counter_offset = value as i64 - self.position.floor() as i64;
    }
    /// Raw 12-bit current sense.
    pub fn current(&self) -> u16 {
        let i = (self.duty as f64 / 1000.0 - self.velocity / self.max_speed).abs();
        (i * 4095.0).round().clamp(0.0, 4095.0) as u16
    }
    /// Rotor angle, counts.
    pub fn position(&self) -> f64 {
        self.position
    }
    /// Rotor speed, counts/s.
    pub fn velocity(&self) -> f64 {
        self.velocity
    }
    /// Whether the angle is driven from outside.
    pub fn is_external(&self) -> bool {
        self.external
    }
    /// Hands the joint to an outside model (`true`) or back to the built-in motor.
    pub fn set_external(&mut self, external: bool) {
        self.external = external;
    }
    /// Sets angle (counts) and speed (counts/s) from outside; between calls the angle moves
    /// on at that speed so the encoder changes smoothly.
    pub fn set_motion(&mut self, position: f64, velocity: f64) {
        self.position = position;
        self.velocity = velocity;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn full_duty_reaches_max_speed_and_integrates_position() {
        let mut j = SimJoint::new(10_000.0, 0.01);
        j.set_duty(1000);
        j.advance_to(200_000); // 20 tau
        assert!((j.velocity() - 10_000.0).abs() < 1.0);
        // position = v t - v tau (1 - e^-20)
        assert!((j.position() - (2000.0 - 100.0)).abs() < 1.0, "{}", j.position());
        // Same result in many small steps.
        let mut k = SimJoint::new(10_000.0, 0.01);
        k.set_duty(1000);
        for t in (0..=200_000).step_by(37) {
            k.advance_to(t);
        }
        k.advance_to(200_000);
        assert!((k.position() - j.position()).abs() < 1e-6);
    }

    #[test]
    fn counter_wraps_and_presets() {
        let mut j = SimJoint::default();
        j.preset_count(0x8000);
        assert_eq!(j.count(), 0x8000);
        j.set_motion(-0x8001 as f64, 0.0);
        assert_eq!(j.count(), 0xFFFF);
    }
}
