//! Drift correction for the template tracker: aligning the current frame with memory cell 1
//! under a rotation + translation, by inverse-compositional Gauss-Newton (Baker & Matthews).
//!
//! Why: the adaptive cells of [3.28] are mostly the last frame's best patch (a = 0.15), so a
//! translation-only match of a rotating target is biased by a fraction of a pixel each frame
//! (the best shift of a slightly rotated patch is the gradient-weighted mean of the rotation's
//! displacement field, zero only for symmetric texture), and the bias accumulates: on the
//! Table 3.1 path the AIS alone drifts by several pixels. Cell 1 never changes, so aligning
//! with it — allowing the rotation the translation-only cells cannot express — removes the
//! drift (the template-update strategy of Matthews, Ishikawa & Baker, 2004). The tracker aligns
//! from both the AIS result and the prediction and keeps the better fit when its NCC is high.

use nalgebra::{Matrix3, Vector3};

use super::image::GreyImage;

/// Cell 1 prepared for inverse-compositional alignment.
#[derive(Debug, Clone)]
pub struct Aligner {
    size: usize,
    /// Zero-mean template, row-major.
    t: Vec<f32>,
    t_norm: f32,
    /// Steepest-descent images `grad T . dW/dp` for p = (theta, tx, ty).
    sd: Vec<[f32; 3]>,
    h_inv: Matrix3<f32>,
}

/// Result of an alignment.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Alignment {
    /// Column of the template centre in the frame.
    pub u: f32,
    /// Row of the template centre.
    pub v: f32,
    /// Rotation of the frame's patch relative to the template, radians.
    pub theta: f32,
    /// Zero-mean NCC between the warped frame patch and the template.
    pub ncc: f32,
}

impl Aligner {
    /// Prepares a `size x size` row-major patch; `None` if it has too little texture.
    pub fn new(patch: &[f32], size: usize) -> Option<Self> {
        let n = size * size;
        let mean = patch.iter().sum::<f32>() / n as f32;
        let t: Vec<f32> = patch.iter().map(|p| p - mean).collect();
        let t_norm = t.iter().map(|x| x * x).sum::<f32>().sqrt();
        let c = (size as f32 - 1.0) / 2.0;
        let at = |x: usize, y: usize| t[y.min(size - 1) * size + x.min(size - 1)];
        let mut sd = Vec::with_capacity(n);
        let mut h = Matrix3::<f32>::zeros();
        for y in 0..size {
            for x in 0..size {
                let gx = 0.5 * (at(x + 1, y) - at(x.saturating_sub(1), y));
                let gy = 0.5 * (at(x, y + 1) - at(x, y.saturating_sub(1)));
                let (px, py) = (x as f32 - c, y as f32 - c);
                let s = [gx * -py + gy * px, gx, gy];
                let sv = Vector3::from(s);
                h += sv * sv.transpose();
                sd.push(s);
            }
        }
        let h_inv = h.try_inverse()?;
        (t_norm > 1.0).then_some(Self {
            size,
            t,
            t_norm,
            sd,
            h_inv,
        })
    }

    /// Aligns from an initial centre and rotation; `None` if it diverges or leaves the frame.
    pub fn align(
        &self,
        frame: &GreyImage,
        u: f32,
        v: f32,
        theta: f32,
        iterations: usize,
    ) -> Option<Alignment> {
        let n = self.size * self.size;
        let c = (self.size as f32 - 1.0) / 2.0;
        let (mut tu, mut tv, mut th) = (u, v, theta);
        let mut warped = vec![0.0f32; n];
        let margin = c * std::f32::consts::SQRT_2 + 2.0;
        let mut ncc = -1.0;
        let mut converged = false;
        for it in 0..=iterations {
            if tu < margin
                || tv < margin
                || tu > frame.width() as f32 - 1.0 - margin
                || tv > frame.height() as f32 - 1.0 - margin
            {
                return None;
            }
            let (cs, sn) = (th.cos(), th.sin());
            for y in 0..self.size {
                for x in 0..self.size {
                    let (px, py) = (x as f32 - c, y as f32 - c);
                    warped[y * self.size + x] =
                        frame.sample(tu + cs * px - sn * py, tv + sn * px + cs * py);
                }
            }
            let mean = warped.iter().sum::<f32>() / n as f32;
            let norm = warped
                .iter()
                .map(|w| (w - mean) * (w - mean))
                .sum::<f32>()
                .sqrt();
            if norm < 1e-3 {
                return None;
            }
            // photometric normalisation: compare zero-mean patches at the template's contrast
            let gain = self.t_norm / norm;
            let mut b = Vector3::<f32>::zeros();
            let mut dot = 0.0;
            for ((&w, &t), sd) in warped.iter().zip(&self.t).zip(&self.sd) {
                let wi = (w - mean) * gain;
                dot += wi * t;
                b += Vector3::from(*sd) * (wi - t);
            }
            ncc = dot / (self.t_norm * self.t_norm);
            if converged || it == iterations {
                break;
            }
            let dp = self.h_inv * b;
            // W(p) <- W(p) o W(dp)^-1: theta -= d_theta, t -= R(theta_new) d_t
            th -= dp[0];
            let (cs, sn) = (th.cos(), th.sin());
            tu -= cs * dp[1] - sn * dp[2];
            tv -= sn * dp[1] + cs * dp[2];
            if !(tu.is_finite() && tv.is_finite() && th.is_finite()) {
                return None;
            }
            // converged: one more pass only to score the final warp
            converged = dp[1].hypot(dp[2]) < 0.01 && dp[0].abs() < 1e-3;
        }
        Some(Alignment {
            u: tu,
            v: tv,
            theta: th,
            ncc,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::vision::synth::{render_target, value_noise};

    #[test]
    fn recovers_rotation_and_subpixel_translation() {
        let tex = value_noise(121, 121, 5);
        let bg = GreyImage::new(200, 200, 128.0);
        let frame0 = render_target(&bg, &tex, 100.0, 100.0, 0.0, 0.0, 0);
        let patch = frame0.crop(88, 88, 25, 25);
        let a = Aligner::new(patch.data(), 25).unwrap();
        let theta = 6f32.to_radians();
        let frame1 = render_target(&bg, &tex, 101.4, 99.3, theta, 0.0, 0);
        let r = a.align(&frame1, 100.0, 100.0, 0.0, 30).unwrap();
        assert!(
            (r.u - 101.4).abs() < 0.05 && (r.v - 99.3).abs() < 0.05,
            "{r:?}"
        );
        assert!((r.theta - theta).abs() < 0.01, "{r:?}");
        assert!(r.ncc > 0.99);
    }
}
