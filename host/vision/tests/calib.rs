//! Camera calibration (docs/reference.md §3) on synthetic data with known intrinsics.

use nalgebra::{Vector2, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};
use vservo_vision::calib::{
    checkerboard, dlt, intrinsics, reprojection_rms, rotation_from_vector, zhang, Camera,
};
use vservo_vision::synth::render_checkerboard;

/// DLT + LM recovers the focal lengths to 0.5 % from 60 non-coplanar points with 0.5 px noise.
#[test]
fn dlt_recovers_intrinsics_from_noisy_correspondences() {
    let truth = Camera {
        k: intrinsics(1135.0, 1150.0, 0.0, 320.0, 240.0),
        r: rotation_from_vector(&Vector3::new(0.2, -0.3, 0.1)),
        t: Vector3::new(-0.1, 0.05, 1.0),
    };
    let noise = Normal::new(0.0, 0.5).unwrap();
    for seed in 0..5 {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        // a 40 cm calibration cage, like two orthogonal checkerboards
        let world: Vec<Vector3<f64>> = (0..60)
            .map(|_| {
                Vector3::new(
                    rng.random_range(-0.2..0.2),
                    rng.random_range(-0.2..0.2),
                    rng.random_range(-0.2..0.2),
                )
            })
            .collect();
        let image: Vec<Vector2<f64>> = world
            .iter()
            .map(|p| {
                truth.project(p).unwrap()
                    + Vector2::new(noise.sample(&mut rng), noise.sample(&mut rng))
            })
            .collect();
        let cam = dlt::calibrate(&world, &image).unwrap();
        let (efx, efy) = (
            (cam.fx() / truth.fx() - 1.0).abs(),
            (cam.fy() / truth.fy() - 1.0).abs(),
        );
        eprintln!(
            "seed {seed}: fx {:.1} fy {:.1} u0 {:.1} v0 {:.1} skew {:.2} rms {:.3}",
            cam.fx(),
            cam.fy(),
            cam.u0(),
            cam.v0(),
            cam.skew(),
            reprojection_rms(&cam, &world, &image)
        );
        assert!(efx < 0.005 && efy < 0.005, "focal error {efx} {efy}");
        // the principal point trades off against the pose: a few pixels, ~0.5 deg, ~1 cm
        assert!((cam.u0() - 320.0).abs() < 10.0 && (cam.v0() - 240.0).abs() < 10.0);
        assert!(
            (cam.r - truth.r).norm() < 0.02,
            "R error {}",
            (cam.r - truth.r).norm()
        );
        assert!(
            (cam.t - truth.t).norm() < 0.02,
            "t error {}",
            (cam.t - truth.t).norm()
        );
        // the refined RMS is about the noise level (0.5 px per axis -> ~0.7 px)
        let rms = reprojection_rms(&cam, &world, &image);
        assert!(rms < 0.8 && rms > 0.4, "rms {rms}");
    }
}

/// Rendered checkerboards (7x7 inner corners, 2.75 cm squares, as the reference): detection,
/// sub-pixel corners and Zhang's method recover the intrinsics.
#[test]
fn checkerboard_calibration_on_rendered_images() {
    let k = intrinsics(700.0, 690.0, 0.0, 322.0, 236.0);
    let (cols, rows, square) = (7, 7, 2.75);
    let centre = Vector3::new(3.0 * square, 3.0 * square, 0.0);
    let poses = [
        (0.35, -0.2, 0.05),
        (-0.3, 0.3, -0.1),
        (0.1, 0.45, 0.2),
        (-0.4, -0.25, 0.3),
        (0.25, 0.2, -0.25),
    ];
    let mut views = Vec::new();
    for (i, &(a, b, c)) in poses.iter().enumerate() {
        let r = rotation_from_vector(&Vector3::new(a, b, c));
        // board centre 60 cm in front of the camera
        let t = Vector3::new(1.0, -0.5, 60.0) - r * centre;
        let img = render_checkerboard(&k, &r, &t, cols, rows, square, 640, 480, 3);
        let corners =
            checkerboard::detect(&img, cols, rows).unwrap_or_else(|e| panic!("view {i}: {e}"));
        // every detected corner is within 0.3 px of the true projection of some grid corner
        let truth: Vec<Vector2<f64>> = (0..cols * rows)
            .map(|j| {
                vservo_vision::calib::project(
                    &k,
                    &r,
                    &t,
                    &Vector3::new((j % cols) as f64 * square, (j / cols) as f64 * square, 0.0),
                )
                .unwrap()
            })
            .collect();
        let worst = corners
            .iter()
            .map(|c| {
                truth
                    .iter()
                    .map(|t| (t - c).norm())
                    .fold(f64::MAX, f64::min)
            })
            .fold(0.0, f64::max);
        assert!(worst < 0.3, "view {i}: corner error {worst} px");
        let plane = (0..cols * rows)
            .map(|j| Vector2::new((j % cols) as f64 * square, (j / cols) as f64 * square))
            .collect();
        views.push(zhang::View {
            plane,
            image: corners,
        });
    }
    let cal = zhang::calibrate(&views).unwrap();
    let c = cal.cameras[0];
    eprintln!(
        "fx {:.2} fy {:.2} u0 {:.2} v0 {:.2} skew {:.3} rms {:.3}",
        c.fx(),
        c.fy(),
        c.u0(),
        c.v0(),
        c.skew(),
        cal.rms
    );
    assert!((c.fx() / 700.0 - 1.0).abs() < 0.01 && (c.fy() / 690.0 - 1.0).abs() < 0.01);
    assert!((c.u0() - 322.0).abs() < 4.0 && (c.v0() - 236.0).abs() < 4.0);
    assert!(cal.rms < 0.2, "rms {}", cal.rms);
}

#[test]
fn a_blank_image_is_a_clear_error() {
    let img = vservo_vision::GreyImage::new(200, 100, 128.0);
    let err = checkerboard::detect(&img, 7, 7).unwrap_err().to_string();
    assert!(err.contains("found 0 checkerboard corners"), "{err}");
}
