//! The artificial-immune-system (AIS) feature tracker, docs/reference.md §4 [3.22-3.30].
//!
//! Each tracked feature is a *B-cell*: N memory cells with weights. Cell 1 is the feature as
//! first seen and never changes; the others start as copies and adapt by somatic mutation, so
//! the tracker follows slow appearance change (rotation, lighting) while cell 1 anchors it to
//! what it was asked to track. Per frame and feature ([`AisTracker::update`]):
//!
//! 1. predict the search centre with constant velocity, `s_hat = s(k) + (s(k) - s(k-1))`, or
//!    take it from the caller ([`AisTracker::update_with_hints`]: the control loop knows how the
//!    camera moved between frames);
//! 2. sample L clone positions uniformly in the square ROI of half-side `search_radius` around
//!    `s_hat` (doubled while the feature is lost, to find it again);
//! 3. score each clone by the total affinity `A = sum_i w_i f(x_i, Y)` [3.22], f in [0, 1],
//!    optionally times the dynamics factor `exp(-||s - s_hat|| / scale)` [3.27];
//! 4. take the best clone; then (not in the reference, which stopped here and so was only as
//!    exact as its random sampling) climb to the local maximum of A over the 8-neighbourhood
//!    and fit a parabola through A at +-1 px in u and v for a sub-pixel position;
//! 5. somatic mutation [3.28]: `x_i <- a x_i + (1 - a) Y_best` for every cell but cell 1, a
//!    fixed (the reference: 0.15) or uniform in [0, a_max] (the reference's range: 0.3);
//! 6. weights [3.29, 3.30]: `w_i = sum_l g(f(x_i, Y_l)) / sum_i sum_l g(f(x_i, Y_l))` with
//!    `g(f) = 1 if f > e else 0` (kept unchanged when no clone passes for any cell).
//!
//! The reported score is the appearance affinity `sum_i w_i f_i` of the result (no dynamics
//! factor), or, for a template whose drift correction succeeded, the larger of that and the
//! mapped NCC of the fit to cell 1. Below `lost_threshold` the feature is flagged lost (occluded or gone): its cells
//! and weights are frozen so they do not learn the occluder, its search centre stays at its
//! last confident position with zero velocity, and the ROI doubles until it is found again;
//! it is re-acquired only on strong evidence (a fit to cell 1, or a score halfway between the
//! threshold and 1).
//! The reference had no occlusion handling.
//!
//! Representations: 25x25 template with zero-mean NCC [3.16] (on the frame rounded to whole
//! grey levels, exact in integers: [`super::similarity::ncc_many_int`]); 15-bin histogram of
//! the same window with the Hellinger affinity [3.13]; contour of 12 control points (see
//! [`super::contour`]). Features are independent and
//! run in parallel (rayon); each has its own ChaCha8 stream derived from the seed and its
//! index, so results do not depend on the thread count.

use super::align::Aligner;
use super::contour::ContourVector;
use super::features::Gradients;
use super::image::GreyImage;
use super::integral::Integral;
use super::rect::PixelRect;
use super::similarity::{
    int_kernel_available, ncc_affinity, ncc_many, ncc_many_int, window_inv_norm, Histogram,
    NccTemplate, NccTemplateInt, QuantRegion,
};
use super::VisionError;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;

mod cell;
mod config;
mod score;

use cell::*;
pub use config::AisTrackerConfig;
use score::*;

/// What a memory cell holds and how it is compared with an antigen.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Representation {
    /// `size x size` grey patch, zero-mean NCC mapped to [0, 1].
    Template,
    /// 15-bin grey histogram of the window, Hellinger affinity.
    Histogram,
    /// 12 normal-gradient responses on a circle ([`super::contour`]).
    Contour,
}
/// The mutation rate a of [3.28].
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Mutation {
    /// The same a every frame (the reference's experiments: 0.15).
    Fixed(f32),
    /// a drawn uniformly from [0, max] per cell and frame (the reference: max = 0.3).
    Random {
        /// Upper end of the range.
        max: f32,
    },
}
/// One feature's result for one frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FeatureState {
    /// Column, pixels.
    pub u: f32,
    /// Row, pixels.
    pub v: f32,
    /// Confidence in [0, 1]: appearance affinity `sum_i w_i f_i`, or the mapped NCC with cell 1
    /// when the template's drift correction succeeded and that is higher.
    pub score: f32,
    /// True when the score fell below the lost threshold (occluded or out of view); `u, v` are
    /// then the best candidate seen, not a confident position.
    pub lost: bool,
}

/// The AIS tracker (docs/reference.md §4): tracks several features through a sequence of
/// equally sized frames by clonal selection of candidate positions around each prediction.
#[derive(Debug, Clone)]
pub struct AisTracker {
    config: AisTrackerConfig,
    features: Vec<BCell>,
    width: usize,
    height: usize,
}
impl AisTracker {
    /// Starts tracking the features centred at `seeds` (u, v) in `frame`. Fails, naming the
    /// feature, if a window does not fit in the frame, or if the configuration is unusable.
    pub fn new(
        frame: &GreyImage,
        seeds: &[(f32, f32)],
        config: AisTrackerConfig,
    ) -> Result<Self, VisionError> {
        config.validate()?;
        let (w, h) = (frame.width(), frame.height());
        let valid = valid_centres(&config, w, h);
        let mut features = Vec::with_capacity(seeds.len());
        for (index, &(u, v)) in seeds.iter().enumerate() {
            let inside = u.is_finite()
                && v.is_finite()
                && valid.is_some_and(|(x0, y0, x1, y1)| {
                    let (x, y) = (u.round() as isize, v.round() as isize);
                    // the bilinear template sample of a sub-pixel seed needs one more pixel
                    let m = isize::from(
                        config.representation == Representation::Template
                            && (u.fract() != 0.0 || v.fract() != 0.0),
                    );
                    x - m >= x0 && x + m <= x1 && y - m >= y0 && y + m <= y1
                });
            if !inside {
                return Err(VisionError::WindowOutside {
                    index,
                    u,
                    v,
                    size: match config.representation {
                        Representation::Contour => 1,
                        _ => config.size,
                    },
                    width: w,
                    height: h,
                });
            }
            features.push(BCell::new(frame, u, v, &config, index));
        }
        Ok(Self {
            config,
            features,
            width: w,
            height: h,
        })
    }

    /// Tracks every feature into `frame` with constant-velocity prediction.
    pub fn update(&mut self, frame: &GreyImage) -> Result<Vec<FeatureState>, VisionError> {
        self.update_with_hints(frame, &[])
    }

    /// Like [`AisTracker::update`], but `hints[i]`, when given, replaces feature i's predicted
    /// search centre (e.g. the controller's prediction from the commanded camera motion).
    /// `hints` may be shorter than the feature list; missing entries mean "no hint".
    pub fn update_with_hints(
        &mut self,
        frame: &GreyImage,
        hints: &[Option<(f32, f32)>],
    ) -> Result<Vec<FeatureState>, VisionError> {
        if frame.width() != self.width || frame.height() != self.height {
            return Err(VisionError::FrameSize {
                got_w: frame.width(),
                got_h: frame.height(),
                want_w: self.width,
                want_h: self.height,
            });
        }
        let config = &self.config;
        let hint = |i: usize| {
            hints
                .get(i)
                .copied()
                .flatten()
                .filter(|(u, v)| u.is_finite() && v.is_finite())
        };
        if self.features.len() == 1 {
            return Ok(vec![self.features[0].step(frame, hint(0), config)]);
        }
        Ok(self
            .features
            .par_iter_mut()
            .enumerate()
            .map(|(i, f)| f.step(frame, hint(i), config))
            .collect())
    }

    /// The rectangle of pixels each feature's next [`AisTracker::update_with_hints`] with
    /// `hints` can read from a frame (`None`: none of them), in feature order: a camera that
    /// renders only these pixels, and leaves the rest as anything, gives the same update as the
    /// whole frame.
    pub fn reads(&self, hints: &[Option<(f32, f32)>]) -> Vec<Option<PixelRect>> {
        self.features
            .iter()
            .enumerate()
            .map(|(i, f)| {
                let hint = hints
                    .get(i)
                    .copied()
                    .flatten()
                    .filter(|(u, v)| u.is_finite() && v.is_finite());
                f.reads(hint, &self.config, self.width, self.height)
            })
            .collect()
    }

    /// The latest state of every feature (the seeds before the first update).
    pub fn states(&self) -> Vec<FeatureState> {
        self.features.iter().map(|f| f.state).collect()
    }

    /// Current weights of feature `index`'s memory cells.
    pub fn weights(&self, index: usize) -> Option<&[f32]> {
        self.features.get(index).map(|f| f.weights.as_slice())
    }

    /// The configuration.
    pub fn config(&self) -> &AisTrackerConfig {
        &self.config
    }

    /// Number of features.
    pub fn len(&self) -> usize {
        self.features.len()
    }

    /// Whether no feature is tracked.
    pub fn is_empty(&self) -> bool {
        self.features.is_empty()
    }
}
#[cfg(test)]
mod tests {
    use super::*;
    use crate::synth::value_noise;

    #[test]
    fn both_template_scorers_agree() {
        // the integer scorer where the CPU has its kernel, the integral images elsewhere
        let img = value_noise(120, 90, 4);
        let cells = [
            NccTemplate::new(img.crop(40, 30, 25, 25).data(), 25),
            NccTemplate::new(img.crop(43, 28, 25, 25).data(), 25),
        ];
        let ints: Vec<NccTemplateInt> = cells
            .iter()
            .map(|t| NccTemplateInt::new(t).unwrap())
            .collect();
        let mut quant = QuantRegion::default();
        quant.rebuild(&img, (20, 10), 80, 70);
        let ii = Integral::over_region(&img, 20, 10, 80, 70);
        let scorer = |windows| Scorer::Template {
            img: &img,
            windows,
            distinct: cells.iter().collect(),
            source: &[0, 1, 1],
            half: 12,
        };
        let q = scorer(TemplateWindows::Quantised(&quant, ints.iter().collect()));
        let f = scorer(TemplateWindows::Integral(&ii));
        let positions = [(52isize, 42isize), (40, 30), (70, 60), (33, 23)];
        let (mut a, mut b) = ([0.0f32; 12], [0.0f32; 12]);
        q.eval_many(&positions, &mut a);
        f.eval_many(&positions, &mut b);
        for (i, (a, b)) in a.chunks(3).zip(b.chunks(3)).enumerate() {
            for (a, b) in a.iter().zip(b) {
                assert!((a - b).abs() < 1e-3, "{:?}: {a} vs {b}", positions[i]);
            }
            assert_eq!(a[1], a[2]);
        }
    }
}
