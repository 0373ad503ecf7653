//! Zero-mean NCC in integers: whole grey levels against 14-bit templates, exact in `i32`, with
//! the window's statistics summed in the pass that loads it ([`ncc_many_int`]). It pays off only
//! with the AVX-512 VNNI kernel ([`int_kernel_available`]).

use super::ncc::NccTemplate;
#[cfg(target_arch = "x86_64")]
use super::simd::{int_dots_avx2, int_dots_avx512, quantise_avx2, quantise_avx512};
use crate::image::GreyImage;

/// A grey-level window region quantised to whole grey levels (`u8`), for [`ncc_many_int`].
/// Rows are padded by 32 bytes so that a 32-byte load at any column stays inside the buffer.
#[derive(Debug, Clone, Default)]
pub struct QuantRegion {
    u0: isize,
    v0: isize,
    width: usize,
    height: usize,
    pub(super) stride: usize,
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

    /// Where in [`QuantRegion::data`] the window of `size` px whose top-left is (u, v) in
    /// image coordinates starts.
    pub(super) fn offset(&self, u: isize, v: isize, size: usize) -> usize {
        assert!(
            u >= self.u0
                && v >= self.v0
                && (u - self.u0) as usize + size <= self.width
                && (v - self.v0) as usize + size <= self.height,
            "window inside the quantised region"
        );
        (v - self.v0) as usize * self.stride + (u - self.u0) as usize
    }

    /// The rows at [`QuantRegion::stride`], each followed by 32 bytes of padding.
    pub(super) fn data(&self) -> &[u8] {
        &self.data
    }
}

/// `out[i]` = `row[i]` rounded half up to a whole grey level in [0, 255] (AVX-512 or AVX2 when
/// the CPU has it: the scalar loop was a tenth of the tracker's time).
pub fn quantise_row(row: &[f32], out: &mut [u8]) {
    assert_eq!(row.len(), out.len());
    let mut done = 0;
    #[cfg(target_arch = "x86_64")]
    if super::avx512_enabled() {
        // SAFETY: the CPU supports the feature the function is compiled for.
        done = unsafe { quantise_avx512(row, out) };
    } else if std::arch::is_x86_feature_detected!("avx2") {
        // SAFETY: as above.
        unsafe { quantise_avx2(row, out) };
        return;
    }
    quantise_portable(&row[done..], &mut out[done..]);
}

/// Portable [`quantise_row`].
#[inline(always)]
pub(super) fn quantise_portable(row: &[f32], out: &mut [u8]) {
    for (o, &p) in out.iter_mut().zip(row) {
        // the float-to-int cast saturates to [0, 255] (and takes NaN to 0)
        *o = (p + 0.5) as u8;
    }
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

/// Zero-mean NCC of up to four same-size integer templates with the windows of `region`
/// whose top-left corners are `corners` in image coordinates (the tracker's scoring): `out`
/// holds `templates.len()` values per corner, in order.
///
/// Why integers: the products and sums of whole grey levels with 14-bit template values are
/// exact in `i32`, so the window's sum and sum of squares come out of the same pass exactly
/// (no cancellation in `q - s^2 / n`, no integral images to build), and the AVX-512 VNNI
/// instruction `vpdpwssd` does 32 multiply-adds in one, half the instructions of an `f32`
/// kernel that sums the statistics too. The price is rounding the frame to whole grey levels
/// (a camera's frames are whole grey levels already; the renderer's noise is 2 grey levels
/// against the rounding's 0.3) and the template to 14 bits (NCC within 2e-3 of the `f32` NCC,
/// tested). Results are exact, so the SIMD and the portable path agree to the bit.
///
/// Why many windows in one call: the integer sums of a batch are made in one loop, then the
/// NCCs in another. One window's sums end in a chain of reductions, a square root and a
/// division; one at a time, each window waited on the one before it.
pub fn ncc_many_int(
    templates: &[&NccTemplateInt],
    region: &QuantRegion,
    corners: &[(isize, isize)],
    out: &mut [f32],
) {
    let k = templates.len();
    assert!(k <= 4 && out.len() >= k * corners.len());
    let Some(first) = templates.first() else {
        return;
    };
    let size = first.size;
    assert!(
        templates.iter().all(|t| t.size == size),
        "templates of one size"
    );
    const BATCH: usize = 32;
    let mut starts = [0usize; BATCH];
    let mut sums = [WindowSums::default(); BATCH];
    let n = (size * size) as i64;
    for (corners, out) in corners.chunks(BATCH).zip(out.chunks_mut(k * BATCH)) {
        for (s, &(u, v)) in starts.iter_mut().zip(corners) {
            *s = region.offset(u, v, size);
        }
        let m = corners.len();
        int_dots(
            templates,
            size,
            region.data(),
            region.stride,
            &starts[..m],
            &mut sums[..m],
        );
        for (w, out) in sums[..m].iter().zip(out.chunks_exact_mut(k)) {
            let (s, q) = (i64::from(w.sum), i64::from(w.sq));
            // n^2 times the variance, exact
            let var_nn = n * q - s * s;
            if var_nn <= 0 {
                out.fill(0.0);
                continue;
            }
            let window_norm = (var_nn as f32).sqrt();
            for ((o, t), &d) in out.iter_mut().zip(templates).zip(&w.dots) {
                // n sum (t - mean t) p = n sum t p - sum t sum p, exact; over both norms times n
                let num = (n * i64::from(d) - t.sum * s) as f32;
                *o = if t.textured {
                    (num * t.inv_norm / window_norm).clamp(-1.0, 1.0)
                } else {
                    0.0
                };
            }
        }
    }
}

/// One window's integer sums against up to four templates: `dots[k]` = sum t_k p, `sum` =
/// sum p, `sq` = sum p^2.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub(super) struct WindowSums {
    pub(super) dots: [i32; 4],
    pub(super) sum: i32,
    pub(super) sq: i32,
}

/// The SIMD kernels of [`int_dots`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(super) enum IntKernel {
    /// AVX-512 VNNI (`vpdpwssd`, 32 multiply-adds per instruction).
    Vnni,
    /// AVX2 (`vpmaddwd` and an addition, 16 per two instructions).
    Avx2,
}

/// [`int_dots`]'s kernel on this CPU: VNNI where it has it, else AVX2 (`VSERVO_NO_VNNI=1` or
/// `VSERVO_NO_AVX512=1` in the environment: AVX2, as on a CPU without VNNI).
fn int_kernel() -> Option<IntKernel> {
    static KERNEL: std::sync::OnceLock<Option<IntKernel>> = std::sync::OnceLock::new();
    *KERNEL.get_or_init(|| {
        #[cfg(target_arch = "x86_64")]
        {
            use std::arch::is_x86_feature_detected as has;
            let vnni = has!("avx512bw") && has!("avx512vnni");
            if vnni && super::avx512_enabled() && !super::env_flag("VSERVO_NO_VNNI") {
                return Some(IntKernel::Vnni);
            }
            if has!("avx2") {
                return Some(IntKernel::Avx2);
            }
        }
        None
    })
}

/// Whether [`ncc_many_int`] has a SIMD kernel on this CPU (AVX-512 VNNI or AVX2). Without one
/// the portable integer loop is slower than the integral images with `ncc_many`, which the
/// tracker then uses.
pub fn int_kernel_available() -> bool {
    int_kernel().is_some()
}

/// [`ncc_many_int`]'s dot products and window sums of the windows of `size` rows that start
/// at `starts` in `img` (rows `stride` apart, each readable 32 bytes past its start), with this
/// CPU's kernel ([`int_kernel`]).
pub(super) fn int_dots(
    templates: &[&NccTemplateInt],
    size: usize,
    img: &[u8],
    stride: usize,
    starts: &[usize],
    out: &mut [WindowSums],
) {
    match int_kernel() {
        // SAFETY: `int_kernel` names only a kernel whose features the CPU has.
        #[cfg(target_arch = "x86_64")]
        Some(kernel) => unsafe { int_dots_with(kernel, templates, size, img, stride, starts, out) },
        _ => int_dots_portable(templates, size, img, stride, starts, out),
    }
}

/// [`int_dots`] with `kernel`.
///
/// # Safety
/// The CPU must have the features of `kernel` (AVX-512F, BW and VNNI; or AVX2).
#[cfg(target_arch = "x86_64")]
pub(super) unsafe fn int_dots_with(
    kernel: IntKernel,
    templates: &[&NccTemplateInt],
    size: usize,
    img: &[u8],
    stride: usize,
    starts: &[usize],
    out: &mut [WindowSums],
) {
    let t = |k: usize| templates[k.min(templates.len() - 1)].values();
    macro_rules! kernel {
        ($($k:expr),+) => {
            // SAFETY: the caller guarantees the CPU's features; the bounds are asserted inside.
            unsafe {
                match kernel {
                    IntKernel::Vnni => int_dots_avx512([$(t($k)),+], size, img, stride, starts, out),
                    IntKernel::Avx2 => int_dots_avx2([$(t($k)),+], size, img, stride, starts, out),
                }
            }
        };
    }
    match templates.len() {
        0 => {}
        1 => kernel!(0),
        2 => kernel!(0, 1),
        3 => kernel!(0, 1, 2),
        _ => kernel!(0, 1, 2, 3),
    }
}

/// Portable [`int_dots`].
pub(super) fn int_dots_portable(
    templates: &[&NccTemplateInt],
    size: usize,
    img: &[u8],
    stride: usize,
    starts: &[usize],
    out: &mut [WindowSums],
) {
    for (&start, o) in starts.iter().zip(out.iter_mut()) {
        *o = WindowSums::default();
        for r in 0..size {
            let row = &img[start + r * stride..start + r * stride + size];
            for &p in row {
                let p = i32::from(p);
                o.sum += p;
                o.sq += p * p;
            }
            for (d, t) in o.dots.iter_mut().zip(templates) {
                let tr = &t.values()[r * 32..r * 32 + size];
                *d += tr
                    .iter()
                    .zip(row)
                    .map(|(&a, &p)| i32::from(a) * i32::from(p))
                    .sum::<i32>();
            }
        }
    }
}
