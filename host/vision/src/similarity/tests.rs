use super::ncc_int::{int_dots, int_dots_portable, quantise_portable, WindowSums};
#[cfg(target_arch = "x86_64")]
use super::ncc_int::{int_dots_with, IntKernel};
use crate::image::GreyImage;
use crate::integral::Integral;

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

/// The integer kernels this CPU can run.
#[cfg(target_arch = "x86_64")]
fn simd_kernels() -> Vec<IntKernel> {
    use std::arch::is_x86_feature_detected as has;
    let vnni = has!("avx512f") && has!("avx512bw") && has!("avx512vnni");
    [(IntKernel::Vnni, vnni), (IntKernel::Avx2, has!("avx2"))]
        .into_iter()
        .filter_map(|(k, ok)| ok.then_some(k))
        .collect()
}

#[test]
fn integer_ncc_is_exact_on_every_path_and_close_to_float_ncc() {
    let img = texture(90, 60);
    let ii = Integral::new(&img);
    let mut region = QuantRegion::default();
    region.rebuild(&img, (0, 0), 90, 60);
    for size in [7usize, 25, 32] {
        let ts: Vec<NccTemplate> = (0..4)
            .map(|k| NccTemplate::new(img.crop(3 * k, 2 * k, size, size).data(), size))
            .collect();
        let qs: Vec<NccTemplateInt> = ts.iter().map(|t| NccTemplateInt::new(t).unwrap()).collect();
        let refs: Vec<&NccTemplateInt> = qs.iter().collect();
        // the frame's rounding to whole grey levels weighs more in a window of 49 pixels (up
        // to 3.6e-3 over these windows) than in the tracker's 625 (under 1e-3)
        let tol = if size < 25 { 5e-3 } else { 2e-3 };
        // interior, the bottom-right corner where the padded rows would overrun, and more
        // windows than one batch of the kernels, scattered
        let (w, h) = (90 - size as isize, 60 - size as isize);
        let mut corners = vec![(11isize, 9isize), (w, h), (0, 0)];
        corners.extend((0..70).map(|i| ((i * 37) % (w + 1), (i * 11) % (h + 1))));
        let starts: Vec<usize> = corners
            .iter()
            .map(|&(u, v)| region.offset(u, v, size))
            .collect();
        let (data, stride) = (region.data(), region.stride);
        for k in 1..=refs.len() {
            let sums = |f: &dyn Fn(&mut [WindowSums])| {
                let mut out = vec![WindowSums::default(); starts.len()];
                f(&mut out);
                out
            };
            let portable = sums(&|o| int_dots_portable(&refs[..k], size, data, stride, &starts, o));
            let got = sums(&|o| int_dots(&refs[..k], size, data, stride, &starts, o));
            assert_eq!(got, portable, "size {size} k {k}");
            // every SIMD kernel this CPU has, whichever `int_dots` chose
            #[cfg(target_arch = "x86_64")]
            for kernel in simd_kernels() {
                // SAFETY: `simd_kernels` lists only kernels this CPU has.
                let got = sums(&|o| unsafe {
                    int_dots_with(kernel, &refs[..k], size, data, stride, &starts, o)
                });
                assert_eq!(got, portable, "{kernel:?} size {size} k {k}");
            }
            let mut out = vec![9.0f32; k * corners.len()];
            ncc_many_int(&refs[..k], &region, &corners, &mut out);
            for (&(u, v), out) in corners.iter().zip(out.chunks_exact(k)) {
                // a window scored alone, as in a batch
                let mut alone = vec![9.0f32; k];
                ncc_many_int(&refs[..k], &region, &[(u, v)], &mut alone);
                assert_eq!(out, &alone[..]);
                for (t, &got) in ts.iter().zip(out) {
                    // the frame rounded to whole grey levels, the template to 14 bits
                    let want = t.ncc(&img, &ii, u, v);
                    assert!((got - want).abs() < tol, "size {size}: {got} vs {want}");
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
    ncc_many_int(&[&t], &region, &[(3, 4)], &mut out);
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
    #[cfg(target_arch = "x86_64")]
    if std::arch::is_x86_feature_detected!("avx2") {
        let mut avx2 = vec![0u8; 53];
        // SAFETY: the CPU has AVX2.
        unsafe { super::simd::quantise_avx2(&row, &mut avx2) };
        assert_eq!(avx2, slow);
    }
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
