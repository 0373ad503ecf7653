//! Motors, gears, H-bridges and encoders of the six joints (thesis-facts §1, puma560.md).
//!
//! *Reading* of [5.3] V = Ke qd + Ra Km^-1 tau: Ke, Km and Ra are the PUMA manual's motor-side
//! values, so with gear ratio G (motor turns per joint turn) the joint-side form is
//! V = Ke G qd + Ra tau / (Km G). The H-bridge turns a duty in [-1, 1] into duty x 24 V; the
//! armature inductance is neglected (as in [5.3]), so the current is (V - Ke G qd) / Ra,
//! clamped to the bridge's 8 A, and the joint torque is G Km i.

use super::Robot;
use nalgebra::Vector6;

/// Electrical and sensing data of the six joint drives.
#[derive(Debug, Clone, PartialEq)]
pub struct Drives {
    /// Back-EMF constant Ke, motor side (V s/rad); the torque constant Km equals it (N m/A).
    pub ke: Vector6<f64>,
    /// Armature resistance (ohm).
    pub ra: Vector6<f64>,
    /// Gear ratios G (motor turns per joint turn, signed).
    pub gear: Vector6<f64>,
    /// H-bridge supply (V): volts = duty x supply.
    pub supply_v: f64,
    /// H-bridge current limit (A).
    pub current_limit_a: f64,
    /// PWM counts for full duty (the PIC's Timer2 period gives 800); duty is quantised to it.
    pub pwm_full_scale: f64,
    /// Encoder counts per motor revolution (250-line encoders counted on one edge of channel A,
    /// as the PIC board does).
    pub encoder_counts_per_motor_rev: f64,
}

impl Drives {
    /// The drives of thesis-facts §1 on the arm's gears.
    pub fn puma(robot: &Robot) -> Drives {
        Drives {
            ke: Vector6::new(0.26, 0.26, 0.26, 0.09, 0.09, 0.09),
            ra: Vector6::new(1.6, 1.6, 1.6, 3.76, 3.76, 3.76),
            gear: robot.gears(),
            supply_v: 24.0,
            current_limit_a: 8.0,
            pwm_full_scale: 800.0,
            encoder_counts_per_motor_rev: 250.0,
        }
    }

    /// [5.3], joint-side: the voltage that makes joint torques tau at joint velocities qd.
    pub fn torque_to_volts(&self, qd: &Vector6<f64>, tau: &Vector6<f64>) -> Vector6<f64> {
        Vector6::from_fn(|i, _| {
            self.ke[i] * self.gear[i] * qd[i] + self.ra[i] * tau[i] / (self.ke[i] * self.gear[i])
        })
    }

    /// The duty the H-bridge applies for requested volts: clamped to +-1 and quantised to the
    /// PWM resolution.
    pub fn duty(&self, volts: &Vector6<f64>) -> Vector6<f64> {
        volts.map(|v| {
            ((v / self.supply_v).clamp(-1.0, 1.0) * self.pwm_full_scale).round()
                / self.pwm_full_scale
        })
    }

    /// Joint torques produced by duties at joint velocities qd (back-EMF, current limit).
    pub fn torque(&self, duty: &Vector6<f64>, qd: &Vector6<f64>) -> Vector6<f64> {
        Vector6::from_fn(|i, _| {
            let v = duty[i].clamp(-1.0, 1.0) * self.supply_v;
            let wm = self.gear[i] * qd[i];
            let cur = ((v - self.ke[i] * wm) / self.ra[i])
                .clamp(-self.current_limit_a, self.current_limit_a);
            self.gear[i] * self.ke[i] * cur
        })
    }

    /// Largest joint torque each drive can give at standstill (current limit or supply).
    pub fn stall_torque(&self) -> Vector6<f64> {
        Vector6::from_fn(|i, _| {
            let cur = (self.supply_v / self.ra[i]).min(self.current_limit_a);
            (self.gear[i] * self.ke[i] * cur).abs()
        })
    }

    /// Encoder counts for joint angles q (signed, not wrapped).
    pub fn encoder_counts(&self, q: &Vector6<f64>) -> [i64; 6] {
        std::array::from_fn(|i| {
            (q[i] * self.gear[i] * self.encoder_counts_per_motor_rev / std::f64::consts::TAU)
                .floor() as i64
        })
    }

    /// Joint angles read back from encoder counts.
    pub fn angles_from_counts(&self, counts: &[i64; 6]) -> Vector6<f64> {
        Vector6::from_fn(|i, _| {
            counts[i] as f64 * std::f64::consts::TAU
                / (self.gear[i] * self.encoder_counts_per_motor_rev)
        })
    }

    /// Joint angles as the encoders quantise them.
    pub fn quantise(&self, q: &Vector6<f64>) -> Vector6<f64> {
        self.angles_from_counts(&self.encoder_counts(q))
    }
}
