//! The contour representation of a feature (docs/reference.md §4): 12 control points on a circle
//! (radius 20 px in the reference, a ball tracked through clutter).
//!
//! The reference does not define a contour affinity; this one is chosen here and documented:
//!
//! - the *antigen* at a centre c is the 12-vector `g_j = grad I(c + r n_j) . n_j`, the image
//!   gradient (Sobel, bilinearly sampled) projected on the outward normal `n_j` of control
//!   point j. It keeps the edge polarity (a dark ball on a light background gives all
//!   positive g_j), and ignores gradient along the contour, which is what clutter mostly adds;
//! - the affinity between a memory cell x and an antigen Y is
//!   `f = clamp(<x, Y> / max(|x|^2, |Y|^2), 0, 1)`: 1 only for Y = x, `cos(x, Y)` times the
//!   ratio of the smaller to the larger edge strength otherwise. So a contour in the wrong place
//!   (random gradients, cos ~ 0), of the wrong polarity (cos < 0) or much weaker/stronger than
//!   remembered (ratio << 1) all score low, and partial occlusion of k points lowers f by about
//!   k/12 rather than destroying it;
//! - somatic mutation [3.28] blends the vectors linearly.

use super::features::Gradients;

/// Number of control points.
pub const CONTROL_POINTS: usize = 12;

/// The 12 normal-gradient responses of a contour at one centre.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ContourVector(pub [f32; CONTROL_POINTS]);

/// Unit outward normals of the control points, at angles 2 pi j / 12.
pub fn normals() -> [(f32, f32); CONTROL_POINTS] {
    std::array::from_fn(|j| {
        let a = std::f32::consts::TAU * j as f32 / CONTROL_POINTS as f32;
        (a.cos(), a.sin())
    })
}

impl ContourVector {
    /// The antigen at centre (u, v) for a circle of `radius`, from gradients covering it.
    pub fn at(g: &Gradients, u: f32, v: f32, radius: f32) -> Self {
        let n = normals();
        ContourVector(std::array::from_fn(|j| {
            let (nx, ny) = n[j];
            let (gx, gy) = g.sample(u + radius * nx, v + radius * ny);
            gx * nx + gy * ny
        }))
    }

    /// The affinity f in [0, 1] described in the module documentation.
    pub fn affinity(&self, other: &ContourVector) -> f32 {
        let dot: f32 = self.0.iter().zip(&other.0).map(|(a, b)| a * b).sum();
        let na: f32 = self.0.iter().map(|a| a * a).sum();
        let nb: f32 = other.0.iter().map(|b| b * b).sum();
        let denom = na.max(nb);
        if denom <= 1e-6 {
            return 0.0;
        }
        (dot / denom).clamp(0.0, 1.0)
    }

    /// Somatic mutation [3.28]: `a self + (1 - a) other`.
    pub fn blend(&self, other: &ContourVector, a: f32) -> ContourVector {
        ContourVector(std::array::from_fn(|j| {
            a * self.0[j] + (1.0 - a) * other.0[j]
        }))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::image::GreyImage;

    fn disc(cu: f32, cv: f32, r: f32) -> GreyImage {
        GreyImage::from_fn(100, 100, |u, v| {
            let d = (u as f32 - cu).hypot(v as f32 - cv);
            // dark disc on a light background, 1-px soft edge
            200.0 - 150.0 * (r + 0.5 - d).clamp(0.0, 1.0)
        })
    }

    #[test]
    fn a_disc_matches_itself_and_not_a_shifted_or_inverted_disc() {
        let img = disc(50.0, 50.0, 20.0);
        let g = Gradients::new(&img);
        let x = ContourVector::at(&g, 50.0, 50.0, 20.0);
        // dark inside, light outside: gradient points outward, every g_j positive
        assert!(x.0.iter().all(|&gj| gj > 10.0), "{x:?}");
        assert!((x.affinity(&x) - 1.0).abs() < 1e-6);
        let shifted = ContourVector::at(&g, 56.0, 50.0, 20.0);
        assert!(x.affinity(&shifted) < 0.5, "{}", x.affinity(&shifted));
        let inverted = ContourVector(x.0.map(|a| -a));
        assert_eq!(x.affinity(&inverted), 0.0);
        let weak = ContourVector(x.0.map(|a| 0.25 * a));
        assert!((x.affinity(&weak) - 0.25).abs() < 1e-5);
    }
}
