//! The joint PID of the P control [5.2]: tau = KP e + KD e_dot + KI int(e), e = q_d - q.
//!
//! *Reading*: the reference tuned KP, KD, KI on its drives, where they set the motor-side
//! torque; on the joint side the gear multiplies them by |G| (so joint 2's KP = 10 is
//! 1078 N m/rad), which is what lets this PID hold the arm against gravity without a model.
//! The integral is clamped (anti-windup) to the torque the drive can give.

use nalgebra::Vector6;

/// PID gains per joint.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PidGains {
    /// Proportional (motor-side N m per rad of joint error).
    pub kp: Vector6<f64>,
    /// Derivative (N m s/rad).
    pub kd: Vector6<f64>,
    /// Integral (N m per rad s).
    pub ki: Vector6<f64>,
}

impl Default for PidGains {
    /// The reference's gains [5.2].
    fn default() -> Self {
        PidGains {
            kp: Vector6::new(10.0, 10.0, 10.0, 15.0, 15.0, 15.0),
            kd: Vector6::new(3.0, 3.0, 3.0, 2.0, 2.0, 2.0),
            ki: Vector6::new(0.5, 0.5, 0.5, 0.2, 0.2, 0.2),
        }
    }
}

/// A joint PID with its integrator.
#[derive(Debug, Clone, PartialEq)]
pub struct JointPid {
    /// Gains.
    pub gains: PidGains,
    gear: Vector6<f64>,
    limit: Vector6<f64>,
    integral: Vector6<f64>,
}

impl JointPid {
    /// A PID for joints with gear ratios `gear` and drive torque limits `limit` (joint side).
    pub fn new(gains: PidGains, gear: Vector6<f64>, limit: Vector6<f64>) -> JointPid {
        JointPid {
            gains,
            gear: gear.abs(),
            limit,
            integral: Vector6::zeros(),
        }
    }

    /// Clears the integrator.
    pub fn reset(&mut self) {
        self.integral = Vector6::zeros();
    }

    /// Joint torques for error e = q_d - q and its rate.
    pub fn torque(&mut self, e: &Vector6<f64>, e_dot: &Vector6<f64>, dt: f64) -> Vector6<f64> {
        Vector6::from_fn(|i, _| {
            let g = self.gear[i];
            let ki = self.gains.ki[i] * g;
            if ki > 0.0 {
                let cap = self.limit[i] / ki;
                self.integral[i] = (self.integral[i] + e[i] * dt).clamp(-cap, cap);
            }
            g * (self.gains.kp[i] * e[i] + self.gains.kd[i] * e_dot[i]) + ki * self.integral[i]
        })
    }
}
