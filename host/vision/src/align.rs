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
    /// Steepest-descent images `grad T . dW/dp` for p = (theta, tx, ty), one plane per
    /// parameter (structure of arrays, so the per-iteration sums vectorise).
    sd: [Vec<f32>; 3],
    /// `sum sd t`, the constant part of the Gauss-Newton right-hand side.
    sd_t: Vector3<f32>,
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
        let mut sd = [
            Vec::with_capacity(n),
            Vec::with_capacity(n),
            Vec::with_capacity(n),
        ];
        let mut h = Matrix3::<f32>::zeros();
        let mut sd_t = Vector3::<f32>::zeros();
        for y in 0..size {
            for x in 0..size {
                let gx = 0.5 * (at(x + 1, y) - at(x.saturating_sub(1), y));
                let gy = 0.5 * (at(x, y + 1) - at(x, y.saturating_sub(1)));
                let (px, py) = (x as f32 - c, y as f32 - c);
                let s = [gx * -py + gy * px, gx, gy];
                let sv = Vector3::from(s);
                h += sv * sv.transpose();
                sd_t += sv * t[y * size + x];
                for (plane, &sk) in sd.iter_mut().zip(&s) {
                    plane.push(sk);
                }
            }
        }
        let h_inv = h.try_inverse()?;
        (t_norm > 1.0).then_some(Self {
            size,
            t,
            t_norm,
            sd,
            sd_t,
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
        let all = [
            f32::NEG_INFINITY,
            f32::NEG_INFINITY,
            f32::INFINITY,
            f32::INFINITY,
        ];
        self.align_within(frame, u, v, theta, iterations, all)
    }

    /// [`Aligner::align`], also `None` if the centre leaves `[u0, v0, u1, v1]`: then every
    /// pixel it reads lies within half the window's diagonal and 1 px of that rectangle.
    pub fn align_within(
        &self,
        frame: &GreyImage,
        u: f32,
        v: f32,
        theta: f32,
        iterations: usize,
        [u0, v0, u1, v1]: [f32; 4],
    ) -> Option<Alignment> {
        let n = self.size * self.size;
        let c = (self.size as f32 - 1.0) / 2.0;
        let (mut tu, mut tv, mut th) = (u, v, theta);
        let mut warped = vec![0.0f32; n];
        let margin = c * std::f32::consts::SQRT_2 + 2.0;
        let mut ncc = -1.0;
        for it in 0..=iterations {
            if tu < margin
                || tv < margin
                || tu > frame.width() as f32 - 1.0 - margin
                || tv > frame.height() as f32 - 1.0 - margin
                || !(u0..=u1).contains(&tu)
                || !(v0..=v1).contains(&tv)
            {
                return None;
            }
            let (cs, sn) = (th.cos(), th.sin());
            // the margin test above keeps every sample and its 2x2 neighbourhood inside
            warp(frame, (tu, tv), (cs, sn), c, self.size, &mut warped);
            let mean = lane_sum(&warped) / n as f32;
            // One pass for the zero-mean sums; the photometric gain is applied afterwards:
            // with wi = (w - mean) gain, sum sd (wi - t) = gain sum sd (w - mean) - sum sd t.
            let sums = self.centred_sums(&warped, mean);
            let norm = sums[0].max(0.0).sqrt();
            if norm < 1e-3 {
                return None;
            }
            // photometric normalisation: compare zero-mean patches at the template's contrast
            let gain = self.t_norm / norm;
            let dot = gain * sums[1];
            let b = Vector3::new(sums[2], sums[3], sums[4]) * gain - self.sd_t;
            ncc = dot / (self.t_norm * self.t_norm);
            if it == iterations {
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
            // Converged: the pose includes this last, tiny step, the NCC is that of the warp
            // before it (at most 0.01 px and 1 mrad away, a change of ~1e-4). One more warp
            // only to score the final pose cost a quarter of the alignment. (Stopping at
            // 0.03 px and 3 mrad saved 0.8 warps a frame, but the whole chain's
            // initial-depth-52.5 run then lost a feature at the goal, where the markers have
            // grown 1.5x since the templates were taken: the looser fit scored below the
            // lost threshold.)
            if dp[1].hypot(dp[2]) < 0.01 && dp[0].abs() < 1e-3 {
                break;
            }
        }
        Some(Alignment {
            u: tu,
            v: tv,
            theta: th,
            ncc,
        })
    }
}

impl Aligner {
    /// With d = w - mean: `[sum d^2, sum d t, sum d sd_theta, sum d sd_x, sum d sd_y]`, with
    /// AVX2 + FMA when the CPU has them (the compiler does not vectorise the portable loop
    /// well: it was a tenth of the tracker's time).
    #[inline]
    fn centred_sums(&self, warped: &[f32], mean: f32) -> [f32; 5] {
        #[cfg(target_arch = "x86_64")]
        if std::arch::is_x86_feature_detected!("avx2") && std::arch::is_x86_feature_detected!("fma")
        {
            // SAFETY: the CPU supports the features the function is compiled for.
            return unsafe { self.centred_sums_avx2(warped, mean) };
        }
        self.centred_sums_portable(warped, mean)
    }

    /// AVX2 + FMA [`Aligner::centred_sums`]: eight pixels at a time, the five sums in five
    /// registers; the last `len % 8` pixels as in the portable code.
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2,fma")]
    unsafe fn centred_sums_avx2(&self, warped: &[f32], mean: f32) -> [f32; 5] {
        use std::arch::x86_64::*;
        let [s0, s1, s2] = &self.sd;
        let planes = [&self.t[..], &s0[..], &s1[..], &s2[..]];
        let n = warped.len();
        // every load below stays inside these bounds
        assert!(planes.iter().all(|p| p.len() >= n));
        let full = n / 8 * 8;
        let m = _mm256_set1_ps(mean);
        let mut acc = [_mm256_setzero_ps(); 5];
        let pp = planes.map(|p| p.as_ptr());
        for base in (0..full).step_by(8) {
            // SAFETY: base + 8 <= full <= n <= the length of `warped` and of every plane.
            unsafe {
                let d = _mm256_sub_ps(_mm256_loadu_ps(warped.as_ptr().add(base)), m);
                acc[0] = _mm256_fmadd_ps(d, d, acc[0]);
                for k in 0..4 {
                    acc[k + 1] = _mm256_fmadd_ps(d, _mm256_loadu_ps(pp[k].add(base)), acc[k + 1]);
                }
            }
        }
        let mut out = acc.map(|a| {
            let mut lanes = [0.0f32; 8];
            // SAFETY: lanes holds 8 floats.
            unsafe { _mm256_storeu_ps(lanes.as_mut_ptr(), a) };
            lanes.iter().sum::<f32>()
        });
        add_tail(&mut out, warped, mean, &planes, full);
        out
    }

    /// [`Aligner::centred_sums`] for any CPU.
    #[inline(always)]
    fn centred_sums_portable(&self, warped: &[f32], mean: f32) -> [f32; 5] {
        let [s0, s1, s2] = &self.sd;
        let planes = [&self.t[..], &s0[..], &s1[..], &s2[..]];
        let mut acc = [[0.0f32; 8]; 5];
        let full = warped.len() / 8 * 8;
        for base in (0..full).step_by(8) {
            let w: &[f32; 8] = warped[base..base + 8].try_into().expect("8 lanes");
            let p: [&[f32; 8]; 4] = planes.map(|q| q[base..base + 8].try_into().expect("8 lanes"));
            for l in 0..8 {
                let d = w[l] - mean;
                acc[0][l] += d * d;
                for k in 0..4 {
                    acc[k + 1][l] += d * p[k][l];
                }
            }
        }
        let mut out = acc.map(|a| a.iter().sum::<f32>());
        add_tail(&mut out, warped, mean, &planes, full);
        out
    }
}

/// Adds the pixels from `full` on (fewer than 8) to the five centred sums, one at a time: the
/// tail of both [`Aligner::centred_sums`] kernels.
#[inline(always)]
fn add_tail(out: &mut [f32; 5], warped: &[f32], mean: f32, planes: &[&[f32]; 4], full: usize) {
    for (i, &w) in warped.iter().enumerate().skip(full) {
        let d = w - mean;
        out[0] += d * d;
        for k in 0..4 {
            out[k + 1] += d * planes[k][i];
        }
    }
}

/// Bilinear samples of the frame on the `size x size` grid centred on `t`, rotated by the
/// angle whose cosine and sine are `rot`: `out[y size + x] = I(t + R (x - c, y - c))`. Every
/// sample and its 2x2 neighbourhood must lie inside the frame (the caller checks the margin).
fn warp(frame: &GreyImage, t: (f32, f32), rot: (f32, f32), c: f32, size: usize, out: &mut [f32]) {
    #[cfg(target_arch = "x86_64")]
    {
        if std::arch::is_x86_feature_detected!("avx2") && std::arch::is_x86_feature_detected!("fma")
        {
            // SAFETY: the CPU supports the features the function is compiled for.
            return unsafe { warp_avx2(frame, t, rot, c, size, out) };
        }
    }
    warp_scalar(frame, t, rot, c, size, out, 0);
}

/// Portable [`warp`] of the columns from `x0` on.
#[inline(always)]
fn warp_scalar(
    frame: &GreyImage,
    (tu, tv): (f32, f32),
    (cs, sn): (f32, f32),
    c: f32,
    size: usize,
    out: &mut [f32],
    x0: usize,
) {
    for (y, row) in out.chunks_exact_mut(size).enumerate() {
        let py = y as f32 - c;
        let (ru, rv) = (tu - sn * py, tv + cs * py);
        for (x, w) in row.iter_mut().enumerate().skip(x0) {
            let px = x as f32 - c;
            *w = frame.sample_inside(ru + cs * px, rv + sn * px);
        }
    }
}

/// [`warp`] eight columns at a time with AVX2 gathers (the scalar loop spends most of its time
/// converting and bounds-checking indices one sample at a time). Each sample's two horizontal
/// neighbours are gathered as one 64-bit pair: half the gathered elements of gathering each
/// neighbour on its own, the same values.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
unsafe fn warp_avx2(
    frame: &GreyImage,
    (tu, tv): (f32, f32),
    (cs, sn): (f32, f32),
    c: f32,
    size: usize,
    out: &mut [f32],
) {
    use std::arch::x86_64::*;
    let (w, h) = (frame.width(), frame.height());
    let data = frame.data();
    assert!(out.len() >= size * size && w >= 2 && h >= 2 && w * h <= i32::MAX as usize);
    // The caller's margin keeps all samples inside; clamping the integer parts to
    // [0, w - 2] x [0, h - 2] anyway makes every gather below provably in bounds.
    let full = size / 8 * 8;
    let lanes = _mm256_setr_ps(0.0, 1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0);
    let (vcs, vsn) = (_mm256_set1_ps(cs), _mm256_set1_ps(sn));
    let umax = _mm256_set1_epi32(w as i32 - 2);
    let vmax = _mm256_set1_epi32(h as i32 - 2);
    let zero = _mm256_setzero_si256();
    let stride = _mm256_set1_epi32(w as i32);
    let base = data.as_ptr();
    for y in 0..size {
        let py = y as f32 - c;
        let ru = _mm256_set1_ps(tu - sn * py);
        let rv = _mm256_set1_ps(tv + cs * py);
        for x in (0..full).step_by(8) {
            let px = _mm256_add_ps(lanes, _mm256_set1_ps(x as f32 - c));
            let su = _mm256_fmadd_ps(vcs, px, ru);
            let sv = _mm256_fmadd_ps(vsn, px, rv);
            // truncation is floor for the positive coordinates the margin guarantees
            let iu = _mm256_min_epi32(_mm256_max_epi32(_mm256_cvttps_epi32(su), zero), umax);
            let iv = _mm256_min_epi32(_mm256_max_epi32(_mm256_cvttps_epi32(sv), zero), vmax);
            let fu = _mm256_sub_ps(su, _mm256_cvtepi32_ps(iu));
            let fv = _mm256_sub_ps(sv, _mm256_cvtepi32_ps(iv));
            let i = _mm256_add_epi32(_mm256_mullo_epi32(iv, stride), iu);
            // SAFETY: 0 <= i <= (h - 2) w + w - 2, so i + w + 1 <= h w - 1 < data.len(): each
            // pair (i, i + 1) and (i + w, i + w + 1) is inside.
            let ((p00, p10), (p01, p11)) =
                unsafe { (gather_pairs(base, i), gather_pairs(base.add(w), i)) };
            let top = _mm256_fmadd_ps(fu, _mm256_sub_ps(p10, p00), p00);
            let bottom = _mm256_fmadd_ps(fu, _mm256_sub_ps(p11, p01), p01);
            let v = _mm256_fmadd_ps(fv, _mm256_sub_ps(bottom, top), top);
            // SAFETY: y size + x + 8 <= y size + full <= out.len().
            unsafe { _mm256_storeu_ps(out.as_mut_ptr().add(y * size + x), v) };
        }
    }
    warp_scalar(frame, (tu, tv), (cs, sn), c, size, out, full);
}

/// `(p[i], p[i + 1])` for the eight indices of `i`, as two vectors: two gathers of four 64-bit
/// pairs, then the pairs' first and second halves put back in lane order.
///
/// # Safety
/// The CPU must have AVX2, and `p + i` and `p + i + 1` must be readable for every lane.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
#[inline]
unsafe fn gather_pairs(
    p: *const f32,
    i: std::arch::x86_64::__m256i,
) -> (std::arch::x86_64::__m256, std::arch::x86_64::__m256) {
    use std::arch::x86_64::*;
    // SAFETY: the caller's.
    let (lo, hi) = unsafe {
        (
            _mm256_castsi256_ps(_mm256_i32gather_epi64::<4>(
                p.cast(),
                _mm256_castsi256_si128(i),
            )),
            _mm256_castsi256_ps(_mm256_i32gather_epi64::<4>(
                p.cast(),
                _mm256_extracti128_si256::<1>(i),
            )),
        )
    };
    // per 128-bit lane [lo's pairs' firsts, hi's]: 64-bit chunks (0 1) (4 5) | (2 3) (6 7)
    let first = _mm256_shuffle_ps::<0b10_00_10_00>(lo, hi);
    let second = _mm256_shuffle_ps::<0b11_01_11_01>(lo, hi);
    let order =
        |v: __m256| _mm256_castpd_ps(_mm256_permute4x64_pd::<0b11_01_10_00>(_mm256_castps_pd(v)));
    (order(first), order(second))
}

/// `sum x` with eight independent accumulators, so that the compiler may vectorise it
/// (it will not reorder a single floating-point accumulator's additions).
#[inline]
fn lane_sum(x: &[f32]) -> f32 {
    let mut acc = [0.0f32; 8];
    let mut chunks = x.chunks_exact(8);
    for c in &mut chunks {
        for (a, &v) in acc.iter_mut().zip(c) {
            *a += v;
        }
    }
    acc.iter().sum::<f32>() + chunks.remainder().iter().sum::<f32>()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::synth::{render_target, value_noise};

    #[test]
    fn vector_warp_equals_per_pixel_bilinear_sampling() {
        let img = value_noise(90, 80, 3);
        let (size, c) = (25usize, 12.0f32);
        let th = 0.4f32;
        let (mut fast, mut slow) = (vec![0.0; size * size], vec![0.0; size * size]);
        warp(&img, (45.3, 39.8), (th.cos(), th.sin()), c, size, &mut fast);
        warp_scalar(
            &img,
            (45.3, 39.8),
            (th.cos(), th.sin()),
            c,
            size,
            &mut slow,
            0,
        );
        for (i, (a, b)) in fast.iter().zip(&slow).enumerate() {
            assert!((a - b).abs() < 1e-3, "pixel {i}: {a} vs {b}");
        }
        // the first and last samples are the rotated grid's corners
        let (cs, sn) = (th.cos(), th.sin());
        let corner = img.sample(45.3 - c * cs + c * sn, 39.8 - c * sn - c * cs);
        assert!((fast[0] - corner).abs() < 1e-3);
    }

    #[test]
    fn vector_sums_equal_portable_sums() {
        let img = value_noise(90, 80, 3);
        let a = Aligner::new(img.crop(30, 20, 25, 25).data(), 25).unwrap();
        let w = img.crop(33, 21, 25, 25);
        let mean = lane_sum(w.data()) / 625.0;
        let (fast, slow) = (
            a.centred_sums(w.data(), mean),
            a.centred_sums_portable(w.data(), mean),
        );
        for (f, s) in fast.iter().zip(&slow) {
            assert!(
                (f - s).abs() <= 1e-4 * s.abs().max(1.0),
                "{fast:?} vs {slow:?}"
            );
        }
    }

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
