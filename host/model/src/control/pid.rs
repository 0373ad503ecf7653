//! The joint PID of the P control [5.2]: tau = KP e + KD e_dot + KI int(e), e = q_d - q.
//!
//! *Reading*: the reference tuned KP, KD, KI on its drives, where they set the motor-side
//! torque; on the joint side the gear multiplies them by |G| (so joint 2's KP = 10 is
//! 1078 N m/rad), which is what lets this PID hold the arm against gravity without a model.
//! The integral is clamped (anti-windup) to the torque the drive can give.
//!
//! Beyond the reference: an optional Coulomb-friction feed-forward, `friction_v` volts in the
//! direction of the joint error. On a geared drive whose friction takes a large share of the
//! torque the PID can give near the goal, KP e alone breaks the joint free only several pixels
//! away; the integrator then winds up through the friction band while the visual reference keeps
//! moving, and the joint sticks and slips around the goal (a limit cycle of several pixels, seen
//! on the simulated bench motors). Fed forward a little below the breakaway volts, the friction
//! no longer hides small errors, and the feed-forward alone never moves a joint that is at rest.
//! Within [`FRICTION_BAND_RAD`] of the reference it fades out, so encoder quantisation does not
//! flip it from tick to tick.

use super::reference::JointReference;
use crate::robot::{dynamics, Drives, Robot};

use nalgebra::Vector6;

/// The nominal model's joint friction at the joint reference's velocity (N m), to add to the
/// PID's torque: the friction the motion asked for needs, as the robust law's Y_d theta_hat
/// carries it in its friction columns ([`crate::robot::regressor()`]), so a joint whose reference
/// creeps is not left to its integrator to break free.
///
/// Why (docs/simulation.md, "Why P and quasi-Newton hunt in the chain"): with the PID [5.2]
/// alone, Coulomb friction holds a slowly moving joint until the integrator has wound up
/// through the friction band, and then lets it slip. Tracked features move by a tenth of a
/// pixel as the pose changes; along the weak directions of J_img that keeps the reference
/// creeping, and the joints' slips, joint by joint, show in the image as several pixels of
/// hunting. A reference at rest asks for none, so the feed-forward never moves a joint the
/// law wants still.
pub fn reference_friction(robot: &Robot, qd_ref: &Vector6<f64>) -> Vector6<f64> {
    dynamics::friction(robot, qd_ref)
}

/// Joint error (rad) under which the friction feed-forward fades linearly to zero.
pub const FRICTION_BAND_RAD: f64 = 1e-4;

/// PID gains per joint.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PidGains {
    /// Proportional (motor-side N m per rad of joint error).
    pub kp: Vector6<f64>,
    /// Derivative (N m s/rad).
    pub kd: Vector6<f64>,
    /// Integral (N m per rad s).
    pub ki: Vector6<f64>,
    /// Coulomb-friction feed-forward (drive volts, applied in the direction of the error);
    /// 0 in the reference.
    pub friction_v: Vector6<f64>,
}

impl Default for PidGains {
    /// The reference's gains [5.2].
    fn default() -> Self {
        PidGains {
            kp: Vector6::new(10.0, 10.0, 10.0, 15.0, 15.0, 15.0),
            kd: Vector6::new(3.0, 3.0, 3.0, 2.0, 2.0, 2.0),
            ki: Vector6::new(0.5, 0.5, 0.5, 0.2, 0.2, 0.2),
            friction_v: Vector6::zeros(),
        }
    }
}

/// A joint PID with its integrator.
#[derive(Debug, Clone, PartialEq)]
pub struct JointPid {
    /// Gains.
    pub gains: PidGains,
    /// The drives: their gears scale the gains, their stall torque limits the integrator and
    /// their armature bounds the gains ([`Drives::sampled_damping`]).
    drives: Drives,
    integral: Vector6<f64>,
}

impl JointPid {
    /// A PID for the joints of `drives`.
    pub fn new(gains: PidGains, drives: &Drives) -> JointPid {
        JointPid {
            gains,
            drives: drives.clone(),
            integral: Vector6::zeros(),
        }
    }

    /// Clears the integrator.
    pub fn reset(&mut self) {
        self.integral = Vector6::zeros();
    }

    /// Joint torques for error e = q_d - q and its rate, the damping and stiffness as a loop
    /// sampled every `dt` can apply them ([`Drives::sampled_damping`],
    /// [`Drives::sampled_stiffness`]).
    pub fn torque(&mut self, e: &Vector6<f64>, e_dot: &Vector6<f64>, dt: f64) -> Vector6<f64> {
        let d = &self.drives;
        let gear = d.gear.abs();
        let kd = d.sampled_damping(&self.gains.kd.component_mul(&gear), dt);
        let kp = d.sampled_stiffness(&self.gains.kp.component_mul(&gear), dt);
        let limit = d.stall_torque();
        Vector6::from_fn(|i, _| {
            let ki = self.gains.ki[i] * gear[i];
            if ki > 0.0 {
                let cap = limit[i] / ki;
                self.integral[i] = (self.integral[i] + e[i] * dt).clamp(-cap, cap);
            }
            // volts to joint torque at standstill, |Km G| / Ra ([5.3] inverted)
            let friction = self.gains.friction_v[i] * d.ke[i].abs() * gear[i] / d.ra[i]
                * (e[i] / FRICTION_BAND_RAD).clamp(-1.0, 1.0);
            kp[i] * e[i] + kd[i] * e_dot[i] + ki * self.integral[i] + friction
        })
    }

    /// One tick of the P and quasi-Newton laws' joint servo: advances the joint reference by
    /// `dt` and gives the PID's torque on its error [5.2], plus, with `friction` (the nominal
    /// model), the friction at the reference's velocity ([`reference_friction`]).
    pub fn follow(
        &mut self,
        reference: &mut JointReference,
        q: &Vector6<f64>,
        qd: &Vector6<f64>,
        dt: f64,
        friction: Option<&Robot>,
    ) -> Vector6<f64> {
        reference.advance(dt);
        let tau = self.torque(&(reference.q - q), &(reference.qd - qd), dt);
        match friction {
            Some(robot) => tau + reference_friction(robot, &reference.qd),
            None => tau,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::robot::Robot;

    /// The volts [5.3] asks for, at rest, for the torque of one PID step.
    fn volts(gains: PidGains, e: f64) -> Vector6<f64> {
        let drives = Drives::puma(&Robot::puma560());
        let mut pid = JointPid::new(gains, &drives);
        let tau = pid.torque(&Vector6::repeat(e), &Vector6::zeros(), 0.0);
        drives.torque_to_volts(&Vector6::zeros(), &tau)
    }

    #[test]
    fn friction_feed_forward_is_its_volts_in_the_direction_of_the_error() {
        let plain = PidGains::default();
        let with = PidGains {
            friction_v: Vector6::new(3.0, 2.0, 2.0, 1.0, 1.0, 0.5),
            ..plain
        };
        for e in [1e-3, -1e-3, 0.02] {
            let d = volts(with, e) - volts(plain, e);
            for i in 0..6 {
                // [5.3] turns the torque back into the configured volts, whatever the gear's
                // sign; the torque itself pushes towards the reference.
                let g = Drives::puma(&Robot::puma560()).gear[i];
                let want = with.friction_v[i] * e.signum() * g.signum();
                assert!((d[i] - want).abs() < 1e-9, "joint {i}, e {e}: {d}");
            }
        }
        // At the reference and within the band it fades out.
        assert_eq!(volts(with, 0.0), volts(plain, 0.0));
        let half = volts(with, FRICTION_BAND_RAD / 2.0) - volts(plain, FRICTION_BAND_RAD / 2.0);
        assert!((half[0].abs() - 1.5).abs() < 1e-9, "{half}");
    }

    // How the drives bound what a sampled loop applies of the reference's gains [5.2]
    // (`Drives::sampled_damping`, `Drives::sampled_stiffness`).

    #[test]
    fn damping_a_sampled_loop_cannot_apply_is_halved_to_its_bound() {
        let d = Drives::puma(&Robot::puma560());
        // The reference's joint damping [5.2], motor-side KD times |G|.
        let kd = PidGains::default().kd.component_mul(&d.gear.abs());
        let a = |kd: &Vector6<f64>, dt: f64, i: usize| kd[i] * dt / d.armature[i];
        // 1 kHz: a <= 0.84 on every joint, within the bound: applied as asked.
        assert!((0..6).all(|i| a(&kd, 1e-3, i) < 0.85));
        assert_eq!(d.sampled_damping(&kd, 1e-3), kd);
        // 200 Hz: a is about 4 on the wrists; those past the bound end at a = 1/2.
        let dt = 5e-3;
        let applied = d.sampled_damping(&kd, dt);
        for i in 0..6 {
            if a(&kd, dt, i) >= 1.0 {
                assert!((a(&applied, dt, i) - 0.5).abs() < 1e-12, "joint {}", i + 1);
            } else {
                assert_eq!(applied[i], kd[i], "joint {}", i + 1);
            }
        }
        assert!((3..6).all(|i| a(&kd, dt, i) > 3.5 && applied[i] < kd[i] / 7.0));
        // Without an armature (a rigid-body model) nothing bounds it.
        let rigid = Drives {
            armature: Vector6::zeros(),
            ..d.clone()
        };
        assert_eq!(rigid.sampled_damping(&kd, dt), kd);
    }

    #[test]
    fn stiffness_a_sampled_loop_cannot_apply_is_lowered_to_b_one_tenth() {
        let d = Drives::puma(&Robot::puma560());
        let kp = PidGains::default().kp.component_mul(&d.gear.abs());
        let b = |kp: &Vector6<f64>, dt: f64, i: usize| kp[i] * dt * dt / d.armature[i];
        // 1 kHz and 200 Hz: within the bound on every joint, applied as asked.
        for dt in [1e-3, 5e-3] {
            assert_eq!(d.sampled_stiffness(&kp, dt), kp, "dt {dt}");
        }
        // 100 Hz: the wrists' b is about 0.6; lowered to 0.1.
        let dt = 1e-2;
        let applied = d.sampled_stiffness(&kp, dt);
        for i in 3..6 {
            assert!(b(&kp, dt, i) > 0.5 && (b(&applied, dt, i) - 0.1).abs() < 1e-12);
        }
    }
}
