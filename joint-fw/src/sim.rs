//! A simulated H-bridge, brushed DC motor and quadrature encoder behind the board's hardware
//! traits. The `qemu` firmware build and the host's mock bus both use it, so a duty command
//! really moves a joint and the encoder the host reads back is the simulated rotor's.
//!
//! Model (motor side, SI units; averaged PWM):
//! - bridge: `v = duty/1000 · V_supply`, |duty| ≤ 1000, so the terminal voltage saturates at
//!   the supply;
//! - armature: `L di/dt = v − R i − K ω` (back-EMF `K ω`), integrated backward-Euler so
//!   it is stable for any step;
//! - rotor: `J dω/dt = K i − B ω − τ_c sgn ω + τ_load`, with stiction: at rest the rotor stays
//!   at rest while |K i + τ_load| is within the Coulomb torque;
//! - encoder: the angle quantised to whole counts (`floor`), seen through a wrapping 16-bit
//!   counter; kept as integer counts plus a fraction so it is exact however far the joint turns;
//! - current sense: |i| to a 12-bit ADC with a few LSB of deterministic noise;
//! - holding brake (when [`MotorParams::brake_torque`] > 0): while engaged it adds its torque
//!   to the Coulomb friction both ways, so the shaft stays held against any drive and load
//!   below it, and a turning shaft is stopped by it. It starts engaged, as a spring-applied
//!   brake does with its coil off.
//!
//! Default parameters ([`MotorParams::default`]) are those of a PUMA 560 base-joint motor
//! (Jm, B, Tc of the PUMA 560 joint 1, docs/reference.md §1) with a 1024-line encoder and a 40 V bridge.

use crate::hw::{Brake, CurrentSense, Encoder, HBridge, JointHardware};

/// Motor, bridge and sensor parameters.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MotorParams {
    /// Bridge supply, V.
    pub supply_v: f32,
    /// Armature resistance, Ω.
    pub resistance_ohm: f32,
    /// Armature inductance, H.
    pub inductance_h: f32,
    /// Torque constant = back-EMF constant, N·m/A = V·s/rad.
    pub torque_constant: f32,
    /// Rotor inertia plus reflected load, kg·m².
    pub inertia: f32,
    /// Viscous friction, N·m·s/rad.
    pub viscous: f32,
    /// Coulomb friction turning forwards, N·m (magnitude).
    pub coulomb_pos: f32,
    /// Coulomb friction turning backwards, N·m (magnitude).
    pub coulomb_neg: f32,
    /// Encoder counts per motor revolution (4 × lines).
    pub counts_per_rev: u32,
    /// Current-sense gain, ADC counts per ampere.
    pub adc_per_amp: f32,
    /// Largest integration step, s.
    pub max_step_s: f32,
    /// Holding torque of the brake on the motor shaft while engaged, N·m; 0 = no brake fitted.
    pub brake_torque: f32,
}

impl Default for MotorParams {
    fn default() -> Self {
        MotorParams {
            supply_v: 40.0,
            resistance_ohm: 2.1,
            inductance_h: 2.4e-3,
            torque_constant: 0.2,
            // Jm = 2e-4 plus about 1.3e-4 of link inertia reflected through the gear.
            inertia: 3.3e-4,
            viscous: 1.48e-3,
            coulomb_pos: 0.395,
            coulomb_neg: 0.435,
            counts_per_rev: 4096,
            adc_per_amp: 200.0,
            max_step_s: 100e-6,
            brake_torque: 0.0,
        }
    }
}

impl MotorParams {
    /// Steady no-load speed at full forward duty, rad/s (where drive torque equals friction).
    pub fn no_load_speed(&self) -> f32 {
        let k = self.torque_constant;
        let r = self.resistance_ohm;
        ((k * self.supply_v / r) - self.coulomb_pos) / (k * k / r + self.viscous)
    }
}

const TWO_PI: f32 = core::f32::consts::TAU;

/// One simulated joint: bridge, motor, encoder and current sense in one (they share the rotor).
#[derive(Debug, Clone)]
pub struct SimJoint {
    p: MotorParams,
    duty: i16,
    current_a: f32,
    omega: f32,
    /// Whole encoder counts turned since start (exact).
    counts: i64,
    /// Fraction of a count, 0 ≤ frac < 1.
    frac: f32,
    /// The 16-bit counter's reading at count 0 (a real counter starts anywhere).
    counter_origin: u16,
    t_us: u64,
    /// External load torque on the motor shaft, N·m (e.g. gravity through the gear).
    pub load_torque: f32,
    /// The gate driver's fault line, as a test or a simulated board sets it (a short, an
    /// over-temperature): the bridge reports it through [`HBridge::driver_fault`].
    pub driver_fault: bool,
    noise: u32,
    brake_released: bool,
}

impl SimJoint {
    /// A joint at rest at time 0 whose 16-bit counter reads `counter_origin`.
    pub fn new(p: MotorParams, counter_origin: u16) -> Self {
        SimJoint {
            p,
            duty: 0,
            current_a: 0.0,
            omega: 0.0,
            counts: 0,
            frac: 0.0,
            counter_origin,
            t_us: 0,
            load_torque: 0.0,
            driver_fault: false,
            noise: 0x9E37_79B9 ^ counter_origin as u32,
            brake_released: false,
        }
    }

    /// The parameters.
    pub fn params(&self) -> &MotorParams {
        &self.p
    }
    /// Rotor speed, rad/s.
    pub fn speed(&self) -> f32 {
        self.omega
    }
    /// Rotor angle since start, rad (from the exact count).
    pub fn angle(&self) -> f64 {
        (self.counts as f64 + self.frac as f64) * core::f64::consts::TAU
            / self.p.counts_per_rev as f64
    }
    /// Whole encoder counts turned since start (the count the board should see, unwrapped).
    pub fn counts(&self) -> i64 {
        self.counts
    }
    /// Armature current, A.
    pub fn current(&self) -> f32 {
        self.current_a
    }
    /// Duty the bridge was last given.
    pub fn duty(&self) -> i16 {
        self.duty
    }
    /// Averaged terminal voltage, V (saturates at ± the supply).
    pub fn voltage(&self) -> f32 {
        self.duty.clamp(-1000, 1000) as f32 / 1000.0 * self.p.supply_v
    }
    /// Simulated time, µs.
    pub fn time_us(&self) -> u64 {
        self.t_us
    }
    /// Whether the brake coil is energised (the last [`Brake::set_brake_released`]).
    pub fn brake_released(&self) -> bool {
        self.brake_released
    }
    /// Whether a fitted brake holds the shaft now.
    pub fn braked(&self) -> bool {
        self.p.brake_torque > 0.0 && !self.brake_released
    }

    /// Integrates `dt` seconds.
    pub fn step(&mut self, dt: f32) {
        let p = &self.p;
        let v = self.voltage();
        // Backward Euler on L di/dt = v − R i − K ω.
        let a = dt / p.inductance_h;
        self.current_a = (self.current_a + a * (v - p.torque_constant * self.omega))
            / (1.0 + a * p.resistance_ohm);
        let drive = p.torque_constant * self.current_a + self.load_torque;
        let w = self.omega;
        let brake = if self.braked() { p.brake_torque } else { 0.0 };
        let (c_pos, c_neg) = (p.coulomb_pos + brake, p.coulomb_neg + brake);
        if w == 0.0 && drive <= c_pos && drive >= -c_neg {
            // Stiction (and the brake, if engaged) holds the rotor.
        } else {
            let friction = if w > 0.0 || (w == 0.0 && drive > 0.0) {
                -c_pos
            } else {
                c_neg
            };
            let acc = (drive - p.viscous * w + friction) / p.inertia;
            let mut w_new = w + acc * dt;
            // Friction stops the rotor; it does not reverse it within a step.
            if (w > 0.0 && w_new < 0.0) || (w < 0.0 && w_new > 0.0) {
                w_new = 0.0;
            }
            self.omega = w_new;
        }
        // Semi-implicit: the angle moves with the new speed.
        self.frac += self.omega * dt * p.counts_per_rev as f32 / TWO_PI;
        let whole = floor(self.frac);
        self.counts += whole as i64;
        self.frac -= whole;
    }
}

fn floor(x: f32) -> f32 {
    let t = x as i64 as f32;
    if t > x {
        t - 1.0
    } else {
        t
    }
}

impl HBridge for SimJoint {
    fn set_duty(&mut self, duty: i16) {
        self.duty = duty.clamp(-1000, 1000);
    }

    fn driver_fault(&mut self) -> bool {
        self.driver_fault
    }
}

impl Encoder for SimJoint {
    fn count(&mut self) -> u16 {
        self.counter_origin.wrapping_add(self.counts as u16)
    }
}

impl CurrentSense for SimJoint {
    fn read(&mut self) -> u16 {
        // xorshift32: deterministic ±2 LSB of converter noise.
        self.noise ^= self.noise << 13;
        self.noise ^= self.noise >> 17;
        self.noise ^= self.noise << 5;
        let noise = (self.noise % 5) as f32 - 2.0;
        let i = if self.current_a < 0.0 {
            -self.current_a
        } else {
            self.current_a
        };
        (i * self.p.adc_per_amp + noise).clamp(0.0, 4095.0) as u16
    }
}

impl Brake for SimJoint {
    fn set_brake_released(&mut self, released: bool) {
        self.brake_released = released;
    }
}

impl JointHardware for SimJoint {
    fn advance_to(&mut self, now_us: u64) {
        if now_us <= self.t_us {
            return;
        }
        let mut left = (now_us - self.t_us) as f32 * 1e-6;
        self.t_us = now_us;
        let h = self.p.max_step_s;
        while left > 0.0 {
            let dt = if left < h { left } else { h };
            self.step(dt);
            left -= dt;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn run(j: &mut SimJoint, duty: i16, ms: u64) {
        j.set_duty(duty);
        let t = j.time_us();
        j.advance_to(t + ms * 1000);
    }

    #[test]
    fn reaches_the_no_load_speed_and_back_emf_limits_current() {
        let mut j = SimJoint::new(MotorParams::default(), 0);
        run(&mut j, 1000, 1000);
        let w0 = j.params().no_load_speed();
        assert!((j.speed() - w0).abs() / w0 < 0.01, "{} vs {w0}", j.speed());
        // At speed the current is what friction needs, far below the stall current V/R.
        let stall = 40.0 / 2.1;
        assert!(j.current() < 0.2 * stall, "{}", j.current());
    }

    #[test]
    fn duty_saturates_at_the_supply() {
        let mut a = SimJoint::new(MotorParams::default(), 0);
        let mut b = SimJoint::new(MotorParams::default(), 0);
        a.set_duty(1000);
        b.set_duty(i16::MAX);
        assert_eq!(a.voltage(), b.voltage());
        assert_eq!(b.voltage(), 40.0);
    }

    #[test]
    fn stiction_holds_small_duty_and_friction_stops_the_rotor() {
        let mut j = SimJoint::new(MotorParams::default(), 0);
        // 5 % of 40 V = 2 V → 0.19 N·m < 0.395 N·m Coulomb: no motion.
        run(&mut j, 50, 200);
        assert_eq!(j.counts(), 0);
        run(&mut j, -600, 300);
        assert!(j.counts() < -1000);
        run(&mut j, 0, 1000);
        assert_eq!(j.speed(), 0.0);
        let c = j.counts();
        run(&mut j, 0, 100);
        assert_eq!(j.counts(), c);
    }

    #[test]
    fn counter_wraps_at_16_bits_and_counts_stay_exact() {
        let mut j = SimJoint::new(MotorParams::default(), 65_000);
        run(&mut j, 1000, 2000);
        let c = j.counts();
        assert!(c > 3 * 65_536, "{c}");
        assert_eq!(j.count(), 65_000u16.wrapping_add(c as u16));
        // The angle is consistent with whole counts.
        let revs = j.angle() / core::f64::consts::TAU;
        assert!((revs * 4096.0 - c as f64).abs() < 1.0);
    }

    #[test]
    fn an_engaged_brake_holds_the_shaft_against_full_duty_and_load() {
        let p = MotorParams {
            brake_torque: 5.0,
            ..MotorParams::default()
        };
        let mut j = SimJoint::new(p, 0);
        j.load_torque = -0.5; // gravity through the gear
        assert!(j.braked(), "a spring brake starts engaged");
        run(&mut j, 1000, 300);
        assert_eq!(j.counts(), 0);
        assert_eq!(j.speed(), 0.0);
        j.set_brake_released(true);
        run(&mut j, 1000, 300);
        assert!(j.counts() > 1000, "{}", j.counts());
        // Engaging it at speed stops the shaft within a few milliseconds and holds it.
        j.set_brake_released(false);
        run(&mut j, 1000, 20);
        assert_eq!(j.speed(), 0.0);
        let c = j.counts();
        run(&mut j, -1000, 200);
        assert_eq!(j.counts(), c);
    }

    #[test]
    fn without_a_brake_fitted_the_output_changes_nothing() {
        let mut j = SimJoint::new(MotorParams::default(), 0);
        assert!(!j.braked());
        run(&mut j, 800, 200);
        assert!(j.counts() > 1000);
    }

    #[test]
    fn current_sense_reads_magnitude_with_little_noise() {
        let mut j = SimJoint::new(MotorParams::default(), 0);
        j.set_duty(-1000);
        j.advance_to(20_000); // 20 ms: current rising, rotor not yet at speed
        let adc = j.read() as f32;
        let expect = -j.current() * 200.0;
        assert!(j.current() < -5.0);
        assert!((adc - expect).abs() <= 3.0, "{adc} vs {expect}");
    }
}
