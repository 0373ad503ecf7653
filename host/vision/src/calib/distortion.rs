//! Brown–Conrady lens distortion with OpenCV's five coefficients (k1, k2, p1, p2, k3), on
//! normalised image coordinates (x, y) = (X / Z, Y / Z):
//!
//! ```text
//! r² = x² + y²,  radial = 1 + k1 r² + k2 r⁴ + k3 r⁶
//! x_d = x radial + 2 p1 x y + p2 (r² + 2 x²)
//! y_d = y radial + p1 (r² + 2 y²) + 2 p2 x y
//! ```
//!
//! then the pixel is `K (x_d, y_d, 1)`. The same definition as OpenCV's `calibrateCamera`, so
//! coefficients carry over between the two. The inverse has no closed form: [`Distortion::undistort`]
//! solves it by Newton's method.

use nalgebra::{Matrix2, Matrix3, Vector2};

/// Radial (k1, k2, k3) and tangential (p1, p2) distortion coefficients; all zero is a pinhole.
#[derive(Debug, Clone, Copy, PartialEq, Default, serde::Serialize, serde::Deserialize)]
pub struct Distortion {
    /// r² radial coefficient.
    pub k1: f64,
    /// r⁴ radial coefficient.
    pub k2: f64,
    /// First tangential coefficient.
    pub p1: f64,
    /// Second tangential coefficient.
    pub p2: f64,
    /// r⁶ radial coefficient.
    pub k3: f64,
}

impl Distortion {
    /// The coefficients in OpenCV's order (k1, k2, p1, p2, k3).
    pub fn to_array(&self) -> [f64; 5] {
        [self.k1, self.k2, self.p1, self.p2, self.k3]
    }

    /// From OpenCV's order (k1, k2, p1, p2, k3).
    pub fn from_array(c: [f64; 5]) -> Distortion {
        Distortion {
            k1: c[0],
            k2: c[1],
            p1: c[2],
            p2: c[3],
            k3: c[4],
        }
    }

    /// No distortion at all (a pinhole).
    pub fn is_zero(&self) -> bool {
        self.to_array().iter().all(|&c| c == 0.0)
    }

    /// Every coefficient finite.
    pub fn is_finite(&self) -> bool {
        self.to_array().iter().all(|c| c.is_finite())
    }

    /// Distorted normalised coordinates of the ideal (pinhole) ones.
    #[inline]
    pub fn distort(&self, p: Vector2<f64>) -> Vector2<f64> {
        let (x, y) = (p.x, p.y);
        let r2 = x * x + y * y;
        let radial = 1.0 + r2 * (self.k1 + r2 * (self.k2 + r2 * self.k3));
        Vector2::new(
            x * radial + 2.0 * self.p1 * x * y + self.p2 * (r2 + 2.0 * x * x),
            y * radial + self.p1 * (r2 + 2.0 * y * y) + 2.0 * self.p2 * x * y,
        )
    }

    /// d(distorted) / d(ideal) at `p`.
    fn jacobian(&self, p: Vector2<f64>) -> Matrix2<f64> {
        let (x, y) = (p.x, p.y);
        let r2 = x * x + y * y;
        let radial = 1.0 + r2 * (self.k1 + r2 * (self.k2 + r2 * self.k3));
        // d radial / d r²
        let dr = self.k1 + r2 * (2.0 * self.k2 + 3.0 * r2 * self.k3);
        Matrix2::new(
            radial + 2.0 * x * x * dr + 2.0 * self.p1 * y + 6.0 * self.p2 * x,
            2.0 * x * y * dr + 2.0 * self.p1 * x + 2.0 * self.p2 * y,
            2.0 * x * y * dr + 2.0 * self.p1 * x + 2.0 * self.p2 * y,
            radial + 2.0 * y * y * dr + 6.0 * self.p1 * y + 2.0 * self.p2 * x,
        )
    }

    /// Ideal normalised coordinates whose distortion is `pd`: Newton's method from `pd`, to
    /// 1e-12. None where it does not converge or the map folds over (past the radius where
    /// the polynomial stops growing, no ideal point maps there uniquely).
    pub fn undistort(&self, pd: Vector2<f64>) -> Option<Vector2<f64>> {
        if self.is_zero() {
            return Some(pd);
        }
        let mut p = pd;
        for _ in 0..30 {
            let e = self.distort(p) - pd;
            if e.norm() < 1e-12 {
                return self.radially_monotonic(p.norm()).then_some(p);
            }
            let step = self.jacobian(p).try_inverse()? * e;
            p -= step;
            if !p.iter().all(|c| c.is_finite()) {
                return None;
            }
        }
        None
    }

    /// The radial map r -> r (1 + k1 r² + k2 r⁴ + k3 r⁶) rises all the way from 0 to `r`
    /// (checked at 16 steps): inside that radius each distorted point has one ideal point.
    fn radially_monotonic(&self, r: f64) -> bool {
        let slope = |r: f64| {
            let r2 = r * r;
            1.0 + r2 * (3.0 * self.k1 + r2 * (5.0 * self.k2 + r2 * 7.0 * self.k3))
        };
        (1..=16).all(|i| slope(r * f64::from(i) / 16.0) > 0.0)
    }

    /// Pixel of an ideal normalised point under intrinsics `k`.
    pub fn pixel(&self, k: &Matrix3<f64>, p: Vector2<f64>) -> Vector2<f64> {
        let d = self.distort(p);
        Vector2::new(
            k[(0, 0)] * d.x + k[(0, 1)] * d.y + k[(0, 2)],
            k[(1, 1)] * d.y + k[(1, 2)],
        )
    }

    /// Ideal normalised point of a (distorted) pixel under intrinsics `k`; None as for
    /// [`Distortion::undistort`] or when K is singular.
    pub fn normalised(&self, k: &Matrix3<f64>, px: Vector2<f64>) -> Option<Vector2<f64>> {
        let (fx, fy, s, u0, v0) = (k[(0, 0)], k[(1, 1)], k[(0, 1)], k[(0, 2)], k[(1, 2)]);
        if fx == 0.0 || fy == 0.0 {
            return None;
        }
        let yd = (px.y - v0) / fy;
        let xd = (px.x - u0 - s * yd) / fx;
        self.undistort(Vector2::new(xd, yd))
    }

    /// The distortion's shift at raw pixel `px` under intrinsics `k`: `px` less the pinhole
    /// pixel of the same ray. None where the model cannot be inverted.
    pub fn shift(&self, k: &Matrix3<f64>, px: Vector2<f64>) -> Option<Vector2<f64>> {
        self.normalised(k, px)
            .map(|p| px - Distortion::default().pixel(k, p))
    }
}

/// Largest difference (px) over the pixel centres of a `width x height` frame between the
/// distortion shifts ([`Distortion::shift`]) of two calibrations (`ka`, `da`) and (`kb`,
/// `db`): how far apart the two would put an undistorted feature. Pixels either cannot invert
/// count as infinitely far apart.
pub fn max_shift_difference(
    (ka, da): (&Matrix3<f64>, &Distortion),
    (kb, db): (&Matrix3<f64>, &Distortion),
    width: u32,
    height: u32,
) -> f64 {
    let mut worst: f64 = 0.0;
    for v in 0..height {
        for u in 0..width {
            let px = Vector2::new(f64::from(u), f64::from(v));
            worst = match (da.shift(ka, px), db.shift(kb, px)) {
                (Some(a), Some(b)) => worst.max((a - b).norm()),
                _ => f64::INFINITY,
            };
        }
    }
    worst
}

/// A camera's lens as the control loop sees it: intrinsics `k` and distortion `d`, mapping the
/// raw pixels the tracker works in to the ideal (pinhole) pixels the controller's image
/// Jacobian is written for, and back (for the tracker's search centres). With zero
/// distortion both maps are the identity.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Lens {
    /// Intrinsic matrix.
    pub k: Matrix3<f64>,
    /// Distortion.
    pub d: Distortion,
}

impl Lens {
    /// A lens of intrinsics `k` and distortion `d`.
    pub fn new(k: Matrix3<f64>, d: Distortion) -> Lens {
        Lens { k, d }
    }

    /// Whether it is a pinhole (the maps are the identity).
    pub fn is_pinhole(&self) -> bool {
        self.d.is_zero()
    }

    /// The ideal pixel of a raw pixel; None where the model cannot be inverted.
    pub fn ideal(&self, raw: Vector2<f64>) -> Option<Vector2<f64>> {
        if self.is_pinhole() {
            return Some(raw);
        }
        self.d
            .normalised(&self.k, raw)
            .map(|p| Distortion::default().pixel(&self.k, p))
    }

    /// The raw pixel of an ideal pixel (where the lens puts that ray).
    pub fn raw(&self, ideal: Vector2<f64>) -> Vector2<f64> {
        if self.is_pinhole() {
            return ideal;
        }
        match Distortion::default().normalised(&self.k, ideal) {
            Some(p) => self.d.pixel(&self.k, p),
            None => ideal,
        }
    }
}

/// Ideal (undistorted) pixels of raw pixels ([`Lens::ideal`] of each): each raw pixel's ideal
/// normalised point, put back through K without distortion. This is what a pinhole controller
/// needs from a tracker that runs on the raw image. None for a pixel the model cannot invert
/// (far outside the frame).
pub fn undistort_points(
    k: &Matrix3<f64>,
    d: &Distortion,
    raw: &[Vector2<f64>],
) -> Vec<Option<Vector2<f64>>> {
    let lens = Lens::new(*k, *d);
    raw.iter().map(|&px| lens.ideal(px)).collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn lens() -> Distortion {
        Distortion::from_array([-0.12, 0.05, 0.001, -0.0008, 0.0])
    }

    #[test]
    fn distortion_matches_opencv_s_formula_at_one_point() {
        // x = 0.3, y = -0.2: r² = 0.13, radial = 1 - 0.12 * 0.13 + 0.05 * 0.0169 = 0.985245
        let d = lens().distort(Vector2::new(0.3, -0.2));
        let xd = 0.3 * 0.985245 + 2.0 * 0.001 * 0.3 * -0.2 - 0.0008 * (0.13 + 2.0 * 0.09);
        let yd = -0.2 * 0.985245 + 0.001 * (0.13 + 2.0 * 0.04) + 2.0 * -0.0008 * 0.3 * -0.2;
        assert!((d.x - xd).abs() < 1e-15 && (d.y - yd).abs() < 1e-15, "{d}");
    }

    #[test]
    fn undistort_inverts_distort_over_a_wide_frame() {
        let l = lens();
        for i in -10..=10 {
            for j in -10..=10 {
                let p = Vector2::new(i as f64 * 0.05, j as f64 * 0.04);
                let q = l.undistort(l.distort(p)).expect("inside the valid radius");
                assert!((q - p).norm() < 1e-10, "{p} -> {q}");
            }
        }
        // the analytic Jacobian is the numeric one
        let p = Vector2::new(0.31, -0.22);
        let h = 1e-7;
        let jn = Matrix2::from_columns(&[
            (l.distort(p + Vector2::new(h, 0.0)) - l.distort(p)) / h,
            (l.distort(p + Vector2::new(0.0, h)) - l.distort(p)) / h,
        ]);
        assert!((l.jacobian(p) - jn).norm() < 1e-5, "{}", l.jacobian(p) - jn);
        // past the fold of a strong barrel there is no inverse, and no wrong answer
        let strong = Distortion::from_array([-0.5, 0.0, 0.0, 0.0, 0.0]);
        assert!(strong.undistort(Vector2::new(2.0, 0.0)).is_none());
    }

    #[test]
    fn undistort_points_gives_the_pinhole_pixels() {
        let k = super::super::intrinsics(800.0, 790.0, 0.0, 321.0, 239.0);
        let l = lens();
        let ideal: Vec<Vector2<f64>> = (0..5)
            .map(|i| Vector2::new(20.0 + 150.0 * i as f64, 30.0 + 100.0 * i as f64))
            .collect();
        let raw: Vec<_> = ideal
            .iter()
            .map(|px| {
                let p = Distortion::default().normalised(&k, *px).unwrap();
                l.pixel(&k, p)
            })
            .collect();
        // the raw pixels are moved (by up to ~20 px at the corner), and come back
        assert!((raw[0] - ideal[0]).norm() > 5.0);
        for (got, want) in undistort_points(&k, &l, &raw).iter().zip(&ideal) {
            assert!((got.unwrap() - want).norm() < 1e-8, "{got:?} {want}");
        }
    }
}
