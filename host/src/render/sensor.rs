//! What happens between the scene's radiance and the frame grabber's bytes: illumination
//! gain and offset, lens blur, sensor noise, 8-bit quantisation.
//!
//! Order: radiance -> gain/offset -> blur -> + shot noise + read noise -> round and clamp to
//! 0..255. Gain and offset commute with the (normalised) blur, so they are applied with the
//! noise in one pass.

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal, StandardNormal};
use rayon::prelude::*;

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

/// Applies blur, lighting, noise and quantisation to a radiance image in place. Noise comes
/// from one ChaCha8 stream per row (seed `seed`, stream = row), so the frame is the same
/// whatever the number of threads.
pub(crate) fn expose(img: &mut GreyImage, opts: &RenderOptions, seed: u64) {
    if opts.blur_sigma_px > 0.0 && opts.blur_sigma_px.is_finite() {
        *img = gaussian_blur(img, opts.blur_sigma_px);
    }
    let Lighting { gain, offset } = opts.lighting;
    let noise = (opts.noise_sigma > 0.0 && opts.noise_sigma.is_finite())
        .then(|| Normal::new(0.0f32, opts.noise_sigma).expect("sigma is positive and finite"));
    // grey levels per electron: a signal of g grey levels counted g / per_e electrons
    let per_e =
        (opts.full_well_e > 0.0 && opts.full_well_e.is_finite()).then(|| 255.0 / opts.full_well_e);
    let identity = gain == 1.0 && offset == 0.0;
    if identity && noise.is_none() && per_e.is_none() && !opts.quantise {
        return;
    }
    let w = img.width().max(1);
    let sensor = Sensor {
        gain,
        offset,
        per_e: per_e.unwrap_or(0.0),
    };
    let (shot, read, quantise) = (per_e.is_some(), noise.is_some(), opts.quantise);
    img.data_mut().par_chunks_mut(w).enumerate().for_each_init(
        Draws::default,
        |draws, (row, px)| {
            // The row's draws first, in the order the pixels take them (each pixel its shot
            // noise, then its read noise): they do not depend on the pixel values, so the
            // arithmetic can then run several pixels at a time.
            draws.shot.clear();
            draws.read.clear();
            if shot || read {
                let mut rng = ChaCha8Rng::seed_from_u64(seed);
                rng.set_stream(row as u64);
                for _ in 0..px.len() {
                    if shot {
                        draws.shot.push(StandardNormal.sample(&mut rng));
                    }
                    if let Some(n) = &noise {
                        draws.read.push(n.sample(&mut rng));
                    }
                }
            }
            match (shot, read, quantise) {
                (false, false, false) => sensor.row::<false, false, false>(px, draws),
                (false, false, true) => sensor.row::<false, false, true>(px, draws),
                (false, true, false) => sensor.row::<false, true, false>(px, draws),
                (false, true, true) => sensor.row::<false, true, true>(px, draws),
                (true, false, false) => sensor.row::<true, false, false>(px, draws),
                (true, false, true) => sensor.row::<true, false, true>(px, draws),
                (true, true, false) => sensor.row::<true, true, false>(px, draws),
                (true, true, true) => sensor.row::<true, true, true>(px, draws),
            }
        },
    );
}

/// One row's noise draws: standard normal shot-noise factors and read-noise values, one per
/// pixel each when that noise is on.
#[derive(Default)]
struct Draws {
    shot: Vec<f32>,
    read: Vec<f32>,
}

/// The sensor's arithmetic on a pixel, after its noise draws.
#[derive(Clone, Copy)]
struct Sensor {
    gain: f32,
    offset: f32,
    per_e: f32,
}

impl Sensor {
    /// The row's pixels: lighting, the shot noise of the lit signal and the read noise (each
    /// where on, from `draws`), then 8-bit quantisation if on. The switches are constants, so
    /// each of the eight loops is free of branches and the compiler runs it several pixels
    /// at a time; every pixel still gets the same operations in the same order.
    #[inline(always)]
    fn row<const SHOT: bool, const READ: bool, const QUANTISE: bool>(
        self,
        px: &mut [f32],
        draws: &Draws,
    ) {
        let Sensor {
            gain,
            offset,
            per_e,
        } = self;
        let pixel = |p: f32, z: f32, r: f32| {
            let mut g = gain * p + offset;
            if SHOT {
                g += z * (g.max(0.0) * per_e).sqrt();
            }
            if READ {
                g += r;
            }
            if QUANTISE {
                g.round().clamp(0.0, 255.0)
            } else {
                g
            }
        };
        match (SHOT, READ) {
            (false, false) => px.iter_mut().for_each(|p| *p = pixel(*p, 0.0, 0.0)),
            (true, false) => px
                .iter_mut()
                .zip(&draws.shot)
                .for_each(|(p, &z)| *p = pixel(*p, z, 0.0)),
            (false, true) => px
                .iter_mut()
                .zip(&draws.read)
                .for_each(|(p, &r)| *p = pixel(*p, 0.0, r)),
            (true, true) => px
                .iter_mut()
                .zip(draws.shot.iter().zip(&draws.read))
                .for_each(|(p, (&z, &r))| *p = pixel(*p, z, r)),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// [`expose`] after the blur as it was written before its draws and arithmetic were
    /// split: a pixel at a time, each drawing its shot noise, then its read noise.
    fn one_pixel_at_a_time(img: &mut GreyImage, opts: &RenderOptions, seed: u64) {
        let Lighting { gain, offset } = opts.lighting;
        let noise =
            (opts.noise_sigma > 0.0).then(|| Normal::new(0.0f32, opts.noise_sigma).unwrap());
        let per_e = (opts.full_well_e > 0.0).then(|| 255.0 / opts.full_well_e);
        let w = img.width();
        for (row, px) in img.data_mut().chunks_mut(w).enumerate() {
            let mut rng = ChaCha8Rng::seed_from_u64(seed);
            rng.set_stream(row as u64);
            for p in px {
                let mut g = gain * *p + offset;
                if let Some(per_e) = per_e {
                    let z: f32 = StandardNormal.sample(&mut rng);
                    g += z * (g.max(0.0) * per_e).sqrt();
                }
                if let Some(n) = &noise {
                    g += n.sample(&mut rng);
                }
                *p = if opts.quantise {
                    g.round().clamp(0.0, 255.0)
                } else {
                    g
                };
            }
        }
    }

    /// Every combination of shot noise, read noise and quantisation gives the bits of the
    /// pixel-at-a-time loop, on rows of lengths that leave every vector tail, with values
    /// below 0, above 255 and on the half grey levels where rounding is decided.
    #[test]
    fn the_split_loops_give_the_pixel_at_a_time_bits() {
        for w in [1, 7, 13, 64] {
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
                expose(&mut a, &opts, 9);
                one_pixel_at_a_time(&mut b, &opts, 9);
                let bits = |i: &GreyImage| i.data().iter().map(|x| x.to_bits()).collect::<Vec<_>>();
                assert_eq!(bits(&a), bits(&b), "{opts:?}, width {w}");
            }
        }
    }
}
