//! Direct linear transform from 3D-2D correspondences [3.5-3.8], decomposition of the 3x4
//! matrix into K, R, t, and Levenberg-Marquardt refinement of the reprojection error.

use nalgebra::{DMatrix, DVector, Matrix3, Matrix3x4, Matrix4, Vector2, Vector3};

use super::{
    intrinsics, lm, nearest_rotation, normalise_2d, rotation_from_vector, rotation_to_vector,
    Camera,
};
use crate::VisionError;

/// Solves for M (||m|| = 1) from >= 6 non-coplanar correspondences: each gives the rows
/// `[X Y Z 1 0 0 0 0 -uX -uY -uZ -u]` and `[0 0 0 0 X Y Z 1 -vX -vY -vZ -v]`, and m is the
/// right singular vector of the smallest singular value. Points are Hartley-normalised first
/// (the unnormalised system is badly conditioned: pixel coordinates ~ 500 times world ones).
pub fn dlt(world: &[Vector3<f64>], image: &[Vector2<f64>]) -> Result<Matrix3x4<f64>, VisionError> {
    let n = world.len();
    if n != image.len() {
        return Err(VisionError::Calibration(format!(
            "{n} world points but {} image points",
            image.len()
        )));
    }
    if n < 6 {
        return Err(VisionError::Calibration(format!(
            "DLT needs at least 6 correspondences, got {n}"
        )));
    }
    check_not_coplanar(world)?;
    let t2 = normalise_2d(image);
    let t3 = normalise_3d(world);
    let mut a = DMatrix::<f64>::zeros(2 * n, 12);
    for (i, (pw, m)) in world.iter().zip(image).enumerate() {
        let x = t3 * pw.push(1.0);
        let (x, y, z) = (x.x / x.w, x.y / x.w, x.z / x.w);
        let q = t2 * m.push(1.0);
        let (u, v) = (q.x / q.z, q.y / q.z);
        let r0 = [x, y, z, 1.0, 0.0, 0.0, 0.0, 0.0, -u * x, -u * y, -u * z, -u];
        let r1 = [0.0, 0.0, 0.0, 0.0, x, y, z, 1.0, -v * x, -v * y, -v * z, -v];
        for c in 0..12 {
            a[(2 * i, c)] = r0[c];
            a[(2 * i + 1, c)] = r1[c];
        }
    }
    let m = smallest_right_singular_vector(&a);
    let mn = Matrix3x4::from_row_slice(m.as_slice());
    let t2inv = t2.try_inverse().expect("normalisation is invertible");
    let mut out = t2inv * mn * t3;
    let norm = out.norm();
    out /= norm;
    Ok(out)
}

/// The right singular vector of the smallest singular value (unit norm).
pub(crate) fn smallest_right_singular_vector(a: &DMatrix<f64>) -> DVector<f64> {
    // The eigenvectors of A^T A are A's right singular vectors; symmetric eigen is robust for
    // any number of rows (nalgebra's thin SVD of a wide matrix lacks the null vector).
    let ata = a.transpose() * a;
    let eig = ata.symmetric_eigen();
    let (k, _) = eig
        .eigenvalues
        .iter()
        .enumerate()
        .min_by(|a, b| a.1.total_cmp(b.1))
        .expect("non-empty");
    eig.eigenvectors.column(k).normalize()
}

fn normalise_3d(pts: &[Vector3<f64>]) -> Matrix4<f64> {
    let n = pts.len() as f64;
    let c = pts.iter().fold(Vector3::zeros(), |a, p| a + p) / n;
    let d = pts.iter().map(|p| (p - c).norm()).sum::<f64>() / n;
    let s = if d > 1e-12 { 3f64.sqrt() / d } else { 1.0 };
    Matrix4::new(
        s,
        0.0,
        0.0,
        -s * c.x,
        0.0,
        s,
        0.0,
        -s * c.y,
        0.0,
        0.0,
        s,
        -s * c.z,
        0.0,
        0.0,
        0.0,
        1.0,
    )
}

fn check_not_coplanar(world: &[Vector3<f64>]) -> Result<(), VisionError> {
    let n = world.len() as f64;
    let c = world.iter().fold(Vector3::zeros(), |a, p| a + p) / n;
    let cov = world
        .iter()
        .fold(Matrix3::zeros(), |a, p| a + (p - c) * (p - c).transpose())
        / n;
    let ev = cov.symmetric_eigenvalues();
    let (min, max) = (ev.min(), ev.max());
    if max <= 0.0 || min < 1e-6 * max {
        return Err(VisionError::Calibration(
            "the 3D points are coplanar (or collinear): DLT needs a non-planar target; use the checkerboard (Zhang) calibration for a plane".into(),
        ));
    }
    Ok(())
}

/// Splits `M = K [R | t]` by RQ decomposition of its left 3x3 block, with K's diagonal
/// positive, `K[2,2] = 1` and det R = +1 (M's overall sign is chosen so that the scene is in
/// front of the camera).
pub fn decompose(m: &Matrix3x4<f64>) -> Camera {
    let mut m = *m;
    if m.fixed_view::<3, 3>(0, 0).determinant() < 0.0 {
        m = -m;
    }
    let a: Matrix3<f64> = m.fixed_view::<3, 3>(0, 0).into_owned();
    let (k_raw, r) = rq(&a);
    let t = k_raw
        .try_inverse()
        .map(|ki| ki * m.column(3))
        .unwrap_or_else(Vector3::zeros);
    let k = k_raw / k_raw[(2, 2)];
    Camera { k, r, t }
}

/// RQ decomposition `A = K R` (K upper triangular with positive diagonal, R orthonormal), via
/// the QR decomposition of the row-reversed, transposed matrix.
pub fn rq(a: &Matrix3<f64>) -> (Matrix3<f64>, Matrix3<f64>) {
    let p = Matrix3::new(0.0, 0.0, 1.0, 0.0, 1.0, 0.0, 1.0, 0.0, 0.0);
    let qr = (p * a).transpose().qr();
    let (q, r) = (qr.q(), qr.r());
    let mut k = p * r.transpose() * p;
    let mut rot = p * q.transpose();
    for i in 0..3 {
        if k[(i, i)] < 0.0 {
            k.column_mut(i).neg_mut();
            rot.row_mut(i).neg_mut();
        }
    }
    (k, rot)
}

/// Refines all 11 parameters (fx, fy, skew, u0, v0, rotation vector, t) by Levenberg-Marquardt
/// on the reprojection error.
pub fn refine(camera: &Camera, world: &[Vector3<f64>], image: &[Vector2<f64>]) -> Camera {
    let w = rotation_to_vector(&camera.r);
    let k = &camera.k;
    let p0 = DVector::from_vec(vec![
        k[(0, 0)],
        k[(1, 1)],
        k[(0, 1)],
        k[(0, 2)],
        k[(1, 2)],
        w.x,
        w.y,
        w.z,
        camera.t.x,
        camera.t.y,
        camera.t.z,
    ]);
    let unpack = |p: &DVector<f64>| Camera {
        k: intrinsics(p[0], p[1], p[2], p[3], p[4]),
        r: rotation_from_vector(&Vector3::new(p[5], p[6], p[7])),
        t: Vector3::new(p[8], p[9], p[10]),
    };
    let res = |p: &DVector<f64>| {
        let cam = unpack(p);
        let mut r = DVector::zeros(2 * world.len());
        for (i, (pw, m)) in world.iter().zip(image).enumerate() {
            let q = cam.project(pw).unwrap_or(Vector2::new(1e6, 1e6));
            r[2 * i] = q.x - m.x;
            r[2 * i + 1] = q.y - m.y;
        }
        r
    };
    let (p, _) = lm::minimise(p0, res, 100);
    let mut cam = unpack(&p);
    cam.r = nearest_rotation(&cam.r);
    cam
}

/// DLT, decomposition and refinement in one call.
pub fn calibrate(world: &[Vector3<f64>], image: &[Vector2<f64>]) -> Result<Camera, VisionError> {
    let m = dlt(world, image)?;
    Ok(refine(&decompose(&m), world, image))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rq_reassembles_and_is_well_formed() {
        let k = intrinsics(800.0, 780.0, 2.0, 320.0, 240.0);
        let r = rotation_from_vector(&Vector3::new(0.3, -0.2, 0.9));
        let (k2, r2) = rq(&(k * r * 3.0));
        assert!((k2 * r2 - k * r * 3.0).norm() < 1e-9);
        assert!(((k2 / k2[(2, 2)]) - k).norm() < 1e-9);
        assert!((r2 - r).norm() < 1e-9);
    }

    #[test]
    fn exact_correspondences_give_the_exact_camera() {
        let cam = Camera {
            k: intrinsics(900.0, 880.0, 0.0, 330.0, 250.0),
            r: rotation_from_vector(&Vector3::new(0.1, 0.4, -0.2)),
            t: Vector3::new(0.05, -0.1, 1.2),
        };
        let world: Vec<_> = (0..12)
            .map(|i| {
                Vector3::new(
                    (i % 3) as f64 * 0.1,
                    ((i / 3) % 2) as f64 * 0.15,
                    (i / 6) as f64 * 0.2 + 0.01 * i as f64,
                )
            })
            .collect();
        let image: Vec<_> = world.iter().map(|p| cam.project(p).unwrap()).collect();
        let m = dlt(&world, &image).unwrap();
        let est = decompose(&m);
        assert!((est.k - cam.k).norm() < 1e-6, "{}", est.k);
        assert!((est.r - cam.r).norm() < 1e-9);
        assert!((est.t - cam.t).norm() < 1e-9);
        let planar: Vec<_> = world.iter().map(|p| Vector3::new(p.x, p.y, 0.0)).collect();
        let err = dlt(&planar, &image).unwrap_err().to_string();
        assert!(err.contains("coplanar"), "{err}");
        assert!(dlt(&world[..5], &image[..5])
            .unwrap_err()
            .to_string()
            .contains("at least 6"));
    }
}
