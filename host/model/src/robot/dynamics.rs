//! Rigid-body dynamics of the arm [4.2]: H(q) qdd + C(q, qd) qd + G(q) (+ motor terms) = tau.
//!
//! Newton-Euler is written in the base frame: link velocities and accelerations run outwards,
//! and the torque of joint j is the moment, about joint j's axis, of the wrenches of every link
//! it carries. Gravity enters as an upward acceleration of the base (the usual RNE trick).
//! Motor terms follow the toolbox: armature inertia Jm G^2 on the joint side, friction applied on
//! the motor side and scaled by G (viscous B G^2 qd, Coulomb |G| Tc).

use super::kinematics::Frames;
use super::Robot;
use nalgebra::{Matrix6, Vector3, Vector6};

/// Velocity band (rad/s) over which Coulomb friction goes from -Tc to +Tc. A hard sign() makes
/// the dynamics discontinuous at rest, which a fixed-step integrator turns into chatter; this
/// smooth sign keeps RK4 at 1 kHz honest while still holding the arm against small torques.
pub const COULOMB_BAND: f64 = 0.005;

/// Smooth sign used for Coulomb friction (tanh over [`COULOMB_BAND`]).
pub fn smooth_sign(qd: f64) -> f64 {
    (qd / COULOMB_BAND).tanh()
}

/// Link kinematics for Newton-Euler: angular velocity and acceleration of each link, and the
/// acceleration of each frame origin (with the base accelerating at -gravity), base frame.
pub(crate) struct LinkMotion {
    pub w: [Vector3<f64>; 6],
    pub wd: [Vector3<f64>; 6],
    pub a: [Vector3<f64>; 6],
}

pub(crate) fn link_motion(
    f: &Frames,
    qd: &Vector6<f64>,
    qdd: &Vector6<f64>,
    g: &Vector3<f64>,
) -> LinkMotion {
    let mut w = [Vector3::zeros(); 6];
    let mut wd = [Vector3::zeros(); 6];
    let mut a = [Vector3::zeros(); 6];
    let (mut wp, mut wdp, mut ap) = (Vector3::zeros(), Vector3::zeros(), -g);
    for i in 0..6 {
        let z = f.axis(i);
        let wi = wp + z * qd[i];
        let wdi = wdp + z * qdd[i] + wp.cross(&(z * qd[i]));
        let p = f.origin[i + 1] - f.origin[i];
        // o_{i-1} lies on joint i's axis, so it moves with link i too.
        let ai = ap + wdi.cross(&p) + wi.cross(&wi.cross(&p));
        w[i] = wi;
        wd[i] = wdi;
        a[i] = ai;
        (wp, wdp, ap) = (wi, wdi, ai);
    }
    LinkMotion { w, wd, a }
}

/// Rigid-body inverse dynamics by recursive Newton-Euler, gravity `g` (no motor terms).
pub fn rne_rigid(
    robot: &Robot,
    f: &Frames,
    qd: &Vector6<f64>,
    qdd: &Vector6<f64>,
    g: &Vector3<f64>,
) -> Vector6<f64> {
    let lm = link_motion(f, qd, qdd, g);
    // Wrench of each link about its centre of mass, and the centre itself, base frame.
    let mut force = [Vector3::zeros(); 6];
    let mut moment = [Vector3::zeros(); 6];
    let mut com = [Vector3::zeros(); 6];
    for i in 0..6 {
        let l = &robot.links[i];
        let r = f.rot[i + 1] * l.r;
        let c = f.origin[i + 1] + r;
        let ac = lm.a[i] + lm.wd[i].cross(&r) + lm.w[i].cross(&lm.w[i].cross(&r));
        let ib = f.rot[i + 1] * l.inertia * f.rot[i + 1].transpose();
        force[i] = ac * l.m;
        moment[i] = ib * lm.wd[i] + lm.w[i].cross(&(ib * lm.w[i]));
        com[i] = c;
    }
    let mut tau = Vector6::zeros();
    for j in 0..6 {
        let z = f.axis(j);
        let o = f.origin[j];
        let mut n = Vector3::zeros();
        for i in j..6 {
            n += moment[i] + (com[i] - o).cross(&force[i]);
        }
        tau[j] = z.dot(&n);
    }
    tau
}

/// Joint-side friction torque (opposing motion) at joint velocities qd: viscous B G^2 qd plus
/// Coulomb |G| Tc with the smooth sign. Zero when `motor_terms` is off.
pub fn friction(robot: &Robot, qd: &Vector6<f64>) -> Vector6<f64> {
    if !robot.motor_terms {
        return Vector6::zeros();
    }
    Vector6::from_fn(|i, _| {
        let l = &robot.links[i];
        let s = smooth_sign(qd[i]);
        let tc = if s >= 0.0 { l.tc.0 } else { -l.tc.1 };
        l.b * l.gear * l.gear * qd[i] + l.gear.abs() * tc * s
    })
}

/// Joint-side armature inertia Jm G^2 (zero when `motor_terms` is off).
pub fn armature(robot: &Robot) -> Vector6<f64> {
    if !robot.motor_terms {
        return Vector6::zeros();
    }
    Vector6::from_fn(|i, _| robot.links[i].jm * robot.links[i].gear * robot.links[i].gear)
}

/// Inverse dynamics: the joint torques that give accelerations qdd at (q, qd), including the
/// motor terms when the robot has them on.
pub fn rne(robot: &Robot, q: &Vector6<f64>, qd: &Vector6<f64>, qdd: &Vector6<f64>) -> Vector6<f64> {
    let f = Frames::new(robot, q);
    rne_rigid(robot, &f, qd, qdd, &robot.gravity)
        + armature(robot).component_mul(qdd)
        + friction(robot, qd)
}

/// Gravity load G(q).
pub fn gravload(robot: &Robot, q: &Vector6<f64>) -> Vector6<f64> {
    let f = Frames::new(robot, q);
    rne_rigid(
        robot,
        &f,
        &Vector6::zeros(),
        &Vector6::zeros(),
        &robot.gravity,
    )
}

/// Joint-space inertia matrix H(q) (plus the armature inertia when the robot has motor terms),
/// assembled from the link Jacobians: H = sum_i m_i Jv_i^T Jv_i + Jw_i^T I_i Jw_i. This is one
/// kinematic pass instead of six Newton-Euler calls, which matters at 4 evaluations per 1 ms step.
pub fn inertia_from_frames(robot: &Robot, f: &Frames) -> Matrix6<f64> {
    let mut h = Matrix6::zeros();
    let z: [Vector3<f64>; 6] = std::array::from_fn(|j| f.axis(j));
    for i in 0..6 {
        let l = &robot.links[i];
        let c = f.origin[i + 1] + f.rot[i + 1] * l.r;
        let ib = f.rot[i + 1] * l.inertia * f.rot[i + 1].transpose();
        let jv: [Vector3<f64>; 6] = std::array::from_fn(|j| {
            if j <= i {
                z[j].cross(&(c - f.origin[j]))
            } else {
                Vector3::zeros()
            }
        });
        let iz: [Vector3<f64>; 6] =
            std::array::from_fn(|j| if j <= i { ib * z[j] } else { Vector3::zeros() });
        for r in 0..=i {
            for s in 0..=i {
                h[(r, s)] += l.m * jv[r].dot(&jv[s]) + z[r].dot(&iz[s]);
            }
        }
    }
    let arm = armature(robot);
    for i in 0..6 {
        h[(i, i)] += arm[i];
    }
    h
}

/// Joint-space inertia matrix H(q) (with armature inertia when motor terms are on).
pub fn inertia(robot: &Robot, q: &Vector6<f64>) -> Matrix6<f64> {
    inertia_from_frames(robot, &Frames::new(robot, q))
}

/// Coriolis/centripetal matrix C(q, qd) built from the Christoffel symbols (so that
/// H_dot - 2C is skew-symmetric [4.2]), by the toolbox's method: the velocity-product torques of
/// Newton-Euler for unit and pairwise joint velocities give every symbol.
pub fn coriolis(robot: &Robot, q: &Vector6<f64>, qd: &Vector6<f64>) -> Matrix6<f64> {
    let f = Frames::new(robot, q);
    let zero = Vector6::zeros();
    let g0 = Vector3::zeros();
    let mut csq = Matrix6::zeros();
    for j in 0..6 {
        let mut e = Vector6::zeros();
        e[j] = 1.0;
        csq.set_column(j, &rne_rigid(robot, &f, &e, &zero, &g0));
    }
    let mut c = Matrix6::zeros();
    for j in 0..6 {
        for k in (j + 1)..6 {
            let mut e = Vector6::zeros();
            e[j] = 1.0;
            e[k] = 1.0;
            let t = rne_rigid(robot, &f, &e, &zero, &g0) - csq.column(j) - csq.column(k);
            let ck = c.column(k) + t * (qd[j] / 2.0);
            let cj = c.column(j) + t * (qd[k] / 2.0);
            c.set_column(k, &ck);
            c.set_column(j, &cj);
        }
    }
    c + csq * Matrix6::from_diagonal(qd)
}

/// Forward dynamics: joint accelerations under torques tau, qdd = H^-1 (tau - C qd - G - F).
pub fn accel(
    robot: &Robot,
    q: &Vector6<f64>,
    qd: &Vector6<f64>,
    tau: &Vector6<f64>,
) -> Vector6<f64> {
    let f = Frames::new(robot, q);
    let h = inertia_from_frames(robot, &f);
    let bias = rne_rigid(robot, &f, qd, &Vector6::zeros(), &robot.gravity) + friction(robot, qd);
    let rhs = tau - bias;
    match h.cholesky() {
        Some(ch) => ch.solve(&rhs),
        None => h.lu().solve(&rhs).unwrap_or_else(Vector6::zeros),
    }
}
