//! The simulated world of a scenario: the true camera on the tool, the taught (desired) and
//! starting poses, the target's points and their motion.

use super::{CameraKind, MotionKind, Scenario, TargetKind};

use crate::robot::camera::{default_tool_to_camera, Camera, Intrinsics};
use crate::robot::{fkine, ikine, Robot};
use nalgebra::{Isometry3, Point3, Translation3, UnitQuaternion, Vector2, Vector3, Vector6};

/// Where the desired camera sits in the base frame before the scenario's target placement:
/// above the table in front of the arm, looking straight down with its x axis towards the base.
pub const DESIRED_CAMERA_XY: [f64; 2] = [0.50, -0.15];
/// Height of the desired camera above the base frame (m); the table is below the base frame
/// (the arm stands on a pedestal).
pub const DESIRED_CAMERA_Z: f64 = 0.30;
/// Half-size of the desired square in the image (px): Table 4.1's (+-125, +-125).
pub const DESIRED_HALF_SIZE_PX: f64 = 125.0;

/// A seed near which the arm reaches the desired poses (elbow up, wrist flipped down).
pub const IK_SEED: [f64; 6] = [0.0, 0.5, -1.6, 0.0, -1.0, 0.0];

/// Everything fixed about one run of a scenario.
#[derive(Debug, Clone)]
pub struct World {
    /// The true camera.
    pub camera: Camera,
    /// Desired camera pose (base frame).
    pub desired_camera: Isometry3<f64>,
    /// Target points in the target frame (the desired camera frame moved to the target centre).
    pub local_points: Vec<Point3<f64>>,
    /// Target frame at t = 0 (base frame).
    pub target_frame: Isometry3<f64>,
    /// Joint angles at the desired pose.
    pub q_desired: Vector6<f64>,
    /// Joint angles at the start.
    pub q_start: Vector6<f64>,
    /// Desired feature pixels.
    pub desired_px: Vec<Vector2<f64>>,
    /// Depths of the points at the desired pose (m).
    pub desired_depths: Vec<f64>,
    motion: super::TargetMotion,
}

/// A scenario that cannot be set up in the arm's workspace.
#[derive(Debug, thiserror::Error)]
pub enum WorldError {
    /// Inverse kinematics failed.
    #[error("scenario {name}: the {which} pose is out of the arm's reach ({source})")]
    Unreachable {
        /// Scenario.
        name: String,
        /// "desired" or "start".
        which: &'static str,
        /// Cause.
        source: crate::robot::kinematics::IkError,
    },
    /// The target is not fully in view at the start.
    #[error("scenario {name}: feature {feature} is outside the view at the start pose")]
    NotInView {
        /// Scenario.
        name: String,
        /// 1-based feature number.
        feature: usize,
    },
}

fn intrinsics(kind: CameraKind) -> Intrinsics {
    match kind {
        CameraKind::Reference => Intrinsics::reference_camera(),
        CameraKind::Table41 => Intrinsics::table_4_1(),
    }
}

/// Target points in the target frame (z along the desired view; "higher" points have negative
/// z, towards the camera). `a` is the half-size (m).
fn target_points(kind: TargetKind, a: f64) -> Vec<Point3<f64>> {
    let p = |x: f64, y: f64, z: f64| Point3::new(x * a, y * a, z);
    match kind {
        TargetKind::PlanarSquare => vec![
            p(-1.0, -1.0, 0.0),
            p(1.0, -1.0, 0.0),
            p(1.0, 1.0, 0.0),
            p(-1.0, 1.0, 0.0),
        ],
        TargetKind::PlanarTexture => vec![
            p(-1.0, -1.0, 0.0),
            p(0.9, -1.1, 0.0),
            p(1.1, 0.8, 0.0),
            p(-0.8, 1.0, 0.0),
            p(0.1, -0.5, 0.0),
            p(0.6, 0.2, 0.0),
            p(-0.4, 0.4, 0.0),
            p(-0.9, -0.1, 0.0),
        ],
        TargetKind::Scene3d => vec![
            p(-1.0, -0.9, -0.12),
            p(1.0, -1.0, -0.05),
            p(0.9, 0.9, 0.0),
            p(-0.8, 1.0, -0.20),
            p(0.1, 0.05, -0.08),
        ],
    }
}

/// Where the experiment happens: the desired camera position and the camera mounting.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Rig {
    /// Desired camera position before the target placement (base frame, m).
    pub desired_camera: Vector3<f64>,
    /// Camera frame in the tool frame.
    pub tool_to_camera: Isometry3<f64>,
    /// Inverse-kinematics seed for the desired pose (selects the arm configuration).
    pub ik_seed: Vector6<f64>,
}

impl Default for Rig {
    fn default() -> Self {
        Rig {
            desired_camera: Vector3::new(
                DESIRED_CAMERA_XY[0],
                DESIRED_CAMERA_XY[1],
                DESIRED_CAMERA_Z,
            ),
            tool_to_camera: default_tool_to_camera(),
            ik_seed: Vector6::from(IK_SEED),
        }
    }
}

impl World {
    /// Builds the world of `s` on the default rig.
    pub fn new(s: &Scenario, robot: &Robot) -> Result<World, WorldError> {
        World::with_rig(s, robot, &Rig::default())
    }

    /// Builds the world of `s` on `rig`; the scenario's `taught_camera_cm`, when set, places
    /// the desired camera instead of the rig's.
    pub fn with_rig(s: &Scenario, robot: &Robot, rig: &Rig) -> Result<World, WorldError> {
        let taught = s
            .taught_camera_cm
            .map_or(rig.desired_camera, |c| Vector3::from(c) / 100.0);
        let k = intrinsics(s.camera);
        let camera = Camera {
            intrinsics: k,
            tool_to_camera: rig.tool_to_camera,
        };
        let z = s.desired_depth_cm / 100.0;
        // Half-size of the target so that the desired square spans +-125 px (Table 4.1's desired
        // features), whatever the camera.
        let a = DESIRED_HALF_SIZE_PX * z / k.fx;
        let down = UnitQuaternion::from_euler_angles(std::f64::consts::PI, 0.0, 0.0);
        let yaw = UnitQuaternion::from_euler_angles(
            0.0,
            0.0,
            std::f64::consts::PI + s.target_yaw_deg.to_radians(),
        );
        let place = Vector3::new(s.target_place_cm[0], s.target_place_cm[1], 0.0) / 100.0;
        let rot = yaw * down;
        // Place is along the desired camera's x and y (in the table plane).
        let pos = taught + rot * place;
        let desired_camera = Isometry3::from_parts(Translation3::from(pos), rot);
        let to_centre = Isometry3::translation(0.0, 0.0, z);
        let target_frame = desired_camera * to_centre;
        let local_points = target_points(s.target, a);

        let tool_of = |cam: &Isometry3<f64>| cam * camera.tool_to_camera.inverse();
        let unreachable = |which, source| WorldError::Unreachable {
            name: s.name.clone(),
            which,
            source,
        };
        let q_desired = ikine(robot, &tool_of(&desired_camera), &rig.ik_seed)
            .map_err(|e| unreachable("desired", e))?;
        let o = &s.camera_offset;
        let r = o.rotation_deg.map(f64::to_radians);
        let t = o.translation_cm.map(|x| x / 100.0);
        let start_camera = desired_camera
            * to_centre
            * UnitQuaternion::from_euler_angles(r[0], r[1], r[2])
            * to_centre.inverse()
            * Translation3::new(t[0], t[1], t[2]);
        let q_start = ikine(robot, &tool_of(&start_camera), &q_desired)
            .map_err(|e| unreachable("start", e))?;

        let world_pts: Vec<Point3<f64>> = local_points.iter().map(|p| target_frame * p).collect();
        let dc_inv = desired_camera.inverse();
        let desired_depths = world_pts.iter().map(|p| (dc_inv * p).z).collect();
        let desired_px = camera
            .project_world(&desired_camera, &world_pts)
            .into_iter()
            .map(|p| p.expect("target in front of the desired camera"))
            .collect();
        let w = World {
            camera,
            desired_camera,
            local_points,
            target_frame,
            q_desired,
            q_start,
            desired_px,
            desired_depths,
            motion: s.target_motion,
        };
        if s.view_limits {
            let cam0 = camera.pose(&fkine(robot, &q_start));
            for (i, p) in camera
                .project_world(&cam0, &w.points_at(0.0))
                .iter()
                .enumerate()
            {
                if !p.is_some_and(|p| k.in_view(&p, 12.0)) {
                    return Err(WorldError::NotInView {
                        name: s.name.clone(),
                        feature: i + 1,
                    });
                }
            }
        }
        Ok(w)
    }

    /// Offset of the target in its own plane at time t (m), along the target frame's x and y.
    pub fn motion_offset(&self, t: f64) -> Vector2<f64> {
        let m = &self.motion;
        let (w, h) = (m.size_cm[0] / 100.0, m.size_cm[1] / 100.0);
        match m.kind {
            MotionKind::None => Vector2::zeros(),
            MotionKind::Ellipse => {
                let ph = std::f64::consts::TAU * t / m.period_s;
                Vector2::new(0.5 * w * (1.0 - ph.cos()), 0.5 * h * ph.sin())
            }
            MotionKind::Rectangle => {
                let per = 2.0 * (w + h);
                let mut d = (t / m.period_s).fract() * per;
                let legs = [
                    (w, Vector2::new(1.0, 0.0)),
                    (h, Vector2::new(0.0, 1.0)),
                    (w, Vector2::new(-1.0, 0.0)),
                    (h, Vector2::new(0.0, -1.0)),
                ];
                let mut p = Vector2::zeros();
                for (len, dir) in legs {
                    let s = d.min(len);
                    p += dir * s;
                    d -= s;
                }
                p
            }
        }
    }

    /// Target points in the base frame at time t.
    pub fn points_at(&self, t: f64) -> Vec<Point3<f64>> {
        let o = self.motion_offset(t);
        let frame = self.target_frame * Translation3::new(o.x, o.y, 0.0);
        self.local_points.iter().map(|p| frame * p).collect()
    }

    /// The camera pose that sees the target as desired at time t (follows the target's motion).
    pub fn desired_camera_at(&self, t: f64) -> Isometry3<f64> {
        let o = self.motion_offset(t);
        self.desired_camera * Translation3::new(o.x, o.y, 0.0)
    }
}
