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
mod tests {
    use super::*;

    /// A marker: a ring with a dot, the same at every place it is drawn.
    fn marker(du: f64, dv: f64) -> f32 {
        let r = du.hypot(dv);
        if r < 3.0 || (7.0..10.0).contains(&r) {
            0.9
        } else {
            0.2
        }
    }

    /// A 640x480 image with identical markers at `at`, on a faint texture (so that every window
    /// has some variance and NCC means something).
    fn scene(at: &[(f64, f64)]) -> GreyImage {
        GreyImage::from_fn(640, 480, |u, v| {
            let (x, y) = (u as f64, v as f64);
            let base = 0.2 + 0.01 * ((0.7 * x).sin() * (0.9 * y).cos()) as f32;
            at.iter()
                .map(|&(mu, mv)| (mu - x, mv - y))
                .find(|(du, dv)| du.abs() <= 12.0 && dv.abs() <= 12.0)
                .map_or(base, |(du, dv)| marker(du, dv))
        })
    }

    fn square(u0: f64, v0: f64, side: f64) -> Vec<(f64, f64)> {
        vec![
            (u0, v0),
            (u0 + side, v0),
            (u0 + side, v0 + side),
            (u0, v0 + side),
        ]
    }

    fn px(p: &[(f64, f64)]) -> Vec<Vector2<f64>> {
        p.iter().map(|&(u, v)| Vector2::new(u, v)).collect()
    }

    fn assert_at(got: &[(f32, f32)], want: &[(f64, f64)]) {
        for (i, (g, w)) in got.iter().zip(want).enumerate() {
            let d = (g.0 as f64 - w.0).hypot(g.1 as f64 - w.1);
            assert!(d < 1.5, "feature {i} at {g:?}, want {w:?} ({got:?})");
        }
    }

    /// Identical markers after an image shift of (-30, +20) px: the feature on the right has
    /// its left neighbour's marker inside its search radius and first in raster order (the
    /// per-feature search took it, and two features shared one marker); assigned jointly,
    /// every feature gets its own.
    #[test]
    fn identical_markers_are_assigned_after_a_shift() {
        let taught = square(260.0, 200.0, 80.0);
        let goal = scene(&taught);
        let shifted: Vec<(f64, f64)> = taught.iter().map(|&(u, v)| (u - 30.0, v + 20.0)).collect();
        let frame = scene(&shifted);
        let got = acquire(&goal, &px(&taught), &frame, 25, &AcquireConfig::default()).unwrap();
        assert_at(&got, &shifted);
        // What feature 1 alone finds: the strongest peak in its radius (a tie, raster order
        // first) is feature 0's marker.
        let (c, _) = candidates(&goal, px(&taught)[1], &frame, 25, &AcquireConfig::default());
        assert!(
            (c[0].u - shifted[0].0).abs() < 1.5,
            "the per-feature search took its own marker here, the case tests nothing: {c:?}"
        );
    }

    /// A rotation of the view by 12 deg about the square's centre and a scale of 1.1: still
    /// one similarity.
    #[test]
    fn a_rotated_and_scaled_view_is_assigned() {
        let taught = square(260.0, 200.0, 80.0);
        let goal = scene(&taught);
        let (c, s) = (12f64.to_radians(), 1.1);
        let moved: Vec<(f64, f64)> = taught
            .iter()
            .map(|&(u, v)| {
                let (x, y) = (u - 300.0, v - 240.0);
                (
                    300.0 + s * (c.cos() * x - c.sin() * y) + 15.0,
                    240.0 + s * (c.sin() * x + c.cos() * y),
                )
            })
            .collect();
        let frame = scene(&moved);
        let got = acquire(&goal, &px(&taught), &frame, 25, &AcquireConfig::default()).unwrap();
        assert_at(&got, &moved);
    }

    /// A square turned by 90 deg maps onto itself four ways: beyond the rotation bound, so the
    /// only assignment is the unturned one; with the bound lifted, the turns tie and the
    /// acquisition is refused as ambiguous, naming the features.
    #[test]
    fn a_symmetric_target_is_ambiguous_without_the_motion_bound() {
        let taught = square(260.0, 200.0, 80.0);
        let goal = scene(&taught);
        let frame = scene(&taught);
        let got = acquire(&goal, &px(&taught), &frame, 25, &AcquireConfig::default()).unwrap();
        assert_at(&got, &taught);
        let loose = AcquireConfig {
            max_rotation_deg: 180.0,
            ..AcquireConfig::default()
        };
        let e = acquire(&goal, &px(&taught), &frame, 25, &loose).unwrap_err();
        assert!(matches!(e, AcquireError::Ambiguous { .. }), "{e}");
        assert!(e.to_string().contains("features [0, 1, 2, 3]"), "{e}");
    }

    /// A marker gone from the frame: an error naming that feature.
    #[test]
    fn a_missing_feature_is_named() {
        let taught = square(260.0, 200.0, 80.0);
        let goal = scene(&taught);
        let mut seen = taught.clone();
        seen.remove(2);
        let frame = scene(&seen);
        let e = acquire(&goal, &px(&taught), &frame, 25, &AcquireConfig::default()).unwrap_err();
        // Feature 2's radius holds the other markers (its candidates), but none where the
        // other three put it.
        assert!(matches!(e, AcquireError::Absent { feature: 2, .. }), "{e}");
        assert!(
            e.to_string()
                .contains("feature 2 is not in the first frame where"),
            "{e}"
        );
        assert!(e.to_string().contains("near 340,280"), "{e}");
        // Far from the others, a lone marker missing is reported as missing by number.
        let taught = vec![
            (100.0, 100.0),
            (500.0, 100.0),
            (500.0, 380.0),
            (100.0, 380.0),
        ];
        let goal = scene(&taught);
        let frame = scene(&[taught[0], taught[1], taught[3]]);
        let e = acquire(&goal, &px(&taught), &frame, 25, &AcquireConfig::default()).unwrap_err();
        assert!(matches!(e, AcquireError::Missing { feature: 2, .. }), "{e}");
        assert!(
            e.to_string().contains("feature 2 (taught at 500,380)"),
            "{e}"
        );
    }

    /// One marker 40 px off the square: it is not where the others put it. Two markers off
    /// two ways: no single motion explains the view.
    #[test]
    fn a_view_no_motion_explains_is_refused() {
        let taught = square(260.0, 200.0, 80.0);
        let goal = scene(&taught);
        let mut moved = taught.clone();
        moved[2].0 += 40.0;
        let e = acquire(
            &goal,
            &px(&taught),
            &scene(&moved),
            25,
            &AcquireConfig::default(),
        )
        .unwrap_err();
        assert!(matches!(e, AcquireError::Absent { feature: 2, .. }), "{e}");
        moved[0].1 -= 40.0;
        let e = acquire(
            &goal,
            &px(&taught),
            &scene(&moved),
            25,
            &AcquireConfig::default(),
        )
        .unwrap_err();
        assert!(matches!(e, AcquireError::Inconsistent { .. }), "{e}");
        assert!(e.to_string().contains("features [0, 1, 2, 3]"), "{e}");
    }
}
