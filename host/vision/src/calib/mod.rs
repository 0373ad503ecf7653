//! Camera calibration (docs/reference.md §3): the pinhole model [3.1-3.4], DLT from 3D-2D
//! correspondences [3.5-3.8] with decomposition into K, R, t and Levenberg-Marquardt refinement
//! of the reprojection error, and Zhang's planar (checkerboard) calibration with corner
//! detection.
//!
//! Conventions: camera point `P = R Pw + t` [3.3]; pixel `(u, v, 1) ~ K P` with
//! `K = [[fx, skew, u0], [0, fy, v0], [0, 0, 1]]` [3.4]. The reference modelled no lens
//! distortion; Zhang's calibration here also estimates OpenCV's five Brown–Conrady
//! coefficients ([`distortion`]), the DLT does not.

pub mod checkerboard;
pub mod coverage;
pub mod distortion;
pub mod dlt;
pub mod lm;
pub mod saddle;
pub mod zhang;

pub use distortion::{undistort_points, Distortion, Lens};
pub use zhang::PlanarCalibration;

use nalgebra::{Matrix3, Matrix3x4, Rotation3, Vector2, Vector3};

/// Intrinsics and pose of a pinhole camera.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Camera {
    /// Intrinsic matrix K [3.4].
    pub k: Matrix3<f64>,
    /// World-to-camera rotation.
    pub r: Matrix3<f64>,
    /// World origin in camera coordinates.
    pub t: Vector3<f64>,
}

impl Camera {
    /// Focal length in pixels along u.
    pub fn fx(&self) -> f64 {
        self.k[(0, 0)]
    }
    /// Focal length in pixels along v.
    pub fn fy(&self) -> f64 {
        self.k[(1, 1)]
    }
    /// Skew kxy.
    pub fn skew(&self) -> f64 {
        self.k[(0, 1)]
    }
    /// Principal point u0.
    pub fn u0(&self) -> f64 {
        self.k[(0, 2)]
    }
    /// Principal point v0.
    pub fn v0(&self) -> f64 {
        self.k[(1, 2)]
    }

    /// The 3x4 projection matrix `K [R | t]`.
    pub fn matrix(&self) -> Matrix3x4<f64> {
        let mut rt = Matrix3x4::zeros();
        rt.fixed_view_mut::<3, 3>(0, 0).copy_from(&self.r);
        rt.set_column(3, &self.t);
        self.k * rt
    }

    /// Pixel of a world point (None if it is not in front of the camera).
    pub fn project(&self, pw: &Vector3<f64>) -> Option<Vector2<f64>> {
        project(&self.k, &self.r, &self.t, pw)
    }
}

/// Pixel of world point `pw` for intrinsics `k` and pose (r, t); None behind the camera.
pub fn project(
    k: &Matrix3<f64>,
    r: &Matrix3<f64>,
    t: &Vector3<f64>,
    pw: &Vector3<f64>,
) -> Option<Vector2<f64>> {
    let p = k * (r * pw + t);
    (p.z > 1e-12).then(|| Vector2::new(p.x / p.z, p.y / p.z))
}

/// K from its five parameters.
pub fn intrinsics(fx: f64, fy: f64, skew: f64, u0: f64, v0: f64) -> Matrix3<f64> {
    Matrix3::new(fx, skew, u0, 0.0, fy, v0, 0.0, 0.0, 1.0)
}

/// Rotation from a rotation vector (axis times angle, radians).
pub fn rotation_from_vector(w: &Vector3<f64>) -> Matrix3<f64> {
    Rotation3::from_scaled_axis(*w).into_inner()
}

/// Rotation vector of a rotation matrix (re-orthonormalised first).
pub fn rotation_to_vector(r: &Matrix3<f64>) -> Vector3<f64> {
    Rotation3::from_matrix(r).scaled_axis()
}

/// The rotation nearest (Frobenius) to a 3x3 matrix, with det +1.
pub fn nearest_rotation(m: &Matrix3<f64>) -> Matrix3<f64> {
    let svd = m.svd(true, true);
    let (u, vt) = (svd.u.expect("u requested"), svd.v_t.expect("v_t requested"));
    let mut r = u * vt;
    if r.determinant() < 0.0 {
        let mut u2 = u;
        u2.column_mut(2).neg_mut();
        r = u2 * vt;
    }
    r
}

/// Root-mean-square reprojection error in pixels (points behind the camera count 1e6 px).
pub fn reprojection_rms(camera: &Camera, world: &[Vector3<f64>], image: &[Vector2<f64>]) -> f64 {
    if world.is_empty() {
        return 0.0;
    }
    let sum: f64 = world
        .iter()
        .zip(image)
        .map(|(pw, m)| camera.project(pw).map_or(1e12, |p| (p - m).norm_squared()))
        .sum();
    (sum / world.len() as f64).sqrt()
}

/// Hartley normalisation of 2D points: centroid to the origin, mean distance sqrt(2).
/// Returns the normalising transform.
pub(crate) fn normalise_2d(pts: &[Vector2<f64>]) -> Matrix3<f64> {
    let n = pts.len() as f64;
    let c = pts.iter().fold(Vector2::zeros(), |a, p| a + p) / n;
    let d = pts.iter().map(|p| (p - c).norm()).sum::<f64>() / n;
    let s = if d > 1e-12 {
        std::f64::consts::SQRT_2 / d
    } else {
        1.0
    };
    Matrix3::new(s, 0.0, -s * c.x, 0.0, s, -s * c.y, 0.0, 0.0, 1.0)
}
