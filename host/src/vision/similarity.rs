//! Similarity measures between a feature's memory cells and image windows (docs/reference.md §4):
//! zero-mean normalised cross-correlation [3.16], SSD [3.14], and 15-bin grey histograms with the
//! Bhattacharyya [3.12] and Hellinger [3.13] measures.
//!
//! Zero-mean NCC is computed as `<t_hat, I_w> / ||I_w - mean(I_w)||`, where `t_hat` is the
//! template minus its mean, scaled to unit norm. Because `t_hat` sums to zero, the window mean
//! need not be subtracted inside the dot product, and the window's norm comes from the integral
//! images in O(1). What remains per position is one dot product per template, on rows padded
//! to a multiple of 8 so that every load is full-width SIMD: [`dot_padded`] (AVX2 + FMA when
//! the CPU has it, chosen at run time), or, for all of a feature's distinct memory cells at
//! once, [`ncc_many`], which loads each window row once for all of them (AVX-512 for rows of
//! 32 floats, i.e. the 25x25 template, when the CPU has it).
//!
//! The tracker, which scores a few hundred scattered windows per frame rather than all of
//! them, does without the integral images where the CPU has AVX-512 VNNI: [`ncc_many_int`]
//! (whole grey levels and 14-bit templates, exact in integers) sums the window's statistics
//! in the pass that loads it for the dot products ([`int_kernel_available`]).

use super::image::GreyImage;
use super::integral::Integral;

/// A square template prepared for zero-mean NCC: mean removed, unit norm, rows padded with
/// zeros to `stride` (a multiple of 8), stored from a 64-byte boundary.
#[derive(Debug, Clone, PartialEq)]
pub struct NccTemplate {
    size: usize,
    stride: usize,
    data: AlignedF32,
    /// False when the template is flat (no texture): its NCC with anything is 0.
    textured: bool,
}

/// One 64-byte cache line of floats.
#[derive(Debug, Clone, Copy, PartialEq)]
#[repr(C, align(64))]
struct Line([f32; 16]);

/// Floats that start on a cache line. A 64-byte AVX-512 load that straddles two lines costs
/// two; with rows of 32 floats every template load then stays within one line (an ordinary
/// `Vec<f32>` is only 16-byte aligned, and three template loads in four straddled).
#[derive(Debug, Clone, PartialEq)]
struct AlignedF32 {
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
        if padded_fits && stride == 32 && std::arch::is_x86_feature_detected!("avx512f") {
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

/// A grey-level window region quantised to whole grey levels (`u8`), for [`ncc_many_int`].
/// Rows are padded by 32 bytes so that a 32-byte load at any column stays inside the buffer.
#[derive(Debug, Clone, Default)]
pub struct QuantRegion {
    u0: isize,
    v0: isize,
    width: usize,
    height: usize,
    stride: usize,
    data: Vec<u8>,
}

impl QuantRegion {
    /// The `width x height` block at (u0, v0), which must lie in the image, rounded to whole
    /// grey levels, reusing this memory.
    pub fn rebuild(
        &mut self,
        img: &GreyImage,
        (u0, v0): (usize, usize),
        width: usize,
        height: usize,
    ) {
        assert!(u0 + width <= img.width() && v0 + height <= img.height());
        img.prefetch(u0, v0, width, height);
        let stride = width + 32;
        self.data.clear();
        self.data.resize(stride * height, 0);
        for (y, out) in self.data.chunks_exact_mut(stride).enumerate() {
            quantise_row(&img.row(v0 + y)[u0..u0 + width], &mut out[..width]);
        }
        (self.u0, self.v0) = (u0 as isize, v0 as isize);
        (self.width, self.height, self.stride) = (width, height, stride);
    }

    /// The region's bytes from the window whose top-left is (u, v) in image coordinates.
    fn window(&self, u: isize, v: isize, size: usize) -> &[u8] {
        assert!(
            u >= self.u0
                && v >= self.v0
                && (u - self.u0) as usize + size <= self.width
                && (v - self.v0) as usize + size <= self.height,
            "window inside the quantised region"
        );
        &self.data[(v - self.v0) as usize * self.stride + (u - self.u0) as usize..]
    }
}

/// `out[i]` = `row[i]` rounded half up to a whole grey level in [0, 255] (AVX-512 when the
/// CPU has it: the scalar loop was a tenth of the tracker's time).
pub fn quantise_row(row: &[f32], out: &mut [u8]) {
    assert_eq!(row.len(), out.len());
    let mut done = 0;
    #[cfg(target_arch = "x86_64")]
    if std::arch::is_x86_feature_detected!("avx512f") {
        // SAFETY: the CPU supports the feature the function is compiled for.
        done = unsafe { quantise_avx512(row, out) };
    }
    quantise_portable(&row[done..], &mut out[done..]);
}

/// Portable [`quantise_row`].
fn quantise_portable(row: &[f32], out: &mut [u8]) {
    for (o, &p) in out.iter_mut().zip(row) {
        // the float-to-int cast saturates to [0, 255] (and takes NaN to 0)
        *o = (p + 0.5) as u8;
    }
}

/// [`quantise_row`] 16 pixels at a time; returns how many it did (a multiple of 16).
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
unsafe fn quantise_avx512(row: &[f32], out: &mut [u8]) -> usize {
    use std::arch::x86_64::*;
    let n = row.len().min(out.len()) / 16 * 16;
    let (half, zero) = (_mm512_set1_ps(0.5), _mm512_setzero_ps());
    for i in (0..n).step_by(16) {
        // SAFETY: i + 16 <= n <= the length of both slices.
        unsafe {
            // max(NaN, 0) is 0, like the scalar cast; truncating a non-negative value is floor
            let p = _mm512_max_ps(
                _mm512_add_ps(_mm512_loadu_ps(row.as_ptr().add(i)), half),
                zero,
            );
            // values past i32 saturate to i32::MIN, which the unsigned pack would take to 0:
            // clamp to 255 first
            let p = _mm512_min_ps(p, _mm512_set1_ps(255.0));
            let q = _mm512_cvtusepi32_epi8(_mm512_cvttps_epi32(p));
            _mm_storeu_si128(out.as_mut_ptr().add(i).cast(), q);
        }
    }
    n
}

/// An [`NccTemplate`] of at most 32 px quantised to 14-bit integers for [`ncc_many_int`], one
/// 64-byte line per row.
#[derive(Debug, Clone, PartialEq)]
pub struct NccTemplateInt {
    size: usize,
    rows: Vec<IntRow>,
    /// Sum of the quantised values (rounding leaves them not quite zero-mean).
    sum: i64,
    /// `1 / (||t - mean t|| sqrt(n))` of the quantised values.
    inv_norm: f32,
    textured: bool,
}

/// One template row of 32 `i16`, on a cache line.
#[derive(Debug, Clone, Copy, PartialEq)]
#[repr(C, align(64))]
struct IntRow([i16; 32]);

impl NccTemplateInt {
    /// Largest quantised magnitude: 625 products of it with 255 stay inside `i32`.
    const SCALE: f32 = 8191.0;

    /// `None` for a template wider than 32 px.
    pub fn new(t: &NccTemplate) -> Option<Self> {
        let size = t.size;
        if size > 32 {
            return None;
        }
        let max = t.data.iter().fold(0.0f32, |m, &x| m.max(x.abs()));
        let scale = if max > 0.0 { Self::SCALE / max } else { 0.0 };
        let mut rows = vec![IntRow([0; 32]); size];
        for (r, row) in rows.iter_mut().enumerate() {
            for (c, q) in row.0[..size].iter_mut().enumerate() {
                *q = (t.data[r * t.stride + c] * scale).round() as i16;
            }
        }
        let vals = rows.iter().flat_map(|r| r.0.iter().map(|&q| i64::from(q)));
        let (sum, sq) = vals.fold((0i64, 0i64), |(s, q), x| (s + x, q + x * x));
        let n = (size * size) as i64;
        // n^2 times the variance of the quantised values, exact
        let var_nn = n * sq - sum * sum;
        Some(Self {
            size,
            rows,
            sum,
            inv_norm: if var_nn > 0 {
                (1.0 / (var_nn as f64).sqrt()) as f32
            } else {
                0.0
            },
            textured: t.textured && var_nn > 0,
        })
    }

    fn values(&self) -> &[i16] {
        // SAFETY: `IntRow` is `repr(C)` around `[i16; 32]`, 64 bytes without padding, so the
        // rows are 32 * rows.len() contiguous, initialised `i16`.
        unsafe {
            std::slice::from_raw_parts(self.rows.as_ptr().cast::<i16>(), 32 * self.rows.len())
        }
    }
}

/// Zero-mean NCC of up to four same-size integer templates with the window of `region`
/// whose top-left is (u, v) (the tracker's scoring).
///
/// Why integers: the products and sums of whole grey levels with 14-bit template values are
/// exact in `i32`, so the window's sum and sum of squares come out of the same pass exactly
/// (no cancellation in `q - s^2 / n`, no integral images to build), and the AVX-512 VNNI
/// instruction `vpdpwssd` does 32 multiply-adds in one, half the instructions of an `f32`
/// kernel that sums the statistics too. The price is rounding the frame to whole grey levels
/// (a camera's frames are whole grey levels already; the renderer's noise is 2 grey levels
/// against the rounding's 0.3) and the template to 14 bits (NCC within 2e-3 of the `f32` NCC,
/// tested). Results are exact, so the SIMD and the portable path agree to the bit.
pub fn ncc_many_int(
    templates: &[&NccTemplateInt],
    region: &QuantRegion,
    u: isize,
    v: isize,
    out: &mut [f32],
) {
    assert!(templates.len() <= 4 && out.len() >= templates.len());
    let Some(first) = templates.first() else {
        return;
    };
    let size = first.size;
    assert!(
        templates.iter().all(|t| t.size == size),
        "templates of one size"
    );
    let window = region.window(u, v, size);
    let (dots, s, q) = int_dots(templates, size, window, region.stride);
    let n = (size * size) as i64;
    let (s, q) = (i64::from(s), i64::from(q));
    // n^2 times the variance, exact
    let var_nn = n * q - s * s;
    if var_nn <= 0 {
        out[..templates.len()].fill(0.0);
        return;
    }
    let window_norm = (var_nn as f32).sqrt();
    for ((o, t), &d) in out.iter_mut().zip(templates).zip(&dots) {
        // n sum (t - mean t) p = n sum t p - sum t sum p, exact; over both norms times n
        let num = (n * i64::from(d) - t.sum * s) as f32;
        *o = if t.textured {
            (num * t.inv_norm / window_norm).clamp(-1.0, 1.0)
        } else {
            0.0
        };
    }
}

/// Whether [`ncc_many_int`] has its AVX-512 VNNI kernel on this CPU. Without it the portable
/// integer loop is slower than the integral images with [`ncc_many`] (AVX2), which the
/// tracker then uses. `VSERVO_NO_VNNI=1` in the environment takes the path of a CPU without
/// it (to reproduce, on a machine that has it, what another machine runs).
pub fn int_kernel_available() -> bool {
    static AVAILABLE: std::sync::OnceLock<bool> = std::sync::OnceLock::new();
    *AVAILABLE.get_or_init(|| {
        if std::env::var_os("VSERVO_NO_VNNI").is_some_and(|v| v != "0") {
            return false;
        }
        #[cfg(target_arch = "x86_64")]
        {
            std::arch::is_x86_feature_detected!("avx512f")
                && std::arch::is_x86_feature_detected!("avx512bw")
                && std::arch::is_x86_feature_detected!("avx512vnni")
        }
        #[cfg(not(target_arch = "x86_64"))]
        false
    })
}

/// [`ncc_many_int`]'s dot products and window sums, with AVX-512 VNNI when the CPU has it.
fn int_dots(
    templates: &[&NccTemplateInt],
    size: usize,
    window: &[u8],
    stride: usize,
) -> ([i32; 4], i32, i32) {
    #[cfg(target_arch = "x86_64")]
    if int_kernel_available() {
        let t = |k: usize| templates[k.min(templates.len() - 1)].values();
        let mut dots = [0i32; 4];
        // SAFETY: the CPU supports the features; the bounds are asserted inside.
        let (s, q) = unsafe {
            match templates.len() {
                1 => widen_int(&mut dots, int_dots_avx512([t(0)], size, window, stride)),
                2 => widen_int(
                    &mut dots,
                    int_dots_avx512([t(0), t(1)], size, window, stride),
                ),
                3 => widen_int(
                    &mut dots,
                    int_dots_avx512([t(0), t(1), t(2)], size, window, stride),
                ),
                _ => widen_int(
                    &mut dots,
                    int_dots_avx512([t(0), t(1), t(2), t(3)], size, window, stride),
                ),
            }
        };
        return (dots, s, q);
    }
    int_dots_portable(templates, size, window, stride)
}

fn widen_int<const K: usize>(dots: &mut [i32; 4], (d, s, q): ([i32; K], i32, i32)) -> (i32, i32) {
    dots[..K].copy_from_slice(&d);
    (s, q)
}

/// Portable [`int_dots`].
fn int_dots_portable(
    templates: &[&NccTemplateInt],
    size: usize,
    window: &[u8],
    stride: usize,
) -> ([i32; 4], i32, i32) {
    let (mut dots, mut s, mut q) = ([0i32; 4], 0i32, 0i32);
    for r in 0..size {
        let row = &window[r * stride..r * stride + size];
        for &p in row {
            let p = i32::from(p);
            s += p;
            q += p * p;
        }
        for (d, t) in dots.iter_mut().zip(templates) {
            let tr = &t.values()[r * 32..r * 32 + size];
            *d += tr
                .iter()
                .zip(row)
                .map(|(&a, &p)| i32::from(a) * i32::from(p))
                .sum::<i32>();
        }
    }
    (dots, s, q)
}

/// AVX-512 kernel of [`int_dots`]: per window row, 32 grey levels widened to `i16` (masked
/// to the window's width) and `vpdpwssd` into two accumulators per quantity (row parity).
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f,avx512bw,avx512vnni")]
unsafe fn int_dots_avx512<const K: usize>(
    t: [&[i16]; K],
    size: usize,
    img: &[u8],
    stride: usize,
) -> ([i32; K], i32, i32) {
    use std::arch::x86_64::*;
    // every load below stays inside these bounds
    assert!((1..=32).contains(&size));
    assert!(t.iter().all(|t| t.len() >= size * 32));
    assert!(img.len() >= (size - 1) * stride + 32);
    let mask: __mmask32 = (u64::MAX >> (64 - size)) as u32;
    let ones = _mm512_set1_epi16(1);
    let zero = _mm512_setzero_si512();
    let (mut acc, mut sum, mut sq) = ([[zero; 2]; K], [zero; 2], [zero; 2]);
    let ip = img.as_ptr();
    let tp = t.map(|t| t.as_ptr());
    macro_rules! row {
        ($r:expr, $p:literal) => {
            // SAFETY: r * stride + 32 <= img.len() and r * 32 + 32 <= t.len(), asserted above.
            unsafe {
                let p8 = _mm256_loadu_si256(ip.add($r * stride).cast());
                let p = _mm512_maskz_cvtepu8_epi16(mask, p8);
                sum[$p] = _mm512_dpwssd_epi32(sum[$p], p, ones);
                sq[$p] = _mm512_dpwssd_epi32(sq[$p], p, p);
                for k in 0..K {
                    let tr = _mm512_loadu_si512(tp[k].add($r * 32).cast());
                    acc[k][$p] = _mm512_dpwssd_epi32(acc[k][$p], p, tr);
                }
            }
        };
    }
    let mut r = 0;
    while r + 1 < size {
        row!(r, 0);
        row!(r + 1, 1);
        r += 2;
    }
    if r < size {
        row!(r, 0);
    }
    let reduce = |a: [__m512i; 2]| _mm512_reduce_add_epi32(_mm512_add_epi32(a[0], a[1]));
    (acc.map(reduce), reduce(sum), reduce(sq))
}

/// AVX-512F kernel of [`ncc_many`] for rows of 32 floats (templates of 17 to 32 px): K
/// templates against one image window. Each window row (two 16-float chunks) is loaded once
/// and feeds 2 K fused multiply-adds, into four accumulators per template (row parity x chunk)
/// so that consecutive FMAs do not wait on each other; all indices are constants, so the
/// accumulators stay in registers.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
unsafe fn dots32_avx512<const K: usize>(
    t: [&[f32]; K],
    rows: usize,
    img: &[f32],
    img_stride: usize,
) -> [f32; K] {
    use std::arch::x86_64::*;
    const STRIDE: usize = 32;
    if rows == 0 {
        return [0.0; K];
    }
    // every load below stays inside these bounds
    assert!(t.iter().all(|t| t.len() >= rows * STRIDE));
    assert!(img.len() >= (rows - 1) * img_stride + STRIDE);
    let ip = img.as_ptr();
    let tp = t.map(|t| t.as_ptr());
    let mut acc = [[_mm512_setzero_ps(); 4]; K];
    let mut r = 0;
    while r < rows {
        let pairs = if r + 1 < rows { 2 } else { 1 };
        for p in 0..2 {
            if p == pairs {
                break;
            }
            // SAFETY: (r + p) * STRIDE + 32 <= rows * STRIDE <= t.len() and
            // (r + p) * img_stride + 32 <= img.len() by the assertions.
            unsafe {
                let row = ip.add((r + p) * img_stride);
                let (w0, w1) = (_mm512_loadu_ps(row), _mm512_loadu_ps(row.add(16)));
                for k in 0..K {
                    let tr = tp[k].add((r + p) * STRIDE);
                    acc[k][2 * p] = _mm512_fmadd_ps(_mm512_loadu_ps(tr), w0, acc[k][2 * p]);
                    acc[k][2 * p + 1] =
                        _mm512_fmadd_ps(_mm512_loadu_ps(tr.add(16)), w1, acc[k][2 * p + 1]);
                }
            }
        }
        r += 2;
    }
    acc.map(|a| {
        _mm512_reduce_add_ps(_mm512_add_ps(
            _mm512_add_ps(a[0], a[1]),
            _mm512_add_ps(a[2], a[3]),
        ))
    })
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

/// AVX2 + FMA kernel: four independent 8-lane accumulators kept in registers (each row's
/// 32-float chunk feeds all four), so consecutive fused multiply-adds do not wait on each other.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
unsafe fn dot_padded_avx2(
    t: &[f32],
    stride: usize,
    rows: usize,
    img: &[f32],
    img_stride: usize,
) -> f32 {
    use std::arch::x86_64::*;
    if rows == 0 {
        return 0.0;
    }
    // every load below stays inside these bounds
    assert!(t.len() >= rows * stride && img.len() >= (rows - 1) * img_stride + stride);
    let chunks = stride / 8;
    let (tp, ip) = (t.as_ptr(), img.as_ptr());
    let (mut a0, mut a1, mut a2, mut a3) = (
        _mm256_setzero_ps(),
        _mm256_setzero_ps(),
        _mm256_setzero_ps(),
        _mm256_setzero_ps(),
    );
    for r in 0..rows {
        // SAFETY: r * stride + 8 * chunks <= t.len() and
        // r * img_stride + 8 * chunks <= img.len() by the assertion.
        unsafe {
            let tr = tp.add(r * stride);
            let ir = ip.add(r * img_stride);
            let mut j = 0;
            while j + 4 <= chunks {
                a0 = _mm256_fmadd_ps(
                    _mm256_loadu_ps(tr.add(8 * j)),
                    _mm256_loadu_ps(ir.add(8 * j)),
                    a0,
                );
                a1 = _mm256_fmadd_ps(
                    _mm256_loadu_ps(tr.add(8 * j + 8)),
                    _mm256_loadu_ps(ir.add(8 * j + 8)),
                    a1,
                );
                a2 = _mm256_fmadd_ps(
                    _mm256_loadu_ps(tr.add(8 * j + 16)),
                    _mm256_loadu_ps(ir.add(8 * j + 16)),
                    a2,
                );
                a3 = _mm256_fmadd_ps(
                    _mm256_loadu_ps(tr.add(8 * j + 24)),
                    _mm256_loadu_ps(ir.add(8 * j + 24)),
                    a3,
                );
                j += 4;
            }
            while j < chunks {
                a0 = _mm256_fmadd_ps(
                    _mm256_loadu_ps(tr.add(8 * j)),
                    _mm256_loadu_ps(ir.add(8 * j)),
                    a0,
                );
                j += 1;
            }
        }
    }
    let s = _mm256_add_ps(_mm256_add_ps(a0, a1), _mm256_add_ps(a2, a3));
    let mut lanes = [0.0f32; 8];
    // SAFETY: lanes holds 8 floats.
    unsafe { _mm256_storeu_ps(lanes.as_mut_ptr(), s) };
    lanes.iter().sum()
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

/// Zero-mean NCC [3.16] of two equally sized patches, directly (no integral images).
pub fn ncc(a: &[f32], b: &[f32]) -> f32 {
    assert_eq!(a.len(), b.len());
    let n = a.len() as f64;
    let ma = a.iter().map(|&x| f64::from(x)).sum::<f64>() / n;
    let mb = b.iter().map(|&x| f64::from(x)).sum::<f64>() / n;
    let (mut sab, mut saa, mut sbb) = (0.0, 0.0, 0.0);
    for (&x, &y) in a.iter().zip(b) {
        let (x, y) = (f64::from(x) - ma, f64::from(y) - mb);
        sab += x * y;
        saa += x * x;
        sbb += y * y;
    }
    if saa <= 1e-12 || sbb <= 1e-12 {
        return 0.0;
    }
    (sab / (saa * sbb).sqrt()) as f32
}

/// Maps NCC in [-1, 1] to an affinity in [0, 1], as [3.22] requires f in [0, 1].
#[inline]
pub fn ncc_affinity(ncc: f32) -> f32 {
    0.5 * (1.0 + ncc)
}

/// Sum of squared differences [3.14].
pub fn ssd(a: &[f32], b: &[f32]) -> f32 {
    assert_eq!(a.len(), b.len());
    a.iter().zip(b).map(|(&x, &y)| (x - y) * (x - y)).sum()
}

/// SSD as an affinity in [0, 1]: `exp(-ssd / (n sigma^2))`, `sigma` the grey-level noise
/// scale at which a window still counts as a match.
pub fn ssd_affinity(a: &[f32], b: &[f32], sigma: f32) -> f32 {
    (-ssd(a, b) / (a.len() as f32 * sigma * sigma)).exp()
}

/// Number of histogram bins (docs/reference.md §4: bin = pixel / 17.05, so 255 falls in bin 14).
pub const HIST_BINS: usize = 15;

/// A normalised 15-bin grey histogram.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Histogram(pub [f32; HIST_BINS]);

impl Histogram {
    /// Bin of a grey level: `pixel / 17.05`, clamped to the 15 bins.
    #[inline]
    pub fn bin(p: f32) -> usize {
        ((p / 17.05) as usize).min(HIST_BINS - 1)
    }

    /// Histogram of the `size x size` window with top-left (u, v) (must be inside the image).
    pub fn of_window(img: &GreyImage, u: usize, v: usize, size: usize) -> Self {
        let mut counts = [0u32; HIST_BINS];
        for r in 0..size {
            for &p in &img.row(v + r)[u..u + size] {
                counts[Self::bin(p)] += 1;
            }
        }
        let n = (size * size) as f32;
        Histogram(counts.map(|c| c as f32 / n))
    }

    /// Histogram of a list of grey levels.
    pub fn of_values(values: &[f32]) -> Self {
        let mut h = [0.0f32; HIST_BINS];
        for &p in values {
            h[Self::bin(p)] += 1.0;
        }
        let n = values.len().max(1) as f32;
        Histogram(h.map(|c| c / n))
    }

    /// Bhattacharyya coefficient `sum sqrt(p q)` in [0, 1] [3.12]; 1 for equal histograms.
    pub fn bhattacharyya(&self, other: &Histogram) -> f32 {
        self.0
            .iter()
            .zip(&other.0)
            .map(|(&p, &q)| (p * q).sqrt())
            .sum::<f32>()
            .min(1.0)
    }

    /// Hellinger distance `sqrt(1 - BC)` in [0, 1] [3.13]; 0 for equal histograms.
    pub fn hellinger_distance(&self, other: &Histogram) -> f32 {
        (1.0 - self.bhattacharyya(other)).max(0.0).sqrt()
    }

    /// Hellinger affinity `1 - H` in [0, 1], the tracker's f for histograms.
    pub fn hellinger_affinity(&self, other: &Histogram) -> f32 {
        1.0 - self.hellinger_distance(other)
    }

    /// Blend for somatic mutation [3.28]: `a self + (1 - a) other` (stays normalised).
    pub fn blend(&self, other: &Histogram, a: f32) -> Histogram {
        let mut h = self.0;
        for (x, &y) in h.iter_mut().zip(&other.0) {
            *x = a * *x + (1.0 - a) * y;
        }
        Histogram(h)
    }
}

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

#[cfg(test)]
mod tests {
    use super::*;

    fn texture(w: usize, h: usize) -> GreyImage {
        GreyImage::from_fn(w, h, |u, v| {
            let (x, y) = (u as f32, v as f32);
            128.0 + 60.0 * (0.31 * x).sin() * (0.17 * y).cos() + 40.0 * (0.05 * x * y).sin()
        })
    }

    #[test]
    fn integral_ncc_equals_direct_ncc_and_is_invariant_to_gain_and_offset() {
        let img = texture(60, 50);
        let patch = img.crop(10, 12, 25, 25);
        let t = NccTemplate::new(patch.data(), 25);
        let ii = Integral::new(&img);
        assert!((t.ncc(&img, &ii, 10, 12) - 1.0).abs() < 1e-4);
        let other = img.crop(20, 15, 25, 25);
        let direct = ncc(patch.data(), other.data());
        assert!((t.ncc(&img, &ii, 20, 15) - direct).abs() < 1e-4);
        // gain and offset do not change zero-mean NCC
        let bright: Vec<f32> = other.data().iter().map(|&p| 0.5 * p + 40.0).collect();
        assert!((ncc(patch.data(), &bright) - direct).abs() < 1e-5);
        // near the bottom-right corner the unpadded fallback is used and agrees
        let corner = img.crop(35, 25, 25, 25);
        let direct = ncc(patch.data(), corner.data());
        assert!((t.ncc(&img, &ii, 35, 25) - direct).abs() < 1e-4);
    }

    #[test]
    fn padded_dot_product_matches_a_plain_loop_for_every_padding() {
        let img = texture(90, 40);
        for size in [3usize, 8, 13, 25, 33] {
            let patch = img.crop(2, 1, size, size);
            let t = NccTemplate::new(patch.data(), size);
            let got = dot_window(&t.data, t.stride, size, &img, 5, 3);
            assert_eq!(t.data.as_ptr() as usize % 64, 0, "aligned template");
            let mut want = 0.0f32;
            for r in 0..size {
                for c in 0..size {
                    want += t.data[r * t.stride + c] * img.get(5 + c, 3 + r);
                }
            }
            assert!(
                (got - want).abs() < 1e-3 * want.abs().max(1.0),
                "size {size}: {got} vs {want}"
            );
        }
    }

    #[test]
    fn scoring_several_templates_at_once_equals_scoring_each() {
        let img = texture(90, 60);
        let ii = Integral::new(&img);
        for size in [7usize, 13, 25] {
            let ts: Vec<NccTemplate> = (0..5)
                .map(|k| NccTemplate::new(img.crop(3 * k, 2 * k, size, size).data(), size))
                .collect();
            let refs: Vec<&NccTemplate> = ts.iter().collect();
            // interior, and the bottom-right corner where the padded rows would overrun
            for (u, v) in [(11isize, 9isize), (90 - size as isize, 60 - size as isize)] {
                let inv = window_inv_norm(&ii, u, v, size);
                for k in 1..=refs.len() {
                    let mut out = vec![9.0f32; k];
                    ncc_many(&refs[..k], &img, u, v, inv, &mut out);
                    for (t, &got) in refs[..k].iter().zip(&out) {
                        let want = t.ncc(&img, &ii, u, v);
                        assert!(
                            (got - want).abs() < 1e-4,
                            "size {size} k {k}: {got} vs {want}"
                        );
                    }
                }
            }
        }
    }

    #[test]
    fn integer_ncc_is_exact_on_both_paths_and_close_to_float_ncc() {
        let img = texture(90, 60);
        let ii = Integral::new(&img);
        let mut region = QuantRegion::default();
        region.rebuild(&img, (0, 0), 90, 60);
        for size in [7usize, 25, 32] {
            let ts: Vec<NccTemplate> = (0..4)
                .map(|k| NccTemplate::new(img.crop(3 * k, 2 * k, size, size).data(), size))
                .collect();
            let qs: Vec<NccTemplateInt> =
                ts.iter().map(|t| NccTemplateInt::new(t).unwrap()).collect();
            let refs: Vec<&NccTemplateInt> = qs.iter().collect();
            for (u, v) in [(11isize, 9isize), (90 - size as isize, 60 - size as isize)] {
                let window = region.window(u, v, size);
                for k in 1..=refs.len() {
                    assert_eq!(
                        int_dots(&refs[..k], size, window, region.stride),
                        int_dots_portable(&refs[..k], size, window, region.stride),
                        "size {size} k {k}"
                    );
                    let mut out = vec![9.0f32; k];
                    ncc_many_int(&refs[..k], &region, u, v, &mut out);
                    for (t, &got) in ts.iter().zip(&out) {
                        // the frame rounded to whole grey levels, the template to 14 bits
                        let want = t.ncc(&img, &ii, u, v);
                        assert!((got - want).abs() < 2e-3, "size {size}: {got} vs {want}");
                    }
                }
            }
        }
        assert!(NccTemplateInt::new(&NccTemplate::new(&[1.0; 33 * 33], 33)).is_none());
        // a flat window scores 0
        let flat = GreyImage::new(40, 40, 250.3);
        region.rebuild(&flat, (0, 0), 40, 40);
        let t = NccTemplateInt::new(&NccTemplate::new(img.crop(5, 5, 25, 25).data(), 25)).unwrap();
        let mut out = [9.0f32];
        ncc_many_int(&[&t], &region, 3, 4, &mut out);
        assert_eq!(out[0], 0.0);
    }

    #[test]
    fn vector_quantisation_equals_the_scalar_cast() {
        let row: Vec<f32> = (0..53)
            .map(|i| match i {
                0 => f32::NAN,
                1 => -3.0,
                2 => 254.5,
                3 => 1e10,
                4 => -0.4,
                _ => i as f32 * 4.87 + 0.5,
            })
            .collect();
        let (mut fast, mut slow) = (vec![0u8; 53], vec![0u8; 53]);
        quantise_row(&row, &mut fast);
        quantise_portable(&row, &mut slow);
        assert_eq!(fast, slow);
        assert_eq!(&slow[..6], &[0, 0, 255, 255, 0, 25]);
    }

    #[test]
    fn exhaustive_search_finds_the_template() {
        let img = texture(120, 100);
        let t = NccTemplate::new(img.crop(47, 33, 25, 25).data(), 25);
        let m = ncc_search(&img, &t, 30, 20, 80).unwrap();
        assert_eq!((m.u, m.v), (47 + 12, 33 + 12));
        assert!(m.ncc > 0.999);
    }

    #[test]
    fn ssd_and_histogram_measures() {
        let a = [1.0, 2.0, 3.0];
        assert_eq!(ssd(&a, &[1.0, 2.0, 5.0]), 4.0);
        assert_eq!(ssd_affinity(&a, &a, 10.0), 1.0);
        assert_eq!(Histogram::bin(0.0), 0);
        assert_eq!(Histogram::bin(17.0), 0);
        assert_eq!(Histogram::bin(17.1), 1);
        assert_eq!(Histogram::bin(255.0), 14);
        let h1 = Histogram::of_values(&[0.0, 0.0, 100.0, 255.0]);
        assert!((h1.0.iter().sum::<f32>() - 1.0).abs() < 1e-6);
        assert!((h1.bhattacharyya(&h1) - 1.0).abs() < 1e-6);
        assert!(h1.hellinger_distance(&h1) < 1e-3);
        let h2 = Histogram::of_values(&[50.0; 4]);
        assert_eq!(h1.bhattacharyya(&h2), 0.0);
        assert_eq!(h1.hellinger_affinity(&h2), 0.0);
        let half = Histogram::of_values(&[0.0, 50.0]);
        let zero = Histogram::of_values(&[0.0]);
        assert!((half.bhattacharyya(&zero) - 0.5f32.sqrt()).abs() < 1e-6);
    }
}
