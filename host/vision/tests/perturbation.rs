//! A perturbation experiment in the manner of Baker & Matthews ("Lucas-Kanade 20 years on"):
//! on real photographs (CC0, see tests/data/LICENSE.md), a 25x25 template is taken at a random
//! textured location, the three corners (top-left, top-right, bottom-left) of its window are
//! displaced by Gaussian noise of standard deviation sigma, the affine warp they define is
//! applied to the image, and the tracker gets one update on the warped frame. It has
//! converged if the template centre is found within 1 px of where the warp moved it. The rate
//! against sigma is printed (the README table) and checked.

use std::path::Path;

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};
use vservo_vision::features::Gradients;
use vservo_vision::{AisTracker, AisTrackerConfig, GreyImage, Representation};

const SIGMAS: [f32; 8] = [0.5, 1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 8.0];
const TRIALS: usize = 40;
/// Side of the sub-image each trial works in.
const SUB: usize = 121;

fn load(name: &str) -> GreyImage {
    GreyImage::load(
        &Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("tests/data")
            .join(name),
    )
    .unwrap()
}

/// One trial: converged (error < 1 px)?
fn trial(img: &GreyImage, config: &AisTrackerConfig, sigma: f32, rng: &mut ChaCha8Rng) -> bool {
    let half = (SUB / 2) as isize;
    // a location worth tracking (Shi-Tomasi: both eigenvalues of the window's structure
    // tensor large), as a tracker would be seeded; a flat patch or a straight edge has
    // nothing, or only a line, to converge to
    let (x0, y0) = loop {
        let x = rng.random_range(half as i64..img.width() as i64 - half as i64) as isize;
        let y = rng.random_range(half as i64..img.height() as i64 - half as i64) as isize;
        let w = img.crop(x - 13, y - 13, 27, 27);
        let g = Gradients::new(&w);
        let (mut a, mut b, mut cc) = (0.0f32, 0.0f32, 0.0f32);
        for v in 1..26 {
            for u in 1..26 {
                let (gx, gy) = (g.gx.get(u, v), g.gy.get(u, v));
                a += gx * gx;
                b += gx * gy;
                cc += gy * gy;
            }
        }
        let min_eig = 0.5 * (a + cc - ((a - cc).powi(2) + 4.0 * b * b).sqrt()) / 625.0;
        if min_eig > 25.0 {
            break (x, y);
        }
    };
    let frame0 = img.crop(x0 - half, y0 - half, SUB, SUB);
    let c = half as f32;
    // corners h_k relative to the centre, displaced by N(0, sigma^2) each coordinate
    let normal = Normal::new(0.0f32, sigma).unwrap();
    let h = [(-12.0f32, -12.0f32), (12.0, -12.0), (-12.0, 12.0)];
    let q: Vec<(f32, f32)> = h
        .iter()
        .map(|&(x, y)| (x + normal.sample(rng), y + normal.sample(rng)))
        .collect();
    // the affine A(p) = M p + d (about the centre) mapping h_k to q_k, solved in closed form
    // from the three corners: columns of M from the two edge vectors
    let m00 = (q[1].0 - q[0].0) / 24.0;
    let m10 = (q[1].1 - q[0].1) / 24.0;
    let m01 = (q[2].0 - q[0].0) / 24.0;
    let m11 = (q[2].1 - q[0].1) / 24.0;
    let d = (q[0].0 + 12.0 * (m00 + m01), q[0].1 + 12.0 * (m10 + m11));
    let det = m00 * m11 - m01 * m10;
    if det.abs() < 1e-3 {
        return false;
    }
    // frame1(x) = frame0(A^-1(x)): the template content moves to the displaced corners
    let frame1 = GreyImage::from_fn(SUB, SUB, |u, v| {
        let (px, py) = (u as f32 - c - d.0, v as f32 - c - d.1);
        let sx = (m11 * px - m01 * py) / det;
        let sy = (-m10 * px + m00 * py) / det;
        frame0.sample(sx + c, sy + c)
    });
    let mut tracker = AisTracker::new(&frame0, &[(c, c)], config.clone()).unwrap();
    let s = tracker.update(&frame1).unwrap()[0];
    (s.u - (c + d.0)).hypot(s.v - (c + d.1)) < 1.0
}

fn rates(config: &AisTrackerConfig) -> Vec<f32> {
    let images = [load("camera.png"), load("coffee_grey.png")];
    SIGMAS
        .iter()
        .enumerate()
        .map(|(k, &sigma)| {
            let mut ok = 0;
            for (i, img) in images.iter().enumerate() {
                let mut rng = ChaCha8Rng::seed_from_u64(100 * k as u64 + i as u64);
                ok += (0..TRIALS)
                    .filter(|_| trial(img, config, sigma, &mut rng))
                    .count();
            }
            100.0 * ok as f32 / (TRIALS * images.len()) as f32
        })
        .collect()
}

#[test]
fn convergence_rate_against_perturbation_sigma() {
    let template = AisTrackerConfig::new(Representation::Template);
    let mut plain = template.clone();
    plain.drift_correction = false;
    let with = rates(&template);
    let without = rates(&plain);
    eprintln!(
        "| sigma (px) | {} |",
        SIGMAS.map(|s| format!("{s}")).join(" | ")
    );
    eprintln!("|---|{}", "---|".repeat(SIGMAS.len()));
    for (name, r) in [
        ("template + drift correction", &with),
        ("template, AIS only", &without),
    ] {
        eprintln!(
            "| {name} | {} |",
            r.iter()
                .map(|x| format!("{x:.0} %"))
                .collect::<Vec<_>>()
                .join(" | ")
        );
    }
    // small perturbations converge almost always; large ones much less
    assert!(with[1] >= 85.0, "sigma 1: {}", with[1]);
    assert!(without[1] >= 80.0, "sigma 1: {}", without[1]);
    assert!(with[7] < with[1] && without[7] < without[1]);
    // the rotation-aware refinement helps under affine distortion
    assert!(with.iter().sum::<f32>() >= without.iter().sum::<f32>());
}
