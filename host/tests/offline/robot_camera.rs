//! Camera, image Jacobian (§5) and system Jacobian [4.20] against the check value and finite
//! differences.

use approx::assert_relative_eq;

use nalgebra::{Isometry3, Point3, Translation3, UnitQuaternion, Vector2, Vector3, Vector6};
use vservo::robot::camera::*;
use vservo::robot::*;

#[test]
fn point_jacobian_matches_the_corke_visp_check_value() {
    let l = point_jacobian(-300.0, -200.0, 2.0, 800.0, 800.0);
    let want = [
        [-400.0, 0.0, -150.0, 75.0, -912.5, -200.0],
        [0.0, -400.0, -100.0, 850.0, -75.0, 300.0],
    ];
    for r in 0..2 {
        for c in 0..6 {
            assert_relative_eq!(l[(r, c)], want[r][c], epsilon = 1e-9);
        }
    }
    let s = image_jacobian(
        &[Vector2::new(-300.0, -200.0), Vector2::new(10.0, 20.0)],
        &[2.0, 1.0],
        800.0,
        800.0,
    );
    assert_eq!(s.shape(), (4, 6));
    assert_relative_eq!(s[(0, 4)], -912.5);
    assert_relative_eq!(s[(2, 0)], -800.0);
}

fn camera() -> Camera {
    Camera {
        intrinsics: Intrinsics::reference_camera(),
        tool_to_camera: Isometry3::from_parts(
            Translation3::new(0.03, -0.02, 0.08),
            UnitQuaternion::from_euler_angles(0.05, -0.1, 0.3),
        ),
    }
}

#[test]
fn system_jacobian_matches_finite_differences_of_projected_features() {
    let robot = Robot::puma560();
    let cam = camera();
    let q = Vector6::new(0.1, 0.7, -2.3, 0.2, -0.6, 0.4);
    let pose = cam.pose(&fkine(&robot, &q));
    // Points in front of the camera at different depths.
    let pts: Vec<Point3<f64>> = [(-0.1, 0.05, 0.9), (0.12, -0.08, 1.1), (0.0, 0.1, 0.7)]
        .iter()
        .map(|&(x, y, z)| pose * Point3::new(x, y, z))
        .collect();
    let feats = |q: &Vector6<f64>| -> Vec<Vector2<f64>> {
        let p = cam.pose(&fkine(&robot, q));
        cam.project_world(&p, &pts)
            .into_iter()
            .map(|x| cam.intrinsics.centred(&x.unwrap()))
            .collect()
    };
    let s = feats(&q);
    let inv = pose.inverse();
    let z: Vec<f64> = pts.iter().map(|p| (inv * p).z).collect();
    let j = system_jacobian(&robot, &cam, &q, &s, &z);
    let h = 1e-6;
    for i in 0..6 {
        let mut qp = q;
        qp[i] += h;
        let mut qm = q;
        qm[i] -= h;
        let (sp, sm) = (feats(&qp), feats(&qm));
        for k in 0..pts.len() {
            let d = (sp[k] - sm[k]) / (2.0 * h);
            assert_relative_eq!(j[(2 * k, i)], d.x, epsilon = 1e-3, max_relative = 1e-5);
            assert_relative_eq!(j[(2 * k + 1, i)], d.y, epsilon = 1e-3, max_relative = 1e-5);
        }
    }
}

#[test]
fn projection_uses_the_intrinsics_and_rejects_points_behind() {
    let k = Intrinsics::reference_camera();
    let p = k.project(&Point3::new(0.1, -0.05, 1.0)).unwrap();
    close!(p, Vector2::new(323.15 + 130.023, 241.26 - 65.0605), 1e-9);
    assert!(k.project(&Point3::new(0.0, 0.0, -1.0)).is_none());
    assert!(k.in_view(&p, 12.0));
    assert!(!k.in_view(&Vector2::new(635.0, 200.0), 12.0));
    let _ = Vector3::<f64>::zeros();
}
