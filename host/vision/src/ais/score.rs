//! Scoring clone positions: each representation's memory cells, the affinity of a window to
//! them (template NCC, histogram, contour), the per-frame cache of scored windows, and the
//! windows a feature may be searched in.

use super::*;

/// The memory cells of one B-cell, in the chosen representation.
#[derive(Debug, Clone)]
pub(super) enum Cells {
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
/// Per-frame working memory of a B-cell, kept between frames for its capacity only.
#[derive(Debug, Clone, Default)]
pub(super) struct Scratch {
    pub(super) quant: QuantRegion,
    pub(super) ii: Integral,
    /// [`ScoreCache`] storage.
    pub(super) slot: Vec<u32>,
    pub(super) f: Vec<f32>,
    pub(super) pending: Vec<(isize, isize)>,
    pub(super) counts: Vec<u32>,
    pub(super) clones: Vec<(isize, isize)>,
    pub(super) top: Vec<(isize, isize, f32)>,
    pub(super) starts: Vec<(isize, isize, f32)>,
}
/// Distinct template cells scored without a heap allocation per position.
pub(super) const MAX_INLINE: usize = 8;
/// How the template scorer reads the search box's windows (see [`Scorer::Template`]).
pub(super) enum TemplateWindows<'a> {
    Quantised(&'a QuantRegion, Vec<&'a NccTemplateInt>),
    Integral(&'a Integral),
}
/// Per-frame, per-feature evaluator of f(x_i, Y) at integer centres.
pub(super) enum Scorer<'a> {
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
    /// f of every cell at each of `positions`: `out` holds as many values per position as
    /// there are cells, in order.
    pub(super) fn eval_many(&self, positions: &[(isize, isize)], out: &mut [f32]) {
        if positions.is_empty() {
            return;
        }
        let cells = out.len() / positions.len();
        match self {
            Scorer::Template {
                img,
                windows,
                distinct,
                source,
                half,
            } => {
                // the distinct cells' NCCs of a batch of positions at a time, without a heap
                // allocation per batch while there are at most MAX_INLINE distinct cells
                const BATCH: usize = 32;
                let k = distinct.len();
                let mut inline = [0.0f32; MAX_INLINE * BATCH];
                let mut heap;
                let ncc = if k <= MAX_INLINE {
                    &mut inline[..k * BATCH]
                } else {
                    heap = vec![0.0f32; k * BATCH];
                    &mut heap[..]
                };
                for (positions, out) in positions.chunks(BATCH).zip(out.chunks_mut(cells * BATCH)) {
                    let m = positions.len();
                    match windows {
                        TemplateWindows::Quantised(region, quantised) => {
                            let mut corners = [(0isize, 0isize); BATCH];
                            for (c, &(x, y)) in corners.iter_mut().zip(positions) {
                                *c = (x - half, y - half);
                            }
                            ncc_many_int(quantised, region, &corners[..m], &mut ncc[..k * m]);
                        }
                        TemplateWindows::Integral(ii) => {
                            for (&(x, y), ncc) in positions.iter().zip(ncc.chunks_exact_mut(k)) {
                                let (u, v) = (x - half, y - half);
                                let inv = window_inv_norm(ii, u, v, distinct[0].size());
                                ncc_many(distinct, img, u, v, inv, ncc);
                            }
                        }
                    }
                    for (out, ncc) in out.chunks_exact_mut(cells).zip(ncc.chunks_exact(k)) {
                        for (o, &i) in out.iter_mut().zip(source.iter()) {
                            *o = ncc_affinity(ncc[i]);
                        }
                    }
                }
            }
            Scorer::Histogram {
                img,
                cells: memory,
                half,
                size,
            } => {
                for (&(x, y), out) in positions.iter().zip(out.chunks_exact_mut(cells)) {
                    let h = Histogram::of_window(img, x as usize - half, y as usize - half, *size);
                    for (o, c) in out.iter_mut().zip(memory.iter()) {
                        *o = c.hellinger_affinity(&h);
                    }
                }
            }
            Scorer::Contour {
                g,
                cells: memory,
                radius,
            } => {
                for (&(x, y), out) in positions.iter().zip(out.chunks_exact_mut(cells)) {
                    let a = ContourVector::at(g, x as f32, y as f32, *radius);
                    for (o, c) in out.iter_mut().zip(memory.iter()) {
                        *o = c.affinity(&a);
                    }
                }
            }
        }
    }
}
/// f(x_i, Y) of every cell at the integer positions of a feature's search box, each computed
/// once per frame (the scores are deterministic, so a repeated position needs no new look).
pub(super) struct ScoreCache<'s> {
    pub(super) x0: isize,
    pub(super) y0: isize,
    pub(super) x1: isize,
    pub(super) y1: isize,
    pub(super) cells: usize,
    /// Per position of the box, row-major: 1 + its entry in `f`, or 0 if not yet evaluated.
    pub(super) slot: &'s mut Vec<u32>,
    /// `cells` values per evaluated position.
    pub(super) f: &'s mut Vec<f32>,
    /// The positions [`ScoreCache::fill`] is evaluating.
    pub(super) pending: &'s mut Vec<(isize, isize)>,
}
impl<'s> ScoreCache<'s> {
    /// An empty cache over the box, in the given (reused) storage.
    pub(super) fn new(
        (x0, y0, x1, y1): (isize, isize, isize, isize),
        cells: usize,
        slot: &'s mut Vec<u32>,
        f: &'s mut Vec<f32>,
        pending: &'s mut Vec<(isize, isize)>,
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
            pending,
        }
    }

    /// The index in `slot` of (x, y), `None` outside the box.
    fn index(&self, x: isize, y: isize) -> Option<usize> {
        if x < self.x0 || x > self.x1 || y < self.y0 || y > self.y1 {
            return None;
        }
        let w = (self.x1 - self.x0 + 1) as usize;
        Some((y - self.y0) as usize * w + (x - self.x0) as usize)
    }

    /// Evaluates, in one batch, those of `positions` in the box not evaluated yet.
    pub(super) fn fill(&mut self, scorer: &Scorer<'_>, positions: &[(isize, isize)]) {
        let n = self.cells.max(1);
        self.pending.clear();
        for &(x, y) in positions {
            if let Some(i) = self.index(x, y) {
                if self.slot[i] == 0 {
                    self.slot[i] = (self.f.len() / n + self.pending.len()) as u32 + 1;
                    self.pending.push((x, y));
                }
            }
        }
        let at = self.f.len();
        self.f.resize(at + self.pending.len() * self.cells, 0.0);
        scorer.eval_many(self.pending, &mut self.f[at..]);
    }

    /// f of every cell at (x, y), evaluated on first use; `None` outside the box.
    pub(super) fn get(&mut self, scorer: &Scorer<'_>, x: isize, y: isize) -> Option<&[f32]> {
        let i = self.index(x, y)?;
        if self.slot[i] == 0 {
            self.fill(scorer, &[(x, y)]);
        }
        let n = self.cells;
        let at = (self.slot[i] - 1) as usize * n;
        Some(&self.f[at..at + n])
    }
}
/// The integer centres at which a feature's window (template, histogram) or circle centre
/// (contour) may be placed in a `w x h` frame.
pub(super) fn valid_centres(
    config: &AisTrackerConfig,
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
/// The `size x size` patch centred on real (u, v), bilinearly sampled.
pub(super) fn sample_patch(frame: &GreyImage, u: f32, v: f32, size: usize) -> Vec<f32> {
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
        let mut p = vec![0.0f32; size * size];
        // in slices of known length, so that the compiler vectorises the rows
        for (r, out) in p.chunks_exact_mut(size).enumerate() {
            let top = &frame.row(iv + r)[iu..iu + size + 1];
            let bottom = &frame.row(iv + r + 1)[iu..iu + size + 1];
            let pairs = top.windows(2).zip(bottom.windows(2));
            for (o, (t2, b2)) in out.iter_mut().zip(pairs) {
                let t = t2[0] + fu * (t2[1] - t2[0]);
                let b = b2[0] + fu * (b2[1] - b2[0]);
                *o = t + fv * (b - t);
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
pub(super) fn contour_gradients(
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
