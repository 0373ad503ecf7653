//! Quasi-Newton adaptive IBVS [5.4]: the image Jacobian estimate starts as the model's L_s*
//! and is corrected at every camera frame by Broyden's rank-one update from the measured camera
//! motion dr and feature change ds,
//! J_hat += alpha (ds - J_hat dr) dr^T / (dr^T dr)
//! (*reading*: the dimensionally consistent form of the reference's printed inverse update);
//! the motion then follows the P control [5.1, 5.2] with J_hat.

use super::gain::AdaptiveGain;
use super::hold::Hold;
use super::model::{JacobianAt, VisualModel};
use super::pid::{JointPid, PidGains};
use super::proportional::joint_velocity_from_twist;
use super::reference::{FrameMotion, JointReference};
use super::{feature_error, ControlInput, ControlOutput, Controller};
use nalgebra::{DMatrix, DVector, Vector6};

/// Gains of the quasi-Newton control.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Gains {
    /// Visual gain (as the P control's kp).
    pub kp: AdaptiveGain,
    /// Joint PID.
    pub pid: PidGains,
    /// Broyden step alpha in (0, 1].
    pub alpha: f64,
    /// Smallest camera displacement norm for an update (mixed m and rad): below it ds is noise.
    pub min_motion: f64,
    /// Joint speed cap (rad/s).
    pub max_joint_speed: f64,
    /// Add the nominal model's friction at the joint reference's velocity to the PID's torque
    /// ([`super::pid::reference_friction`]); off in the reference, whose PID [5.2] ran alone.
    pub friction_feedforward: bool,
    /// Damping of the least-squares inverse of the estimated J_img (as the P control's).
    pub damping: f64,
}

impl Default for Gains {
    fn default() -> Self {
        Gains {
            kp: AdaptiveGain::constant(3.0),
            pid: PidGains::default(),
            alpha: 0.3,
            min_motion: 1e-3,
            max_joint_speed: 1.0,
            damping: 0.0,
            friction_feedforward: false,
        }
    }
}

/// The quasi-Newton controller.
pub struct QuasiNewton {
    model: VisualModel,
    gains: Gains,
    pid: JointPid,
    reference: JointReference,
    hold: Hold,
    motion: FrameMotion,
    j_hat: Option<DMatrix<f64>>,
}

impl QuasiNewton {
    /// A quasi-Newton controller on `model`.
    pub fn new(model: VisualModel, gains: Gains) -> QuasiNewton {
        let pid = JointPid::new(gains.pid, &model.drives);
        QuasiNewton {
            model,
            gains,
            pid,
            reference: JointReference::new(Vector6::zeros(), gains.max_joint_speed),
            hold: Hold::new(),
            motion: FrameMotion::default(),
            j_hat: None,
        }
    }

    /// The current Jacobian estimate (None before the first frame).
    pub fn jacobian(&self) -> Option<&DMatrix<f64>> {
        self.j_hat.as_ref()
    }
}

/// Broyden's rank-one update [5.4] in place.
pub fn broyden_update(j: &mut DMatrix<f64>, ds: &DVector<f64>, dr: &DVector<f64>, alpha: f64) {
    let n = dr.dot(dr);
    if n <= 0.0 {
        return;
    }
    let r = ds - &*j * dr;
    *j += (r * dr.transpose()) * (alpha / n);
}

impl Controller for QuasiNewton {
    fn name(&self) -> &'static str {
        "quasi-newton"
    }

    fn reset(&mut self, q: &Vector6<f64>) {
        self.reference = JointReference::new(*q, self.gains.max_joint_speed);
        self.pid.reset();
        self.hold.release();
        self.motion.reset();
        self.j_hat = None;
        self.model.depth.reset();
    }

    fn step(&mut self, inp: &ControlInput) -> ControlOutput {
        if let Some(stop) = self.hold.engage(&self.model.robot, &self.model.drives, inp) {
            return stop;
        }
        if inp.new_frame {
            self.model.next_frame();
            let px: Vec<_> = inp.features.iter().map(|f| f.px).collect();
            let j = self.j_hat.get_or_insert_with(|| {
                self.model
                    .image_jacobian_at(JacobianAt::Desired, &px, inp.desired)
            });
            let s = self.model.centred(&px);
            if let Some((s0, dr)) = self.motion.observe(&s, &self.model.camera_pose(&inp.q)) {
                if dr.norm() > self.gains.min_motion {
                    let ds = DVector::from_iterator(
                        2 * s.len(),
                        s.iter().zip(&s0).flat_map(|(a, b)| [a.x - b.x, a.y - b.y]),
                    );
                    broyden_update(
                        j,
                        &ds,
                        &DVector::from_column_slice(dr.as_slice()),
                        self.gains.alpha,
                    );
                }
            }
            let e = feature_error(inp.features, inp.desired);
            let k = self.gains.kp.value(e.norm());
            let v = joint_velocity_from_twist(&self.model, j, k, &e, &inp.q, self.gains.damping);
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
