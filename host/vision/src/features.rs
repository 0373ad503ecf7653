//! Low-level image features: Gaussian smoothing, Sobel gradients, Harris corners and sub-pixel
//! corner refinement (used by checkerboard calibration, §3, where the reference picked Harris
//! corners in a window).

use rayon::prelude::*;

use super::image::GreyImage;

/// Separable Gaussian blur with standard deviation `sigma` (kernel radius 3 sigma, border
/// replicated). Rows in parallel; each output is `sum_i k_i x_i` summed in kernel order, so
/// the result does not depend on the thread count.
pub fn gaussian_blur(img: &GreyImage, sigma: f32) -> GreyImage {
    if sigma <= 0.0 || !sigma.is_finite() {
        return img.clone();
    }
    let r = (3.0 * sigma).ceil() as usize;
    let kernel: Vec<f32> = (-(r as isize)..=r as isize)
        .map(|i| (-(i * i) as f32 / (2.0 * sigma * sigma)).exp())
        .collect();
    let ksum: f32 = kernel.iter().sum();
    let kernel: Vec<f32> = kernel.iter().map(|k| k / ksum).collect();
    let (w, h) = (img.width(), img.height());
    if w == 0 || h == 0 {
        return img.clone();
    }
    let src = img.data();
    // Each output is -0.0 + k_0 x_0 + k_1 x_1 + ... in kernel order, accumulated a tap at a
    // time over the whole row: the same sums as one pixel at a time, with the inner loop over
    // the pixels, which the compiler runs several at a time.
    // along rows: the row padded by r replicated pixels each side
    let mut tmp = vec![-0.0f32; w * h];
    tmp.par_chunks_mut(w)
        .enumerate()
        .for_each_init(Vec::new, |padded, (v, out)| {
            let row = &src[v * w..(v + 1) * w];
            padded.clear();
            padded.resize(r, row[0]);
            padded.extend_from_slice(row);
            padded.resize(w + 2 * r, row[w - 1]);
            for (i, k) in kernel.iter().enumerate() {
                for (o, x) in out.iter_mut().zip(&padded[i..i + w]) {
                    *o += k * x;
                }
            }
        });
    // along columns: the kernel's rows of `tmp` (replicated past the borders)
    let mut data = vec![-0.0f32; w * h];
    data.par_chunks_mut(w).enumerate().for_each(|(v, out)| {
        for (i, k) in kernel.iter().enumerate() {
            let y = (v + i).saturating_sub(r).min(h - 1);
            for (o, x) in out.iter_mut().zip(&tmp[y * w..(y + 1) * w]) {
                *o += k * x;
            }
        }
    });
    GreyImage::from_vec(w, h, data).expect("w * h values")
}

/// Sobel gradients of a rectangle of an image, kept with the rectangle's offset so they can be
/// sampled in image coordinates. Scaled by 1/8 so that a unit ramp has gradient 1.
#[derive(Debug, Clone)]
pub struct Gradients {
    u0: isize,
    v0: isize,
    /// d/du of the image.
    pub gx: GreyImage,
    /// d/dv of the image.
    pub gy: GreyImage,
}

impl Gradients {
    /// Gradients of the whole image.
    pub fn new(img: &GreyImage) -> Self {
        Self::over_region(img, 0, 0, img.width(), img.height())
    }

    /// Gradients over the `w x h` rectangle with top-left (u0, v0) (border replicated outside
    /// the image).
    pub fn over_region(img: &GreyImage, u0: isize, v0: isize, w: usize, h: usize) -> Self {
        let p = |u: usize, v: usize, du: isize, dv: isize| {
            img.get_clamped(u0 + u as isize + du, v0 + v as isize + dv)
        };
        let gx = GreyImage::from_fn(w, h, |u, v| {
            (p(u, v, 1, -1) + 2.0 * p(u, v, 1, 0) + p(u, v, 1, 1)
                - p(u, v, -1, -1)
                - 2.0 * p(u, v, -1, 0)
                - p(u, v, -1, 1))
                / 8.0
        });
        let gy = GreyImage::from_fn(w, h, |u, v| {
            (p(u, v, -1, 1) + 2.0 * p(u, v, 0, 1) + p(u, v, 1, 1)
                - p(u, v, -1, -1)
                - 2.0 * p(u, v, 0, -1)
                - p(u, v, 1, -1))
                / 8.0
        });
        Self { u0, v0, gx, gy }
    }

    /// Bilinearly interpolated gradient at image coordinates (u, v).
    #[inline]
    pub fn sample(&self, u: f32, v: f32) -> (f32, f32) {
        let x = u - self.u0 as f32;
        let y = v - self.v0 as f32;
        (self.gx.sample(x, y), self.gy.sample(x, y))
    }
}

/// A detected corner.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Corner {
    /// Column in pixels.
    pub u: f32,
    /// Row in pixels.
    pub v: f32,
    /// Harris response.
    pub response: f32,
}

/// Harris response `det(M) - k trace(M)^2`, M the Gaussian-weighted (`sigma`) structure tensor.
pub fn harris_response(img: &GreyImage, k: f32, sigma: f32) -> GreyImage {
    let g = Gradients::new(img);
    let (w, h) = (img.width(), img.height());
    let xx = GreyImage::from_fn(w, h, |u, v| g.gx.get(u, v) * g.gx.get(u, v));
    let yy = GreyImage::from_fn(w, h, |u, v| g.gy.get(u, v) * g.gy.get(u, v));
    let xy = GreyImage::from_fn(w, h, |u, v| g.gx.get(u, v) * g.gy.get(u, v));
    let (xx, yy, xy) = (
        gaussian_blur(&xx, sigma),
        gaussian_blur(&yy, sigma),
        gaussian_blur(&xy, sigma),
    );
    GreyImage::from_fn(w, h, |u, v| {
        let (a, b, c) = (xx.get(u, v), yy.get(u, v), xy.get(u, v));
        a * b - c * c - k * (a + b) * (a + b)
    })
}

/// Harris corners: local maxima of the response over a `(2 min_distance + 1)^2` neighbourhood,
/// above `rel_threshold` times the strongest response, strongest first, at most `max_corners`.
pub fn harris_corners(
    img: &GreyImage,
    sigma: f32,
    min_distance: usize,
    rel_threshold: f32,
    max_corners: usize,
) -> Vec<Corner> {
    let r = harris_response(img, 0.04, sigma);
    let max = r.data().iter().cloned().fold(0.0f32, f32::max);
    if max <= 0.0 {
        return Vec::new();
    }
    let thr = rel_threshold * max;
    let d = min_distance as isize;
    let (w, h) = (img.width() as isize, img.height() as isize);
    let mut corners = Vec::new();
    for v in 1..h - 1 {
        for u in 1..w - 1 {
            let c = r.get(u as usize, v as usize);
            if c < thr {
                continue;
            }
            let mut is_max = true;
            'n: for dv in -d..=d {
                for du in -d..=d {
                    let (x, y) = (u + du, v + dv);
                    if (du, dv) == (0, 0) || x < 0 || y < 0 || x >= w || y >= h {
                        continue;
                    }
                    let o = r.get(x as usize, y as usize);
                    // ties broken by scan order so a plateau yields one corner
                    if o > c || (o == c && (dv, du) < (0, 0)) {
                        is_max = false;
                        break 'n;
                    }
                }
            }
            if is_max {
                corners.push(Corner {
                    u: u as f32,
                    v: v as f32,
                    response: c,
                });
            }
        }
    }
    corners.sort_by(|a, b| b.response.total_cmp(&a.response));
    corners.truncate(max_corners);
    corners
}

/// Sub-pixel corner refinement (the `cornerSubPix` idea): the corner q is where every image
/// gradient g(p) in the window is orthogonal to p - q, so q solves
/// `(sum g g^T) q = sum g g^T p`, iterated from the initial guess. Returns the refined point,
/// or the guess if the window has no gradient structure.
pub fn refine_corner(
    img: &GreyImage,
    u: f32,
    v: f32,
    half_window: usize,
    iterations: usize,
) -> (f32, f32) {
    let hw = half_window as isize;
    let g = Gradients::over_region(
        img,
        u as isize - hw - 3,
        v as isize - hw - 3,
        2 * half_window + 8,
        2 * half_window + 8,
    );
    let (mut qu, mut qv) = (u, v);
    for _ in 0..iterations {
        let (mut a, mut b, mut c, mut bu, mut bv) = (0.0f64, 0.0f64, 0.0f64, 0.0f64, 0.0f64);
        for dv in -hw..=hw {
            for du in -hw..=hw {
                let (pu, pv) = (qu + du as f32, qv + dv as f32);
                // Gaussian weight de-emphasises the window's rim
                let wgt = (-((du * du + dv * dv) as f32) / (0.5 * (hw * hw) as f32 + 1.0)).exp();
                let (gx, gy) = g.sample(pu, pv);
                let (gx, gy) = (f64::from(gx * wgt.sqrt()), f64::from(gy * wgt.sqrt()));
                a += gx * gx;
                b += gx * gy;
                c += gy * gy;
                bu += gx * gx * f64::from(pu) + gx * gy * f64::from(pv);
                bv += gx * gy * f64::from(pu) + gy * gy * f64::from(pv);
            }
        }
        let det = a * c - b * b;
        if det.abs() < 1e-9 * (a + c).powi(2).max(1e-12) {
            break;
        }
        let nu = ((c * bu - b * bv) / det) as f32;
        let nv = ((a * bv - b * bu) / det) as f32;
        // a refinement that jumps out of the window is rejected
        if (nu - u).abs() > half_window as f32 || (nv - v).abs() > half_window as f32 {
            return (u, v);
        }
        let step = (nu - qu).hypot(nv - qv);
        qu = nu;
        qv = nv;
        if step < 1e-3 {
            break;
        }
    }
    (qu, qv)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The blur as first written, one clamped read per tap: the reference the fast one must
    /// equal bit for bit.
    fn blur_per_pixel(img: &GreyImage, sigma: f32) -> GreyImage {
        let r = (3.0 * sigma).ceil() as isize;
        let kernel: Vec<f32> = (-r..=r)
            .map(|i| (-(i * i) as f32 / (2.0 * sigma * sigma)).exp())
            .collect();
        let ksum: f32 = kernel.iter().sum();
        let kernel: Vec<f32> = kernel.iter().map(|k| k / ksum).collect();
        let (w, h) = (img.width(), img.height());
        let tap = |i: usize| i as isize - r;
        let tmp = GreyImage::from_fn(w, h, |u, v| {
            let taps = kernel.iter().enumerate();
            taps.map(|(i, k)| k * img.get_clamped(u as isize + tap(i), v as isize))
                .sum()
        });
        GreyImage::from_fn(w, h, |u, v| {
            let taps = kernel.iter().enumerate();
            taps.map(|(i, k)| k * tmp.get_clamped(u as isize, v as isize + tap(i)))
                .sum()
        })
    }

    #[test]
    fn the_blur_equals_its_per_pixel_form_bit_for_bit() {
        let img = crate::synth::value_noise(37, 23, 5);
        for sigma in [0.3, 0.5, 1.0, 2.0, 9.0] {
            let fast = gaussian_blur(&img, sigma);
            let slow = blur_per_pixel(&img, sigma);
            assert!(
                fast.data()
                    .iter()
                    .zip(slow.data())
                    .all(|(a, b)| a.to_bits() == b.to_bits()),
                "sigma {sigma}"
            );
        }
        // a one-pixel image and a kernel wider than the image
        let dot = GreyImage::from_fn(1, 1, |_, _| 7.0);
        assert_eq!(gaussian_blur(&dot, 3.0), blur_per_pixel(&dot, 3.0));
        assert!((gaussian_blur(&dot, 3.0).get(0, 0) - 7.0).abs() < 1e-5);
    }

    #[test]
    fn sobel_of_a_ramp_is_its_slope() {
        let img = GreyImage::from_fn(10, 10, |u, v| 3.0 * u as f32 - 2.0 * v as f32);
        let g = Gradients::new(&img);
        assert!((g.gx.get(5, 5) - 3.0).abs() < 1e-5);
        assert!((g.gy.get(5, 5) + 2.0).abs() < 1e-5);
    }

    #[test]
    fn harris_finds_the_corner_of_a_square_and_refinement_is_subpixel() {
        // A bright square whose top-left corner is at (20.3, 15.6) in continuous coordinates
        // (pixel centres at integers), rendered with area coverage.
        let (cu, cv) = (20.3f32, 15.6f32);
        let img = GreyImage::from_fn(50, 40, |u, v| {
            let cov = |p: f32, e: f32| (p + 0.5 - e).clamp(0.0, 1.0);
            50.0 + 150.0 * cov(u as f32, cu) * cov(v as f32, cv)
        });
        let corners = harris_corners(&img, 1.5, 5, 0.1, 10);
        assert_eq!(corners.len(), 1, "{corners:?}");
        let c = corners[0];
        assert!((c.u - cu).abs() <= 2.0 && (c.v - cv).abs() <= 2.0, "{c:?}");
        let (ru, rv) = refine_corner(&img, c.u, c.v, 5, 20);
        assert!((ru - cu).abs() < 0.4 && (rv - cv).abs() < 0.4, "{ru} {rv}");
    }
}
