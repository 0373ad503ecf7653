//! The simulated motors: the joints the servo loop drives when the simulation models the drives
//! directly (no bus). The loop's volts (its torques turned into volts by [5.3] with the host's
//! model of the drives) become H-bridge duties of the arm's own drives, which turn them into
//! torque through back-EMF and the current limit; the joint angles come back through the
//! quantised encoders. With a motor error the torque applied is therefore not the torque the
//! controller asked for, as on a real arm.

use crate::bus::BusStats;
use crate::robot::{Arm, Drive};
use crate::servo::{JointBus, JointReading};
use nalgebra::Vector6;

/// The arm's drives and encoders as a [`JointBus`]; the arm itself is integrated by the
/// backend between ticks ([`SimDrives::step`]) on the duty of the latest exchange.
#[derive(Debug, Clone)]
pub struct SimDrives {
    /// The simulated arm.
    pub arm: Arm,
    duty: Vector6<f64>,
    cycles: u64,
}

impl SimDrives {
    /// The drives of `arm`, at rest (duty 0).
    pub fn new(arm: Arm) -> SimDrives {
        SimDrives {
            arm,
            duty: Vector6::zeros(),
            cycles: 0,
        }
    }

    /// The duty applied now (fractions of full scale).
    pub fn duty(&self) -> Vector6<f64> {
        self.duty
    }

    /// Advances the arm by `dt` on the applied duty.
    pub fn step(&mut self, dt: f64) {
        self.arm.step(dt, &Drive::Duty(self.duty));
    }

    fn reading(&self) -> JointReading {
        JointReading {
            q: self.arm.drives.quantise(&self.arm.state.q),
            answered: [true; 6],
            latched_fault: None,
            board_reset: None,
            errors: 0,
            age_s: [0.0; 6],
        }
    }
}

impl JointBus for SimDrives {
    fn describe(&self) -> String {
        "simulated drives (H-bridges and encoders modelled directly)".into()
    }

    fn len(&self) -> usize {
        6
    }

    /// The arm is where the simulation put it: `home` is where it already is.
    fn start(
        &mut self,
        _watchdog_ms: u16,
        _home: Option<&Vector6<f64>>,
    ) -> Result<JointReading, crate::servo::joints::JointError> {
        self.duty = Vector6::zeros();
        Ok(self.reading())
    }

    fn exchange(
        &mut self,
        volts: &Vector6<f64>,
    ) -> Result<JointReading, crate::servo::joints::JointError> {
        // A non-finite volt stops its joint, as a board's duty clamp would.
        let v = volts.map(|v| if v.is_finite() { v } else { 0.0 });
        self.duty = self.arm.drives.duty(&v);
        self.cycles += 1;
        Ok(self.reading())
    }

    fn stop(&mut self, _hard: bool) -> Result<(), crate::servo::joints::JointError> {
        self.duty = Vector6::zeros();
        Ok(())
    }

    fn stats(&self) -> BusStats {
        BusStats {
            cycles: self.cycles,
            ..BusStats::default()
        }
    }

    fn port(&self) -> String {
        "simulated drives".into()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::robot::{Drives, Robot};

    /// The host turns torques into volts with its model of the drives; a motor whose torque
    /// constant is 20 % high then gives 20 % more torque than asked. With the arm's own drives
    /// as the model the error would cancel.
    #[test]
    fn torques_become_volts_by_the_hosts_model_of_the_drives() {
        let robot = Robot::puma560();
        let nominal = Drives::puma(&robot);
        let mut arm = Arm::new(robot, Vector6::zeros());
        arm.drives.ke *= 1.2;
        let own = arm.drives.clone();
        let mut joints = SimDrives::new(arm);
        let tau = Vector6::new(20.0, 30.0, 15.0, 2.0, 2.0, 1.0);
        let still = Vector6::zeros();
        let mut produced = |model: &Drives| {
            joints
                .exchange(&model.torque_to_volts(&still, &tau))
                .unwrap();
            joints.arm.drives.torque(&joints.duty(), &still)
        };
        let with_model = produced(&nominal);
        let exact = produced(&own);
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

    /// A stop sets every duty to 0, and a non-finite volt drives nothing.
    #[test]
    fn stop_and_bad_volts_leave_the_motors_unpowered() {
        let mut joints = SimDrives::new(Arm::new(Robot::puma560(), Vector6::zeros()));
        joints.exchange(&Vector6::repeat(10.0)).unwrap();
        assert!(joints.duty().iter().all(|d| *d > 0.0));
        joints.stop(false).unwrap();
        assert_eq!(joints.duty(), Vector6::zeros());
        let mut v = Vector6::repeat(10.0);
        v[2] = f64::NAN;
        joints.exchange(&v).unwrap();
        assert_eq!(joints.duty()[2], 0.0);
    }
}
