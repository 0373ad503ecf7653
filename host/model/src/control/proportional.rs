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
pub fn joint_velocity_from_twist(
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
        let friction = self.gains.friction_feedforward.then_some(&self.model.robot);
        let tau = self
            .pid
            .follow(&mut self.reference, &inp.q, &inp.qd, inp.dt, friction);
        ControlOutput {
            tau,
            stopped: false,
        }
    }
}
