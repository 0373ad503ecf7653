//! Zero-mean NCC [3.16] in `f32`: templates prepared once (mean removed, unit norm, rows padded
//! to a multiple of 8 and 64-byte aligned), the window norm from the integral images, and the
//! dot products, one template ([`dot_padded`]) or all of a feature's cells at once ([`ncc_many`]).

#[cfg(target_arch = "x86_64")]
use super::simd::{dot_padded_avx2, dots32_avx512};
use crate::image::GreyImage;
use crate::integral::Integral;

/// A square template prepared for zero-mean NCC: mean removed, unit norm, rows padded with
/// zeros to `stride` (a multiple of 8), stored from a 64-byte boundary.
#[derive(Debug, Clone, PartialEq)]
pub struct NccTemplate {
    pub(super) size: usize,
    pub(super) stride: usize,
    pub(super) data: AlignedF32,
    /// False when the template is flat (no texture): its NCC with anything is 0.
    pub(super) textured: bool,
}

/// One 64-byte cache line of floats.
#[derive(Debug, Clone, Copy, PartialEq)]
#[repr(C, align(64))]
struct Line([f32; 16]);

/// Floats that start on a cache line. A 64-byte AVX-512 load that straddles two lines costs
/// two; with rows of 32 floats every template load then stays within one line (an ordinary
/// `Vec<f32>` is only 16-byte aligned, and three template loads in four straddled).
#[derive(Debug, Clone, PartialEq)]
pub(super) struct AlignedF32 {
    lines: Vec<Line>,
    len: usize,
}

impl AlignedF32 {
    fn zeros(len: usize) -> Self {
        Self {
            lines: vec![Line([0.0; 16]); len.div_ceil(16)],
            len,
        }
    }

    fn as_slice(&self) -> &[f32] {
        // SAFETY: `Line` is `repr(C)` around `[f32; 16]` with size 64 = 16 floats and no
        // padding, so the lines are `16 * lines.len() >= len` contiguous, initialised floats.
        unsafe { std::slice::from_raw_parts(self.lines.as_ptr().cast::<f32>(), self.len) }
    }

    fn as_mut_slice(&mut self) -> &mut [f32] {
        // SAFETY: as in `as_slice`, and `&mut self` makes the borrow unique.
        unsafe { std::slice::from_raw_parts_mut(self.lines.as_mut_ptr().cast::<f32>(), self.len) }
    }
}

impl std::ops::Deref for AlignedF32 {
    type Target = [f32];
    fn deref(&self) -> &[f32] {
        self.as_slice()
    }
}

impl NccTemplate {
    /// Prepares a `size x size` row-major patch.
    pub fn new(patch: &[f32], size: usize) -> Self {
        assert_eq!(patch.len(), size * size, "patch must be size x size");
        let stride = size.div_ceil(8) * 8;
        let n = (size * size) as f64;
        let mean = patch.iter().map(|&p| f64::from(p)).sum::<f64>() / n;
        let norm = patch
            .iter()
            .map(|&p| (f64::from(p) - mean).powi(2))
            .sum::<f64>()
            .sqrt();
        let textured = norm > 1e-3 * n.sqrt();
        let scale = if textured { 1.0 / norm } else { 0.0 };
        let mut data = AlignedF32::zeros(stride * size);
        let d = data.as_mut_slice();
        for r in 0..size {
            for c in 0..size {
                d[r * stride + c] = ((f64::from(patch[r * size + c]) - mean) * scale) as f32;
            }
        }
        Self {
            size,
            stride,
            data,
            textured,
        }
    }

    /// Zero-mean NCC given `1 / ||I_w - mean||` of the window (from [`window_inv_norm`]), so
    /// that several templates scored at one position share the window statistics.
    #[inline]
    pub fn ncc_with_inv_norm(&self, img: &GreyImage, u: isize, v: isize, inv_norm: f32) -> f32 {
        if !self.textured || inv_norm == 0.0 {
            return 0.0;
        }
        let num = dot_window(
            &self.data,
            self.stride,
            self.size,
            img,
            u as usize,
            v as usize,
        );
        (num * inv_norm).clamp(-1.0, 1.0)
    }

    /// Side length in pixels.
    pub fn size(&self) -> usize {
        self.size
    }

    /// Zero-mean NCC in [-1, 1] with the window whose top-left is (u, v); `ii` must cover it.
    /// A flat window or template scores 0 (no evidence either way).
    #[inline]
    pub fn ncc(&self, img: &GreyImage, ii: &Integral, u: isize, v: isize) -> f32 {
        let n = self.size * self.size;
        let (s, q) = ii.sums(u, v, self.size, self.size);
        let var_n = q - s * s / n as f64;
        if !self.textured || var_n <= 1e-6 * n as f64 {
            return 0.0;
        }
        let num = dot_window(
            &self.data,
            self.stride,
            self.size,
            img,
            u as usize,
            v as usize,
        );
        ((f64::from(num) / var_n.sqrt()) as f32).clamp(-1.0, 1.0)
    }
}

/// `1 / ||I_w - mean(I_w)||` of the `size x size` window with top-left (u, v), O(1) from the
/// integral images; 0 for a flat window.
#[inline]
pub fn window_inv_norm(ii: &Integral, u: isize, v: isize, size: usize) -> f32 {
    let n = (size * size) as f64;
    let (s, q) = ii.sums(u, v, size, size);
    let var_n = q - s * s / n;
    if var_n <= 1e-6 * n {
        0.0
    } else {
        (1.0 / var_n.sqrt()) as f32
    }
}

/// Zero-mean NCC of several templates of one size with the window whose top-left is (u, v),
/// given the window's `1 / ||I_w - mean||` ([`window_inv_norm`]): `out[k]` for
/// `templates[k]`. Each window row is loaded once for all of them (the tracker scores all of a
/// feature's memory cells at every clone position).
pub fn ncc_many(
    templates: &[&NccTemplate],
    img: &GreyImage,
    u: isize,
    v: isize,
    inv_norm: f32,
    out: &mut [f32],
) {
    assert!(out.len() >= templates.len());
    let Some(first) = templates.first() else {
        return;
    };
    let (size, stride) = (first.size, first.stride);
    assert!(
        templates.iter().all(|t| t.size == size),
        "templates of one size"
    );
    let (u, v) = (u as usize, v as usize);
    let w = img.width();
    let start = v * w + u;
    let data = img.data();
    let padded_fits = start + (size - 1) * w + stride <= data.len();
    for (group, out) in templates.chunks(4).zip(out.chunks_mut(4)) {
        let mut dots = [0.0f32; 4];
        let mut done = false;
        #[cfg(target_arch = "x86_64")]
        if padded_fits && stride == 32 && super::avx512_enabled() {
            let img = &data[start..];
            let t = |k: usize| group[k.min(group.len() - 1)].data.as_slice();
            // SAFETY: the CPU supports AVX-512F; the bounds are asserted inside.
            unsafe {
                match group.len() {
                    1 => dots[..1].copy_from_slice(&dots32_avx512([t(0)], size, img, w)),
                    2 => dots[..2].copy_from_slice(&dots32_avx512([t(0), t(1)], size, img, w)),
                    3 => {
                        dots[..3].copy_from_slice(&dots32_avx512([t(0), t(1), t(2)], size, img, w))
                    }
                    _ => {
                        dots = dots32_avx512([t(0), t(1), t(2), t(3)], size, img, w);
                    }
                }
            }
            done = true;
        }
        if !done {
            for (d, t) in dots.iter_mut().zip(group.iter()) {
                *d = dot_window(&t.data, stride, size, img, u, v);
            }
        }
        for ((o, t), d) in out.iter_mut().zip(group.iter()).zip(dots) {
            *o = if !t.textured || inv_norm == 0.0 {
                0.0
            } else {
                (d * inv_norm).clamp(-1.0, 1.0)
            };
        }
    }
}

/// The dot product of a padded template with the image window whose top-left is (u, v).
/// Reads `stride` pixels per row; near the image's end, where that would run past the buffer,
/// it falls back to an exact-width loop.
#[inline]
pub fn dot_window(
    t: &[f32],
    stride: usize,
    size: usize,
    img: &GreyImage,
    u: usize,
    v: usize,
) -> f32 {
    let w = img.width();
    let start = v * w + u;
    let data = img.data();
    if start + (size - 1) * w + stride <= data.len() {
        dot_padded(t, stride, size, &data[start..], w)
    } else {
        let mut acc = 0.0f32;
        for r in 0..size {
            let row = &data[start + r * w..start + r * w + size];
            for (c, &p) in row.iter().enumerate() {
                acc += t[r * stride + c] * p;
            }
        }
        acc
    }
}

/// Sum over `rows` rows of `t[r*stride..][..stride] . img[r*img_stride..][..stride]`;
/// `stride` must be a multiple of 8. Dispatches to an AVX2+FMA build when available.
#[inline]
pub fn dot_padded(t: &[f32], stride: usize, rows: usize, img: &[f32], img_stride: usize) -> f32 {
    debug_assert!(stride.is_multiple_of(8));
    #[cfg(target_arch = "x86_64")]
    {
        if std::arch::is_x86_feature_detected!("avx2") && std::arch::is_x86_feature_detected!("fma")
        {
            // SAFETY: the CPU supports the features this function is compiled for.
            return unsafe { dot_padded_avx2(t, stride, rows, img, img_stride) };
        }
    }
    dot_padded_generic(t, stride, rows, img, img_stride)
}

/// [`dot_padded`] without the AVX2 path (for testing the portable kernel).
pub fn dot_padded_portable(
    t: &[f32],
    stride: usize,
    rows: usize,
    img: &[f32],
    img_stride: usize,
) -> f32 {
    dot_padded_generic(t, stride, rows, img, img_stride)
}

/// Portable kernel: four 8-lane accumulators the compiler can vectorise with any SIMD width.
#[inline(always)]
fn dot_padded_generic(
    t: &[f32],
    stride: usize,
    rows: usize,
    img: &[f32],
    img_stride: usize,
) -> f32 {
    let (mut a0, mut a1, mut a2, mut a3) = ([0.0f32; 8], [0.0f32; 8], [0.0f32; 8], [0.0f32; 8]);
    for r in 0..rows {
        let tr = &t[r * stride..(r + 1) * stride];
        let ir = &img[r * img_stride..r * img_stride + stride];
        let mut t32 = tr.chunks_exact(32);
        let mut i32_ = ir.chunks_exact(32);
        for (tc, ic) in (&mut t32).zip(&mut i32_) {
            fma8(&mut a0, &tc[0..8], &ic[0..8]);
            fma8(&mut a1, &tc[8..16], &ic[8..16]);
            fma8(&mut a2, &tc[16..24], &ic[16..24]);
            fma8(&mut a3, &tc[24..32], &ic[24..32]);
        }
        let mut rest = [&mut a1, &mut a2, &mut a3].into_iter();
        for (tc, ic) in t32
            .remainder()
            .chunks_exact(8)
            .zip(i32_.remainder().chunks_exact(8))
        {
            fma8(rest.next().unwrap_or(&mut a0), tc, ic);
        }
    }
    let mut lanes = [0.0f32; 8];
    for k in 0..8 {
        lanes[k] = (a0[k] + a1[k]) + (a2[k] + a3[k]);
    }
    lanes.iter().sum()
}

#[inline(always)]
fn fma8(a: &mut [f32; 8], t: &[f32], i: &[f32]) {
    let t: &[f32; 8] = t.try_into().expect("chunk of 8");
    let i: &[f32; 8] = i.try_into().expect("chunk of 8");
    for k in 0..8 {
        a[k] += t[k] * i[k];
    }
}
