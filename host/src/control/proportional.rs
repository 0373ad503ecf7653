//! Proportional IBVS [5.1, 5.2]: the camera twist r_dot = -J_img^+ kp s~ (kp = 3.0, "the highest
//! without overshoot"), turned into joint velocities through the arm's Jacobian, integrated into
//! a joint reference and tracked by the joint PID; [5.3] gives volts.
//!
//! *Reading*: the reference computes J_img once, at the taught (desired) features and depth;
//! that is the default here ([`JacobianAt::Desired`]). It is also why this law loses features on
//! large rotations: a constant L_s* makes the features leave the straight image paths that the
//! current-Jacobian laws keep.

use super::gain::AdaptiveGain;
use super::hold::Hold;
use super::model::{dls_solve, pinv_solve, to_v6, JacobianAt, VisualModel};
use super::pid::{JointPid, PidGains};
use super::reference::JointReference;
use super::{feature_error, ControlInput, ControlOutput, Controller};
use nalgebra::{DVector, Vector6};

/// Gains of the P control.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Gains {
    /// Visual gain kp (per second), possibly scheduled by ||s~|| in pixels.
    pub kp: AdaptiveGain,
    /// Joint PID.
    pub pid: PidGains,
    /// Where J_img is evaluated.
    pub jacobian_at: JacobianAt,
    /// Joint speed cap (rad/s).
    pub max_joint_speed: f64,
    /// Damping mu of the least-squares inverse of J_img (px per m/s or rad/s;
    /// [`dls_solve`]); 0 in the reference, which used the pseudo-inverse.
    pub damping: f64,
    /// Add the nominal model's friction at the joint reference's velocity to the PID's torque
    /// ([`super::pid::reference_friction`]); off in the reference, whose PID [5.2] ran alone.
    pub friction_feedforward: bool,
}

impl Default for Gains {
    fn default() -> Self {
        Gains {
            kp: AdaptiveGain::constant(3.0),
            pid: PidGains::default(),
            jacobian_at: JacobianAt::Desired,
            max_joint_speed: 1.0,
            damping: 0.0,
            friction_feedforward: false,
        }
    }
}

/// The P controller.
pub struct Proportional {
    model: VisualModel,
    gains: Gains,
    pid: JointPid,
    reference: JointReference,
    hold: Hold,
}

impl Proportional {
    /// A P controller on `model`.
    pub fn new(model: VisualModel, gains: Gains) -> Proportional {
        let pid = JointPid::new(gains.pid, &model.drives);
        Proportional {
            model,
            gains,
            pid,
            reference: JointReference::new(Vector6::zeros(), gains.max_joint_speed),
            hold: Hold::new(),
        }
    }
}

/// [5.1] and the arm's inverse Jacobian: the joint velocity for camera twist -L^+ k s~, with
/// L^+ damped by `damping` ([`dls_solve`]).
pub(crate) fn joint_velocity_from_twist(
    model: &VisualModel,
    l: &nalgebra::DMatrix<f64>,
    k: f64,
    e: &DVector<f64>,
    q: &Vector6<f64>,
    damping: f64,
) -> Vector6<f64> {
    let twist = dls_solve(l, &(e * -k), damping);
    let tw = model.twist_jacobian(q);
    let a = nalgebra::DMatrix::from_iterator(6, 6, tw.iter().copied());
    to_v6(&pinv_solve(&a, &twist))
}

impl Controller for Proportional {
    fn name(&self) -> &'static str {
        "proportional"
    }

    fn reset(&mut self, q: &Vector6<f64>) {
        self.reference = JointReference::new(*q, self.gains.max_joint_speed);
        self.pid.reset();
        self.hold.release();
        self.model.depth.reset();
    }

    fn step(&mut self, inp: &ControlInput) -> ControlOutput {
        if let Some(stop) = self.hold.engage(&self.model.robot, &self.model.drives, inp) {
            return stop;
        }
        if inp.new_frame {
            self.model.next_frame();
            let e = feature_error(inp.features, inp.desired);
            let px: Vec<_> = inp.features.iter().map(|f| f.px).collect();
            let l = self
                .model
                .image_jacobian_at(self.gains.jacobian_at, &px, inp.desired);
            let k = self.gains.kp.value(e.norm());
            let v = joint_velocity_from_twist(&self.model, &l, k, &e, &inp.q, self.gains.damping);
            self.reference.set_velocity(&v);
        }
        self.reference.advance(inp.dt);
        let e = self.reference.q - inp.q;
        let ed = self.reference.qd - inp.qd;
        let mut tau = self.pid.torque(&e, &ed, inp.dt);
        if self.gains.friction_feedforward {
            tau += super::pid::reference_friction(&self.model.robot, &self.reference.qd);
        }
        ControlOutput {
            tau,
            stopped: false,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::control::depth::DepthSource;
    use crate::robot::Robot;
    use crate::sim::world::World;
    use crate::sim::Scenario;

    /// 2 px of feature error along the weakest and along the strongest direction of J_img at
    /// the planar-translation goal: the fastest joint speed the P law asks for (rad/s).
    fn speeds(mu: f64) -> (f64, f64) {
        let s = Scenario::load("planar-translation").unwrap();
        let robot = Robot::puma560();
        let w = World::new(&s, &robot).unwrap();
        let model = VisualModel::new(
            robot,
            w.camera,
            w.desired_depths.clone(),
            DepthSource::Desired,
        );
        let l = model.image_jacobian_at(JacobianAt::Desired, &w.desired_px, &w.desired_px);
        let svd = l.clone().svd(true, false);
        let u = svd.u.unwrap();
        let along = |i: usize| {
            let e = u.column(i) * 2.0;
            joint_velocity_from_twist(&model, &l, 3.0, &e, &w.q_desired, mu).amax()
        };
        (
            along(svd.singular_values.imin()),
            along(svd.singular_values.imax()),
        )
    }

    #[test]
    fn damping_keeps_errors_the_image_hardly_sees_from_moving_the_arm() {
        let (weak, strong) = speeds(0.0);
        // Undamped, 2 px along the weakest direction asks for deg/s of joint motion.
        assert!(weak > 5f64.to_radians(), "{} deg/s", weak.to_degrees());
        let (weak_d, strong_d) = speeds(30.0);
        assert!(weak_d < weak / 3.0, "{weak_d} vs {weak}");
        // The directions the image sees well are solved as before.
        assert!(
            (strong_d - strong).abs() < 1e-3 * strong,
            "{strong_d} vs {strong}"
        );
    }
}
