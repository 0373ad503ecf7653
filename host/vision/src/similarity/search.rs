//! Exhaustive NCC template search over a region (the reference for `cv::matchTemplate`).

use super::ncc::{ncc_many, window_inv_norm, NccTemplate};
use crate::image::GreyImage;
use crate::integral::Integral;

/// Result of an exhaustive template search.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Match {
    /// Centre of the best window (integer pixels).
    pub u: usize,
    /// Centre row of the best window.
    pub v: usize,
    /// Its zero-mean NCC in [-1, 1].
    pub ncc: f32,
}

/// Exhaustive zero-mean NCC of `template` at every placement inside the `roi x roi` region
/// with top-left (u0, v0) (the comparison for `cv::matchTemplate(TM_CCOEFF_NORMED)`). The
/// region is clipped to the image; `None` if the template does not fit.
pub fn ncc_search(
    img: &GreyImage,
    template: &NccTemplate,
    u0: usize,
    v0: usize,
    roi: usize,
) -> Option<Match> {
    let s = template.size();
    let ii = Integral::over_region(img, u0 as isize, v0 as isize, roi, roi);
    let u1 = (u0 + roi).min(img.width());
    let v1 = (v0 + roi).min(img.height());
    if u1 < u0 + s || v1 < v0 + s {
        return None;
    }
    let mut best: Option<Match> = None;
    for v in v0..=v1 - s {
        for u in u0..=u1 - s {
            let (x, y) = (u as isize, v as isize);
            let inv = window_inv_norm(&ii, x, y, s);
            let mut c = [0.0f32];
            // the single-template case of the tracker's kernel (AVX-512 where available)
            ncc_many(&[template], img, x, y, inv, &mut c);
            let c = c[0];
            if best.is_none_or(|b| c > b.ncc) {
                best = Some(Match {
                    u: u + s / 2,
                    v: v + s / 2,
                    ncc: c,
                });
            }
        }
    }
    best
}
