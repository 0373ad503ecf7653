//! Start-up acquisition: where the taught features are in the first live frame, found jointly.
//!
//! Each feature alone is not enough: the markers of a target often look alike (the four of
//! the default scene do), so a feature's best NCC match within the search radius may be its
//! neighbour's marker, two features may snap to one marker, or two may swap. So each feature
//! gets several candidates (the NCC peaks within ±`radius_px` of where it was taught), and the
//! assignment taken is the one that is unique (no marker used twice) and consistent with one
//! image motion: a similarity transform (rotation, scale, translation) of the taught points,
//! bounded to what the arm can have moved since the teach (|rotation| ≤ `max_rotation_deg`,
//! scale within `max_scale_change`), every point within `max_residual_px` of it. When two
//! consistent assignments score alike (mean NCC within `ambiguity_ncc`) the acquisition is
//! refused, naming the features they disagree on; so is a feature with no candidate, or no
//! consistent assignment at all.

use crate::vision::integral::Integral;
use crate::vision::similarity::{ncc_many, window_inv_norm, NccTemplate};
use crate::vision::GreyImage;
use nalgebra::Vector2;

/// Acquisition limits.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AcquireConfig {
    /// Search radius around each taught position (px).
    pub radius_px: usize,
    /// Least NCC of a candidate.
    pub min_ncc: f32,
    /// Candidates kept per feature (the strongest NCC peaks).
    pub candidates: usize,
    /// Largest distance of a point from the fitted image motion (px).
    pub max_residual_px: f64,
    /// Largest image rotation since the teach (deg).
    pub max_rotation_deg: f64,
    /// Largest scale change since the teach (factor, > 1: 1.5 allows 1/1.5 ..= 1.5).
    pub max_scale_change: f64,
    /// Two assignments whose mean NCC differ by less than this are ambiguous.
    pub ambiguity_ncc: f32,
}

impl Default for AcquireConfig {
    fn default() -> Self {
        AcquireConfig {
            radius_px: 120,
            min_ncc: 0.6,
            candidates: 6,
            max_residual_px: 6.0,
            max_rotation_deg: 30.0,
            max_scale_change: 1.5,
            ambiguity_ncc: 0.05,
        }
    }
}

/// Why the acquisition failed; every variant names the features (0-based, as in the goal).
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum AcquireError {
    /// A feature has no candidate within the radius.
    #[error(
        "feature {feature} (taught at {u:.0},{v:.0}) is not in the first frame within {radius} px \
         (best NCC {best:.2}, need {need}): move the arm closer to the taught pose"
    )]
    Missing {
        /// The feature.
        feature: usize,
        /// Where it was taught.
        u: f64,
        /// See `u`.
        v: f64,
        /// The search radius (px).
        radius: usize,
        /// Best NCC found (NaN: nowhere to search).
        best: f32,
        /// The least NCC asked.
        need: f32,
    },
    /// The other features fit one image motion, and nothing matches this one where it puts it.
    #[error(
        "feature {feature} is not in the first frame where the other features put it (near \
         {u:.0},{v:.0}): it is covered, out of view, or changed since the teach"
    )]
    Absent {
        /// The feature.
        feature: usize,
        /// Where the others' motion puts it.
        u: f64,
        /// See `u`.
        v: f64,
    },
    /// No assignment of candidates fits one image motion.
    #[error(
        "features {features:?} are in the first frame, but no assignment of them fits one \
         image motion of the taught points (within {residual} px, {rotation} deg, scale x{scale}): \
         the view differs from the taught one; move the arm closer to the taught pose"
    )]
    Inconsistent {
        /// The features.
        features: Vec<usize>,
        /// The residual bound (px).
        residual: f64,
        /// The rotation bound (deg).
        rotation: f64,
        /// The scale bound.
        scale: f64,
    },
    /// Two assignments fit nearly as well.
    #[error(
        "the first frame fits the taught features two ways (mean NCC {best:.3} and {second:.3}), \
         which disagree on features {features:?}: move the arm closer to the taught pose"
    )]
    Ambiguous {
        /// Features assigned differently.
        features: Vec<usize>,
        /// The best assignment's mean NCC.
        best: f32,
        /// The runner-up's.
        second: f32,
    },
}

/// One NCC peak: centre (px) and score.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Candidate {
    u: f64,
    v: f64,
    ncc: f32,
}

/// Finds the taught features (`desired`, windows of `size` px in `goal`) in `frame`: their
/// centres, in the order of `desired`.
pub fn acquire(
    goal: &GreyImage,
    desired: &[Vector2<f64>],
    frame: &GreyImage,
    size: usize,
    cfg: &AcquireConfig,
) -> Result<Vec<(f32, f32)>, AcquireError> {
    let mut cands = Vec::with_capacity(desired.len());
    for (i, d) in desired.iter().enumerate() {
        let (c, best) = candidates(goal, *d, frame, size, cfg);
        if c.is_empty() {
            return Err(AcquireError::Missing {
                feature: i,
                u: d.x,
                v: d.y,
                radius: cfg.radius_px,
                best,
                need: cfg.min_ncc,
            });
        }
        cands.push(c);
    }
    let mut found = assignments(desired, &cands, cfg);
    found.sort_by(|a, b| b.0.total_cmp(&a.0));
    let Some((best, pick)) = found.first().cloned() else {
        return Err(
            absent(desired, &cands, cfg).unwrap_or(AcquireError::Inconsistent {
                features: (0..desired.len()).collect(),
                residual: cfg.max_residual_px,
                rotation: cfg.max_rotation_deg,
                scale: cfg.max_scale_change,
            }),
        );
    };
    if let Some((second, other)) = found.get(1) {
        if best - second < cfg.ambiguity_ncc {
            let features = (0..desired.len())
                .filter(|&i| pick[i] != other[i])
                .collect();
            return Err(AcquireError::Ambiguous {
                features,
                best,
                second: *second,
            });
        }
    }
    Ok(pick
        .iter()
        .enumerate()
        .map(|(i, &k)| (cands[i][k].u as f32, cands[i][k].v as f32))
        .collect())
}

/// When leaving out exactly one feature makes the others consistent (and unambiguous): that
/// feature, absent where their motion puts it.
fn absent(
    desired: &[Vector2<f64>],
    cands: &[Vec<Candidate>],
    cfg: &AcquireConfig,
) -> Option<AcquireError> {
    if desired.len() < 3 {
        return None;
    }
    let mut out = None;
    for i in 0..desired.len() {
        let d: Vec<Vector2<f64>> = (0..desired.len())
            .filter(|&j| j != i)
            .map(|j| desired[j])
            .collect();
        let c: Vec<Vec<Candidate>> = (0..desired.len())
            .filter(|&j| j != i)
            .map(|j| cands[j].clone())
            .collect();
        let mut found = assignments(&d, &c, cfg);
        found.sort_by(|a, b| b.0.total_cmp(&a.0));
        let Some((best, pick)) = found.first() else {
            continue;
        };
        if found
            .get(1)
            .is_some_and(|(s, _)| best - s < cfg.ambiguity_ncc)
            || out.is_some()
        {
            return None;
        }
        let to: Vec<Vector2<f64>> = pick
            .iter()
            .enumerate()
            .map(|(j, &k)| Vector2::new(c[j][k].u, c[j][k].v))
            .collect();
        let p = Similarity::fit(&d, &to)?.apply(&desired[i]);
        out = Some(AcquireError::Absent {
            feature: i,
            u: p.x,
            v: p.y,
        });
    }
    out
}

/// The NCC peaks of the feature taught at `d` within the radius, strongest first (at most
/// `cfg.candidates`, each at least `cfg.min_ncc`, no two within half a window), and the best
/// NCC seen (NaN when the window does not fit).
fn candidates(
    goal: &GreyImage,
    d: Vector2<f64>,
    frame: &GreyImage,
    size: usize,
    cfg: &AcquireConfig,
) -> (Vec<Candidate>, f32) {
    let half = size as isize / 2;
    let (u, v) = (d.x.round() as isize, d.y.round() as isize);
    let t = NccTemplate::new(goal.crop(u - half, v - half, size, size).data(), size);
    let r = cfg.radius_px as isize;
    // Top-left corners of the placements, clipped to the frame.
    let (w, h) = (frame.width() as isize, frame.height() as isize);
    let (x0, y0) = ((u - half - r).max(0), (v - half - r).max(0));
    let (x1, y1) = (
        (u - half + r).min(w - size as isize),
        (v - half + r).min(h - size as isize),
    );
    if x1 < x0 || y1 < y0 {
        return (Vec::new(), f32::NAN);
    }
    let (nx, ny) = ((x1 - x0 + 1) as usize, (y1 - y0 + 1) as usize);
    let ii = Integral::over_region(frame, x0, y0, nx + size, ny + size);
    let mut map = vec![0.0f32; nx * ny];
    for y in 0..ny {
        for x in 0..nx {
            let (px, py) = (x0 + x as isize, y0 + y as isize);
            let inv = window_inv_norm(&ii, px, py, size);
            let mut c = [0.0f32];
            ncc_many(&[&t], frame, px, py, inv, &mut c);
            map[y * nx + x] = c[0];
        }
    }
    let best = map.iter().copied().fold(f32::NEG_INFINITY, f32::max);
    // Local maxima (3x3), strongest first, then suppressed within half a window.
    let mut peaks: Vec<(usize, usize, f32)> = Vec::new();
    for y in 0..ny {
        for x in 0..nx {
            let c = map[y * nx + x];
            if c < cfg.min_ncc {
                continue;
            }
            let is_max = (y.saturating_sub(1)..(y + 2).min(ny))
                .all(|yy| (x.saturating_sub(1)..(x + 2).min(nx)).all(|xx| map[yy * nx + xx] <= c));
            if is_max {
                peaks.push((x, y, c));
            }
        }
    }
    peaks.sort_by(|a, b| b.2.total_cmp(&a.2));
    let mut kept: Vec<Candidate> = Vec::new();
    let sep = (size / 2).max(1) as f64;
    for (x, y, c) in peaks {
        let cu = (x0 + x as isize + half) as f64;
        let cv = (y0 + y as isize + half) as f64;
        if kept.iter().all(|k| (k.u - cu).hypot(k.v - cv) >= sep) {
            kept.push(Candidate {
                u: cu,
                v: cv,
                ncc: c,
            });
            if kept.len() == cfg.candidates {
                break;
            }
        }
    }
    (kept, best)
}

/// A similarity transform of the image plane: p -> s R(theta) p + t.
#[derive(Debug, Clone, Copy)]
struct Similarity {
    a: f64,
    b: f64,
    t: Vector2<f64>,
}

impl Similarity {
    /// The least-squares similarity taking `from` onto `to` (at least two distinct points).
    fn fit(from: &[Vector2<f64>], to: &[Vector2<f64>]) -> Option<Similarity> {
        let n = from.len() as f64;
        let cf = from.iter().sum::<Vector2<f64>>() / n;
        let ct = to.iter().sum::<Vector2<f64>>() / n;
        let (mut sa, mut sb, mut ss) = (0.0, 0.0, 0.0);
        for (p, q) in from.iter().zip(to) {
            let (p, q) = (p - cf, q - ct);
            sa += p.x * q.x + p.y * q.y;
            sb += p.x * q.y - p.y * q.x;
            ss += p.norm_squared();
        }
        if ss < 1e-9 {
            return None;
        }
        let (a, b) = (sa / ss, sb / ss);
        let t = ct - Vector2::new(a * cf.x - b * cf.y, b * cf.x + a * cf.y);
        Some(Similarity { a, b, t })
    }

    fn apply(&self, p: &Vector2<f64>) -> Vector2<f64> {
        Vector2::new(self.a * p.x - self.b * p.y, self.b * p.x + self.a * p.y) + self.t
    }

    fn within(&self, cfg: &AcquireConfig) -> bool {
        let scale = self.a.hypot(self.b);
        let rot = self.b.atan2(self.a).to_degrees().abs();
        rot <= cfg.max_rotation_deg
            && scale <= cfg.max_scale_change
            && scale * cfg.max_scale_change >= 1.0
    }
}

/// Every unique assignment (candidate index per feature) consistent with one bounded image
/// motion, with its mean NCC. The motion is hypothesised from the two features taught
/// farthest apart (every pair of their candidates), the others take the candidates near its
/// prediction, and each full assignment is refitted and checked point by point.
fn assignments(
    desired: &[Vector2<f64>],
    cands: &[Vec<Candidate>],
    cfg: &AcquireConfig,
) -> Vec<(f32, Vec<usize>)> {
    let n = desired.len();
    let at = |i: usize, k: usize| Vector2::new(cands[i][k].u, cands[i][k].v);
    let mean_ncc = |pick: &[usize]| {
        pick.iter()
            .enumerate()
            .map(|(i, &k)| cands[i][k].ncc)
            .sum::<f32>()
            / n as f32
    };
    let check = |pick: &[usize]| -> bool {
        let to: Vec<Vector2<f64>> = pick.iter().enumerate().map(|(i, &k)| at(i, k)).collect();
        Similarity::fit(desired, &to).is_some_and(|s| {
            s.within(cfg)
                && desired
                    .iter()
                    .zip(&to)
                    .all(|(d, p)| (s.apply(d) - p).norm() <= cfg.max_residual_px)
        })
    };
    if n == 1 {
        return (0..cands[0].len())
            .map(|k| (cands[0][k].ncc, vec![k]))
            .collect();
    }
    // The pair taught farthest apart fixes the motion best.
    let (mut i0, mut i1, mut far) = (0, 1, -1.0);
    for i in 0..n {
        for j in i + 1..n {
            let d = (desired[i] - desired[j]).norm();
            if d > far {
                (i0, i1, far) = (i, j, d);
            }
        }
    }
    let mut out: Vec<(f32, Vec<usize>)> = Vec::new();
    for a in 0..cands[i0].len() {
        for b in 0..cands[i1].len() {
            let Some(s) = Similarity::fit(&[desired[i0], desired[i1]], &[at(i0, a), at(i1, b)])
            else {
                continue;
            };
            if !s.within(cfg) {
                continue;
            }
            // Candidates of every other feature near the motion's prediction.
            let near: Vec<Vec<usize>> = (0..n)
                .map(|i| match i {
                    _ if i == i0 => vec![a],
                    _ if i == i1 => vec![b],
                    _ => (0..cands[i].len())
                        .filter(|&k| {
                            (s.apply(&desired[i]) - at(i, k)).norm() <= 2.0 * cfg.max_residual_px
                        })
                        .collect(),
                })
                .collect();
            let mut pick = vec![0; n];
            extend(&near, 0, &mut pick, &mut |pick: &[usize]| {
                let unique = (0..n)
                    .all(|i| (i + 1..n).all(|j| (at(i, pick[i]) - at(j, pick[j])).norm() >= 1.0));
                if unique && check(pick) && !out.iter().any(|(_, p)| p == pick) {
                    out.push((mean_ncc(pick), pick.to_vec()));
                }
            });
        }
    }
    out
}

/// Calls `f` with every choice of one entry per list of `near`.
fn extend(near: &[Vec<usize>], i: usize, pick: &mut Vec<usize>, f: &mut dyn FnMut(&[usize])) {
    if i == near.len() {
        f(pick);
        return;
    }
    for &k in &near[i] {
        pick[i] = k;
        extend(near, i + 1, pick, f);
    }
}

#[cfg(test)]
mod tests;
