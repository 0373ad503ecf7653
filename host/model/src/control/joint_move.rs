//! Joint-space moves for `vservo servo jog` and `play`: a joint path q_d(t) tracked by the joint
//! PID of the P control [5.2] (no image), through the same servo loop and safety checks as the
//! visual controllers.
//!
//! Beyond the reference: with [`JointMove::with_gravity`], the gravity torque of the nominal
//! model is fed forward, as the controlled stop's hold does ([`super::hold`]). The reference's
//! PID alone lets a loaded joint sag by tau_g / KP (1.7 deg on the shoulder of a PUMA with 1 kg
//! at the flange) and takes the sag out through its integral over tens of seconds: a 3 deg
//! shoulder jog on the simulated PUMA was still 1.2 deg short after 10 s.

use super::pid::{JointPid, PidGains};
use super::{ControlInput, ControlOutput, Controller};
use crate::robot::{gravload, Drives, Robot};
use nalgebra::Vector6;

/// A joint path: the desired joint angles at time t (s) from the start of the move.
pub type JointPathFn = Box<dyn Fn(f64) -> Vector6<f64> + Send>;

/// Tracks a joint path with the joint PID.
pub struct JointMove {
    path: JointPathFn,
    pid: JointPid,
    t: f64,
    dt_diff: f64,
    /// The model whose gravity torque is fed forward, if any.
    gravity: Option<Robot>,
}

impl JointMove {
    /// Follows `path` with the reference's PID gains on `drives`.
    pub fn new(path: JointPathFn, drives: &Drives) -> JointMove {
        JointMove::with_gains(path, PidGains::default(), drives)
    }

    /// Follows `path` with PID `gains` (a bench's motors want other gains than the PUMA's).
    pub fn with_gains(path: JointPathFn, gains: PidGains, drives: &Drives) -> JointMove {
        JointMove {
            path,
            pid: JointPid::new(gains, drives),
            t: 0.0,
            dt_diff: 1e-3,
            gravity: None,
        }
    }

    /// Feeds the gravity torque of `robot` (the nominal model) forward at the measured angles.
    pub fn with_gravity(mut self, robot: Robot) -> JointMove {
        self.gravity = Some(robot);
        self
    }

    /// A straight move from `from` to `to` with every joint at most `speed` rad/s (all joints
    /// arrive together).
    pub fn straight(
        from: Vector6<f64>,
        to: Vector6<f64>,
        speed: f64,
        gains: PidGains,
        drives: &Drives,
    ) -> JointMove {
        let d = to - from;
        let duration = (d.amax() / speed.max(1e-6)).max(1e-3);
        JointMove::with_gains(
            Box::new(move |t| from + d * (t / duration).clamp(0.0, 1.0)),
            gains,
            drives,
        )
    }

    /// Desired angles now.
    pub fn target(&self) -> Vector6<f64> {
        (self.path)(self.t)
    }
}

impl Controller for JointMove {
    fn name(&self) -> &'static str {
        "joint-move"
    }

    fn reset(&mut self, _q: &Vector6<f64>) {
        self.t = 0.0;
        self.pid.reset();
    }

    fn step(&mut self, inp: &ControlInput) -> ControlOutput {
        self.t += inp.dt;
        let qd_des = (self.path)(self.t);
        let qd_rate = ((self.path)(self.t + self.dt_diff) - qd_des) / self.dt_diff;
        let e = qd_des - inp.q;
        let ed = qd_rate - inp.qd;
        let g = self
            .gravity
            .as_ref()
            .map_or(Vector6::zeros(), |r| gravload(r, &inp.q));
        ControlOutput {
            tau: self.pid.torque(&e, &ed, inp.dt) + g,
            stopped: false,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::robot::{Arm, Drive, Robot};

    #[test]
    fn a_straight_move_reaches_its_target_on_the_simulated_arm() {
        let robot = Robot::puma560();
        let drives = Drives::puma(&robot);
        let q0 = Vector6::new(0.0, 0.5, -1.6, 0.0, -1.0, 0.0);
        let q1 = q0 + Vector6::new(0.2, -0.1, 0.1, 0.3, 0.2, -0.3);
        let mut arm = Arm::new(robot, q0);
        let mut c = JointMove::straight(q0, q1, 0.5, PidGains::default(), &drives);
        c.reset(&q0);
        let dt = 1e-3;
        let mut err_at = vec![];
        for k in 1..=20_000 {
            let out = c.step(&ControlInput {
                features: &[],
                new_frame: false,
                desired: &[],
                q: arm.state.q,
                qd: arm.state.qd,
                dt,
            });
            let v = drives.torque_to_volts(&arm.state.qd, &out.tau);
            arm.step(dt, &Drive::Duty(drives.duty(&v)));
            if k % 4000 == 0 {
                err_at.push((arm.state.q - q1).amax());
            }
        }
        // The reference's PID has no gravity model: the arm first sags by about tau_g / KP
        // (31.6 N m / 1078 N m/rad on joint 2), then the integral takes the sag out.
        assert!(err_at[0] < 0.05, "joint error {:?} rad every 4 s", err_at);
        assert!(
            err_at[4] < 0.6 * err_at[0],
            "the integral does not act: {err_at:?}"
        );
        assert!(arm.state.qd.amax() < 0.01, "still moving: {}", arm.state.qd);
    }
}
