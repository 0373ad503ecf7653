//! The x86-64 SIMD kernels (AVX2, AVX2 + FMA, AVX-512F, AVX-512 VNNI). Each is `unsafe` because it
//! is compiled for CPU features the caller must have checked at run time; the portable
//! versions beside their callers give the same results (the tests compare them).

#[cfg(target_arch = "x86_64")]
use super::ncc_int::WindowSums;

/// [`quantise_row`] 16 pixels at a time; returns how many it did (a multiple of 16).
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
pub(super) unsafe fn quantise_avx512(row: &[f32], out: &mut [u8]) -> usize {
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

/// The bounds every load of the integer kernels stays inside: windows of `size` rows (1 to 32)
/// starting at `starts` in `img`, read 32 bytes at a time at `stride`, and `size` template rows
/// of 32 values.
#[cfg(target_arch = "x86_64")]
fn assert_int_bounds<const K: usize>(
    t: &[&[i16]; K],
    size: usize,
    img: &[u8],
    stride: usize,
    starts: &[usize],
    out: &[WindowSums],
) {
    assert!((1..=32).contains(&size) && (1..=4).contains(&K));
    // the template rows are 64-byte lines ([`NccTemplateInt`]): aligned loads
    assert!(t
        .iter()
        .all(|t| t.len() >= size * 32 && (t.as_ptr() as usize).is_multiple_of(64)));
    assert!(out.len() >= starts.len());
    let last = starts.iter().max().copied().unwrap_or(0);
    assert!(img.len() >= last + (size - 1) * stride + 32);
}

/// The sums of the eight `i32` lanes of each of `v[..n]` (wrapping, as the portable loop's
/// integer sums would), four vectors at a time with horizontal additions: a quarter of the
/// instructions of reducing each vector on its own, which a window's few dozen row
/// instructions would otherwise have to carry six times.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
#[inline]
fn lane_sums<const N: usize>(v: [std::arch::x86_64::__m256i; N]) -> [i32; N] {
    use std::arch::x86_64::*;
    let mut out = [0i32; N];
    for (group, sums) in v.chunks(4).zip(out.chunks_mut(4)) {
        let at = |i: usize| group.get(i).copied().unwrap_or(_mm256_setzero_si256());
        // [a01 a23 b01 b23 c01 c23 d01 d23 | the same of lanes 4-7]
        let h = _mm256_hadd_epi32(
            _mm256_hadd_epi32(at(0), at(1)),
            _mm256_hadd_epi32(at(2), at(3)),
        );
        let total = _mm_add_epi32(_mm256_castsi256_si128(h), _mm256_extracti128_si256::<1>(h));
        let mut lanes = [0i32; 4];
        // SAFETY: `lanes` holds four i32.
        unsafe { _mm_storeu_si128(lanes.as_mut_ptr().cast(), total) };
        sums.copy_from_slice(&lanes[..sums.len()]);
    }
    out
}

/// AVX-512 kernel of [`int_dots`]: per window row, 32 grey levels widened to `i16` (masked
/// to the window's width) and `vpdpwssd` into two accumulators per quantity (row parity).
/// The windows are one loop, so that the processor overlaps one window's reduction with the
/// next one's rows.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f,avx512bw,avx512vnni")]
pub(super) unsafe fn int_dots_avx512<const K: usize>(
    t: [&[i16]; K],
    size: usize,
    img: &[u8],
    stride: usize,
    starts: &[usize],
    out: &mut [WindowSums],
) {
    use std::arch::x86_64::*;
    assert_int_bounds(&t, size, img, stride, starts, out);
    let mask: __mmask32 = (u64::MAX >> (64 - size)) as u32;
    let ones = _mm512_set1_epi16(1);
    let zero = _mm512_setzero_si512();
    let tp = t.map(|t| t.as_ptr());
    for (&start, o) in starts.iter().zip(out.iter_mut()) {
        let (mut acc, mut sum, mut sq) = ([[zero; 2]; K], [zero; 2], [zero; 2]);
        // SAFETY: start + (size - 1) * stride + 32 <= img.len(), asserted above.
        let ip = unsafe { img.as_ptr().add(start) };
        macro_rules! row {
            ($r:expr, $p:literal) => {
                // SAFETY: r * stride + 32 <= img.len() - start and r * 32 + 32 <= t.len(),
                // asserted above.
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
        // the two parities added, then the halves of each 512-bit vector
        let half = |a: [__m512i; 2]| {
            let a = _mm512_add_epi32(a[0], a[1]);
            _mm256_add_epi32(_mm512_castsi512_si256(a), _mm512_extracti64x4_epi64::<1>(a))
        };
        let mut v = [_mm256_setzero_si256(); 6];
        for k in 0..K {
            v[k] = half(acc[k]);
        }
        (v[4], v[5]) = (half(sum), half(sq));
        let s = lane_sums(v);
        o.dots[..K].copy_from_slice(&s[..K]);
        (o.sum, o.sq) = (s[4], s[5]);
    }
}

/// AVX2 kernel of [`int_dots`], for CPUs without AVX-512 VNNI: per window row, two halves of
/// 16 grey levels, each loaded and widened to `i16` in one instruction (the values past the
/// window's width zeroed), and `vpmaddwd` (pairs of `i16` products summed into `i32`) into
/// one accumulator per quantity. Two instructions for 16 multiply-adds where VNNI needs one
/// for 32. The window's sum is kept in `i16` lanes (at most 2 * 255 per lane and row, 12,750
/// over 25 rows; 16,320 over 32), widened once at the end. The sums are the same integers, so
/// the result is the VNNI kernel's and the portable loop's to the bit.
///
/// The loads are written so that the compiler keeps each one instruction: built for
/// `x86-64-v2`, it splits an unaligned 32-byte load into two 16-byte halves and an insert
/// (five of the thirty instructions of a row were those). So the pixels are loaded as the two
/// halves the widening needs anyway, and the template rows, which are aligned, with aligned
/// loads.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
pub(super) unsafe fn int_dots_avx2<const K: usize>(
    t: [&[i16]; K],
    size: usize,
    img: &[u8],
    stride: usize,
    starts: &[usize],
    out: &mut [WindowSums],
) {
    use std::arch::x86_64::*;
    assert_int_bounds(&t, size, img, stride, starts, out);
    // 0xFFFF in the `i16` lanes of the window's columns (index < size), 0 past them, for
    // each half of a row
    let index = _mm256_setr_epi16(0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12, 13, 14, 15);
    let width = _mm256_set1_epi16(size as i16);
    let keep_lo = _mm256_cmpgt_epi16(width, index);
    let keep_hi = _mm256_cmpgt_epi16(width, _mm256_add_epi16(index, _mm256_set1_epi16(16)));
    let zero = _mm256_setzero_si256();
    let tp = t.map(|t| t.as_ptr());
    for (&start, o) in starts.iter().zip(out.iter_mut()) {
        let (mut acc, mut sum, mut sq) = ([zero; K], zero, zero);
        // SAFETY: start + (size - 1) * stride + 32 <= img.len(), asserted above.
        let ip = unsafe { img.as_ptr().add(start) };
        for r in 0..size {
            // SAFETY: r * stride + 32 <= img.len() - start and r * 32 + 32 <= t.len(),
            // asserted above; the template rows are 64-byte aligned.
            unsafe {
                let row = ip.add(r * stride);
                let lo =
                    _mm256_and_si256(_mm256_cvtepu8_epi16(_mm_loadu_si128(row.cast())), keep_lo);
                let hi = _mm256_and_si256(
                    _mm256_cvtepu8_epi16(_mm_loadu_si128(row.add(16).cast())),
                    keep_hi,
                );
                sum = _mm256_add_epi16(sum, _mm256_add_epi16(lo, hi));
                sq = _mm256_add_epi32(
                    sq,
                    _mm256_add_epi32(_mm256_madd_epi16(lo, lo), _mm256_madd_epi16(hi, hi)),
                );
                for k in 0..K {
                    let t_lo = _mm256_load_si256(tp[k].add(r * 32).cast());
                    let t_hi = _mm256_load_si256(tp[k].add(r * 32 + 16).cast());
                    acc[k] = _mm256_add_epi32(
                        acc[k],
                        _mm256_add_epi32(_mm256_madd_epi16(lo, t_lo), _mm256_madd_epi16(hi, t_hi)),
                    );
                }
            }
        }
        let mut v = [zero; 6];
        v[..K].copy_from_slice(&acc);
        // the i16 sums, non-negative and below 2^15, widened in pairs
        (v[4], v[5]) = (_mm256_madd_epi16(sum, _mm256_set1_epi16(1)), sq);
        let s = lane_sums(v);
        o.dots[..K].copy_from_slice(&s[..K]);
        (o.sum, o.sq) = (s[4], s[5]);
    }
}

/// [`quantise_row`] with AVX2, 32 pixels at a time, the rest by the portable loop. Written
/// out because the compiler turns the saturating cast of the portable loop into one scalar
/// conversion and byte insert per pixel, even when built for AVX2.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
pub(super) unsafe fn quantise_avx2(row: &[f32], out: &mut [u8]) {
    use std::arch::x86_64::*;
    let n = row.len().min(out.len()) / 32 * 32;
    let (half, zero, top) = (
        _mm256_set1_ps(0.5),
        _mm256_setzero_ps(),
        _mm256_set1_ps(255.0),
    );
    // the scalar cast: max(NaN, 0) is 0 (maxps returns its second operand when either is
    // NaN), clamped to 255, truncated
    let whole = |p: *const f32| {
        // SAFETY: the caller loads inside `row` (i + 32 <= n).
        let x = unsafe { _mm256_loadu_ps(p) };
        _mm256_cvttps_epi32(_mm256_min_ps(
            _mm256_max_ps(_mm256_add_ps(x, half), zero),
            top,
        ))
    };
    // the packs below work within 128-bit lanes: double words [a0-3 b0-3 c0-3 d0-3 | a4-7
    // b4-7 c4-7 d4-7] back into order
    let order = _mm256_setr_epi32(0, 4, 1, 5, 2, 6, 3, 7);
    for i in (0..n).step_by(32) {
        // SAFETY: i + 32 <= n <= the length of both slices.
        unsafe {
            let p = row.as_ptr().add(i);
            let ab = _mm256_packus_epi32(whole(p), whole(p.add(8)));
            let cd = _mm256_packus_epi32(whole(p.add(16)), whole(p.add(24)));
            let bytes = _mm256_permutevar8x32_epi32(_mm256_packus_epi16(ab, cd), order);
            _mm256_storeu_si256(out.as_mut_ptr().add(i).cast(), bytes);
        }
    }
    super::ncc_int::quantise_portable(&row[n..], &mut out[n..]);
}

/// AVX-512F kernel of [`ncc_many`] for rows of 32 floats (templates of 17 to 32 px): K
/// templates against one image window. Each window row (two 16-float chunks) is loaded once
/// and feeds 2 K fused multiply-adds, into four accumulators per template (row parity x chunk)
/// so that consecutive FMAs do not wait on each other; all indices are constants, so the
/// accumulators stay in registers.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
pub(super) unsafe fn dots32_avx512<const K: usize>(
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

/// AVX2 + FMA kernel: four independent 8-lane accumulators kept in registers (each row's
/// 32-float chunk feeds all four), so consecutive fused multiply-adds do not wait on each other.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
pub(super) unsafe fn dot_padded_avx2(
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
