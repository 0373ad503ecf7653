//! The eye-in-hand camera: pinhole projection [3.1-3.4], the point-feature image Jacobian
//! [4.5-4.17] (docs/reference.md §5) and the system Jacobian J of [4.20].
//!
//! Frames: the camera frame has z along the optical axis, x right, y down; its pose on the
//! tool is `tool_to_camera` (camera frame expressed in the tool frame). Image coordinates in
//! the Jacobians are pixels relative to the principal point.

use super::kinematics::{skew, Frames};
use super::Robot;
use nalgebra::{
    DMatrix, Isometry3, Matrix6, Point3, Translation3, UnitQuaternion, Vector2, Vector6,
};

/// The camera mounting on the tool of the simulated arm (every scenario, the rehearsal arm, the
/// shipped PUMA config): 6 cm in front of the flange and 3 cm to the side, tilted -0.55 rad
/// about the tool y axis. With the desired camera below, this rig
/// keeps the built-in scenarios' poses inside the joint limits and the moving targets' paths
/// (both towards +x) away from the wrist singularity (found by a search over rigs; the PUMA 560's
/// elbow and wrist limits are what bind).
pub fn default_tool_to_camera() -> Isometry3<f64> {
    Isometry3::from_parts(
        Translation3::new(0.0, 0.03, 0.06),
        UnitQuaternion::from_euler_angles(0.0, -0.55, 0.0),
    )
}

/// Camera intrinsics [3.4] and image size.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Intrinsics {
    /// Focal length in pixels along u.
    pub fx: f64,
    /// Focal length in pixels along v.
    pub fy: f64,
    /// Principal point u0 (px).
    pub u0: f64,
    /// Principal point v0 (px).
    pub v0: f64,
    /// Image width (px).
    pub width: u32,
    /// Image height (px).
    pub height: u32,
}

impl Intrinsics {
    /// The reference's calibrated camera (docs/reference.md §1): 640x480, 12 mm lens.
    pub fn reference_camera() -> Intrinsics {
        Intrinsics {
            fx: 1300.23,
            fy: 1301.21,
            u0: 323.15,
            v0: 241.26,
            width: 640,
            height: 480,
        }
    }

    /// The camera of the reference's simulation (Table 4.1), *reading* the printed principal
    /// point (240, 320) as (v0, u0) of a 640x480 image.
    pub fn table_4_1() -> Intrinsics {
        Intrinsics {
            fx: 1135.0,
            fy: 1150.0,
            u0: 320.0,
            v0: 240.0,
            width: 640,
            height: 480,
        }
    }

    /// Pixel of a point in the camera frame, or None behind the camera.
    pub fn project(&self, p: &Point3<f64>) -> Option<Vector2<f64>> {
        if p.z <= 1e-6 {
            return None;
        }
        Some(Vector2::new(
            self.fx * p.x / p.z + self.u0,
            self.fy * p.y / p.z + self.v0,
        ))
    }

    /// True when a pixel lies inside the image with `margin` pixels to spare (a tracker needs
    /// its window inside the frame).
    pub fn in_view(&self, px: &Vector2<f64>, margin: f64) -> bool {
        px.x >= margin
            && px.y >= margin
            && px.x <= self.width as f64 - margin
            && px.y <= self.height as f64 - margin
    }

    /// Pixel relative to the principal point.
    pub fn centred(&self, px: &Vector2<f64>) -> Vector2<f64> {
        Vector2::new(px.x - self.u0, px.y - self.v0)
    }
}

/// A camera mounted on the tool.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Camera {
    /// Intrinsics.
    pub intrinsics: Intrinsics,
    /// Camera frame in the tool frame.
    pub tool_to_camera: Isometry3<f64>,
}

impl Camera {
    /// Camera pose in the base frame for a tool pose.
    pub fn pose(&self, tool: &Isometry3<f64>) -> Isometry3<f64> {
        tool * self.tool_to_camera
    }

    /// Pixels of world points seen from camera pose `cam` (None for points behind it).
    pub fn project_world(
        &self,
        cam: &Isometry3<f64>,
        points: &[Point3<f64>],
    ) -> Vec<Option<Vector2<f64>>> {
        let inv = cam.inverse();
        points
            .iter()
            .map(|p| self.intrinsics.project(&(inv * p)))
            .collect()
    }

    /// The 6x6 matrix from joint velocities to the camera twist (v; w) in the camera frame:
    /// the tool's geometric Jacobian moved to the camera origin and rotated into the camera
    /// frame (the [[I, 0], [0, T(q)]] J_A(q) part of [4.20], for a geometric Jacobian).
    pub fn twist_jacobian(&self, frames: &Frames) -> Matrix6<f64> {
        let j0 = frames.jacob0();
        let tool = frames.tool();
        let cam = self.pose(&tool);
        let rbc = cam.rotation.to_rotation_matrix().into_inner();
        let d = cam.translation.vector - tool.translation.vector;
        let rt = rbc.transpose();
        // v_cam = v_tool + w x d = v_tool - [d]x w
        let mut m = Matrix6::zeros();
        m.fixed_view_mut::<3, 3>(0, 0).copy_from(&rt);
        m.fixed_view_mut::<3, 3>(0, 3).copy_from(&(-rt * skew(&d)));
        m.fixed_view_mut::<3, 3>(3, 3).copy_from(&rt);
        m * j0
    }
}

/// The 2x6 image Jacobian of one point (§5): pixel (u, v) relative to the principal point,
/// depth z (m), focal lengths in px. For fx = fy = f it is exactly §5's formula; for fx != fy
/// the rows are the normalised-coordinate Jacobian scaled by fx and fy.
pub fn point_jacobian(u: f64, v: f64, z: f64, fx: f64, fy: f64) -> nalgebra::SMatrix<f64, 2, 6> {
    let (x, y) = (u / fx, v / fy);
    nalgebra::SMatrix::<f64, 2, 6>::from_row_slice(&[
        -fx / z,
        0.0,
        fx * x / z,
        fx * x * y,
        -fx * (1.0 + x * x),
        fx * y,
        0.0,
        -fy / z,
        fy * y / z,
        fy * (1.0 + y * y),
        -fy * x * y,
        -fy * x,
    ])
}

/// The stacked image Jacobian (2n x 6) of n points at centred pixels `s` with depths `z`.
pub fn image_jacobian(s: &[Vector2<f64>], z: &[f64], fx: f64, fy: f64) -> DMatrix<f64> {
    let mut l = DMatrix::zeros(2 * s.len(), 6);
    for (k, (p, zk)) in s.iter().zip(z).enumerate() {
        l.view_mut((2 * k, 0), (2, 6))
            .copy_from(&point_jacobian(p.x, p.y, *zk, fx, fy));
    }
    l
}

/// The system Jacobian [4.20] (2n x 6): feature velocity (px/s) per joint velocity (rad/s),
/// J = L_s(s, z) * twist_jacobian(q).
pub fn system_jacobian(
    robot: &Robot,
    camera: &Camera,
    q: &Vector6<f64>,
    s: &[Vector2<f64>],
    z: &[f64],
) -> DMatrix<f64> {
    let frames = Frames::new(robot, q);
    let l = image_jacobian(s, z, camera.intrinsics.fx, camera.intrinsics.fy);
    let tw = camera.twist_jacobian(&frames);
    l * DMatrix::from_iterator(6, 6, tw.iter().copied())
}
