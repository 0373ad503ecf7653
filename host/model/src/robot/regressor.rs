//! The dynamics regressor [4.3]: H(q) qdd_r + C(q, qd) qd_r + G(q) + F(qd) = Y(q, qd, qd_r, qdd_r) theta,
//! linear in the parameter vector theta.
//!
//! Layout of theta ([`N_PARAMS`] = 84 entries):
//! - `10 i .. 10 i + 10` for link i (0-based): `[m, m cx, m cy, m cz, Ixx, Ixy, Ixz, Iyy, Iyz, Izz]`,
//!   the first moment m c and the inertia tensor about the link-frame origin, in the link frame
//!   (the standard barycentric-free set in which Newton-Euler is linear);
//! - `60 + j`: joint-side armature inertia Jm G^2 of joint j;
//! - `66 + j`: joint-side viscous friction B G^2;
//! - `72 + j`, `78 + j`: joint-side Coulomb friction |G| Tc+ and |G| |Tc-|, multiplied by the positive
//!   and negative parts of the smooth sign (so asymmetric friction is exact).
//!
//! Friction columns use the reference velocity qd_r, not qd: a controller then feeds friction
//! forward along the motion it wants (a reference at rest asks for none), and with qd_r = qd the
//! regressor is exactly the simulated arm's inverse dynamics.
//!
//! Y is built numerically from Newton-Euler with one unit parameter at a time (per link, because
//! a link's wrench depends only on its own parameters); C(q, qd) qd_r uses the polarisation
//! identity C(q, qd) qd_r = [N(qd + qd_r) - N(qd - qd_r)] / 4 of the velocity-product torques N,
//! which holds for the Christoffel C of [`super::dynamics::coriolis`].

use super::dynamics::{link_motion, smooth_sign, LinkMotion};
use super::kinematics::Frames;
use super::Robot;
use nalgebra::{Matrix3, SMatrix, SVector, Vector3, Vector6};

/// Number of entries of theta.
pub const N_PARAMS: usize = 84;
/// The regressor matrix type.
pub type Regressor = SMatrix<f64, 6, N_PARAMS>;
/// The parameter vector type.
pub type Theta = SVector<f64, N_PARAMS>;

/// The parameter vector of `robot` (motor entries zero when its motor terms are off).
pub fn theta_nominal(robot: &Robot) -> Theta {
    let mut t = Theta::zeros();
    for (i, l) in robot.links.iter().enumerate() {
        let mc = l.r * l.m;
        let io = l.inertia + (Matrix3::identity() * l.r.dot(&l.r) - l.r * l.r.transpose()) * l.m;
        let p = [
            l.m,
            mc.x,
            mc.y,
            mc.z,
            io[(0, 0)],
            io[(0, 1)],
            io[(0, 2)],
            io[(1, 1)],
            io[(1, 2)],
            io[(2, 2)],
        ];
        for (k, v) in p.iter().enumerate() {
            t[10 * i + k] = *v;
        }
        if robot.motor_terms {
            t[60 + i] = l.jm * l.gear * l.gear;
            t[66 + i] = l.b * l.gear * l.gear;
            t[72 + i] = l.gear.abs() * l.tc.0;
            t[78 + i] = l.gear.abs() * -l.tc.1;
        }
    }
    t
}

/// The symmetric unit matrices of the six inertia entries, in theta's order.
fn unit_inertia(k: usize) -> Matrix3<f64> {
    let (r, c) = [(0, 0), (0, 1), (0, 2), (1, 1), (1, 2), (2, 2)][k];
    let mut e = Matrix3::zeros();
    e[(r, c)] = 1.0;
    e[(c, r)] = 1.0;
    e
}

/// Adds `weight` times the wrenches (force, moment about the frame origin) of link i per unit
/// parameter into `acc`.
fn add_wrenches(
    f: &Frames,
    lm: &LinkMotion,
    i: usize,
    weight: f64,
    acc: &mut [(Vector3<f64>, Vector3<f64>); 10],
) {
    let (w, wd, a) = (lm.w[i], lm.wd[i], lm.a[i]);
    let r = f.rot[i + 1];
    acc[0].0 += a * weight;
    for k in 0..3 {
        let c = r.column(k).into_owned();
        acc[1 + k].0 += (wd.cross(&c) + w.cross(&w.cross(&c))) * weight;
        acc[1 + k].1 += c.cross(&a) * weight;
    }
    let (wl, wdl) = (r.transpose() * w, r.transpose() * wd);
    for k in 0..6 {
        let e = unit_inertia(k);
        acc[4 + k].1 += r * (e * wdl + wl.cross(&(e * wl))) * weight;
    }
}

/// Y(q, qd, qd_r, qdd_r): see the module documentation for the layout of theta.
pub fn regressor(
    robot: &Robot,
    q: &Vector6<f64>,
    qd: &Vector6<f64>,
    qdr: &Vector6<f64>,
    qddr: &Vector6<f64>,
) -> Regressor {
    let f = Frames::new(robot, q);
    let zero = Vector6::zeros();
    let g0 = Vector3::zeros();
    let sets = [
        (link_motion(&f, &zero, qddr, &robot.gravity), 1.0),
        (link_motion(&f, &(qd + qdr), &zero, &g0), 0.25),
        (link_motion(&f, &(qd - qdr), &zero, &g0), -0.25),
    ];
    let mut y = Regressor::zeros();
    for i in 0..6 {
        let mut acc = [(Vector3::zeros(), Vector3::zeros()); 10];
        for (lm, w) in &sets {
            add_wrenches(&f, lm, i, *w, &mut acc);
        }
        for j in 0..=i {
            let z = f.axis(j);
            let d = f.origin[i + 1] - f.origin[j];
            for (k, (force, moment)) in acc.iter().enumerate() {
                y[(j, 10 * i + k)] = z.dot(&(moment + d.cross(force)));
            }
        }
    }
    for j in 0..6 {
        let s = smooth_sign(qdr[j]);
        y[(j, 60 + j)] = qddr[j];
        y[(j, 66 + j)] = qdr[j];
        y[(j, 72 + j)] = s.max(0.0);
        y[(j, 78 + j)] = s.min(0.0);
    }
    y
}
