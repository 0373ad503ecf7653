//! The joint reference every controller tracks: q_d integrated from q_d(0) = q(0) along the
//! joint velocity the visual law asks for [4.23] (for the P control, the joint velocity of the
//! camera twist of [5.1]). The visual law updates only at camera frames; between frames the
//! velocity is smoothed by a first-order filter so that q_dd_d, which the robust controller
//! feeds forward through Y_d, stays finite. Joint speeds are capped (scaled together, so the
//! direction of motion is kept) at what the drives can reach.

use nalgebra::Vector6;

/// Time constant of the velocity smoothing (s): about two camera frames at 60 Hz.
pub const SMOOTHING_S: f64 = 0.03;

/// Joint reference trajectory state.
#[derive(Debug, Clone, PartialEq)]
pub struct JointReference {
    /// q_d.
    pub q: Vector6<f64>,
    /// q_d_dot.
    pub qd: Vector6<f64>,
    /// q_d_ddot.
    pub qdd: Vector6<f64>,
    target: Vector6<f64>,
    /// Largest joint speed (rad/s).
    pub max_speed: f64,
}

impl JointReference {
    /// At rest at q.
    pub fn new(q: Vector6<f64>, max_speed: f64) -> JointReference {
        JointReference {
            q,
            qd: Vector6::zeros(),
            qdd: Vector6::zeros(),
            target: Vector6::zeros(),
            max_speed,
        }
    }

    /// The joint velocity the visual law asks for, capped.
    pub fn set_velocity(&mut self, v: &Vector6<f64>) {
        let m = v.amax();
        self.target = if m > self.max_speed {
            v * (self.max_speed / m)
        } else {
            *v
        };
    }

    /// Advances by dt.
    pub fn advance(&mut self, dt: f64) {
        let a = (self.target - self.qd) / SMOOTHING_S.max(dt);
        self.qdd = a;
        let qd_new = self.qd + a * dt;
        self.q += (self.qd + qd_new) * (0.5 * dt);
        self.qd = qd_new;
    }
}

/// Camera motion between consecutive camera frames, for the Broyden update [5.4] and the online
/// depth estimate: the previous frame's centred features and camera pose.
#[derive(Debug, Clone, Default)]
pub struct FrameMotion {
    prev: Option<(Vec<nalgebra::Vector2<f64>>, nalgebra::Isometry3<f64>)>,
}

impl FrameMotion {
    /// Forgets the previous frame.
    pub fn reset(&mut self) {
        self.prev = None;
    }

    /// Records a frame (centred features `s`, camera pose from the model at the frame); returns
    /// the previous features and the camera displacement dr = (dV; dw) expressed in the previous
    /// camera frame.
    pub fn observe(
        &mut self,
        s: &[nalgebra::Vector2<f64>],
        pose: &nalgebra::Isometry3<f64>,
    ) -> Option<(Vec<nalgebra::Vector2<f64>>, Vector6<f64>)> {
        let out = self.prev.take().map(|(s0, p0)| {
            let rel = p0.inverse() * pose;
            let t = rel.translation.vector;
            let w = rel.rotation.scaled_axis();
            (s0, Vector6::new(t.x, t.y, t.z, w.x, w.y, w.z))
        });
        self.prev = Some((s.to_vec(), *pose));
        out
    }
}
