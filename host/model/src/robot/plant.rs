//! The simulated arm: forward dynamics [4.2] integrated by fixed-step RK4, driven by joint
//! torques or through the drives (duties), with mechanical end stops at the joint limits and
//! power-off joint brakes ([`Brakes`]): a joint whose brake is engaged stays where it is while
//! the torque it takes to hold it is within the brake's, and slips against it otherwise; a
//! joint without one sags under gravity once its drive lets go.

use super::dynamics::{accel, gravload, inertia};
use super::motor::Drives;
use super::Robot;
use nalgebra::Vector6;

/// Joint state.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct JointState {
    /// Angles (rad).
    pub q: Vector6<f64>,
    /// Velocities (rad/s).
    pub qd: Vector6<f64>,
}

/// The arm as a plant: robot model (with motor terms), drives and the current state.
#[derive(Debug, Clone)]
pub struct Arm {
    /// Dynamic model integrated.
    pub robot: Robot,
    /// Drives that turn duties into torques.
    pub drives: Drives,
    /// Current state.
    pub state: JointState,
    /// Simulated time (s).
    pub t: f64,
    /// The joint brakes (none fitted by default).
    pub brakes: Brakes,
}

/// Joint brakes: spring-applied, released by power, as the PUMA 560's.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Brakes {
    /// Which joints have one.
    pub fitted: [bool; 6],
    /// Which are engaged now (only a fitted brake acts).
    pub engaged: [bool; 6],
    /// Holding torque, joint side (N m).
    pub torque_nm: Vector6<f64>,
}

impl Brakes {
    /// No brakes.
    pub fn none() -> Brakes {
        Brakes {
            fitted: [false; 6],
            engaged: [false; 6],
            torque_nm: Vector6::zeros(),
        }
    }

    /// Brakes on the `fitted` joints of `robot`, each holding twice the largest gravity torque
    /// its joint sees over the shoulder and elbow ranges (the poses that load it most; the
    /// PUMA 560's shoulder sees about 40 N m stretched out), and at least 1 N m: twice, so a
    /// worn brake or a payload at the flange still holds. Released.
    pub fn sized_for(robot: &Robot, fitted: [bool; 6]) -> Brakes {
        let mut most = Vector6::<f64>::zeros();
        for q in shoulder_elbow_sweep(robot) {
            most = most.sup(&gravload(robot, &q).abs());
        }
        Brakes {
            fitted,
            engaged: [false; 6],
            torque_nm: (most * 2.0).map(|t| t.max(1.0)),
        }
    }

    fn acting(&self, i: usize) -> bool {
        self.fitted[i] && self.engaged[i]
    }
}

/// What drives the arm during one step (held constant over the step, as a PWM period is).
#[derive(Debug, Clone, Copy)]
pub enum Drive {
    /// Joint torques applied directly (N m).
    Torque(Vector6<f64>),
    /// H-bridge duties in [-1, 1]; the torque follows back-EMF within the step.
    Duty(Vector6<f64>),
}

impl Arm {
    /// An arm at rest at q.
    pub fn new(robot: Robot, q: Vector6<f64>) -> Arm {
        let drives = Drives::puma(&robot);
        Arm {
            robot,
            drives,
            state: JointState {
                q,
                qd: Vector6::zeros(),
            },
            t: 0.0,
            brakes: Brakes::none(),
        }
    }

    /// The drive's torque at `qd` (N m).
    fn drive_torque(&self, qd: &Vector6<f64>, drive: &Drive) -> Vector6<f64> {
        match drive {
            Drive::Torque(t) => *t,
            Drive::Duty(d) => self.drives.torque(d, qd),
        }
    }

    fn deriv(&self, q: &Vector6<f64>, qd: &Vector6<f64>, drive: &Drive) -> Vector6<f64> {
        accel(&self.robot, q, qd, &self.drive_torque(qd, drive))
    }

    /// Advances by dt with one RK4 step, then applies the end stops (an inelastic stop: the
    /// joint is held at the limit and its velocity into the stop is removed).
    pub fn step(&mut self, dt: f64, drive: &Drive) {
        let JointState { q, qd } = self.state;
        // The most velocity an engaged brake can take out of its joint in this step: its
        // torque over the joint's apparent inertia (the others free), times dt. Applied after
        // the smooth dynamics' step, as an impulse: a friction torque inside RK4 would chatter
        // about zero speed instead of sticking.
        // Only an engaged brake needs the inertia (a fifth of a step's cost otherwise).
        let hinv = if (0..6).any(|i| self.brakes.acting(i)) {
            inertia(&self.robot, &q)
                .try_inverse()
                .map_or(Vector6::zeros(), |h| h.diagonal())
        } else {
            Vector6::zeros()
        };
        let grip: Vector6<f64> = Vector6::from_fn(|i, _| {
            if self.brakes.acting(i) {
                self.brakes.torque_nm[i] * hinv[i] * dt
            } else {
                0.0
            }
        });
        let k1v = self.deriv(&q, &qd, drive);
        let k1x = qd;
        let k2x = qd + k1v * (dt / 2.0);
        let k2v = self.deriv(&(q + k1x * (dt / 2.0)), &k2x, drive);
        let k3x = qd + k2v * (dt / 2.0);
        let k3v = self.deriv(&(q + k2x * (dt / 2.0)), &k3x, drive);
        let k4x = qd + k3v * dt;
        let k4v = self.deriv(&(q + k3x * dt), &k4x, drive);
        let mut q = q + (k1x + k2x * 2.0 + k3x * 2.0 + k4x) * (dt / 6.0);
        let mut qd = qd + (k1v + k2v * 2.0 + k3v * 2.0 + k4v) * (dt / 6.0);
        for i in 0..6 {
            if grip[i] > 0.0 {
                if qd[i].abs() <= grip[i] {
                    // Held: what gravity and the drive ask is within the brake's torque.
                    q[i] = self.state.q[i];
                    qd[i] = 0.0;
                } else {
                    // Slipping against the brake's full torque.
                    let s = qd[i].signum();
                    qd[i] -= s * grip[i];
                    q[i] -= s * grip[i] * dt / 2.0;
                }
            }
            let (lo, hi) = self.robot.links[i].qlim;
            if q[i] < lo {
                q[i] = lo;
                qd[i] = qd[i].max(0.0);
            } else if q[i] > hi {
                q[i] = hi;
                qd[i] = qd[i].min(0.0);
            }
        }
        self.state = JointState { q, qd };
        self.t += dt;
    }
}

/// Poses over the shoulder's and the elbow's whole ranges (37 steps each, the other joints at
/// 0): the poses that load the gravity-bearing joints most.
fn shoulder_elbow_sweep(robot: &Robot) -> impl Iterator<Item = Vector6<f64>> {
    let ((lo2, hi2), (lo3, hi3)) = (robot.links[1].qlim, robot.links[2].qlim);
    (0..=36).flat_map(move |a| {
        (0..=36).map(move |b| {
            Vector6::new(
                0.0,
                lo2 + (hi2 - lo2) * a as f64 / 36.0,
                lo3 + (hi3 - lo3) * b as f64 / 36.0,
                0.0,
                0.0,
                0.0,
            )
        })
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The pose that loads the shoulder most (the arm stretched out), from the same sweep as
    /// the brake sizing.
    fn stretched(robot: &Robot) -> Vector6<f64> {
        let mut best = (0.0, Vector6::zeros());
        for q in shoulder_elbow_sweep(robot) {
            let g = gravload(robot, &q)[1].abs();
            if g > best.0 {
                best = (g, q);
            }
        }
        best.1
    }

    /// Stretched out with the drives off (duty 0) for 5 s: braked, no joint moves 0.1 deg;
    /// unbraked, the shoulder sags, slowed only by the shorted motors' back-EMF.
    #[test]
    fn brakes_hold_the_stretched_arm_and_without_them_it_sags() {
        let robot = Robot::puma560();
        let q0 = stretched(&robot);
        let b = Brakes::sized_for(&robot, [true; 6]);
        assert!(b.torque_nm[1] > 2.0 * gravload(&robot, &q0)[1].abs() - 1e-9);
        let run = |brakes: Brakes| {
            let mut arm = Arm::new(robot.clone(), q0);
            arm.brakes = brakes;
            for _ in 0..5000 {
                arm.step(1e-3, &Drive::Duty(Vector6::zeros()));
            }
            (arm.state.q - q0).abs().map(f64::to_degrees)
        };
        let engaged = Brakes {
            engaged: [true; 6],
            ..b
        };
        let held = run(engaged);
        assert!(held.max() < 0.1, "braked joints moved {held:?} deg");
        let sag = run(Brakes::none());
        assert!(
            sag[1] > 5.0,
            "the unbraked shoulder sagged only {sag:?} deg"
        );
        // Fitted but released: as unbraked.
        let released = run(b);
        assert!((released[1] - sag[1]).abs() < 1e-9);
        // A brake too weak for the load slips.
        let weak = Brakes {
            engaged: [true; 6],
            torque_nm: Vector6::repeat(0.5),
            ..b
        };
        assert!(run(weak)[1] > 0.1);
        // Caught moving (0.05 rad/s every joint, as after a stop mid-motion): the brakes stop
        // it within a few steps and then hold.
        let mut arm = Arm::new(robot.clone(), q0);
        arm.brakes = engaged;
        arm.state.qd = Vector6::repeat(0.05);
        for _ in 0..100 {
            arm.step(1e-3, &Drive::Duty(Vector6::zeros()));
        }
        let caught = arm.state.q;
        for _ in 0..5000 {
            arm.step(1e-3, &Drive::Duty(Vector6::zeros()));
        }
        let drift = (arm.state.q - caught).abs().map(f64::to_degrees);
        assert!(
            drift.max() < 0.1,
            "drifted {drift:?} deg after being caught"
        );
    }
}
