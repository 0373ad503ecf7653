//! The simulated arm: forward dynamics [4.2] integrated by fixed-step RK4, driven by joint
//! torques or through the drives (duties), with mechanical end stops at the joint limits.

use super::dynamics::accel;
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
        }
    }

    fn deriv(&self, q: &Vector6<f64>, qd: &Vector6<f64>, drive: &Drive) -> Vector6<f64> {
        let tau = match drive {
            Drive::Torque(t) => *t,
            Drive::Duty(d) => self.drives.torque(d, qd),
        };
        accel(&self.robot, q, qd, &tau)
    }

    /// Advances by dt with one RK4 step, then applies the end stops (an inelastic stop: the
    /// joint is held at the limit and its velocity into the stop is removed).
    pub fn step(&mut self, dt: f64, drive: &Drive) {
        let JointState { q, qd } = self.state;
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
