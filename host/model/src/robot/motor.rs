//! Motors, gears, H-bridges and encoders of the six joints (docs/reference.md §1).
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
    /// Joint-side armature inertia Jm G^2 (kg m^2; 0 where unknown): the least inertia each
    /// joint has, whatever the links do, which bounds the damping a sampled loop can apply
    /// ([`Drives::sampled_damping`]).
    pub armature: Vector6<f64>,
}

impl Drives {
    /// The drives of docs/reference.md §1 on the arm's gears.
    pub fn puma(robot: &Robot) -> Drives {
        Drives {
            ke: Vector6::new(0.26, 0.26, 0.26, 0.09, 0.09, 0.09),
            ra: Vector6::new(1.6, 1.6, 1.6, 3.76, 3.76, 3.76),
            gear: robot.gears(),
            supply_v: 24.0,
            current_limit_a: 8.0,
            pwm_full_scale: 800.0,
            encoder_counts_per_motor_rev: 250.0,
            armature: super::dynamics::armature(robot),
        }
    }

    /// The joint damping (N m s/rad, joint side) a loop sampled every `dt` s applies for the
    /// damping `kd` asked for. The loop's torques go out one tick after the reading they come
    /// from (the bus exchange), so a damping D on an inertia I takes the velocity error as
    /// v(k+1) = v(k) - a v(k-1), a = D dt / I: its roots have modulus sqrt(a), and it diverges
    /// from a = 1. A damping at or past that bound is lowered to a = 1/2, which leaves room for
    /// a slower bus's longer delay; one within it is applied as asked (so the reference's gains
    /// at 1 kHz, a <= 0.84 on the PUMA, are unchanged). I is the armature inertia Jm G^2,
    /// which is conservative: the links only add inertia. Where the armature is unknown (0),
    /// `kd` is applied as asked.
    ///
    /// Why it exists: read as motor-side gains times |G|, the reference's wrist damping
    /// (KD |G| = 150 N m s/rad on Jm G^2 = 0.19 kg m^2) is a = 4 at 200 Hz, and the simulated
    /// wrists chattered ±0.75 deg from frame to frame; the controllers and the hold pass their
    /// damping through here.
    pub fn sampled_damping(&self, kd: &Vector6<f64>, dt: f64) -> Vector6<f64> {
        self.bounded(kd, dt, 1.0, 0.5)
    }

    /// The joint stiffness (N m/rad, joint side) a loop sampled every `dt` s applies for the
    /// stiffness `kp` asked for, with its damping at most a = 1/2 ([`Drives::sampled_damping`]):
    /// with b = KP dt^2 / I the delayed loop x(k+1) = x(k) + dt v(k),
    /// v(k+1) = v(k) - (b x(k-1) + a dt v(k-1)) / dt has a spectral radius of 0.80 at b = 0.1
    /// and passes 1 at b = 0.2. A stiffness at or past b = 0.2 is lowered to b = 0.1; one within
    /// it is applied as asked. The reference's wrist KP (15 |G| on Jm G^2) is b = 0.006 at 1 kHz
    /// and 0.15 at 200 Hz, unchanged, and 0.59 at 100 Hz, where nothing settled without this.
    pub fn sampled_stiffness(&self, kp: &Vector6<f64>, dt: f64) -> Vector6<f64> {
        self.bounded(kp, dt * dt, 0.2, 0.1)
    }

    /// The bound of [`Drives::sampled_damping`] (`step` = dt) and [`Drives::sampled_stiffness`]
    /// (`step` = dt^2): a gain k with k step / I at or past `limit` becomes `to` I / step.
    fn bounded(&self, k: &Vector6<f64>, step: f64, limit: f64, to: f64) -> Vector6<f64> {
        Vector6::from_fn(|i, _| {
            let inertia = self.armature[i];
            if inertia > 0.0 && step > 0.0 && k[i] * step >= limit * inertia {
                to * inertia / step
            } else {
                k[i]
            }
        })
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
