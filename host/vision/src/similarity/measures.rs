//! Direct similarity measures of two equal patches: zero-mean NCC [3.16] and SSD [3.14], and
//! their affinities in [0, 1] as [3.22] needs.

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
