//! Forward kinematics and geometric Jacobians for standard (distal) DH: frame i is fixed to
//! link i and joint i turns about z_{i-1}. The tool frame is frame 6 (tool transform identity).

use super::Robot;
use nalgebra::{Isometry3, Matrix3, Matrix6, Translation3, UnitQuaternion, Vector3, Vector6};

/// The link transform A_i = Rz(theta) Tz(d) Tx(a) Rx(alpha) of standard DH.
pub fn dh_transform(a: f64, d: f64, alpha: f64, theta: f64) -> Isometry3<f64> {
    let (st, ct) = theta.sin_cos();
    let (sa, ca) = alpha.sin_cos();
    let r = Matrix3::new(ct, -st * ca, st * sa, st, ct * ca, -ct * sa, 0.0, sa, ca);
    Isometry3::from_parts(
        Translation3::new(a * ct, a * st, d),
        UnitQuaternion::from_matrix(&r),
    )
}

/// All frames of the chain in the base frame at joint angles q: `frames[0]` is the base,
/// `frames[6]` the tool. Returned as (rotation, origin) pairs because the dynamics only needs
/// those, and a rotation matrix is cheaper to compose than a quaternion here.
#[derive(Debug, Clone)]
pub struct Frames {
    /// Rotation of frame i in the base frame.
    pub rot: [Matrix3<f64>; 7],
    /// Origin of frame i in the base frame (m).
    pub origin: [Vector3<f64>; 7],
}

impl Frames {
    /// Computes every frame of `robot` at `q`.
    pub fn new(robot: &Robot, q: &Vector6<f64>) -> Frames {
        let mut rot = [Matrix3::identity(); 7];
        let mut origin = [Vector3::zeros(); 7];
        for i in 0..6 {
            let l = &robot.links[i];
            let (st, ct) = q[i].sin_cos();
            let (sa, ca) = l.alpha.sin_cos();
            let r = Matrix3::new(ct, -st * ca, st * sa, st, ct * ca, -ct * sa, 0.0, sa, ca);
            let p = Vector3::new(l.a * ct, l.a * st, l.d);
            origin[i + 1] = origin[i] + rot[i] * p;
            rot[i + 1] = rot[i] * r;
        }
        Frames { rot, origin }
    }

    /// Joint axis z_{i-1} of joint i (0-based index `j` = i - 1), base frame.
    pub fn axis(&self, j: usize) -> Vector3<f64> {
        self.rot[j].column(2).into_owned()
    }

    /// The tool pose.
    pub fn tool(&self) -> Isometry3<f64> {
        to_isometry(&self.rot[6], &self.origin[6])
    }

    /// Geometric Jacobian of the tool in the base frame: rows (v; w), v the velocity of the
    /// tool-frame origin.
    pub fn jacob0(&self) -> Matrix6<f64> {
        let mut j = Matrix6::zeros();
        let pe = self.origin[6];
        for i in 0..6 {
            let z = self.axis(i);
            let v = z.cross(&(pe - self.origin[i]));
            j.fixed_view_mut::<3, 1>(0, i).copy_from(&v);
            j.fixed_view_mut::<3, 1>(3, i).copy_from(&z);
        }
        j
    }
}

/// A rotation matrix and origin as an isometry.
pub fn to_isometry(r: &Matrix3<f64>, p: &Vector3<f64>) -> Isometry3<f64> {
    let rot = nalgebra::Rotation3::from_matrix_unchecked(*r);
    Isometry3::from_parts(
        Translation3::from(*p),
        UnitQuaternion::from_rotation_matrix(&rot),
    )
}

/// Tool pose at q.
pub fn fkine(robot: &Robot, q: &Vector6<f64>) -> Isometry3<f64> {
    Frames::new(robot, q).tool()
}

/// Geometric Jacobian in the base frame (rows v, w of the tool origin).
pub fn jacob0(robot: &Robot, q: &Vector6<f64>) -> Matrix6<f64> {
    Frames::new(robot, q).jacob0()
}

/// Geometric Jacobian in the tool frame: the base-frame Jacobian with both halves rotated
/// into the tool frame.
pub fn jacobe(robot: &Robot, q: &Vector6<f64>) -> Matrix6<f64> {
    let f = Frames::new(robot, q);
    let rt = f.rot[6].transpose();
    let mut x = Matrix6::zeros();
    x.fixed_view_mut::<3, 3>(0, 0).copy_from(&rt);
    x.fixed_view_mut::<3, 3>(3, 3).copy_from(&rt);
    x * f.jacob0()
}

/// Pose error (translation; rotation vector) from `a` to `b`, both in the base frame: the
/// twist that, applied for unit time, takes pose a to pose b (small-angle exact for rotation).
pub fn pose_error(a: &Isometry3<f64>, b: &Isometry3<f64>) -> Vector6<f64> {
    let dp = b.translation.vector - a.translation.vector;
    let dr = (b.rotation * a.rotation.inverse()).scaled_axis();
    Vector6::new(dp.x, dp.y, dp.z, dr.x, dr.y, dr.z)
}

/// Why inverse kinematics gave up.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum IkError {
    /// Did not reach the pose within the iteration budget.
    #[error("inverse kinematics did not converge (residual {residual:.2e} after {iterations} iterations)")]
    NoConvergence {
        /// Final pose error norm.
        residual: f64,
        /// Iterations spent.
        iterations: usize,
    },
    /// The solution found violates a joint limit.
    #[error("inverse kinematics solution violates the limit of joint {joint}")]
    JointLimit {
        /// 1-based joint number.
        joint: usize,
    },
}

/// Numerical inverse kinematics by damped least squares from `seed`; the solution is the one
/// nearest the seed, which is what a scenario wants (a small displacement from a taught pose).
pub fn ikine(
    robot: &Robot,
    target: &Isometry3<f64>,
    seed: &Vector6<f64>,
) -> Result<Vector6<f64>, IkError> {
    let mut q = *seed;
    let lambda2 = 1e-4;
    let max_iter = 500;
    for it in 0..max_iter {
        let f = Frames::new(robot, &q);
        let e = pose_error(&f.tool(), target);
        if e.norm() < 1e-10 {
            if let Some(j) =
                (0..6).find(|&j| q[j] < robot.links[j].qlim.0 || q[j] > robot.links[j].qlim.1)
            {
                return Err(IkError::JointLimit { joint: j + 1 });
            }
            return Ok(q);
        }
        let j = f.jacob0();
        let jjt = j * j.transpose() + Matrix6::identity() * lambda2;
        let dq = j.transpose() * jjt.lu().solve(&e).unwrap_or_else(Vector6::zeros);
        // Limit the step so that far targets do not make the iteration jump between branches.
        let n = dq.norm();
        q += if n > 0.3 { dq * (0.3 / n) } else { dq };
        if it == max_iter - 1 {
            return Err(IkError::NoConvergence {
                residual: e.norm(),
                iterations: max_iter,
            });
        }
    }
    unreachable!()
}

/// Skew-symmetric matrix of v (v x . as a matrix).
pub fn skew(v: &Vector3<f64>) -> Matrix3<f64> {
    Matrix3::new(0.0, -v.z, v.y, v.z, 0.0, -v.x, -v.y, v.x, 0.0)
}
