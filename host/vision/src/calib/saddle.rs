//! Checkerboard corner candidates as saddle points of the smoothed image: where two dark and
//! two light squares meet, the grey level curves up along one diagonal and down along the
//! other, so the Hessian's determinant is strongly negative. The response `-det H =
//! Ixy² - Ixx Iyy` peaks exactly at the junction whatever the blur (by the junction's point
//! symmetry), unlike Harris's, which at a blurred X-junction splits into four peaks a couple
//! of pixels off the centre. Straight edges (det H ≈ 0) and blobs (det H > 0) give nothing.

use nalgebra::Vector2;

use crate::features::gaussian_blur;
use crate::image::GreyImage;

/// A saddle point and its response.
#[derive(Debug, Clone, Copy)]
pub struct Saddle {
    /// Position (px), refined to sub-pixel by a quadratic fit of the response.
    pub p: Vector2<f64>,
    /// `-det H` at the peak.
    pub response: f32,
}

/// Local maxima of `-det H` of `img` smoothed by `sigma`, over `(2 min_distance + 1)²`
/// neighbourhoods, above `rel_threshold` times the strongest, strongest first, at most `max`.
pub fn saddle_points(
    img: &GreyImage,
    sigma: f32,
    min_distance: usize,
    rel_threshold: f32,
    max: usize,
) -> Vec<Saddle> {
    let (w, h) = (img.width(), img.height());
    if w < 5 || h < 5 {
        return Vec::new();
    }
    let s = gaussian_blur(img, sigma);
    let resp = GreyImage::from_fn(w, h, |u, v| {
        if u == 0 || v == 0 || u + 1 >= w || v + 1 >= h {
            return 0.0;
        }
        let c = s.get(u, v);
        let ixx = s.get(u + 1, v) - 2.0 * c + s.get(u - 1, v);
        let iyy = s.get(u, v + 1) - 2.0 * c + s.get(u, v - 1);
        let ixy = 0.25
            * (s.get(u + 1, v + 1) - s.get(u + 1, v - 1) - s.get(u - 1, v + 1)
                + s.get(u - 1, v - 1));
        (ixy * ixy - ixx * iyy).max(0.0)
    });
    let top = resp.data().iter().copied().fold(0.0f32, f32::max);
    if top <= 0.0 {
        return Vec::new();
    }
    let thr = rel_threshold * top;
    let md = min_distance.max(1);
    let mut out = Vec::new();
    for v in md..h.saturating_sub(md) {
        for u in md..w.saturating_sub(md) {
            let r = resp.get(u, v);
            if r < thr {
                continue;
            }
            let mut is_max = true;
            'nb: for b in v - md..=v + md {
                for a in u - md..=u + md {
                    let q = resp.get(a, b);
                    // ties go to the first in raster order
                    if q > r || (q == r && (b, a) < (v, u)) {
                        is_max = false;
                        break 'nb;
                    }
                }
            }
            if !is_max {
                continue;
            }
            // quadratic peak along each axis, at most half a pixel
            let peak = |m: f32, c: f32, p: f32| {
                let d = m - 2.0 * c + p;
                if d < 0.0 {
                    (0.5 * (m - p) / d).clamp(-0.5, 0.5)
                } else {
                    0.0
                }
            };
            let du = peak(resp.get(u - 1, v), r, resp.get(u + 1, v));
            let dv = peak(resp.get(u, v - 1), r, resp.get(u, v + 1));
            out.push(Saddle {
                p: Vector2::new(u as f64 + f64::from(du), v as f64 + f64::from(dv)),
                response: r,
            });
        }
    }
    out.sort_by(|a, b| b.response.total_cmp(&a.response));
    out.truncate(max);
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A blurred X-junction's saddle is at its centre; Harris's peaks are not.
    #[test]
    fn the_saddle_of_a_blurred_junction_is_its_centre() {
        let (cu, cv) = (40.3f32, 37.6f32);
        let sharp = GreyImage::from_fn(80, 80, |u, v| {
            if ((u as f32 - cu) > 0.0) == ((v as f32 - cv) > 0.0) {
                30.0
            } else {
                220.0
            }
        });
        let img = gaussian_blur(&sharp, 2.0);
        let s = saddle_points(&img, 1.5, 3, 0.1, 10);
        assert_eq!(s.len(), 1, "{s:?}");
        // the sharp junction sits between pixels: u in (40, 41), v in (37, 38)
        assert!(
            (s[0].p.x - 40.5).abs() <= 0.5 && (s[0].p.y - 37.5).abs() <= 0.5,
            "{s:?}"
        );
        // an edge alone has no saddle
        let edge = GreyImage::from_fn(80, 80, |u, _| if u < 40 { 30.0 } else { 220.0 });
        assert!(saddle_points(&gaussian_blur(&edge, 2.0), 1.5, 3, 0.1, 10).is_empty());
    }
}
