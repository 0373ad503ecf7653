//! What happens between the scene's radiance and the frame grabber's bytes: illumination
//! gain and offset, lens blur, sensor noise, 8-bit quantisation.
//!
//! Order: radiance -> gain/offset -> blur -> + shot noise + read noise -> round and clamp to
//! 0..255. Gain and offset commute with the (normalised) blur, so they are applied with the
//! noise in one pass.

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};
use rayon::prelude::*;

use super::region::Region;
use crate::vision::features::gaussian_blur;
use crate::vision::GreyImage;

/// Illumination at one instant: grey = gain * radiance + offset.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Lighting {
    /// Multiplies the radiance (a brighter or dimmer light, or the camera's exposure).
    pub gain: f32,
    /// Added grey levels (ambient light on the lens, black-level drift).
    pub offset: f32,
}

impl Default for Lighting {
    fn default() -> Self {
        Lighting {
            gain: 1.0,
            offset: 0.0,
        }
    }
}

/// How the lighting changes over a run.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "kebab-case", tag = "kind")]
pub enum LightingChange {
    /// Constant.
    Constant(Lighting),
    /// gain = 1 + gain_amplitude sin(2 pi t / period), offset = offset_amplitude sin(...): a
    /// slow drift such as clouds past a window.
    Sine {
        /// Relative gain swing.
        gain_amplitude: f32,
        /// Offset swing (grey levels).
        offset_amplitude: f32,
        /// Period (s).
        period_s: f64,
    },
    /// Unit lighting until `at_s`, then `after`: a lamp switched on or off.
    Step {
        /// Time of the switch (s).
        at_s: f64,
        /// Lighting after it.
        after: Lighting,
    },
}

impl Default for LightingChange {
    fn default() -> Self {
        LightingChange::Constant(Lighting::default())
    }
}

impl LightingChange {
    /// The lighting at time `t` (s).
    pub fn at(&self, t: f64) -> Lighting {
        match *self {
            LightingChange::Constant(l) => l,
            LightingChange::Sine {
                gain_amplitude,
                offset_amplitude,
                period_s,
            } => {
                let s = if period_s > 0.0 {
                    (std::f64::consts::TAU * t / period_s).sin() as f32
                } else {
                    0.0
                };
                Lighting {
                    gain: 1.0 + gain_amplitude * s,
                    offset: offset_amplitude * s,
                }
            }
            LightingChange::Step { at_s, after } => {
                if t >= at_s {
                    after
                } else {
                    Lighting::default()
                }
            }
        }
    }
}

/// Rendering options.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RenderOptions {
    /// Grey level of rays that hit nothing.
    pub background: f32,
    /// Sub-samples per axis at pixels where the visible object or box face changes (silhouette
    /// anti-aliasing); 1 turns it off. Markers on boards are anti-aliased analytically anyway.
    pub edge_samples: usize,
    /// Lens blur: Gaussian standard deviation (px); 0 = sharp.
    pub blur_sigma_px: f32,
    /// Sensor read noise: Gaussian standard deviation (grey levels); 0 = none.
    pub noise_sigma: f32,
    /// Electrons at full scale (255 grey levels), for photon shot noise of standard deviation
    /// sqrt(grey * 255 / full_well_e) grey levels (the Gaussian limit of the Poisson count);
    /// 0 = none.
    pub full_well_e: f32,
    /// Round to whole grey levels and clamp to 0..255, as an 8-bit frame grabber delivers.
    pub quantise: bool,
    /// Illumination gain and offset of this frame.
    pub lighting: Lighting,
    /// Lens distortion the rays leave through ([`super::lens`]); zero: a pinhole.
    #[serde(default)]
    pub lens: crate::vision::calib::Distortion,
}

impl Default for RenderOptions {
    fn default() -> Self {
        RenderOptions {
            background: 60.0,
            edge_samples: 4,
            blur_sigma_px: 0.0,
            noise_sigma: 0.0,
            full_well_e: 0.0,
            quantise: true,
            lighting: Lighting::default(),
            lens: crate::vision::calib::Distortion::default(),
        }
    }
}

/// An unusable render option, naming it.
#[derive(Debug, thiserror::Error, PartialEq)]
#[error("render option `{key}` {problem}")]
pub struct OptionError {
    /// The option.
    pub key: &'static str,
    /// What is wrong with its value.
    pub problem: String,
}

impl RenderOptions {
    /// Checks every value (for options that come from a user: flags, scenario files).
    /// [`super::render`] itself never fails: it treats negative sigmas as 0 and clamps
    /// `edge_samples` to 1..=16.
    pub fn validate(&self) -> Result<(), OptionError> {
        let bad = |key, problem: String| Err(OptionError { key, problem });
        let nonneg = |x: f32| x.is_finite() && x >= 0.0;
        if !(self.background.is_finite() && (0.0..=255.0).contains(&self.background)) {
            return bad(
                "background",
                format!("must be in 0..255, got {}", self.background),
            );
        }
        if !(1..=16).contains(&self.edge_samples) {
            return bad(
                "edge_samples",
                format!("must be in 1..16, got {}", self.edge_samples),
            );
        }
        if !nonneg(self.blur_sigma_px) || self.blur_sigma_px > 20.0 {
            return bad(
                "blur_sigma_px",
                format!("must be in 0..20 px, got {}", self.blur_sigma_px),
            );
        }
        if !nonneg(self.noise_sigma) || self.noise_sigma > 100.0 {
            return bad(
                "noise_sigma",
                format!("must be in 0..100 grey levels, got {}", self.noise_sigma),
            );
        }
        if !(self.full_well_e == 0.0
            || (self.full_well_e.is_finite() && (500.0..=1e6).contains(&self.full_well_e)))
        {
            return bad(
                "full_well_e",
                format!(
                    "must be 0 or in 500..1000000 electrons, got {}",
                    self.full_well_e
                ),
            );
        }
        if !(self.lighting.gain.is_finite() && self.lighting.gain >= 0.0) {
            return bad(
                "lighting.gain",
                format!("must be finite and >= 0, got {}", self.lighting.gain),
            );
        }
        if !self.lighting.offset.is_finite() {
            return bad(
                "lighting.offset",
                format!("must be finite, got {}", self.lighting.offset),
            );
        }
        Ok(())
    }
}

/// Pixels of a row that draw their noise from one stream ([`expose`]).
pub(crate) const NOISE_BLOCK: usize = 64;

/// The noise stream of pixels `NOISE_BLOCK * block ..` of row `row`.
fn noise_stream(row: usize, block: usize) -> u64 {
    ((row as u64) << 32) | block as u64
}

/// Applies blur, lighting, noise and quantisation to a radiance image in place; with
/// `within`, to those pixels only (their bits are those of the whole frame; the others keep
/// their radiance).
///
/// Shot and read noise are independent and Gaussian, so their sum is one Gaussian of the
/// summed variance, `g.max(0) 255 / full_well_e + noise_sigma^2` grey levels squared: one
/// standard normal draw per pixel. The draws come from ChaCha8 streams of `seed`, one per
/// [`NOISE_BLOCK`] pixels of a row, so that a pixel's draw depends only on the pixels of its
/// block before it: the frame is the same whatever the number of threads, and a part of it
/// can be drawn without the rest.
pub(crate) fn expose(
    img: &mut GreyImage,
    opts: &RenderOptions,
    seed: u64,
    within: Option<&Region>,
) {
    if opts.blur_sigma_px > 0.0 && opts.blur_sigma_px.is_finite() {
        match within {
            None => *img = gaussian_blur(img, opts.blur_sigma_px),
            Some(region) => blur_within(img, opts.blur_sigma_px, region),
        }
    }
    let Lighting { gain, offset } = opts.lighting;
    let read_var = if opts.noise_sigma > 0.0 && opts.noise_sigma.is_finite() {
        opts.noise_sigma * opts.noise_sigma
    } else {
        0.0
    };
    // grey levels per electron: a signal of g grey levels counted g / per_e electrons
    let per_e = if opts.full_well_e > 0.0 && opts.full_well_e.is_finite() {
        255.0 / opts.full_well_e
    } else {
        0.0
    };
    let noise = read_var > 0.0 || per_e > 0.0;
    let identity = gain == 1.0 && offset == 0.0;
    if identity && !noise && !opts.quantise {
        return;
    }
    let w = img.width().max(1);
    let sensor = Sensor {
        gain,
        offset,
        per_e,
        read_var,
    };
    let quantise = opts.quantise;
    // a fresh generator per block, from the seed's key: one that has drawn would refill its
    // buffer when its stream is set, a wasted block
    let key = ChaCha8Rng::seed_from_u64(seed).get_seed();
    // the rows the region touches (a range of rows, with no work for the others)
    let rows = within.map_or(0..img.height(), Region::rows);
    img.data_mut()[rows.start * w..rows.end * w]
        .par_chunks_mut(w)
        .enumerate()
        .for_each_init(
            || (Vec::new(), Vec::new()),
            |(draws, spans), (row, px)| {
                let row = rows.start + row;
                match within {
                    None => {
                        spans.clear();
                        spans.push((0, px.len()));
                    }
                    Some(region) => region.spans(row, spans),
                }
                if spans.is_empty() {
                    return;
                }
                // The spans' draws first (whole blocks, each from the start of its stream): they
                // do not depend on the pixel values, so the arithmetic can then run several pixels
                // at a time.
                if noise {
                    draws.resize(px.len(), 0.0f32);
                    // the block being drawn: its index, its generator and its next pixel (a
                    // block is drawn from its start, and no further than a span needs)
                    let mut open: Option<(usize, ChaCha8Rng, usize)> = None;
                    for &(u0, u1) in spans.iter() {
                        let mut u = u0;
                        while u < u1 {
                            let block = u / NOISE_BLOCK;
                            let stop = ((block + 1) * NOISE_BLOCK).min(u1);
                            if open.as_ref().is_none_or(|(b, _, _)| *b != block) {
                                let mut rng = ChaCha8Rng::from_seed(key);
                                rng.set_stream(noise_stream(row, block));
                                open = Some((block, rng, block * NOISE_BLOCK));
                            }
                            let (_, rng, next) = open.as_mut().expect("opened above");
                            for z in &mut draws[*next..stop] {
                                *z = StandardNormal.sample(rng);
                            }
                            *next = stop;
                            u = stop;
                        }
                    }
                }
                for &(u0, u1) in spans.iter() {
                    let (px, z) = (&mut px[u0..u1], draws.get(u0..u1).unwrap_or(&[]));
                    match (noise, quantise) {
                        (false, false) => sensor.row::<false, false>(px, z),
                        (false, true) => sensor.row::<false, true>(px, z),
                        (true, false) => sensor.row::<true, false>(px, z),
                        (true, true) => sensor.row::<true, true>(px, z),
                    }
                }
            },
        );
}

/// [`gaussian_blur`] of the pixels of `region` alone, with the bits the whole frame's blur
/// gives them: each rectangle is blurred as a crop grown by the kernel's radius (cut at the
/// frame's border, where the crop's replicated border is the frame's).
fn blur_within(img: &mut GreyImage, sigma: f32, region: &Region) {
    let r = (3.0 * sigma).ceil() as usize;
    let (w, h) = (img.width(), img.height());
    let blurred: Vec<_> = region
        .rects()
        .iter()
        .map(|rect| {
            let c = rect.grown(r, w, h);
            let crop = img.crop(c.u0 as isize, c.v0 as isize, c.u1 - c.u0, c.v1 - c.v0);
            (rect, c, gaussian_blur(&crop, sigma))
        })
        .collect();
    for (rect, c, b) in blurred {
        for v in rect.v0..rect.v1 {
            let from = &b.row(v - c.v0)[rect.u0 - c.u0..rect.u1 - c.u0];
            img.data_mut()[v * w + rect.u0..v * w + rect.u1].copy_from_slice(from);
        }
    }
}

/// The sensor's arithmetic on a pixel, after its noise draw.
#[derive(Clone, Copy)]
struct Sensor {
    gain: f32,
    offset: f32,
    /// Shot noise's variance per grey level of lit signal (0: none).
    per_e: f32,
    /// Read noise's variance (0: none).
    read_var: f32,
}

impl Sensor {
    /// The pixels `px`: lighting, the noise of the lit signal with the standard normal draws
    /// `z` (when on), then 8-bit quantisation if on. The switches are constants, so each of
    /// the four loops is free of branches and the compiler runs it several pixels at a time;
    /// every pixel still gets the same operations in the same order.
    #[inline(always)]
    fn row<const NOISE: bool, const QUANTISE: bool>(self, px: &mut [f32], z: &[f32]) {
        let Sensor {
            gain,
            offset,
            per_e,
            read_var,
        } = self;
        let pixel = |p: f32, z: f32| {
            let mut g = gain * p + offset;
            if NOISE {
                g += z * (g.max(0.0) * per_e + read_var).sqrt();
            }
            if QUANTISE {
                g.round().clamp(0.0, 255.0)
            } else {
                g
            }
        };
        if NOISE {
            px.iter_mut().zip(z).for_each(|(p, &z)| *p = pixel(*p, z));
        } else {
            px.iter_mut().for_each(|p| *p = pixel(*p, 0.0));
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::vision::PixelRect;

    /// [`expose`] after the blur written a pixel at a time: each row's blocks of
    /// [`NOISE_BLOCK`] pixels draw from their own stream, one standard normal per pixel,
    /// scaled by the summed shot and read variance.
    fn one_pixel_at_a_time(img: &mut GreyImage, opts: &RenderOptions, seed: u64) {
        let Lighting { gain, offset } = opts.lighting;
        let read_var = opts.noise_sigma * opts.noise_sigma;
        let per_e = if opts.full_well_e > 0.0 {
            255.0 / opts.full_well_e
        } else {
            0.0
        };
        let noisy = read_var > 0.0 || per_e > 0.0;
        let w = img.width();
        for (row, px) in img.data_mut().chunks_mut(w).enumerate() {
            for (block, px) in px.chunks_mut(NOISE_BLOCK).enumerate() {
                let mut rng = ChaCha8Rng::seed_from_u64(seed);
                rng.set_stream(noise_stream(row, block));
                for p in px {
                    let mut g = gain * *p + offset;
                    if noisy {
                        let z: f32 = StandardNormal.sample(&mut rng);
                        g += z * (g.max(0.0) * per_e + read_var).sqrt();
                    }
                    *p = if opts.quantise {
                        g.round().clamp(0.0, 255.0)
                    } else {
                        g
                    };
                }
            }
        }
    }

    fn bits(i: &GreyImage) -> Vec<u32> {
        i.data().iter().map(|x| x.to_bits()).collect()
    }

    /// Every combination of shot noise, read noise and quantisation gives the bits of the
    /// pixel-at-a-time loop, on rows of lengths that leave every vector tail and part blocks,
    /// with values below 0, above 255 and on the half grey levels where rounding is decided.
    #[test]
    fn the_split_loops_give_the_pixel_at_a_time_bits() {
        for w in [1, 7, 13, 64, 150] {
            let img = GreyImage::from_fn(w, 5, |u, v| {
                [-3.0, 0.5, 1.5, 127.5, 254.5, 300.0][(u + 2 * v) % 6] + (u * v) as f32 * 0.37
            });
            for (full_well_e, noise_sigma, quantise) in [0.0, 15_000.0]
                .into_iter()
                .flat_map(|f| [0.0, 0.6].map(move |n| (f, n)))
                .flat_map(|(f, n)| [false, true].map(move |q| (f, n, q)))
            {
                let opts = RenderOptions {
                    full_well_e,
                    noise_sigma,
                    quantise,
                    lighting: Lighting {
                        gain: 1.07,
                        offset: -0.3,
                    },
                    ..RenderOptions::default()
                };
                let (mut a, mut b) = (img.clone(), img.clone());
                expose(&mut a, &opts, 9, None);
                one_pixel_at_a_time(&mut b, &opts, 9);
                assert_eq!(bits(&a), bits(&b), "{opts:?}, width {w}");
            }
        }
    }

    /// Exposed within a region, its pixels get the whole frame's bits (blur, noise, lighting,
    /// quantisation) and the others keep their radiance.
    #[test]
    fn a_region_is_exposed_as_in_the_whole_frame() {
        let img = GreyImage::from_fn(200, 120, |u, v| ((u * 7 + v * 13) % 251) as f32);
        let region = Region::new(
            [
                PixelRect {
                    u0: 0,
                    v0: 0,
                    u1: 30,
                    v1: 20,
                },
                PixelRect {
                    u0: 60,
                    v0: 50,
                    u1: 131,
                    v1: 120,
                },
                PixelRect {
                    u0: 100,
                    v0: 40,
                    u1: 200,
                    v1: 70,
                },
            ],
            200,
            120,
        );
        let opts = RenderOptions {
            blur_sigma_px: 0.8,
            noise_sigma: 0.6,
            full_well_e: 15_000.0,
            lighting: Lighting {
                gain: 0.93,
                offset: 1.2,
            },
            ..RenderOptions::default()
        };
        let (mut whole, mut part) = (img.clone(), img.clone());
        expose(&mut whole, &opts, 5, None);
        expose(&mut part, &opts, 5, Some(&region));
        for v in 0..120 {
            for u in 0..200 {
                let want = if region.contains(u, v) {
                    whole.get(u, v)
                } else {
                    img.get(u, v)
                };
                assert_eq!(part.get(u, v).to_bits(), want.to_bits(), "({u}, {v})");
            }
        }
    }

    /// The one draw per pixel has the summed variance of shot and read noise.
    #[test]
    fn the_noise_has_the_shot_and_read_variance() {
        let (grey, sigma, full_well) = (100.0f32, 0.6f32, 15_000.0f32);
        let img = GreyImage::new(640, 480, grey);
        let mut out = img.clone();
        let opts = RenderOptions {
            noise_sigma: sigma,
            full_well_e: full_well,
            quantise: false,
            ..RenderOptions::default()
        };
        expose(&mut out, &opts, 3, None);
        let n = out.data().len() as f64;
        let mean = out.data().iter().map(|&x| f64::from(x)).sum::<f64>() / n;
        let var = out
            .data()
            .iter()
            .map(|&x| (f64::from(x) - mean).powi(2))
            .sum::<f64>()
            / (n - 1.0);
        let want = f64::from(grey * 255.0 / full_well + sigma * sigma);
        // 307,200 draws: the sample variance's relative standard error is sqrt(2 / n) = 0.26 %
        assert!(
            (var / want - 1.0).abs() < 0.015,
            "variance {var}, want {want}"
        );
        assert!((mean - f64::from(grey)).abs() < 0.01, "mean {mean}");
    }
}
