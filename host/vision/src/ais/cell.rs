//! One tracked feature as a B-cell: its memory cells and weights, one frame's search (clones,
//! best affinity, local refinement, drift correction) and the somatic mutation [3.28]-[3.30].

use super::*;

/// One tracked feature.
#[derive(Debug, Clone)]
pub(super) struct BCell {
    pub(super) cells: Cells,
    pub(super) weights: Vec<f32>,
    pub(super) pos: (f32, f32),
    pub(super) prev: (f32, f32),
    pub(super) state: FeatureState,
    pub(super) rng: ChaCha8Rng,
    /// Cell 1 prepared for drift correction (template only), and the target's rotation.
    pub(super) aligner: Option<Aligner>,
    pub(super) theta: f32,
    /// Buffers reused from frame to frame, so that a step allocates (almost) nothing.
    pub(super) scratch: Scratch,
}
/// Hill-climbing may go this far beyond the search box's clones.
const CLIMB: isize = 4;
/// The eight neighbours a climb compares, in the order it compares them.
const NEIGHBOURS: [(isize, isize); 8] = [
    (-1, -1),
    (0, -1),
    (1, -1),
    (-1, 0),
    (1, 0),
    (-1, 1),
    (0, 1),
    (1, 1),
];

/// Where one step searches ([`BCell::search`]).
struct Search {
    /// The predicted position.
    s_hat: (f32, f32),
    /// The search box's centre: the prediction rounded, within the valid centres.
    cx: isize,
    cy: isize,
    /// The box's radius (twice the configured one while the feature is lost).
    radius: isize,
    /// The valid window centres of the frame ([`valid_centres`]), which bound the box.
    valid: (isize, isize, isize, isize),
}

/// The drift correction's centre stays within the search box `(x0, y0, x1, y1)` and the
/// prediction `s_hat`, 2 px wider: a fit it accepts is within the search radius of the
/// prediction anyway, and the bound makes what a step reads a rectangle known before the
/// frame ([`BCell::reads`]).
fn align_bounds(s_hat: (f32, f32), (x0, y0, x1, y1): (isize, isize, isize, isize)) -> [f32; 4] {
    [
        (x0 as f32).min(s_hat.0) - 2.0,
        (y0 as f32).min(s_hat.1) - 2.0,
        (x1 as f32).max(s_hat.0) + 2.0,
        (y1 as f32).max(s_hat.1) + 2.0,
    ]
}

impl BCell {
    pub(super) fn new(
        frame: &GreyImage,
        u: f32,
        v: f32,
        config: &AisTrackerConfig,
        index: usize,
    ) -> Self {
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

    pub(super) fn step(
        &mut self,
        frame: &GreyImage,
        hint: Option<(f32, f32)>,
        config: &AisTrackerConfig,
    ) -> FeatureState {
        let n = config.cells;
        let lost = self.state.lost;
        let Search {
            s_hat,
            cx,
            cy,
            radius,
            valid: (vx0, vy0, vx1, vy1),
        } = self.search(hint, config, frame.width(), frame.height());
        // the box: the clones' square, as far again as hill-climbing may go ([`CLIMB`])
        let bx0 = (cx - radius - CLIMB).max(vx0);
        let by0 = (cy - radius - CLIMB).max(vy0);
        let bx1 = (cx + radius + CLIMB).min(vx1);
        let by1 = (cy + radius + CLIMB).min(vy1);
        let reach = align_bounds(s_hat, (bx0, by0, bx1, by1));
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
        let mut cache = ScoreCache::new(
            (bx0, by0, bx1, by1),
            n,
            &mut scratch.slot,
            &mut scratch.f,
            &mut scratch.pending,
        );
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
        cache.fill(&scorer, clones);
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
        let affinity_at = |cache: &mut ScoreCache, x: isize, y: isize| -> f32 {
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
            starts.push((cx, cy, affinity_at(&mut cache, cx, cy)));
            best = (cx, cy, f32::NEG_INFINITY);
            for &(sx, sy, sa) in starts.iter() {
                let (mut x, mut y, mut a) = (sx, sy, sa);
                for _ in 0..8 {
                    let mut next = (x, y, a);
                    let around = NEIGHBOURS.map(|(dx, dy)| (x + dx, y + dy));
                    // the new ones scored in one batch
                    cache.fill(&scorer, &around);
                    for (x, y) in around {
                        let an = affinity_at(&mut cache, x, y);
                        if an > next.2 {
                            next = (x, y, an);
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
            let du = parabola(
                affinity_at(&mut cache, x - 1, y),
                a,
                affinity_at(&mut cache, x + 1, y),
            );
            let dv = parabola(
                affinity_at(&mut cache, x, y - 1),
                a,
                affinity_at(&mut cache, x, y + 1),
            );
            bu = x as f32 + du;
            bv = y as f32 + dv;
        }
        let mut anchored = None;
        if let Some(al) = &self.aligner {
            // align from the AIS result, or if that fit is poor from the prediction
            let good = |r: &crate::align::Alignment| {
                r.ncc >= 0.85 && (r.u - s_hat.0).hypot(r.v - s_hat.1) <= radius as f32
            };
            let fit = al
                .align_within(frame, bu, bv, self.theta, 8, reach)
                .filter(good)
                .or_else(|| {
                    al.align_within(frame, s_hat.0, s_hat.1, self.theta, 5, reach)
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

    /// Where the next [`BCell::step`] with `hint` searches a `w x h` frame: its prediction, the
    /// centre of its search box and the box's radius.
    fn search(
        &self,
        hint: Option<(f32, f32)>,
        config: &AisTrackerConfig,
        w: usize,
        h: usize,
    ) -> Search {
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
        let (vx0, vy0, vx1, vy1) = valid_centres(config, w, h).expect("checked in AisTracker::new");
        Search {
            s_hat,
            cx: (s_hat.0.round() as isize).clamp(vx0, vx1),
            cy: (s_hat.1.round() as isize).clamp(vy0, vy1),
            radius,
            valid: (vx0, vy0, vx1, vy1),
        }
    }

    /// Every pixel the next [`BCell::step`] with `hint` can read from a `w x h` frame, as a
    /// rectangle (`None`: none). What it reads lies within a reach of the search box or of the
    /// drift correction's centre, which [`align_bounds`] keeps near the box:
    /// - the template and histogram windows centred in the box (half a window);
    /// - the contour gradients of the box ([`contour_gradients`]: the contour radius, 2 px and
    ///   the Sobel kernel's 1);
    /// - the drift correction's warps, a rotated window around its centre with their 2x2
    ///   neighbourhoods (half the window's diagonal, 1 px);
    /// - the winner's patch for [`BCell::mutate`], at a refined box position or an aligned
    ///   centre (half a window and the bilinear sample's 1).
    pub(super) fn reads(
        &self,
        hint: Option<(f32, f32)>,
        config: &AisTrackerConfig,
        w: usize,
        h: usize,
    ) -> Option<PixelRect> {
        let Search {
            s_hat,
            cx,
            cy,
            radius,
            ..
        } = self.search(hint, config, w, h);
        let r = radius + CLIMB;
        let [x0, y0, x1, y1] = align_bounds(s_hat, (cx - r, cy - r, cx + r, cy + r));
        let c = (config.size as f32 - 1.0) / 2.0;
        let m = match config.representation {
            Representation::Template if self.aligner.is_some() => {
                (c * std::f32::consts::SQRT_2 + 1.0).max(c + 2.0)
            }
            Representation::Template | Representation::Histogram => c + 2.0,
            Representation::Contour => config.contour_radius.ceil() + 3.0,
        }
        .ceil()
            + 1.0;
        // bounds that are not finite (a prediction off the frame) reach past it either way
        let lo = |x: f32| (x.floor() - m).max(-1.0) as isize;
        let hi = |x: f32, n: usize| (x.ceil() + m).min(n as f32) as isize;
        PixelRect::clamped((lo(x0), lo(y0)), (hi(x1, w), hi(y1, h)), w, h)
    }

    /// Somatic mutation [3.28] of every cell but cell 1 towards the winning antigen.
    pub(super) fn mutate(
        &mut self,
        frame: &GreyImage,
        sub: (f32, f32),
        int: (isize, isize),
        config: &AisTrackerConfig,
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
