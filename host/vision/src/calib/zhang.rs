//! Zhang's planar calibration (Zhang 2000): a homography per view of a plane, the closed-form
//! intrinsics from the image of the absolute conic, per-view extrinsics, and a joint
//! Levenberg-Marquardt refinement of all reprojection errors over the intrinsics, OpenCV's
//! five distortion coefficients ([`Distortion`]) and every view's pose. The closed form
//! assumes a pinhole; the distortion starts at zero and the refinement finds it, as in
//! Zhang's paper (§3.3) and OpenCV's `calibrateCamera`. Needs >= 3 views in general position
//! (the reference calibrated from a checkerboard of 49 corners).
//!
//! The refinement uses the crate's own [`lm`] rather than the `levenberg-marquardt` crate:
//! that crate is built on nalgebra 0.34 and this one on 0.35, so it would bring in a second
//! nalgebra and a conversion at every call.

use nalgebra::{DMatrix, DVector, Matrix3, Vector2, Vector3};

use super::dlt::smallest_right_singular_vector;
use super::{
    intrinsics, lm, nearest_rotation, normalise_2d, rotation_from_vector, rotation_to_vector,
    Camera, Distortion,
};
use crate::VisionError;

/// One view of the plane: plane points (X, Y) (Z = 0) and their pixels.
#[derive(Debug, Clone)]
pub struct View {
    /// Points on the plane, world units.
    pub plane: Vec<Vector2<f64>>,
    /// Their detected pixels.
    pub image: Vec<Vector2<f64>>,
}

impl View {
    /// Whether the board's X axis (its first `cols` corners, a row of the board) runs more
    /// down the image than across it: a board counted as `cols` x `rows` that is in fact
    /// `rows` x `cols` shows this in most views. False with fewer than `cols` corners.
    pub fn x_axis_runs_down(&self, cols: usize) -> bool {
        if cols == 0 || self.image.len() < cols {
            return false;
        }
        let x = self.image[cols - 1] - self.image[0];
        x.y.abs() > x.x.abs()
    }
}

/// Result of a planar calibration.
#[derive(Debug, Clone)]
pub struct PlanarCalibration {
    /// Intrinsics and each view's pose, in the order of the views.
    pub cameras: Vec<Camera>,
    /// Lens distortion (shared by all views).
    pub distortion: Distortion,
    /// RMS reprojection error over all views, pixels.
    pub rms: f64,
}

/// Pixel of plane point `q` (Z = 0) seen by `cam` through `d`; None behind the camera.
pub fn project_distorted(cam: &Camera, d: &Distortion, q: &Vector2<f64>) -> Option<Vector2<f64>> {
    let pc = cam.r * Vector3::new(q.x, q.y, 0.0) + cam.t;
    (pc.z > 1e-12).then(|| d.pixel(&cam.k, Vector2::new(pc.x / pc.z, pc.y / pc.z)))
}

/// RMS reprojection error (px) of one view through `d`.
pub fn view_rms(cam: &Camera, d: &Distortion, view: &View) -> f64 {
    if view.plane.is_empty() {
        return 0.0;
    }
    let sum: f64 = view
        .plane
        .iter()
        .zip(&view.image)
        .map(|(q, m)| project_distorted(cam, d, q).map_or(1e12, |p| (p - m).norm_squared()))
        .sum();
    (sum / view.plane.len() as f64).sqrt()
}

/// Homography `image ~ H (X, Y, 1)` from >= 4 correspondences (normalised DLT).
pub fn homography(
    plane: &[Vector2<f64>],
    image: &[Vector2<f64>],
) -> Result<Matrix3<f64>, VisionError> {
    let n = plane.len();
    if n < 4 || image.len() != n {
        return Err(VisionError::Calibration(format!(
            "a homography needs >= 4 point pairs, got {n}"
        )));
    }
    let ta = normalise_2d(plane);
    let tb = normalise_2d(image);
    let mut a = DMatrix::zeros(2 * n, 9);
    for (i, (p, m)) in plane.iter().zip(image).enumerate() {
        let x = ta * p.push(1.0);
        let y = tb * m.push(1.0);
        let (x, y_, u, v) = (x.x, x.y, y.x, y.y);
        let r0 = [x, y_, 1.0, 0.0, 0.0, 0.0, -u * x, -u * y_, -u];
        let r1 = [0.0, 0.0, 0.0, x, y_, 1.0, -v * x, -v * y_, -v];
        for c in 0..9 {
            a[(2 * i, c)] = r0[c];
            a[(2 * i + 1, c)] = r1[c];
        }
    }
    let h = smallest_right_singular_vector(&a);
    let hn = Matrix3::from_row_slice(h.as_slice());
    let h = tb.try_inverse().expect("invertible") * hn * ta;
    Ok(h / h[(2, 2)])
}

fn v_ij(h: &Matrix3<f64>, i: usize, j: usize) -> [f64; 6] {
    let (hi, hj) = (h.column(i), h.column(j));
    [
        hi[0] * hj[0],
        hi[0] * hj[1] + hi[1] * hj[0],
        hi[1] * hj[1],
        hi[2] * hj[0] + hi[0] * hj[2],
        hi[2] * hj[1] + hi[1] * hj[2],
        hi[2] * hj[2],
    ]
}

/// Closed-form intrinsics from >= 3 homographies.
pub fn intrinsics_from_homographies(hs: &[Matrix3<f64>]) -> Result<Matrix3<f64>, VisionError> {
    if hs.len() < 3 {
        return Err(VisionError::Calibration(format!(
            "Zhang's method needs at least 3 views, got {}",
            hs.len()
        )));
    }
    let mut v = DMatrix::zeros(2 * hs.len(), 6);
    for (k, h) in hs.iter().enumerate() {
        // scale each homography to unit norm so views weigh alike
        let h = h / h.norm();
        let v12 = v_ij(&h, 0, 1);
        let v11 = v_ij(&h, 0, 0);
        let v22 = v_ij(&h, 1, 1);
        for c in 0..6 {
            v[(2 * k, c)] = v12[c];
            v[(2 * k + 1, c)] = v11[c] - v22[c];
        }
    }
    let b = smallest_right_singular_vector(&v);
    let b = if b[0] < 0.0 { -b } else { b };
    let (b11, b12, b22, b13, b23, b33) = (b[0], b[1], b[2], b[3], b[4], b[5]);
    let den = b11 * b22 - b12 * b12;
    let degenerate = || {
        VisionError::Calibration("the views are degenerate (too similar or fronto-parallel); tilt the board differently between images".into())
    };
    if den.abs() < 1e-300 || b11.abs() < 1e-300 {
        return Err(degenerate());
    }
    let v0 = (b12 * b13 - b11 * b23) / den;
    let lambda = b33 - (b13 * b13 + v0 * (b12 * b13 - b11 * b23)) / b11;
    if lambda / b11 <= 0.0 || lambda * b11 / den <= 0.0 {
        return Err(degenerate());
    }
    let alpha = (lambda / b11).sqrt();
    let beta = (lambda * b11 / den).sqrt();
    let gamma = -b12 * alpha * alpha * beta / lambda;
    let u0 = gamma * v0 / beta - b13 * alpha * alpha / lambda;
    Ok(intrinsics(alpha, beta, gamma, u0, v0))
}

/// Pose of a view from its homography and K.
pub fn extrinsics(k: &Matrix3<f64>, h: &Matrix3<f64>) -> (Matrix3<f64>, Vector3<f64>) {
    let ki = k.try_inverse().expect("K is invertible");
    let (h1, h2, h3) = (ki * h.column(0), ki * h.column(1), ki * h.column(2));
    let mut s = 1.0 / h1.norm();
    // the plane must be in front of the camera
    if (s * h3).z < 0.0 {
        s = -s;
    }
    let r1 = s * h1;
    let r2 = s * h2;
    let r = nearest_rotation(&Matrix3::from_columns(&[r1, r2, r1.cross(&r2)]));
    (r, s * h3)
}

/// Calibrates from >= 3 views: closed form, then joint refinement of the 5 intrinsics, the
/// 5 distortion coefficients and 6 pose parameters per view.
pub fn calibrate(views: &[View]) -> Result<PlanarCalibration, VisionError> {
    calibrate_with(views, true)
}

/// As [`calibrate`]; `distortion` false holds the lens a pinhole (all coefficients 0).
pub fn calibrate_with(views: &[View], distortion: bool) -> Result<PlanarCalibration, VisionError> {
    let hs = views
        .iter()
        .map(|v| homography(&v.plane, &v.image))
        .collect::<Result<Vec<_>, _>>()?;
    let k0 = intrinsics_from_homographies(&hs)?;
    let mut p = vec![k0[(0, 0)], k0[(1, 1)], k0[(0, 1)], k0[(0, 2)], k0[(1, 2)]];
    p.extend_from_slice(&[0.0; 5]);
    for h in &hs {
        let (r, t) = extrinsics(&k0, h);
        let w = rotation_to_vector(&r);
        p.extend_from_slice(&[w.x, w.y, w.z, t.x, t.y, t.z]);
    }
    const POSES: usize = 10;
    let total: usize = views.iter().map(|v| v.plane.len()).sum();
    let lens = |p: &DVector<f64>| {
        if distortion {
            Distortion::from_array([p[5], p[6], p[7], p[8], p[9]])
        } else {
            Distortion::default()
        }
    };
    let unpack = |p: &DVector<f64>| -> Vec<Camera> {
        let k = intrinsics(p[0], p[1], p[2], p[3], p[4]);
        (0..views.len())
            .map(|i| {
                let o = POSES + 6 * i;
                Camera {
                    k,
                    r: rotation_from_vector(&Vector3::new(p[o], p[o + 1], p[o + 2])),
                    t: Vector3::new(p[o + 3], p[o + 4], p[o + 5]),
                }
            })
            .collect()
    };
    let res = |p: &DVector<f64>| {
        let cams = unpack(p);
        let d = lens(p);
        let mut r = DVector::zeros(2 * total);
        let mut i = 0;
        for (cam, view) in cams.iter().zip(views) {
            for (q, m) in view.plane.iter().zip(&view.image) {
                let pr = project_distorted(cam, &d, q).unwrap_or(Vector2::new(1e6, 1e6));
                r[i] = pr.x - m.x;
                r[i + 1] = pr.y - m.y;
                i += 2;
            }
        }
        r
    };
    let (p, cost) = lm::minimise(DVector::from_vec(p), res, 200);
    Ok(PlanarCalibration {
        cameras: unpack(&p),
        distortion: lens(&p),
        rms: (cost / total as f64).sqrt(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_board_row_down_the_image_is_noticed() {
        let across = View {
            plane: vec![Vector2::zeros(); 3],
            image: vec![
                Vector2::new(10.0, 10.0),
                Vector2::new(20.0, 11.0),
                Vector2::new(30.0, 12.0),
            ],
        };
        let down = View {
            plane: across.plane.clone(),
            image: vec![
                Vector2::new(10.0, 10.0),
                Vector2::new(11.0, 20.0),
                Vector2::new(12.0, 30.0),
            ],
        };
        assert!(!across.x_axis_runs_down(3));
        assert!(down.x_axis_runs_down(3));
        assert!(!down.x_axis_runs_down(4), "too few corners");
        assert!(!down.x_axis_runs_down(0));
    }

    #[test]
    fn exact_views_give_the_exact_intrinsics() {
        let k = intrinsics(820.0, 800.0, 0.0, 315.0, 245.0);
        let grid: Vec<_> = (0..42)
            .map(|i| Vector2::new((i % 7) as f64 * 2.75, (i / 7) as f64 * 2.75))
            .collect();
        let views: Vec<View> = [
            (0.2, -0.3, 0.1),
            (-0.35, 0.1, -0.2),
            (0.1, 0.4, 0.3),
            (-0.2, -0.2, 0.0),
        ]
        .iter()
        .map(|&(a, b, c)| {
            let r = rotation_from_vector(&Vector3::new(a, b, c));
            let t = Vector3::new(-8.0, -7.0, 60.0);
            let image = grid
                .iter()
                .map(|q| super::super::project(&k, &r, &t, &Vector3::new(q.x, q.y, 0.0)).unwrap())
                .collect();
            View {
                plane: grid.clone(),
                image,
            }
        })
        .collect();
        let cal = calibrate(&views).unwrap();
        assert!((cal.cameras[0].k - k).norm() < 1e-4, "{}", cal.cameras[0].k);
        assert!(cal.rms < 1e-6);
        assert!(calibrate(&views[..2]).is_err());
    }
}
