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
//! them, does without the integral images where the CPU has AVX-512 VNNI or AVX2:
//! [`ncc_many_int`] (whole grey levels and 14-bit templates, exact in integers) sums the
//! window's statistics in the pass that loads it for the dot products
//! ([`int_kernel_available`]).
//!
//! Two environment variables take, on a machine that has the instructions, the path of one
//! that has not (to reproduce what another machine runs): `VSERVO_NO_VNNI=1` (no AVX-512
//! VNNI kernel) and `VSERVO_NO_AVX512=1` (no AVX-512 kernel at all: what an AVX2-only CPU runs).

mod histogram;
mod measures;
mod ncc;
mod ncc_int;
mod search;
#[cfg(target_arch = "x86_64")]
mod simd;
#[cfg(test)]
mod tests;

pub use histogram::{Histogram, HIST_BINS};
pub use measures::{ncc, ncc_affinity, ssd, ssd_affinity};
pub use ncc::{
    dot_padded, dot_padded_portable, dot_window, ncc_many, window_inv_norm, NccTemplate,
};
pub use ncc_int::{int_kernel_available, ncc_many_int, quantise_row, NccTemplateInt, QuantRegion};
pub use search::{ncc_search, Match};

/// Whether the AVX-512F kernels may run (the tracker's, and the renderer's rows): the CPU has
/// AVX-512F and `VSERVO_NO_AVX512` is unset (or `0`).
#[cfg(target_arch = "x86_64")]
pub fn avx512_enabled() -> bool {
    static ENABLED: std::sync::OnceLock<bool> = std::sync::OnceLock::new();
    *ENABLED.get_or_init(|| {
        !env_flag("VSERVO_NO_AVX512") && std::arch::is_x86_feature_detected!("avx512f")
    })
}

/// Whether environment variable `name` is set to something other than `0`.
pub(crate) fn env_flag(name: &str) -> bool {
    std::env::var_os(name).is_some_and(|v| v != "0")
}
