//! The artificial-immune-system (AIS) feature tracker, docs/reference.md §4 [3.22-3.30].
//!
//! Each tracked feature is a *B-cell*: N memory cells with weights. Cell 1 is the feature as
//! first seen and never changes; the others start as copies and adapt by somatic mutation, so
//! the tracker follows slow appearance change (rotation, lighting) while cell 1 anchors it to
//! what it was asked to track. Per frame and feature ([`Tracker::update`]):
//!
//! 1. predict the search centre with constant velocity, `s_hat = s(k) + (s(k) - s(k-1))`, or
//!    take it from the caller ([`Tracker::update_with_hints`]: the control loop knows how the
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

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;

use super::align::Aligner;
use super::contour::ContourVector;
use super::features::Gradients;
use super::image::GreyImage;
use super::integral::Integral;
use super::similarity::{
    int_kernel_available, ncc_affinity, ncc_many, ncc_many_int, window_inv_norm, Histogram,
    NccTemplate, NccTemplateInt, QuantRegion,
};
use super::VisionError;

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

/// Tracker parameters. [`TrackerConfig::new`] gives the defaults for a representation.
#[derive(Debug, Clone, PartialEq)]
pub struct TrackerConfig {
    /// Cell representation.
    pub representation: Representation,
    /// Window side in pixels (template and histogram).
    pub size: usize,
    /// Clones L per frame.
    pub clones: usize,
    /// Memory cells N per B-cell (>= 1; cell 1 is fixed).
    pub cells: usize,
    /// Half-side of the square ROI in which clones are sampled, pixels.
    pub search_radius: usize,
    /// Somatic mutation rate [3.28].
    pub mutation: Mutation,
    /// Threshold e of the weight update [3.30].
    pub weight_threshold: f32,
    /// Length scale in pixels of the dynamics factor [3.27]; `None` turns it off,
    /// `Some(1.0)` is the reference's literal `exp(-||s - s_hat||)`.
    pub dynamics: Option<f32>,
    /// Appearance affinity below which a feature is reported lost.
    pub lost_threshold: f32,
    /// Local hill-climb plus parabolic sub-pixel refinement of the winning clone.
    pub refine: bool,
    /// Circle radius of the contour representation, pixels (the reference: 20).
    pub contour_radius: f32,
    /// Template only: re-align each result with cell 1 under rotation + translation to stop
    /// drift ([`super::align`]); kept only if NCC >= 0.85 inside the ROI. Cell 1 never
    /// changes, so a fit that good is more trustworthy than the adapted cells' best clone.
    pub drift_correction: bool,
    /// Seed of the clone sampler.
    pub seed: u64,
}

impl TrackerConfig {
    /// The reference's settings (3 cells, 250 clones, a = 0.15, 25x25 window) with a 20 px
    /// ROI and thresholds suited to each representation's affinity scale.
    pub fn new(representation: Representation) -> Self {
        let (weight_threshold, lost_threshold) = match representation {
            // NCC 0.6 / NCC 0.7
            Representation::Template => (0.8, 0.85),
            Representation::Histogram => (0.7, 0.45),
            Representation::Contour => (0.6, 0.3),
        };
        Self {
            representation,
            size: 25,
            clones: 250,
            cells: 3,
            search_radius: 20,
            mutation: Mutation::Fixed(0.15),
            weight_threshold,
            dynamics: None,
            lost_threshold,
            refine: true,
            contour_radius: 20.0,
            drift_correction: true,
            seed: 0,
        }
    }

    fn validate(&self) -> Result<(), VisionError> {
        let bad = |m: &str| Err(VisionError::Config(m.to_string()));
        if self.size < 3 {
            return bad("window size must be at least 3 px");
        }
        if self.clones == 0 {
            return bad("need at least one clone");
        }
        if self.cells == 0 {
            return bad("need at least one memory cell");
        }
        let a = match self.mutation {
            Mutation::Fixed(a) => a,
            Mutation::Random { max } => max,
        };
        if !(0.0..=1.0).contains(&a) {
            return bad("mutation rate must be in [0, 1]");
        }
        if self.dynamics.is_some_and(|s| s.is_nan() || s <= 0.0) {
            return bad("dynamics scale must be positive");
        }
        if self.representation == Representation::Contour
            && self.contour_radius.partial_cmp(&1.0) != Some(std::cmp::Ordering::Greater)
        {
            return bad("contour radius must exceed 1 px");
        }
        Ok(())
    }
}

impl Default for TrackerConfig {
    fn default() -> Self {
        Self::new(Representation::Template)
    }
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

/// The memory cells of one B-cell, in the chosen representation.
#[derive(Debug, Clone)]
enum Cells {
    Template {
        raw: Vec<Vec<f32>>,
        prepared: Vec<NccTemplate>,
        /// `prepared` in integers, for [`ncc_many_int`] (empty for templates over 32 px).
        quantised: Vec<NccTemplateInt>,
        /// Indices of the distinct prepared cells (each differs from the one before it; with a
        /// fixed mutation rate all adapted cells stay identical, so each is scored once).
        distinct: Vec<usize>,
        /// `source[i]`: index in `distinct` of cell i.
        source: Vec<usize>,
    },
    Histogram(Vec<Histogram>),
    Contour(Vec<ContourVector>),
}

/// One tracked feature.
#[derive(Debug, Clone)]
struct BCell {
    cells: Cells,
    weights: Vec<f32>,
    pos: (f32, f32),
    prev: (f32, f32),
    state: FeatureState,
    rng: ChaCha8Rng,
    /// Cell 1 prepared for drift correction (template only), and the target's rotation.
    aligner: Option<Aligner>,
    theta: f32,
    /// Buffers reused from frame to frame, so that a step allocates (almost) nothing.
    scratch: Scratch,
}

/// Per-frame working memory of a B-cell, kept between frames for its capacity only.
#[derive(Debug, Clone, Default)]
struct Scratch {
    quant: QuantRegion,
    ii: Integral,
    /// [`ScoreCache`] storage.
    slot: Vec<u32>,
    f: Vec<f32>,
    counts: Vec<u32>,
    clones: Vec<(isize, isize)>,
    top: Vec<(isize, isize, f32)>,
    starts: Vec<(isize, isize, f32)>,
}

/// Distinct template cells scored without a heap allocation per position.
const MAX_INLINE: usize = 8;

/// How the template scorer reads the search box's windows (see [`Scorer::Template`]).
enum TemplateWindows<'a> {
    Quantised(&'a QuantRegion, Vec<&'a NccTemplateInt>),
    Integral(&'a Integral),
}

/// Per-frame, per-feature evaluator of f(x_i, Y) at integer centres.
enum Scorer<'a> {
    /// Scores with [`ncc_many_int`] where the CPU has its kernel (templates up to 32 px, up
    /// to four distinct cells): it sums each window's statistics while it loads the window
    /// for the dot products, and the tracker scores ~250 scattered positions of the ~2400 in
    /// its box, too few to pay for integral images over the box every frame. Elsewhere with
    /// integral images and [`ncc_many`].
    Template {
        img: &'a GreyImage,
        /// The box rounded to whole grey levels and the distinct cells in integers, or the
        /// integral images over the box.
        windows: TemplateWindows<'a>,
        /// The distinct cells (see [`Cells::Template`]), scored together at each position.
        distinct: Vec<&'a NccTemplate>,
        /// `source[i]`: index in `distinct` of cell i.
        source: &'a [usize],
        half: isize,
    },
    Histogram {
        img: &'a GreyImage,
        cells: &'a [Histogram],
        half: usize,
        size: usize,
    },
    Contour {
        g: Gradients,
        cells: &'a [ContourVector],
        radius: f32,
    },
}

impl Scorer<'_> {
    #[inline]
    fn eval(&self, x: isize, y: isize, out: &mut [f32]) {
        match self {
            Scorer::Template {
                img,
                windows,
                distinct,
                source,
                half,
            } => {
                let (u, v) = (x - half, y - half);
                let mut ncc = [0.0f32; MAX_INLINE];
                let mut heap;
                let ncc = if distinct.len() <= MAX_INLINE {
                    &mut ncc[..distinct.len()]
                } else {
                    heap = vec![0.0f32; distinct.len()];
                    &mut heap[..]
                };
                match windows {
                    TemplateWindows::Quantised(region, cells) => {
                        ncc_many_int(cells, region, u, v, ncc)
                    }
                    TemplateWindows::Integral(ii) => {
                        let inv = window_inv_norm(ii, u, v, distinct[0].size());
                        ncc_many(distinct, img, u, v, inv, ncc);
                    }
                }
                for (o, &k) in out.iter_mut().zip(source.iter()) {
                    *o = ncc_affinity(ncc[k]);
                }
            }
            Scorer::Histogram {
                img,
                cells,
                half,
                size,
            } => {
                let h = Histogram::of_window(img, x as usize - half, y as usize - half, *size);
                for (o, c) in out.iter_mut().zip(cells.iter()) {
                    *o = c.hellinger_affinity(&h);
                }
            }
            Scorer::Contour { g, cells, radius } => {
                let a = ContourVector::at(g, x as f32, y as f32, *radius);
                for (o, c) in out.iter_mut().zip(cells.iter()) {
                    *o = c.affinity(&a);
                }
            }
        }
    }
}

/// f(x_i, Y) of every cell at the integer positions of a feature's search box, each computed
/// once per frame (the scores are deterministic, so a repeated position needs no new look).
struct ScoreCache<'s> {
    x0: isize,
    y0: isize,
    x1: isize,
    y1: isize,
    cells: usize,
    /// Per position of the box, row-major: 1 + its entry in `f`, or 0 if not yet evaluated.
    slot: &'s mut Vec<u32>,
    /// `cells` values per evaluated position.
    f: &'s mut Vec<f32>,
}

impl<'s> ScoreCache<'s> {
    /// An empty cache over the box, in the given (reused) storage.
    fn new(
        (x0, y0, x1, y1): (isize, isize, isize, isize),
        cells: usize,
        slot: &'s mut Vec<u32>,
        f: &'s mut Vec<f32>,
    ) -> Self {
        let w = (x1 - x0 + 1).max(0) as usize;
        let h = (y1 - y0 + 1).max(0) as usize;
        slot.clear();
        slot.resize(w * h, 0);
        f.clear();
        Self {
            x0,
            y0,
            x1,
            y1,
            cells,
            slot,
            f,
        }
    }

    /// f of every cell at (x, y), evaluated on first use; `None` outside the box.
    fn get(&mut self, scorer: &Scorer<'_>, x: isize, y: isize) -> Option<&[f32]> {
        if x < self.x0 || x > self.x1 || y < self.y0 || y > self.y1 {
            return None;
        }
        let w = (self.x1 - self.x0 + 1) as usize;
        let i = (y - self.y0) as usize * w + (x - self.x0) as usize;
        let n = self.cells;
        if self.slot[i] == 0 {
            let at = self.f.len();
            self.f.resize(at + n, 0.0);
            scorer.eval(x, y, &mut self.f[at..]);
            self.slot[i] = (at / n.max(1)) as u32 + 1;
        }
        let at = (self.slot[i] - 1) as usize * n;
        Some(&self.f[at..at + n])
    }
}

/// The integer centres at which a feature's window (template, histogram) or circle centre
/// (contour) may be placed in a `w x h` frame.
fn valid_centres(
    config: &TrackerConfig,
    w: usize,
    h: usize,
) -> Option<(isize, isize, isize, isize)> {
    match config.representation {
        Representation::Contour => {
            (w > 0 && h > 0).then_some((0, 0, w as isize - 1, h as isize - 1))
        }
        _ => {
            let half = (config.size / 2) as isize;
            (w >= config.size && h >= config.size).then_some((
                half,
                half,
                (w - config.size) as isize + half,
                (h - config.size) as isize + half,
            ))
        }
    }
}

impl BCell {
    fn new(frame: &GreyImage, u: f32, v: f32, config: &TrackerConfig, index: usize) -> Self {
        let n = config.cells;
        let mut aligner = None;
        let cells = match config.representation {
            Representation::Template => {
                let patch = sample_patch(frame, u, v, config.size);
                if config.drift_correction {
                    aligner = Aligner::new(&patch, config.size);
                }
                let t = NccTemplate::new(&patch, config.size);
                let q = NccTemplateInt::new(&t);
                Cells::Template {
                    raw: vec![patch; n],
                    prepared: vec![t; n],
                    quantised: q.map(|q| vec![q; n]).unwrap_or_default(),
                    distinct: vec![0],
                    source: vec![0; n],
                }
            }
            Representation::Histogram => {
                let half = config.size / 2;
                let h = Histogram::of_window(
                    frame,
                    u.round() as usize - half,
                    v.round() as usize - half,
                    config.size,
                );
                Cells::Histogram(vec![h; n])
            }
            Representation::Contour => {
                let g = contour_gradients(
                    frame,
                    u.round() as isize,
                    v.round() as isize,
                    0,
                    config.contour_radius,
                );
                Cells::Contour(vec![ContourVector::at(&g, u, v, config.contour_radius); n])
            }
        };
        let mut rng = ChaCha8Rng::seed_from_u64(config.seed);
        rng.set_stream(index as u64);
        BCell {
            cells,
            weights: vec![1.0 / n as f32; n],
            pos: (u, v),
            prev: (u, v),
            state: FeatureState {
                u,
                v,
                score: 1.0,
                lost: false,
            },
            rng,
            aligner,
            theta: 0.0,
            scratch: Scratch::default(),
        }
    }

    fn step(
        &mut self,
        frame: &GreyImage,
        hint: Option<(f32, f32)>,
        config: &TrackerConfig,
    ) -> FeatureState {
        let n = config.cells;
        let lost = self.state.lost;
        let s_hat = hint.unwrap_or(if lost {
            self.pos
        } else {
            (
                2.0 * self.pos.0 - self.prev.0,
                2.0 * self.pos.1 - self.prev.1,
            )
        });
        let radius = if lost {
            2 * config.search_radius
        } else {
            config.search_radius
        } as isize;
        // Hill-climbing may go this far beyond the ROI.
        const CLIMB: isize = 4;
        let (vx0, vy0, vx1, vy1) =
            valid_centres(config, frame.width(), frame.height()).expect("checked in Tracker::new");
        let cx = (s_hat.0.round() as isize).clamp(vx0, vx1);
        let cy = (s_hat.1.round() as isize).clamp(vy0, vy1);
        let bx0 = (cx - radius - CLIMB).max(vx0);
        let by0 = (cy - radius - CLIMB).max(vy0);
        let bx1 = (cx + radius + CLIMB).min(vx1);
        let by1 = (cy + radius + CLIMB).min(vy1);
        let half = (config.size / 2) as isize;
        let mut scratch = std::mem::take(&mut self.scratch);
        let scorer = match &self.cells {
            Cells::Template {
                prepared,
                quantised,
                distinct,
                source,
                ..
            } => Scorer::Template {
                img: frame,
                windows: {
                    let (u0, v0) = (bx0 - half, by0 - half);
                    let (w, h) = (
                        (bx1 - bx0) as usize + config.size,
                        (by1 - by0) as usize + config.size,
                    );
                    if !quantised.is_empty() && distinct.len() <= 4 && int_kernel_available() {
                        // (prefetches the box, before the clones ask for its windows)
                        scratch
                            .quant
                            .rebuild(frame, (u0 as usize, v0 as usize), w, h);
                        TemplateWindows::Quantised(
                            &scratch.quant,
                            distinct.iter().map(|&i| &quantised[i]).collect(),
                        )
                    } else {
                        scratch.ii.rebuild(frame, u0, v0, w, h);
                        TemplateWindows::Integral(&scratch.ii)
                    }
                },
                distinct: distinct.iter().map(|&i| &prepared[i]).collect(),
                source,
                half,
            },
            Cells::Histogram(cells) => Scorer::Histogram {
                img: frame,
                cells,
                half: half as usize,
                size: config.size,
            },
            Cells::Contour(cells) => Scorer::Contour {
                g: contour_gradients(frame, cx, cy, radius + CLIMB, config.contour_radius),
                cells,
                radius: config.contour_radius,
            },
        };
        let dyn_factor = |x: isize, y: isize| match config.dynamics {
            Some(scale) => (-((x as f32 - s_hat.0).hypot(y as f32 - s_hat.1)) / scale).exp(),
            None => 1.0,
        };
        let weights = &self.weights;
        let total = |f: &[f32]| -> f32 { f.iter().zip(weights).map(|(f, w)| f * w).sum() };

        // Clones [3.22] and the counts of [3.29].
        // f of every cell at each evaluated position of the box: clones often land on the
        // same pixel, and the climbs below revisit clone positions and each other's
        let mut cache = ScoreCache::new((bx0, by0, bx1, by1), n, &mut scratch.slot, &mut scratch.f);
        let counts = &mut scratch.counts;
        counts.clear();
        counts.resize(n, 0);
        // the best clones, best first; refinement climbs from each of them
        const STARTS: usize = 3;
        let top = &mut scratch.top;
        top.clear();
        let r32 = radius as i32;
        // Three passes, with the same results as one: draw the positions, score them, then
        // count and rank. The scores do not depend on each other, so in a loop of their own
        // the processor overlaps one's latency (its sums, square root and division) with the
        // next one's loads; interleaved with the bookkeeping below it could not.
        let clones = &mut scratch.clones;
        clones.clear();
        for _ in 0..config.clones {
            let x = (cx + self.rng.random_range(-r32..=r32) as isize).clamp(bx0, bx1);
            let y = (cy + self.rng.random_range(-r32..=r32) as isize).clamp(by0, by1);
            clones.push((x, y));
        }
        for &(x, y) in clones.iter() {
            cache.get(&scorer, x, y);
        }
        for &(x, y) in clones.iter() {
            let f = cache
                .get(&scorer, x, y)
                .expect("clones are clamped to the box");
            let d = dyn_factor(x, y);
            // without a branch: whether a clone passes is close to a coin toss
            for (c, &fi) in counts.iter_mut().zip(f) {
                *c += u32::from(fi * d > config.weight_threshold);
            }
            let a = total(f) * d;
            if top.len() < STARTS || a > top[top.len() - 1].2 {
                if top.iter().any(|&(tx, ty, _)| (tx, ty) == (x, y)) {
                    continue;
                }
                let at = top.iter().position(|t| a > t.2).unwrap_or(top.len());
                top.insert(at, (x, y, a));
                top.truncate(STARTS);
            }
        }
        let mut best = top[0];
        // total affinity at any position of the box (-inf outside)
        let mut affinity_at = |x: isize, y: isize| -> f32 {
            match cache.get(&scorer, x, y) {
                Some(f) => total(f) * dyn_factor(x, y),
                None => f32::NEG_INFINITY,
            }
        };
        let (mut bu, mut bv) = (best.0 as f32, best.1 as f32);
        if config.refine {
            // Random clones rarely land on a sharp peak, so a clone on a broad false match can
            // beat every clone near the true one. Climbing from the few best clones and from
            // the prediction itself, then comparing the peaks, avoids that.
            let starts = &mut scratch.starts;
            starts.clone_from(top);
            starts.push((cx, cy, affinity_at(cx, cy)));
            best = (cx, cy, f32::NEG_INFINITY);
            for &(sx, sy, sa) in starts.iter() {
                let (mut x, mut y, mut a) = (sx, sy, sa);
                for _ in 0..8 {
                    let mut next = (x, y, a);
                    for (dx, dy) in [
                        (-1, -1),
                        (0, -1),
                        (1, -1),
                        (-1, 0),
                        (1, 0),
                        (-1, 1),
                        (0, 1),
                        (1, 1),
                    ] {
                        let an = affinity_at(x + dx, y + dy);
                        if an > next.2 {
                            next = (x + dx, y + dy, an);
                        }
                    }
                    if (next.0, next.1) == (x, y) {
                        break;
                    }
                    (x, y, a) = next;
                }
                if a > best.2 {
                    best = (x, y, a);
                }
            }
            let (x, y, a) = best;
            let parabola = |am: f32, a0: f32, ap: f32| -> f32 {
                let den = am - 2.0 * a0 + ap;
                if am.is_finite() && ap.is_finite() && den < 0.0 {
                    (0.5 * (am - ap) / den).clamp(-0.5, 0.5)
                } else {
                    0.0
                }
            };
            let du = parabola(affinity_at(x - 1, y), a, affinity_at(x + 1, y));
            let dv = parabola(affinity_at(x, y - 1), a, affinity_at(x, y + 1));
            bu = x as f32 + du;
            bv = y as f32 + dv;
        }
        let mut anchored = None;
        if let Some(al) = &self.aligner {
            // align from the AIS result, or if that fit is poor from the prediction
            let good = |r: &super::align::Alignment| {
                r.ncc >= 0.85 && (r.u - s_hat.0).hypot(r.v - s_hat.1) <= radius as f32
            };
            let fit = al
                .align(frame, bu, bv, self.theta, 8)
                .filter(good)
                .or_else(|| {
                    al.align(frame, s_hat.0, s_hat.1, self.theta, 5)
                        .filter(good)
                });
            if let Some(r) = fit {
                (bu, bv, self.theta) = (r.u, r.v, r.theta);
                anchored = Some(ncc_affinity(r.ncc));
            }
        }
        let f = cache
            .get(&scorer, best.0, best.1)
            .expect("the best position is in the box");
        let mut score = total(f).clamp(0.0, 1.0);
        // The winner counts in [3.29] as one more clone: it is the antigen the cells mutate
        // towards. Without it a sharp cell that no random clone happened to land on gets weight
        // 0 although it fits the winner best (250 clones cover 15 % of a 41x41 region), and a
        // feature whose markers have grown since cell 1 was taken is then scored on cell 1
        // alone and reported lost next to the goal.
        for (c, &fi) in counts.iter_mut().zip(f) {
            *c += u32::from(fi > config.weight_threshold);
        }
        drop(scorer);
        // a good fit to the unchanging cell 1 is proof of the feature by itself
        if let Some(a) = anchored {
            score = score.max(a);
        }
        // Hysteresis: a lost feature is re-acquired only on strong evidence (a good fit to
        // cell 1 where there is one, else a score well above the threshold), so that a chance
        // resemblance met while the search region is widened is not taken for it.
        let is_lost = if lost {
            let reacquire = 0.5 * (1.0 + config.lost_threshold);
            match &self.aligner {
                // NCC >= 0.92 with cell 1 (a chance fit of a textured background reaches ~0.85)
                Some(_) => anchored.is_none_or(|a| a < 0.96),
                None => score < reacquire,
            }
        } else {
            score < config.lost_threshold
        };
        if !is_lost {
            self.mutate(frame, (bu, bv), (best.0, best.1), config);
            let sum: u32 = counts.iter().sum();
            if sum > 0 {
                for (w, &c) in self.weights.iter_mut().zip(counts.iter()) {
                    *w = c as f32 / sum as f32;
                }
            }
            self.prev = self.pos;
            self.pos = (bu, bv);
        } else {
            // Freeze: stay at the last confident position, no velocity.
            self.prev = self.pos;
        }
        self.scratch = scratch;
        self.state = FeatureState {
            u: bu,
            v: bv,
            score,
            lost: is_lost,
        };
        self.state
    }

    /// Somatic mutation [3.28] of every cell but cell 1 towards the winning antigen.
    fn mutate(
        &mut self,
        frame: &GreyImage,
        sub: (f32, f32),
        int: (isize, isize),
        config: &TrackerConfig,
    ) {
        let n = config.cells;
        if n < 2 {
            return;
        }
        let rates: Vec<f32> = (1..n)
            .map(|_| match config.mutation {
                Mutation::Fixed(a) => a,
                Mutation::Random { max } => self.rng.random_range(0.0..=max),
            })
            .collect();
        match &mut self.cells {
            Cells::Template {
                raw,
                prepared,
                quantised,
                distinct,
                source,
            } => {
                let y = sample_patch(frame, sub.0, sub.1, config.size);
                distinct.clear();
                distinct.push(0);
                source[0] = 0;
                for (i, &a) in (1..n).zip(&rates) {
                    for (x, &yb) in raw[i].iter_mut().zip(&y) {
                        *x = a * *x + (1.0 - a) * yb;
                    }
                    // with a fixed rate the adapted cells stay identical: prepare once
                    let same_raw = i > 1 && raw[i] == raw[i - 1];
                    prepared[i] = if same_raw {
                        prepared[i - 1].clone()
                    } else {
                        NccTemplate::new(&raw[i], config.size)
                    };
                    if !quantised.is_empty() {
                        quantised[i] = if same_raw {
                            quantised[i - 1].clone()
                        } else {
                            NccTemplateInt::new(&prepared[i]).expect("32 px or less")
                        };
                    }
                    if !same_raw && prepared[i] != prepared[i - 1] {
                        distinct.push(i);
                    }
                    source[i] = distinct.len() - 1;
                }
            }
            Cells::Histogram(cells) => {
                let half = (config.size / 2) as isize;
                let y = Histogram::of_window(
                    frame,
                    (int.0 - half) as usize,
                    (int.1 - half) as usize,
                    config.size,
                );
                for (i, &a) in (1..n).zip(&rates) {
                    cells[i] = cells[i].blend(&y, a);
                }
            }
            Cells::Contour(cells) => {
                let g = contour_gradients(frame, int.0, int.1, 1, config.contour_radius);
                let y = ContourVector::at(&g, sub.0, sub.1, config.contour_radius);
                for (i, &a) in (1..n).zip(&rates) {
                    cells[i] = cells[i].blend(&y, a);
                }
            }
        }
    }
}

/// The `size x size` patch centred on real (u, v), bilinearly sampled.
fn sample_patch(frame: &GreyImage, u: f32, v: f32, size: usize) -> Vec<f32> {
    let half = (size / 2) as f32;
    let (u0, v0) = (u - half, v - half);
    let (iu, iv) = (u0.floor(), v0.floor());
    if iu >= 0.0
        && iv >= 0.0
        && iu as usize + size < frame.width()
        && iv as usize + size < frame.height()
    {
        // Inside the frame every sample has the same fractional offset, so the patch is a
        // fixed blend of four shifted integer windows (no per-pixel floor or border test).
        let (fu, fv) = (u0 - iu, v0 - iv);
        let (iu, iv) = (iu as usize, iv as usize);
        let mut p = Vec::with_capacity(size * size);
        for r in 0..size {
            let top = &frame.row(iv + r)[iu..iu + size + 1];
            let bottom = &frame.row(iv + r + 1)[iu..iu + size + 1];
            for c in 0..size {
                let t = top[c] + fu * (top[c + 1] - top[c]);
                let b = bottom[c] + fu * (bottom[c + 1] - bottom[c]);
                p.push(t + fv * (b - t));
            }
        }
        return p;
    }
    let mut p = Vec::with_capacity(size * size);
    for r in 0..size {
        for c in 0..size {
            p.push(frame.sample(u - half + c as f32, v - half + r as f32));
        }
    }
    p
}

/// Gradients covering every contour whose centre is within `reach` of (cx, cy).
fn contour_gradients(
    frame: &GreyImage,
    cx: isize,
    cy: isize,
    reach: isize,
    radius: f32,
) -> Gradients {
    let m = reach + radius.ceil() as isize + 2;
    Gradients::over_region(
        frame,
        cx - m,
        cy - m,
        (2 * m + 1) as usize,
        (2 * m + 1) as usize,
    )
}

/// Tracks several features through a sequence of equally sized frames.
#[derive(Debug, Clone)]
pub struct Tracker {
    config: TrackerConfig,
    features: Vec<BCell>,
    width: usize,
    height: usize,
}

impl Tracker {
    /// Starts tracking the features centred at `seeds` (u, v) in `frame`. Fails, naming the
    /// feature, if a window does not fit in the frame, or if the configuration is unusable.
    pub fn new(
        frame: &GreyImage,
        seeds: &[(f32, f32)],
        config: TrackerConfig,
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

    /// Like [`Tracker::update`], but `hints[i]`, when given, replaces feature i's predicted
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

    /// The latest state of every feature (the seeds before the first update).
    pub fn states(&self) -> Vec<FeatureState> {
        self.features.iter().map(|f| f.state).collect()
    }

    /// Current weights of feature `index`'s memory cells.
    pub fn weights(&self, index: usize) -> Option<&[f32]> {
        self.features.get(index).map(|f| f.weights.as_slice())
    }

    /// The configuration.
    pub fn config(&self) -> &TrackerConfig {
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
        for (x, y) in [(52isize, 42isize), (40, 30), (70, 60), (33, 23)] {
            let (mut a, mut b) = ([0.0f32; 3], [0.0f32; 3]);
            q.eval(x, y, &mut a);
            f.eval(x, y, &mut b);
            for (a, b) in a.iter().zip(&b) {
                assert!((a - b).abs() < 1e-3, "({x}, {y}): {a} vs {b}");
            }
            assert_eq!(a[1], a[2]);
        }
    }
}
