//! Rendered frames with known ground truth, for tests, benchmarks and the `vservo track`
//! reproduction command. Test/bench support: the tracker and calibration never call this.
//!
//! - [`value_noise`]: a seeded multi-octave procedural texture (blobs from ~3 to ~50 px, so
//!   that both a 25x25 template and its 15-bin histogram are distinctive);
//! - [`render_target`]: a textured square target pasted onto a background under rotation and
//!   translation (bilinear sampling), with optional Gaussian noise;
//! - [`table31_path`]: the path of the reference's Table 3.1 experiment;
//! - [`render_checkerboard`]: a planar checkerboard seen by a pinhole camera, supersampled.

use nalgebra::{Matrix3, Vector3};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};

use super::image::GreyImage;

/// A `width x height` value-noise texture: octaves of random lattice values at spacings 48, 24,
/// 12, 6 and 3 px, smoothstep-interpolated, summed with slowly falling amplitudes (so that a
/// 25x25 window holds detail, not just a ramp of the coarsest octave) and stretched to grey
/// levels [20, 235].
pub fn value_noise(width: usize, height: usize, seed: u64) -> GreyImage {
    let smooth = |t: f32| t * t * (3.0 - 2.0 * t);
    // Per octave, its lattice values, each row's lattice cell and blend factor, each column's
    // blend factor, and the runs of columns in one lattice cell: the arithmetic of one pixel
    // at a time, with every hash computed once instead of six times a pixel per octave, and
    // each cell's corner values and differences once per row (the bits are the same:
    // `value_noise_per_pixel` in the tests).
    struct Octave {
        amp: f32,
        /// Lattice column i and the columns u0..u1 in its cell.
        runs: Vec<(usize, std::ops::Range<usize>)>,
        fx: Vec<f32>,
        rows: Vec<(usize, f32)>,
        ni: usize,
        lattice: Vec<f32>,
    }
    let octaves: Vec<Octave> = OCTAVES
        .iter()
        .enumerate()
        .map(|(o, &(cell, amp))| {
            let axis = |n: usize| -> Vec<(usize, f32)> {
                (0..n)
                    .map(|p| {
                        let x = p as f32 / cell;
                        (x.floor() as usize, smooth(x - x.floor()))
                    })
                    .collect()
            };
            let (cols, rows) = (axis(width), axis(height));
            let ni = cols.last().map_or(0, |c| c.0) + 2;
            let nj = rows.last().map_or(0, |r| r.0) + 2;
            let lattice: Vec<f32> = (0..nj)
                .flat_map(|j| (0..ni).map(move |i| (i, j)))
                .map(|(i, j)| lattice_value(seed, o as u64, i as i64, j as i64))
                .collect();
            let mut runs: Vec<(usize, std::ops::Range<usize>)> = Vec::new();
            for (u, &(i, _)) in cols.iter().enumerate() {
                match runs.last_mut() {
                    Some((last, r)) if *last == i => r.end = u + 1,
                    _ => runs.push((i, u..u + 1)),
                }
            }
            Octave {
                amp,
                runs,
                fx: cols.iter().map(|c| c.1).collect(),
                rows,
                ni,
                lattice,
            }
        })
        .collect();
    let raw = GreyImage::from_rows_par(width, height, |v, row| {
        for o in &octaves {
            let (j, fy) = o.rows[v];
            let (r0, r1) = (&o.lattice[j * o.ni..], &o.lattice[(j + 1) * o.ni..]);
            for (i, cols) in &o.runs {
                let (c0, d0) = (r0[*i], r0[i + 1] - r0[*i]);
                let (c1, d1) = (r1[*i], r1[i + 1] - r1[*i]);
                for (s, &fx) in row[cols.clone()].iter_mut().zip(&o.fx[cols.clone()]) {
                    let a = c0 + fx * d0;
                    let b = c1 + fx * d1;
                    *s += o.amp * (a + fy * (b - a));
                }
            }
        }
    });
    stretch_to_grey(&raw)
}

/// `raw` stretched to grey levels [20, 235].
fn stretch_to_grey(raw: &GreyImage) -> GreyImage {
    let (lo, hi) = raw
        .data()
        .iter()
        .fold((f32::MAX, f32::MIN), |(l, h), &p| (l.min(p), h.max(p)));
    let scale = if hi > lo { 215.0 / (hi - lo) } else { 0.0 };
    GreyImage::from_rows_par(raw.width(), raw.height(), |v, row| {
        for (o, &p) in row.iter_mut().zip(raw.row(v)) {
            *o = 20.0 + (p - lo) * scale;
        }
    })
}

/// [`value_noise`]'s octaves: lattice spacing (px) and amplitude.
const OCTAVES: [(f32, f32); 5] = [
    (48.0, 0.7),
    (24.0, 0.6),
    (12.0, 0.5),
    (6.0, 0.35),
    (3.0, 0.2),
];

/// The random value in [0, 1) of lattice point (i, j) of octave `o`: SplitMix64 of (seed,
/// octave, lattice point), deterministic, no tables.
fn lattice_value(seed: u64, o: u64, i: i64, j: i64) -> f32 {
    let mut z = seed
        .wrapping_add(o.wrapping_mul(0x9E37_79B9_7F4A_7C15))
        .wrapping_add((i as u64).wrapping_mul(0xBF58_476D_1CE4_E5B9))
        .wrapping_add((j as u64).wrapping_mul(0x94D0_49BB_1331_11EB));
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^= z >> 31;
    (z >> 40) as f32 / (1u64 << 24) as f32
}

/// Renders `target` onto `background` with the target's centre at (u, v) and rotated by
/// `angle` radians (positive turns +u towards +v), bilinear sampling, then adds Gaussian noise
/// of `noise_sigma` grey levels (seeded) and clamps to [0, 255].
pub fn render_target(
    background: &GreyImage,
    target: &GreyImage,
    u: f32,
    v: f32,
    angle: f32,
    noise_sigma: f32,
    seed: u64,
) -> GreyImage {
    let (c, s) = (angle.cos(), angle.sin());
    let tcu = (target.width() as f32 - 1.0) / 2.0;
    let tcv = (target.height() as f32 - 1.0) / 2.0;
    let (tw, th) = (target.width() as f32, target.height() as f32);
    // only the target's bounding box needs resampling; the rest is the background
    let reach = tcu.hypot(tcv) + 2.0;
    let mut img = background.clone();
    let x0 = (u - reach).floor().max(0.0) as usize;
    let y0 = (v - reach).floor().max(0.0) as usize;
    let x1 = ((u + reach).ceil().max(0.0) as usize).min(background.width());
    let y1 = ((v + reach).ceil().max(0.0) as usize).min(background.height());
    for y in y0..y1 {
        for x in x0..x1 {
            let (dx, dy) = (x as f32 - u, y as f32 - v);
            // inverse rotation into target coordinates
            let tx = c * dx + s * dy + tcu;
            let ty = -s * dx + c * dy + tcv;
            if tx >= -0.5 && ty >= -0.5 && tx <= tw - 0.5 && ty <= th - 0.5 {
                img.set(x, y, target.sample(tx, ty));
            }
        }
    }
    add_noise(&mut img, noise_sigma, seed);
    img
}

/// Adds seeded Gaussian noise and clamps to [0, 255].
pub fn add_noise(img: &mut GreyImage, sigma: f32, seed: u64) {
    if sigma <= 0.0 {
        return;
    }
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let normal = Normal::new(0.0f32, sigma).expect("sigma > 0");
    for p in img.data_mut() {
        *p = (*p + normal.sample(&mut rng)).clamp(0.0, 255.0);
    }
}

/// One pose of the Table 3.1 target: centre (u, v) and rotation (radians).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PathPose {
    /// Column of the target centre.
    pub u: f32,
    /// Row of the target centre.
    pub v: f32,
    /// Rotation of the target, radians.
    pub angle: f32,
}

/// The Table 3.1 path (docs/reference.md §4): `v = 0.0056 u^2 - 3.55 u + 690` from u = 90 to
/// `u_end`, `du` pixels of u per frame, rotated a further 25 degrees every 80 px of u (read
/// here as a continuous rotation at that rate).
pub fn table31_path(du: f32, u_end: f32) -> Vec<PathPose> {
    let mut poses = Vec::new();
    let mut u = 90.0f32;
    while u <= u_end + 1e-3 {
        poses.push(PathPose {
            u,
            v: 0.0056 * u * u - 3.55 * u + 690.0,
            angle: (25.0f32).to_radians() * (u - 90.0) / 80.0,
        });
        u += du;
    }
    poses
}

/// The Table 3.1 experiment as a frame sequence: a 161x161 value-noise target on a 640x480
/// value-noise background, moving along [`table31_path`] with `du` px of u per frame (u from 90
/// to 550), Gaussian noise of `noise_sigma` grey levels; everything seeded by `seed`.
#[derive(Debug, Clone)]
pub struct Table31 {
    background: GreyImage,
    target: GreyImage,
    /// The target centre and rotation per frame (ground truth).
    pub path: Vec<PathPose>,
    noise_sigma: f32,
    seed: u64,
}

impl Table31 {
    /// The sequence for one run.
    pub fn new(seed: u64, du: f32, noise_sigma: f32) -> Self {
        Self {
            background: value_noise(640, 480, 1000 + seed),
            target: value_noise(161, 161, seed),
            path: table31_path(du, 550.0),
            noise_sigma,
            seed,
        }
    }

    /// Number of frames.
    pub fn len(&self) -> usize {
        self.path.len()
    }

    /// Whether there are no frames.
    pub fn is_empty(&self) -> bool {
        self.path.is_empty()
    }

    /// Frame `i` (rendered on demand: a whole sequence would take ~190 MB).
    pub fn frame(&self, i: usize) -> GreyImage {
        let p = self.path[i];
        render_target(
            &self.background,
            &self.target,
            p.u,
            p.v,
            p.angle,
            self.noise_sigma,
            self.seed * 10_000 + i as u64,
        )
    }
}

/// Renders a checkerboard with `cols x rows` inner corners and squares of `square` (world
/// units), lying in the world plane Z = 0 with inner corner (i, j) at (i square, j square, 0),
/// seen by a camera with intrinsics `k` and pose (r, t) (camera point = r X + t). The board
/// has a white margin of one square; beyond it the scene is mid-grey. Each pixel averages
/// `ss x ss` sub-samples (anti-aliasing, which the sub-pixel corner refinement relies on).
#[allow(clippy::too_many_arguments)]
pub fn render_checkerboard(
    k: &Matrix3<f64>,
    r: &Matrix3<f64>,
    t: &Vector3<f64>,
    cols: usize,
    rows: usize,
    square: f64,
    width: usize,
    height: usize,
    ss: usize,
) -> GreyImage {
    // plane-to-image homography H = K [r1 r2 t]
    let h = k * Matrix3::from_columns(&[r.column(0).into_owned(), r.column(1).into_owned(), *t]);
    let hinv = h
        .try_inverse()
        .expect("camera must not see the board edge-on");
    let colour = |x: f64, y: f64| -> f32 {
        let (i, j) = ((x / square).floor(), (y / square).floor());
        let inside = i >= -1.0 && j >= -1.0 && i < cols as f64 && j < rows as f64;
        let margin = i >= -2.0 && j >= -2.0 && i < cols as f64 + 1.0 && j < rows as f64 + 1.0;
        if inside {
            if (i as i64 + j as i64).rem_euclid(2) == 0 {
                30.0
            } else {
                225.0
            }
        } else if margin {
            225.0
        } else {
            110.0
        }
    };
    GreyImage::from_fn(width, height, |u, v| {
        let mut acc = 0.0;
        for a in 0..ss {
            for b in 0..ss {
                let pu = u as f64 - 0.5 + (a as f64 + 0.5) / ss as f64;
                let pv = v as f64 - 0.5 + (b as f64 + 0.5) / ss as f64;
                let p = hinv * Vector3::new(pu, pv, 1.0);
                acc += if p.z.abs() < 1e-12 {
                    110.0
                } else {
                    colour(p.x / p.z, p.y / p.z)
                };
            }
        }
        acc / (ss * ss) as f32
    })
}

#[cfg(test)]
mod tests {
    /// [`value_noise`] as it was written, one pixel at a time with six hashes per octave.
    fn value_noise_per_pixel(width: usize, height: usize, seed: u64) -> GreyImage {
        let smooth = |t: f32| t * t * (3.0 - 2.0 * t);
        let raw = GreyImage::from_fn(width, height, |u, v| {
            let mut s = 0.0;
            for (o, &(cell, amp)) in OCTAVES.iter().enumerate() {
                let x = u as f32 / cell;
                let y = v as f32 / cell;
                let (i, j) = (x.floor() as i64, y.floor() as i64);
                let (fx, fy) = (smooth(x - x.floor()), smooth(y - y.floor()));
                let o = o as u64;
                let h = |i, j| lattice_value(seed, o, i, j);
                let a = h(i, j) + fx * (h(i + 1, j) - h(i, j));
                let b = h(i, j + 1) + fx * (h(i + 1, j + 1) - h(i, j + 1));
                s += amp * (a + fy * (b - a));
            }
            s
        });
        stretch_to_grey(&raw)
    }

    #[test]
    fn value_noise_has_the_bits_of_the_pixel_at_a_time_texture() {
        for (w, h, seed) in [(512, 512, 7_777), (101, 37, 3), (1, 1, 0), (49, 97, 12)] {
            let bits = |i: &GreyImage| i.data().iter().map(|x| x.to_bits()).collect::<Vec<_>>();
            assert_eq!(
                bits(&value_noise(w, h, seed)),
                bits(&value_noise_per_pixel(w, h, seed)),
                "{w}x{h}, seed {seed}"
            );
        }
    }

    use super::*;

    #[test]
    fn path_starts_at_the_reference_point_and_rotates_25_degrees_per_80_px() {
        let p = table31_path(2.0, 250.0);
        assert_eq!((p[0].u, p[0].v.round()), (90.0, 416.0)); // 415.96: "(90, 415)"
        assert!((p[40].u - 170.0).abs() < 1e-3);
        assert!((p[40].angle.to_degrees() - 25.0).abs() < 1e-3);
    }

    #[test]
    fn rendered_target_without_rotation_is_the_texture() {
        let bg = GreyImage::new(100, 100, 0.0);
        let tex = value_noise(41, 41, 3);
        let img = render_target(&bg, &tex, 50.0, 50.0, 0.0, 0.0, 0);
        assert!((img.get(50, 50) - tex.get(20, 20)).abs() < 1e-3);
        assert!((img.get(35, 60) - tex.get(5, 30)).abs() < 1e-3);
        assert_eq!(img.get(5, 5), 0.0);
        // a quarter turn maps target +u onto image +v
        let img = render_target(&bg, &tex, 50.0, 50.0, std::f32::consts::FRAC_PI_2, 0.0, 0);
        assert!((img.get(50, 60) - tex.get(30, 20)).abs() < 1e-2);
    }
}
