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

    /// A straight move from `from` to `to`, every joint at most `speed` rad/s and `accel`
    /// rad/s² (all joints arrive together): a trapezoidal velocity profile
    /// ([`Trapezoidal`]) for the joint that moves farthest, the others in proportion.
    ///
    /// Why not a constant velocity from the first tick: its step asks the PID's derivative
    /// term for the whole speed at once. On the live-loop tests' simulated legacy boards
    /// (bare motors, 100 Hz), a 2 deg waist jog planned at 0.52 rad/s peaked at 1.09 rad/s
    /// that way, and a wrist-bend jog planned at 0.79 rad/s at 1.25 rad/s; with the profile,
    /// and the jog's 0.1 s ramps, they peak at 0.60–0.70 and 0.68–0.70 rad/s.
    pub fn straight(
        from: Vector6<f64>,
        to: Vector6<f64>,
        speed: f64,
        accel: f64,
        gains: PidGains,
        drives: &Drives,
    ) -> JointMove {
        let d = to - from;
        let far = d.amax();
        let profile = Trapezoidal::between(&from, &to, speed, accel);
        JointMove::with_gains(
            Box::new(move |t| {
                if far > 0.0 {
                    from + d * (profile.at(t) / far)
                } else {
                    to
                }
            }),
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

/// A trapezoidal velocity profile from rest to rest over a distance, Corke's `trapezoidal`
/// (a linear segment with parabolic blends): constant acceleration up to the speed, cruise,
/// constant deceleration; a triangle, below the speed, when the distance is too short to reach
/// it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Trapezoidal {
    distance: f64,
    accel: f64,
    /// Time of each blend, s.
    t_blend: f64,
    /// The whole duration, s.
    duration: f64,
}

impl Trapezoidal {
    /// Covers `distance` (>= 0) at no more than `speed` and `accel` (> 0; smaller values are
    /// taken as 1e-6).
    pub fn new(distance: f64, speed: f64, accel: f64) -> Trapezoidal {
        let (v, a) = (speed.max(1e-6), accel.max(1e-6));
        let distance = distance.max(0.0);
        let (t_blend, duration) = if distance >= v * v / a {
            (v / a, distance / v + v / a)
        } else {
            let t = (distance / a).sqrt();
            (t, 2.0 * t)
        };
        Trapezoidal {
            distance,
            accel: a,
            t_blend,
            duration,
        }
    }

    /// The profile of [`JointMove::straight`] from `from` to `to`: over the distance of the
    /// joint that moves farthest.
    pub fn between(from: &Vector6<f64>, to: &Vector6<f64>, speed: f64, accel: f64) -> Trapezoidal {
        Trapezoidal::new((to - from).amax(), speed, accel)
    }

    /// How long the move takes, s.
    pub fn duration(&self) -> f64 {
        self.duration
    }

    /// The distance covered at time `t` (s), 0 before the start and `distance` after the end.
    pub fn at(&self, t: f64) -> f64 {
        let (a, tb, tf) = (self.accel, self.t_blend, self.duration);
        if t <= 0.0 {
            0.0
        } else if t < tb {
            0.5 * a * t * t
        } else if t < tf - tb {
            0.5 * a * tb * tb + a * tb * (t - tb)
        } else if t < tf {
            self.distance - 0.5 * a * (tf - t) * (tf - t)
        } else {
            self.distance
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::robot::{Arm, Drive, Robot};

    /// Rest to rest, within the speed and the acceleration, covering the distance: a long
    /// move cruises at the speed, a short one peaks below it.
    #[test]
    fn the_trapezoidal_profile_keeps_its_bounds() {
        for (d, v, a, cruises) in [(0.5, 0.5, 2.0, true), (0.035, 0.52, 5.2, false)] {
            let p = Trapezoidal::new(d, v, a);
            let dt = 1e-4;
            let n = (p.duration() / dt).ceil() as usize + 10;
            let x: Vec<f64> = (0..n).map(|k| p.at(k as f64 * dt)).collect();
            let vel: Vec<f64> = x.windows(2).map(|w| (w[1] - w[0]) / dt).collect();
            let acc: Vec<f64> = vel.windows(2).map(|w| (w[1] - w[0]) / dt).collect();
            let peak = vel.iter().cloned().fold(0.0, f64::max);
            assert_eq!(p.at(0.0), 0.0);
            assert_eq!(p.at(p.duration()), d);
            assert!(vel.iter().all(|&s| s >= 0.0), "never backwards");
            assert!(peak <= v * (1.0 + 1e-9), "peak {peak} > {v}");
            assert!(
                acc.iter().all(|x| x.abs() <= a * 1.001),
                "acceleration past {a}"
            );
            assert_eq!((peak - v).abs() < 1e-3, cruises, "peak {peak} of {v}");
            // from rest and to rest
            assert!(vel[0] < a * 2.0 * dt && vel[vel.len() - 1].abs() < 1e-9);
        }
        // no distance, no time
        assert_eq!(Trapezoidal::new(0.0, 1.0, 1.0).duration(), 0.0);
    }

    /// A straight move's first ticks ask for little: the velocity a loop tick's derivative
    /// term sees grows with the acceleration bound, not as a step to the whole speed.
    #[test]
    fn a_straight_move_starts_from_rest() {
        let robot = Robot::puma560();
        let drives = Drives::puma(&robot);
        let q0 = Vector6::zeros();
        let q1 = Vector6::new(0.1, 0.0, 0.0, 0.0, 0.0, 0.0);
        let mut c = JointMove::straight(q0, q1, 0.5, 5.0, PidGains::default(), &drives);
        c.reset(&q0);
        let dt = 0.01;
        let step = |c: &mut JointMove| {
            c.step(&ControlInput {
                features: &[],
                new_frame: false,
                desired: &[],
                q: q0,
                qd: Vector6::zeros(),
                dt,
            })
        };
        step(&mut c);
        // after one 10 ms tick the path has moved a t^2 / 2 = 0.25 mrad
        assert!(
            (c.target()[0] - 0.5 * 5.0 * dt * dt).abs() < 1e-12,
            "{}",
            c.target()
        );
        for _ in 0..1000 {
            step(&mut c);
        }
        assert_eq!(c.target(), q1);
    }

    #[test]
    fn a_straight_move_reaches_its_target_on_the_simulated_arm() {
        let robot = Robot::puma560();
        let drives = Drives::puma(&robot);
        let q0 = Vector6::new(0.0, 0.5, -1.6, 0.0, -1.0, 0.0);
        let q1 = q0 + Vector6::new(0.2, -0.1, 0.1, 0.3, 0.2, -0.3);
        let mut arm = Arm::new(robot, q0);
        let mut c = JointMove::straight(q0, q1, 0.5, 2.0, PidGains::default(), &drives);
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
