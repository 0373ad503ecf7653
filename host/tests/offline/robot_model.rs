//! The PUMA 560 model against the reference values of docs/reference.md §1 and against finite differences.

use approx::assert_relative_eq;

use nalgebra::{Matrix3, Vector3, Vector6};
use vservo::robot::dynamics::{armature, friction};
use vservo::robot::kinematics::pose_error;
use vservo::robot::*;

fn v6(a: [f64; 6]) -> Vector6<f64> {
    Vector6::from(a)
}

fn rigid() -> Robot {
    Robot::puma560().rigid_body()
}

#[test]
fn fkine_at_qn_matches_the_toolbox() {
    let t = fkine(&rigid(), &v6(QN));
    let p = t.translation.vector;
    close!(p, Vector3::new(0.5963, -0.1501, 0.6575), 1e-4);
    let r = t.rotation.to_rotation_matrix().into_inner();
    close!(
        r,
        Matrix3::new(0.0, 0.0, 1.0, 0.0, 1.0, 0.0, -1.0, 0.0, 0.0),
        1e-9
    );
}

#[test]
fn gravity_load_at_qn_matches_the_toolbox() {
    let tau = rne(&rigid(), &v6(QN), &Vector6::zeros(), &Vector6::zeros());
    close!(tau, v6([0.0, 31.6399, 6.0351, 0.0, 0.0283, 0.0]), 1e-4);
    close!(gravload(&rigid(), &v6(QN)), tau, 1e-12);
}

#[test]
fn rne_with_motion_at_qn_matches_the_toolbox() {
    let tau = rne(
        &rigid(),
        &v6(QN),
        &v6([0.1, 0.2, 0.3, 0.1, 0.2, 0.3]),
        &Vector6::repeat(0.5),
    );
    close!(
        tau,
        v6([1.2382, 32.746, 6.4228, -0.0004, 0.0307, 0.0]),
        1e-3
    );
}

fn test_poses() -> Vec<Vector6<f64>> {
    vec![
        v6(QN),
        v6(QR),
        v6([0.3, 0.9, -2.1, 0.4, -0.7, 1.1]),
        v6([-1.0, 0.2, -0.5, -1.2, 1.0, -2.0]),
    ]
}

#[test]
fn jacobians_match_finite_differences_of_fkine() {
    let r = rigid();
    for q in test_poses() {
        let j = jacob0(&r, &q);
        let h = 1e-6;
        for i in 0..6 {
            let mut qp = q;
            qp[i] += h;
            let mut qm = q;
            qm[i] -= h;
            let d = pose_error(&fkine(&r, &qm), &fkine(&r, &qp)) / (2.0 * h);
            close!(j.column(i).into_owned(), d, 1e-6);
        }
        // Tool-frame Jacobian: the same twist expressed in the tool frame.
        let rt = fkine(&r, &q)
            .rotation
            .to_rotation_matrix()
            .into_inner()
            .transpose();
        let je = jacobe(&r, &q);
        let qd = v6([0.3, -0.2, 0.5, 0.1, 0.7, -0.4]);
        let tw0 = j * qd;
        let twe = je * qd;
        close!(
            rt * tw0.fixed_rows::<3>(0),
            twe.fixed_rows::<3>(0).into_owned(),
            1e-12
        );
        close!(
            rt * tw0.fixed_rows::<3>(3),
            twe.fixed_rows::<3>(3).into_owned(),
            1e-12
        );
    }
}

#[test]
fn inertia_matrix_is_symmetric_positive_definite_and_matches_rne_columns() {
    for robot in [rigid(), Robot::puma560()] {
        for q in test_poses() {
            let h = inertia(&robot, &q);
            close!(h, h.transpose(), 1e-12);
            assert!(h.cholesky().is_some(), "H not positive definite at {q:?}");
            // Column i of H is the torque for unit acceleration of joint i, no gravity, no velocity.
            let mut r0 = robot.clone();
            r0.gravity = Vector3::zeros();
            r0.motor_terms = false;
            for i in 0..6 {
                let mut e = Vector6::zeros();
                e[i] = 1.0;
                let col = rne(&r0, &q, &Vector6::zeros(), &e) + armature(&robot).component_mul(&e);
                close!(h.column(i).into_owned(), col, 1e-10);
            }
        }
    }
}

#[test]
fn h_dot_minus_2c_is_skew_symmetric_and_c_gives_the_velocity_torques() {
    let r = rigid();
    let qd = v6([0.4, -0.3, 0.8, 1.1, -0.6, 0.9]);
    for q in test_poses() {
        let c = coriolis(&r, &q, &qd);
        let eps = 1e-6;
        let hdot = (inertia(&r, &(q + qd * eps)) - inertia(&r, &(q - qd * eps))) / (2.0 * eps);
        let n = hdot - c * 2.0;
        close!(n + n.transpose(), nalgebra::Matrix6::zeros(), 1e-6);
        assert!(n.norm() > 1e-3, "test would not detect a wrong C");
        let qdd = v6([0.5, -1.0, 0.3, 2.0, -0.2, 0.7]);
        let lhs = inertia(&r, &q) * qdd + c * qd + gravload(&r, &q);
        close!(lhs, rne(&r, &q, &qd, &qdd), 1e-9);
    }
}

#[test]
fn regressor_times_theta_equals_newton_euler_terms() {
    for robot in [rigid(), Robot::puma560()] {
        let theta = theta_nominal(&robot);
        let qd = v6([0.4, -0.3, 0.8, 1.1, -0.6, 0.9]);
        let qdr = v6([-0.2, 0.5, 0.1, -0.9, 0.3, 0.4]);
        let qddr = v6([1.0, -0.4, 0.6, -1.5, 0.8, 0.2]);
        for q in test_poses() {
            let y = regressor(&robot, &q, &qd, &qdr, &qddr);
            let expect = inertia(&robot, &q) * qddr
                + coriolis(&robot, &q, &qd) * qdr
                + gravload(&robot, &q)
                + friction(&robot, &qdr);
            close!(y * theta, expect, 1e-9);
            // With qd_r = qd it is plain inverse dynamics.
            let y2 = regressor(&robot, &q, &qd, &qd, &qddr);
            close!(y2 * theta, rne(&robot, &q, &qd, &qddr), 1e-9);
        }
    }
}

#[test]
fn drives_invert_the_voltage_law_and_saturate() {
    let robot = Robot::puma560();
    let d = Drives::puma(&robot);
    let qd = v6([0.1, -0.2, 0.3, 0.5, -0.4, 0.2]);
    let tau = v6([10.0, -30.0, 5.0, 1.0, -0.5, 0.2]);
    let v = d.torque_to_volts(&qd, &tau);
    let duty = v / d.supply_v; // unquantised
    close!(d.torque(&duty, &qd), tau, 1e-9);
    // Quantised duty: within one PWM count.
    let dq = d.duty(&v);
    assert!((dq - duty).amax() <= 0.5 / d.pwm_full_scale + 1e-12);
    // Current limit: 8 A at the motor = |G| Km 8 at the joint.
    let big = d.torque(&Vector6::repeat(1.0), &Vector6::zeros());
    assert_relative_eq!(big[0].abs(), 62.6111 * 0.26 * 8.0, epsilon = 1e-9);
    assert_relative_eq!(
        d.stall_torque()[5],
        76.686 * 0.09 * 6.3829787,
        epsilon = 1e-3
    );
    // Back-EMF: at the no-load speed the full supply gives no torque.
    let w_max = 24.0 / (0.26 * 107.815);
    assert!(
        d.torque(
            &v6([0.0, 1.0, 0.0, 0.0, 0.0, 0.0]),
            &v6([0.0, w_max, 0.0, 0.0, 0.0, 0.0])
        )[1]
        .abs()
            < 1e-9
    );
}

#[test]
fn encoder_quantises_to_one_count() {
    let d = Drives::puma(&Robot::puma560());
    let q = v6([0.123456, -0.5, 1.0, 2.0, -1.3, 0.01]);
    let qq = d.quantise(&q);
    for i in 0..6 {
        let step = std::f64::consts::TAU / (d.gear[i].abs() * d.encoder_counts_per_motor_rev);
        assert!((qq[i] - q[i]).abs() < step, "joint {i}");
        assert!((qq[i] - q[i]).abs() > 0.0 || q[i] == 0.0);
    }
}

fn energy(r: &Robot, s: &JointState) -> f64 {
    let ke = 0.5 * (s.qd.transpose() * inertia(r, &s.q) * s.qd)[0];
    let f = Frames::new(r, &s.q);
    let pe: f64 = (0..6)
        .map(|i| {
            -r.links[i].m
                * r.gravity
                    .dot(&(f.origin[i + 1] + f.rot[i + 1] * r.links[i].r))
        })
        .sum();
    ke + pe
}

#[test]
fn forward_dynamics_conserve_energy_without_friction_or_torque() {
    let r = rigid();
    let mut arm = Arm::new(r.clone(), v6([0.2, 0.9, -2.0, 0.3, 0.5, 0.0]));
    arm.state.qd = v6([0.3, 0.0, 0.2, 0.5, 0.0, 0.4]);
    let e0 = energy(&r, &arm.state);
    for _ in 0..400 {
        arm.step(1e-3, &Drive::Torque(Vector6::zeros()));
        let q = arm.state.q;
        assert!(
            (0..6).all(|i| q[i] > r.links[i].qlim.0 && q[i] < r.links[i].qlim.1),
            "hit an end stop"
        );
    }
    assert!(arm
        .state
        .q
        .iter()
        .zip(&arm.state.qd)
        .all(|(a, b)| a.is_finite() && b.is_finite()));
    assert!(
        (arm.state.q - v6([0.2, 0.9, -2.0, 0.3, 0.5, 0.0])).norm() > 0.1,
        "arm should fall"
    );
    let e1 = energy(&r, &arm.state);
    assert!(
        (e1 - e0).abs() < 1e-3 * (1.0 + e0.abs()),
        "energy drift {e0} -> {e1}, q = {:?}",
        arm.state.q
    );
}

#[test]
fn gravity_compensation_holds_the_arm_through_the_drives() {
    let robot = Robot::puma560();
    let q0 = v6(QN);
    let mut arm = Arm::new(robot.clone(), q0);
    for _ in 0..500 {
        let tau = gravload(&robot, &arm.state.q);
        let duty = arm
            .drives
            .duty(&arm.drives.torque_to_volts(&arm.state.qd, &tau));
        arm.step(1e-3, &Drive::Duty(duty));
    }
    assert!(
        (arm.state.q - q0).amax() < 1e-3,
        "drifted to {:?}",
        arm.state.q
    );
}

#[test]
fn ikine_recovers_a_pose_near_the_seed() {
    let r = Robot::puma560();
    let q = v6([0.3, 0.9, -2.1, 0.4, -0.7, 1.1]);
    let t = fkine(&r, &q);
    let sol = ikine(&r, &t, &(q + Vector6::repeat(0.05))).unwrap();
    close!(sol, q, 1e-6);
}
