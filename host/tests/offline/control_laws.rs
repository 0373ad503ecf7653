//! The controllers' building blocks and the controlled stop.

use nalgebra::{DMatrix, DVector, Vector2, Vector6};
use vservo::control::depth::{DepthEstimator, DepthSource};
use vservo::control::gain::AdaptiveGain;
use vservo::control::quasi_newton::broyden_update;
use vservo::control::{robust, ControlInput, Feature, Kind, VisualModel};
use vservo::robot::camera::default_tool_to_camera;
use vservo::robot::camera::{image_jacobian, Camera, Intrinsics};
use vservo::robot::{Arm, Drive, Robot};
use vservo::scenario::world::IK_SEED;

fn model() -> VisualModel {
    let cam = Camera {
        intrinsics: Intrinsics::reference_camera(),
        tool_to_camera: default_tool_to_camera(),
    };
    VisualModel::new(Robot::puma560(), cam, vec![1.0; 4], DepthSource::Desired)
}

fn square(offset: f64) -> Vec<Vector2<f64>> {
    [(-75.0, -75.0), (75.0, -75.0), (75.0, 75.0), (-75.0, 75.0)]
        .iter()
        .map(|&(u, v)| Vector2::new(323.0 + u + offset, 241.0 + v))
        .collect()
}

#[test]
fn broyden_update_satisfies_the_secant_condition() {
    let mut j = DMatrix::from_fn(4, 6, |r, c| (r * 6 + c) as f64 * 0.1 - 1.0);
    let dr = DVector::from_vec(vec![0.01, -0.02, 0.005, 0.001, 0.0, -0.003]);
    let ds = DVector::from_vec(vec![1.0, -2.0, 0.5, 3.0]);
    let mut j1 = j.clone();
    broyden_update(&mut j1, &ds, &dr, 1.0);
    assert!(
        (&j1 * &dr - &ds).amax() < 1e-9,
        "alpha = 1 must map dr to ds"
    );
    // A partial step moves the prediction a fraction alpha of the way.
    let before = &j * &dr;
    broyden_update(&mut j, &ds, &dr, 0.3);
    let after = &j * &dr;
    assert!((after - (&before + (&ds - &before) * 0.3)).amax() < 1e-9);
}

#[test]
fn adaptive_gain_goes_from_its_zero_value_to_its_infinity_value() {
    let g = AdaptiveGain {
        at_zero: 4.0,
        at_infinity: 0.4,
        slope_at_zero: 0.05,
    };
    assert!((g.value(0.0) - 4.0).abs() < 1e-12);
    assert!((g.value(1e6) - 0.4).abs() < 1e-9);
    let h = 1e-6;
    assert!(
        ((g.value(h) - g.value(0.0)) / h + 0.05).abs() < 1e-4,
        "slope at zero"
    );
    assert!(g.value(50.0) < g.value(10.0));
    assert_eq!(AdaptiveGain::constant(3.0).value(123.0), 3.0);
}

#[test]
fn online_depth_estimate_converges_to_the_true_depths() {
    let depths = [0.8, 1.0, 1.2, 0.9];
    let mut est = DepthEstimator::new(DepthSource::Online, &[1.0; 4]);
    let f = 1300.0;
    let mut s: Vec<Vector2<f64>> = vec![
        Vector2::new(-100.0, -80.0),
        Vector2::new(90.0, -60.0),
        Vector2::new(110.0, 70.0),
        Vector2::new(-70.0, 100.0),
    ];
    let mut z = depths.to_vec();
    for k in 0..40 {
        // A small camera motion, mostly translation, changing direction.
        let a = k as f64 * 0.7;
        let dr = Vector6::new(
            0.004 * a.cos(),
            0.004 * a.sin(),
            0.002,
            0.001 * a.sin(),
            -0.001,
            0.002,
        );
        let l = image_jacobian(&s, &z, f, f);
        let ds = &l * DVector::from_column_slice(dr.as_slice());
        let s1: Vec<Vector2<f64>> = s
            .iter()
            .enumerate()
            .map(|(i, p)| p + Vector2::new(ds[2 * i], ds[2 * i + 1]))
            .collect();
        est.update(&s, &s1, &dr, f, f);
        // Depth changes with the forward motion: Z_dot = -Vz + ... (first order)
        for (i, zi) in z.iter_mut().enumerate() {
            let (x, y) = (s[i].x / f, s[i].y / f);
            *zi += -dr[2] - *zi * (y * dr[3] - x * dr[4]);
        }
        s = s1;
    }
    for (e, t) in est.depths().iter().zip(&z) {
        assert!((e - t).abs() / t < 0.03, "estimate {e} vs true {t}");
    }
}

#[test]
fn sigma_modification_bounds_the_parameter_drift() {
    let drift = |sigma: f64| {
        let gains = robust::Gains {
            sigma,
            ..robust::Gains::default()
        };
        let mut c = robust::Robust::new(model(), gains);
        let theta0 = *c.theta();
        let q = Vector6::from(IK_SEED);
        vservo::control::Controller::reset(&mut c, &q);
        let desired = square(0.0);
        let feats: Vec<Feature> = square(5.0)
            .into_iter()
            .map(|px| Feature { px, lost: false })
            .collect();
        // A persistent disturbance: the arm keeps moving although the reference does not.
        for k in 0..4000 {
            let qd =
                Vector6::new(0.05, -0.05, 0.05, 0.1, -0.1, 0.1) * (k as f64 * 0.01).sin().signum();
            vservo::control::Controller::step(
                &mut c,
                &ControlInput {
                    features: &feats,
                    new_frame: k % 33 == 0,
                    desired: &desired,
                    q,
                    qd,
                    dt: 1e-3,
                },
            );
        }
        (c.theta() - theta0).norm()
    };
    let (free, modified) = (drift(0.0), drift(20.0));
    assert!(free > 0.0);
    assert!(
        modified < 0.5 * free,
        "sigma-modification should bound drift: {modified} vs {free}"
    );
}

#[test]
fn every_controller_makes_a_controlled_stop_when_a_feature_is_lost() {
    for kind in Kind::ALL {
        let robot = Robot::puma560();
        let q0 = Vector6::from(IK_SEED);
        let mut arm = Arm::new(robot.clone(), q0);
        arm.state.qd = Vector6::new(0.3, -0.2, 0.3, 0.5, -0.5, 0.5);
        let mut c = kind.build(model());
        c.reset(&q0);
        let desired = square(0.0);
        let mut feats: Vec<Feature> = square(60.0)
            .into_iter()
            .map(|px| Feature { px, lost: false })
            .collect();
        feats[2].lost = true;
        let limit = arm.drives.stall_torque();
        let mut q_at_stop = None;
        for k in 0..2000 {
            let out = c.step(&ControlInput {
                features: &feats,
                new_frame: k % 33 == 0,
                desired: &desired,
                q: arm.state.q,
                qd: arm.state.qd,
                dt: 1e-3,
            });
            assert!(out.stopped, "{kind}: not stopped");
            for i in 0..6 {
                assert!(
                    out.tau[i].abs() <= limit[i] + 1e-9,
                    "{kind}: runaway torque on joint {}",
                    i + 1
                );
            }
            q_at_stop.get_or_insert(arm.state.q);
            if k == 5 {
                // The features come back: a stop stays latched.
                feats[2].lost = false;
            }
            let duty = arm
                .drives
                .duty(&arm.drives.torque_to_volts(&arm.state.qd, &out.tau));
            arm.step(1e-3, &Drive::Duty(duty));
        }
        assert!(
            arm.state.qd.amax() < 1e-2,
            "{kind}: still moving {:?}",
            arm.state.qd
        );
        assert!(
            (arm.state.q - q_at_stop.unwrap()).amax() < 0.05,
            "{kind}: drifted from where it stopped"
        );
    }
}

/// 2 px of feature error along the weakest and along the strongest direction of J_img at
/// the planar-translation goal: the fastest joint speed the P law asks for (rad/s).
fn speeds(mu: f64) -> (f64, f64) {
    let s = vservo::scenario::Scenario::load("planar-translation").unwrap();
    let robot = Robot::puma560();
    let w = vservo::scenario::world::World::new(&s, &robot).unwrap();
    let model = VisualModel::new(
        robot,
        w.camera,
        w.desired_depths.clone(),
        DepthSource::Desired,
    );
    let l = model.image_jacobian_at(
        vservo::control::JacobianAt::Desired,
        &w.desired_px,
        &w.desired_px,
    );
    let svd = l.clone().svd(true, false);
    let u = svd.u.unwrap();
    let along = |i: usize| {
        let e = u.column(i) * 2.0;
        vservo::control::proportional::joint_velocity_from_twist(
            &model,
            &l,
            3.0,
            &e,
            &w.q_desired,
            mu,
        )
        .amax()
    };
    (
        along(svd.singular_values.imin()),
        along(svd.singular_values.imax()),
    )
}

#[test]
fn damping_keeps_errors_the_image_hardly_sees_from_moving_the_arm() {
    let (weak, strong) = speeds(0.0);
    // Undamped, 2 px along the weakest direction asks for deg/s of joint motion.
    assert!(weak > 5f64.to_radians(), "{} deg/s", weak.to_degrees());
    let (weak_d, strong_d) = speeds(30.0);
    assert!(weak_d < weak / 3.0, "{weak_d} vs {weak}");
    // The directions the image sees well are solved as before.
    assert!(
        (strong_d - strong).abs() < 1e-3 * strong,
        "{strong_d} vs {strong}"
    );
}
