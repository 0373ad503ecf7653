//! From controller torques to the arm, and from the arm to measured joint states.

use crate::robot::{Arm, Drive, Drives, JointState};
use nalgebra::Vector6;

/// The path between controller and arm. Implementations decide how torques become drive
/// commands (volts by [5.3], duties, bus frames) and how joint states are measured.
pub trait Actuation {
    /// Sets the torques the controller asked for; they act until the next call.
    fn command(&mut self, arm: &Arm, tau: &Vector6<f64>, measured: &JointState);
    /// Advances the arm by one plant step of dt.
    fn step(&mut self, arm: &mut Arm, dt: f64);
    /// The joint state as the controller sees it.
    fn measure(&mut self, arm: &Arm, dt: f64) -> JointState;
}

/// Torques to volts by [5.3] (with the measured velocity), volts to quantised H-bridge duties,
/// and back through back-EMF and the current limit; joint angles from quantised encoders and
/// velocities as a filtered difference of them (what a joint board reports).
#[derive(Debug, Clone)]
pub struct DirectDrives {
    /// The drives the host believes it has, which turn torques into volts; None: the arm's own
    /// (the host's model of the drives is exact).
    model: Option<Drives>,
    duty: Vector6<f64>,
    last_q: Option<Vector6<f64>>,
    vel: Vector6<f64>,
    /// Time constant of the velocity filter (s).
    pub velocity_filter_s: f64,
}

impl Default for DirectDrives {
    fn default() -> Self {
        DirectDrives {
            model: None,
            duty: Vector6::zeros(),
            last_q: None,
            vel: Vector6::zeros(),
            velocity_filter_s: 0.002,
        }
    }
}

impl DirectDrives {
    /// Drives whose torques become volts by the host's model `model` of them ([5.3] with its
    /// torque constants), while the arm's own drives turn the volts into torque: with a motor
    /// error the torque applied is not the torque asked for, as on a real arm.
    pub fn with_model(model: Drives) -> DirectDrives {
        DirectDrives {
            model: Some(model),
            ..DirectDrives::default()
        }
    }
}

impl Actuation for DirectDrives {
    fn command(&mut self, arm: &Arm, tau: &Vector6<f64>, measured: &JointState) {
        let d = self.model.as_ref().unwrap_or(&arm.drives);
        self.duty = d.duty(&d.torque_to_volts(&measured.qd, tau));
    }

    fn step(&mut self, arm: &mut Arm, dt: f64) {
        arm.step(dt, &Drive::Duty(self.duty));
    }

    fn measure(&mut self, arm: &Arm, dt: f64) -> JointState {
        let q = arm.drives.quantise(&arm.state.q);
        if let Some(prev) = self.last_q {
            let raw = (q - prev) / dt;
            let a = dt / (self.velocity_filter_s + dt);
            self.vel += (raw - self.vel) * a;
        }
        self.last_q = Some(q);
        JointState { q, qd: self.vel }
    }
}

/// Torques straight into the arm and exact joint states (for checking a controller without the
/// drives in the way).
#[derive(Debug, Clone, Default)]
pub struct IdealTorque {
    tau: Vector6<f64>,
}

impl Actuation for IdealTorque {
    fn command(&mut self, _arm: &Arm, tau: &Vector6<f64>, _measured: &JointState) {
        self.tau = *tau;
    }

    fn step(&mut self, arm: &mut Arm, dt: f64) {
        arm.step(dt, &Drive::Torque(self.tau));
    }

    fn measure(&mut self, arm: &Arm, _dt: f64) -> JointState {
        arm.state
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::robot::Robot;

    /// With the host's model of the drives, a motor whose torque constant is 20 % high gives 20 %
    /// more torque than asked; with the arm's own drives (no model) the error would cancel.
    #[test]
    fn torques_become_volts_by_the_hosts_model_of_the_drives() {
        let robot = Robot::puma560();
        let nominal = Drives::puma(&robot);
        let mut arm = Arm::new(robot, Vector6::zeros());
        arm.drives.ke *= 1.2;
        let tau = Vector6::new(20.0, 30.0, 15.0, 2.0, 2.0, 1.0);
        let still = JointState {
            q: Vector6::zeros(),
            qd: Vector6::zeros(),
        };
        let produced = |act: &mut DirectDrives| {
            act.command(&arm, &tau, &still);
            arm.drives.torque(&act.duty, &still.qd)
        };
        let with_model = produced(&mut DirectDrives::with_model(nominal));
        let exact = produced(&mut DirectDrives::default());
        for i in 0..6 {
            // PWM quantisation: about 0.3 N m on the large joints, 0.05 N m on the wrists.
            assert!(
                (with_model[i] - 1.2 * tau[i]).abs() < 0.4,
                "joint {}",
                i + 1
            );
            assert!((exact[i] - tau[i]).abs() < 0.4, "joint {}", i + 1);
        }
    }
}
