//! What a controller knows about the arm and camera: the nominal robot model, the estimated
//! camera, where depths come from, and the error the reference injected into J (up to 25 %
//! per entry, docs/reference.md §7). One place computes the image and system Jacobians [4.20] for
//! every controller.

use super::depth::{DepthEstimator, DepthSource};
use crate::robot::camera::{image_jacobian, Camera};
use crate::robot::{Drives, Frames, Robot};
use nalgebra::{DMatrix, Matrix6, Vector2, Vector6};
use rand::{Rng, SeedableRng};

/// Where the image Jacobian is evaluated.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum JacobianAt {
    /// At the current features and depths (L_s of [4.5-4.17]).
    Current,
    /// At the desired features and depths (the constant L_s* computed at the taught pose).
    Desired,
}

/// How the injected Jacobian error behaves over time.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum ErrorMode {
    /// Drawn anew at every camera frame: zero-mean noise on J whose mean is right (a study).
    PerFrame,
    /// Drawn once for the run: a consistently wrong model, the reading of the reference's
    /// "random error in every entry of J" (docs/readings.md: Assumption 2 bounds a fixed
    /// model error).
    #[default]
    Fixed,
}

/// The controller's model of the system.
#[derive(Debug, Clone)]
pub struct VisualModel {
    /// Nominal robot (kinematics and dynamics, motor terms included).
    pub robot: Robot,
    /// Drives, for [5.3] and for torque limits.
    pub drives: Drives,
    /// Estimated camera (intrinsics and mounting).
    pub camera: Camera,
    /// Depths of the features at the desired pose (m), from the taught pose.
    pub desired_depths: Vec<f64>,
    /// Where the depths in the Jacobian come from.
    pub depth: DepthEstimator,
    /// Multiplicative error of each image-Jacobian entry: L_used = L o (1 + E); zero for none.
    /// Redrawn by [`VisualModel::next_frame`] in [`ErrorMode::PerFrame`].
    pub jacobian_error: DMatrix<f64>,
    /// Largest injected error, its mode and the generator that draws it.
    error: (f64, ErrorMode, rand_chacha::ChaCha8Rng),
}

impl VisualModel {
    /// A model with exact Jacobian entries and the given depth source.
    pub fn new(
        robot: Robot,
        camera: Camera,
        desired_depths: Vec<f64>,
        depth: DepthSource,
    ) -> VisualModel {
        let n = desired_depths.len();
        VisualModel {
            drives: Drives::puma(&robot),
            depth: DepthEstimator::new(depth, &desired_depths),
            robot,
            camera,
            desired_depths,
            jacobian_error: DMatrix::zeros(2 * n, 6),
            error: (
                0.0,
                ErrorMode::Fixed,
                rand_chacha::ChaCha8Rng::seed_from_u64(0),
            ),
        }
    }

    /// Injects a uniform random error in [-max, max] into every image-Jacobian entry (as the
    /// reference did), reproducibly from `seed`, drawn once or at every frame (`mode`).
    pub fn with_jacobian_error(mut self, max: f64, seed: u64, mode: ErrorMode) -> VisualModel {
        self.error = (max, mode, rand_chacha::ChaCha8Rng::seed_from_u64(seed));
        self.draw_error();
        self
    }

    fn draw_error(&mut self) {
        let (max, _, rng) = &mut self.error;
        let n = self.desired_depths.len();
        self.jacobian_error = DMatrix::from_fn(2 * n, 6, |_, _| {
            if *max > 0.0 {
                rng.random_range(-*max..=*max)
            } else {
                0.0
            }
        });
    }

    /// A new camera frame: controllers call this before using the Jacobian of a frame, so an
    /// [`ErrorMode::PerFrame`] error is drawn anew.
    pub fn next_frame(&mut self) {
        if self.error.1 == ErrorMode::PerFrame && self.error.0 > 0.0 {
            self.draw_error();
        }
    }

    /// Number of features.
    pub fn n_features(&self) -> usize {
        self.desired_depths.len()
    }

    /// Centred pixels (relative to the estimated principal point).
    pub fn centred(&self, px: &[Vector2<f64>]) -> Vec<Vector2<f64>> {
        px.iter()
            .map(|p| self.camera.intrinsics.centred(p))
            .collect()
    }

    /// The image Jacobian (2n x 6) the controller uses at pixels `px` and depths `z`, with the
    /// injected error.
    pub fn image_jacobian(&self, px: &[Vector2<f64>], z: &[f64]) -> DMatrix<f64> {
        let k = &self.camera.intrinsics;
        let l = image_jacobian(&self.centred(px), z, k.fx, k.fy);
        l.component_mul(&self.jacobian_error.map(|e| 1.0 + e))
    }

    /// The image Jacobian where `at` says: at the current features with the estimated depths,
    /// or at the desired features with the desired-pose depths of the depth source.
    pub fn image_jacobian_at(
        &self,
        at: JacobianAt,
        current: &[Vector2<f64>],
        desired: &[Vector2<f64>],
    ) -> DMatrix<f64> {
        match at {
            JacobianAt::Current => self.image_jacobian(current, &self.depth.depths()),
            JacobianAt::Desired => self.image_jacobian(desired, &self.depth.desired_pose_depths()),
        }
    }

    /// Joint velocities to camera twist (camera frame) at q.
    pub fn twist_jacobian(&self, q: &Vector6<f64>) -> Matrix6<f64> {
        self.camera.twist_jacobian(&Frames::new(&self.robot, q))
    }

    /// The system Jacobian [4.20] J = L * twist_jacobian(q) from an image Jacobian L.
    pub fn system_jacobian(&self, l: &DMatrix<f64>, q: &Vector6<f64>) -> DMatrix<f64> {
        let tw = self.twist_jacobian(q);
        l * DMatrix::from_iterator(6, 6, tw.iter().copied())
    }

    /// Camera pose at q (base frame), from the nominal model.
    pub fn camera_pose(&self, q: &Vector6<f64>) -> nalgebra::Isometry3<f64> {
        self.camera.pose(&crate::robot::fkine(&self.robot, q))
    }

    /// Mean focal length (px): the scale between pixels and normalised image coordinates.
    pub fn focal(&self) -> f64 {
        0.5 * (self.camera.intrinsics.fx + self.camera.intrinsics.fy)
    }
}

/// Damped least-squares pseudo-inverse solve x = A^+ b (Moore-Penrose when well conditioned;
/// the damping only matters near singularities, where it bounds the answer).
pub fn pinv_solve(a: &DMatrix<f64>, b: &nalgebra::DVector<f64>) -> nalgebra::DVector<f64> {
    dls_solve(a, b, 0.0)
}

/// Damped least squares x = (A^T A + mu^2 I)^-1 A^T b (Nakamura and Hanafusa; Wampler), by
/// the SVD: each singular direction's gain 1/s becomes s / (s^2 + mu^2), so directions with
/// s well above mu are solved as by the pseudo-inverse and those well below it are damped.
/// mu is in the units of A's singular values; at least 1e-4 of the largest is always used.
///
/// Why the visual laws want it: four coplanar points that span a small part of the image
/// leave two nearly unobservable camera motions (a sideways translation with the rotation that
/// keeps the points in place; for 250 px at 1 m the singular values are 3697, 3695, 354, 354,
/// 17 and 17 px per m/s or rad/s). At the reference's kp = 3, the pseudo-inverse answers 2 px
/// of tracker noise or joint slip along the weakest with 30 deg/s of joint motion (along the
/// strongest, with 0.15 deg/s); damped with mu = 30, with 7 deg/s.
pub fn dls_solve(a: &DMatrix<f64>, b: &nalgebra::DVector<f64>, mu: f64) -> nalgebra::DVector<f64> {
    let svd = a.clone().svd(true, true);
    let smax = svd.singular_values.max();
    let tol = smax * 1e-9;
    let lambda2 = (smax * 1e-4).max(mu).powi(2);
    let u = svd.u.as_ref().unwrap();
    let vt = svd.v_t.as_ref().unwrap();
    let mut x = nalgebra::DVector::zeros(a.ncols());
    for (i, s) in svd.singular_values.iter().enumerate() {
        if *s > tol {
            let c = u.column(i).dot(b) * s / (s * s + lambda2);
            x += vt.row(i).transpose() * c;
        }
    }
    x
}

/// The first six entries of a dynamic vector as a Vector6.
pub fn to_v6(x: &nalgebra::DVector<f64>) -> Vector6<f64> {
    Vector6::from_fn(|i, _| x[i])
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::robot::camera::{Camera, Intrinsics};

    fn model(mode: ErrorMode) -> VisualModel {
        let camera = Camera {
            intrinsics: Intrinsics::reference_camera(),
            tool_to_camera: nalgebra::Isometry3::identity(),
        };
        VisualModel::new(Robot::puma560(), camera, vec![1.0; 4], DepthSource::Desired)
            .with_jacobian_error(0.25, 3, mode)
    }

    #[test]
    fn a_per_frame_error_is_redrawn_each_frame_and_a_fixed_one_is_not() {
        let mut m = model(ErrorMode::PerFrame);
        let e0 = m.jacobian_error.clone();
        assert!(e0.amax() > 0.0 && e0.amax() <= 0.25);
        m.next_frame();
        assert_ne!(m.jacobian_error, e0);
        assert!(m.jacobian_error.amax() <= 0.25);
        let mut f = model(ErrorMode::Fixed);
        let e0 = f.jacobian_error.clone();
        f.next_frame();
        assert_eq!(f.jacobian_error, e0);
        // Reproducible from the seed.
        assert_eq!(
            model(ErrorMode::PerFrame).jacobian_error,
            model(ErrorMode::Fixed).jacobian_error
        );
    }

    #[test]
    fn damped_least_squares_damps_only_the_weak_directions() {
        // Singular values 100 and 1 along the axes.
        let a = DMatrix::from_row_slice(2, 2, &[100.0, 0.0, 0.0, 1.0]);
        let b = nalgebra::DVector::from_column_slice(&[100.0, 1.0]);
        // Undamped but for the floor of 1e-4 of the largest singular value.
        let plain = pinv_solve(&a, &b);
        assert!(
            (plain[0] - 1.0).abs() < 1e-6 && (plain[1] - 1.0 / (1.0 + 1e-4)).abs() < 1e-12,
            "{plain}"
        );
        let damped = dls_solve(&a, &b, 10.0);
        // s^2 / (s^2 + mu^2): 0.99 for s = 100, 1/101 for s = 1.
        assert!((damped[0] - 1e4 / 10_100.0).abs() < 1e-12, "{damped}");
        assert!((damped[1] - 1.0 / 101.0).abs() < 1e-12, "{damped}");
    }
}
