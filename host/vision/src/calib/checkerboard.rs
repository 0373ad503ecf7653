//! Checkerboard corner detection for Zhang's calibration: saddle points of the smoothed image
//! ([`super::saddle`]), kept only where the neighbourhood looks like a checkerboard
//! X-junction, ordered into the `cols x rows` grid of inner corners through a homography, and
//! refined to sub-pixel accuracy.
//!
//! X-junction test: on circles of radius 4 and 6 px around the candidate (each sample the mean
//! of three radii, against sensor noise) the grey level crosses its mid-level exactly 4 times
//! (dark, light, dark, light). The board's outer corners against the white margin (L-corners,
//! 2 crossings) and texture blobs fail it.
//!
//! Grid ordering: the four extreme corners of the grid are the convex-hull points spanning the
//! largest quadrilateral; a homography from the ideal grid to them predicts every inner
//! corner, each prediction takes its nearest candidate, and the homography is re-fitted to
//! all of them. Both assignments of cols/rows to the quadrilateral's sides are tried and the
//! one with the smaller residual kept. Corner (i, j) (column i, row j) is at plane point
//! (i s, j s), counted from the grid corner nearest the image's top-left.

use nalgebra::{Matrix3, Vector2};

use super::saddle::saddle_points;
use super::zhang::homography;
use crate::features::{gaussian_blur, refine_corner};
use crate::image::GreyImage;
use crate::VisionError;

/// Detected inner corners, row-major: index `j * cols + i`.
pub fn detect(img: &GreyImage, cols: usize, rows: usize) -> Result<Vec<Vector2<f64>>, VisionError> {
    let n = cols * rows;
    if cols < 2 || rows < 2 {
        return Err(VisionError::Calibration(
            "a checkerboard needs at least 2x2 inner corners".into(),
        ));
    }
    let smooth = gaussian_blur(img, 1.0);
    let candidates = saddle_points(img, 1.5, 3, 0.03, 10 * n + 100);
    let mut x: Vec<(Vector2<f64>, f32)> = candidates
        .iter()
        .filter(|c| is_x_junction(&smooth, c.p.x as f32, c.p.y as f32))
        .map(|c| (c.p, c.response))
        .collect();
    if x.len() < n {
        return Err(VisionError::Calibration(format!(
            "found {} checkerboard corners, need {cols}x{rows} = {n}",
            x.len()
        )));
    }
    x.sort_by(|a, b| b.1.total_cmp(&a.1));
    let pts: Vec<Vector2<f64>> = x.iter().map(|p| p.0).collect();
    let grid = order(&pts, cols, rows).ok_or_else(|| {
        VisionError::Calibration(format!(
            "could not arrange the detected corners into a {cols}x{rows} grid"
        ))
    })?;
    // sub-pixel refinement with a window a third of the grid spacing
    let spacing = (grid[1] - grid[0])
        .norm()
        .min((grid[cols] - grid[0]).norm());
    let hw = ((spacing / 3.0) as usize).clamp(2, 7);
    Ok(grid
        .iter()
        .map(|p| {
            let (u, v) = refine_corner(img, p.x as f32, p.y as f32, hw, 30);
            Vector2::new(f64::from(u), f64::from(v))
        })
        .collect())
}

fn is_x_junction(img: &GreyImage, u: f32, v: f32) -> bool {
    const N: usize = 32;
    for r in [4.0f32, 6.0] {
        let s: Vec<f32> = (0..N)
            .map(|k| {
                let a = std::f32::consts::TAU * k as f32 / N as f32;
                let (c, sn) = (a.cos(), a.sin());
                [r - 1.0, r, r + 1.0]
                    .iter()
                    .map(|&q| img.sample(u + q * c, v + q * sn))
                    .sum::<f32>()
                    / 3.0
            })
            .collect();
        let (lo, hi) = s
            .iter()
            .fold((f32::MAX, f32::MIN), |(l, h), &p| (l.min(p), h.max(p)));
        let contrast = hi - lo;
        if contrast < 30.0 {
            return false;
        }
        let mid = 0.5 * (lo + hi);
        let runs = (0..N)
            .filter(|&k| (s[k] > mid) != (s[(k + 1) % N] > mid))
            .count();
        if runs != 4 {
            return false;
        }
    }
    true
}

fn cross(o: Vector2<f64>, a: Vector2<f64>, b: Vector2<f64>) -> f64 {
    (a.x - o.x) * (b.y - o.y) - (a.y - o.y) * (b.x - o.x)
}

fn convex_hull(pts: &[Vector2<f64>]) -> Vec<Vector2<f64>> {
    let mut p = pts.to_vec();
    p.sort_by(|a, b| a.x.total_cmp(&b.x).then(a.y.total_cmp(&b.y)));
    let mut hull: Vec<Vector2<f64>> = Vec::new();
    for pass in 0..2 {
        let start = hull.len();
        let iter: Box<dyn Iterator<Item = &Vector2<f64>>> = if pass == 0 {
            Box::new(p.iter())
        } else {
            Box::new(p.iter().rev())
        };
        for &q in iter {
            while hull.len() >= start + 2
                && cross(hull[hull.len() - 2], hull[hull.len() - 1], q) <= 0.0
            {
                hull.pop();
            }
            hull.push(q);
        }
        hull.pop();
    }
    hull
}

fn area(q: &[Vector2<f64>; 4]) -> f64 {
    0.5 * (cross(q[0], q[1], q[2]) + cross(q[0], q[2], q[3])).abs()
}

/// Arranges `pts` (strongest first; extras allowed) into the grid, row-major.
fn order(pts: &[Vector2<f64>], cols: usize, rows: usize) -> Option<Vec<Vector2<f64>>> {
    let n = cols * rows;
    // the n strongest candidates carry the grid; weaker ones are clutter
    let use_pts = &pts[..n.min(pts.len())];
    let hull = convex_hull(use_pts);
    if hull.len() < 4 {
        return None;
    }
    let m = hull.len();
    let mut best_q = None;
    let mut best_a = 0.0;
    for a in 0..m {
        for b in a + 1..m {
            for c in b + 1..m {
                for d in c + 1..m {
                    let q = [hull[a], hull[b], hull[c], hull[d]];
                    let ar = area(&q);
                    if ar > best_a {
                        best_a = ar;
                        best_q = Some(q);
                    }
                }
            }
        }
    }
    let mut q = best_q?;
    // start at the corner nearest the image origin, keep the hull's winding
    let first = (0..4).min_by(|&i, &j| q[i].norm_squared().total_cmp(&q[j].norm_squared()))?;
    q.rotate_left(first);
    let mut best: Option<(f64, Vec<Vector2<f64>>)> = None;
    // the grid's columns run along one side or the other of the quadrilateral
    let (c, r) = (cols, rows);
    for quad in [q, [q[0], q[3], q[2], q[1]]] {
        let ideal = |i: usize| Vector2::new((i % c) as f64, (i / c) as f64);
        let corners = [ideal(0), ideal(c - 1), ideal(c * r - 1), ideal(c * (r - 1))];
        let Ok(mut h) = homography(&corners, &quad) else {
            continue;
        };
        let mut assigned = Vec::new();
        let mut ok = true;
        for _ in 0..2 {
            assigned.clear();
            let mut used = vec![false; pts.len()];
            for i in 0..n {
                let pr = apply(&h, ideal(i));
                let spacing = (apply(&h, ideal(i) + Vector2::new(1.0, 0.0)) - pr)
                    .norm()
                    .min((apply(&h, ideal(i) + Vector2::new(0.0, 1.0)) - pr).norm());
                let (k, d) = pts
                    .iter()
                    .enumerate()
                    .filter(|(k, _)| !used[*k])
                    .map(|(k, p)| (k, (p - pr).norm()))
                    .min_by(|a, b| a.1.total_cmp(&b.1))?;
                if d > 0.4 * spacing {
                    ok = false;
                    break;
                }
                used[k] = true;
                assigned.push(pts[k]);
            }
            if !ok {
                break;
            }
            let ideals: Vec<_> = (0..n).map(ideal).collect();
            h = homography(&ideals, &assigned).ok()?;
        }
        if !ok {
            continue;
        }
        let res: f64 = (0..n)
            .map(|i| (apply(&h, ideal(i)) - assigned[i]).norm_squared())
            .sum();
        if best.as_ref().is_none_or(|b| res < b.0) {
            best = Some((res, assigned.clone()));
        }
    }
    best.map(|b| b.1)
}

fn apply(h: &Matrix3<f64>, p: Vector2<f64>) -> Vector2<f64> {
    let q = h * p.push(1.0);
    Vector2::new(q.x / q.z, q.y / q.z)
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;
    use rand_distr::{Distribution, Normal};

    /// A soft junction under heavy noise (sigma 30 grey levels on a contrast of 190) is still
    /// a junction: averaging three radii keeps noise from adding crossings (with one radius,
    /// 14 of these 20 fail). An L-corner is not a junction.
    #[test]
    fn the_junction_test_holds_under_noise_and_rejects_l_corners() {
        let noise = Normal::new(0.0f32, 30.0).unwrap();
        let soft = |d: f32| 1.0 / (1.0 + (-d / 1.2).exp());
        let mut passed = 0;
        for seed in 0..20 {
            let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
            let (cu, cv) = (30.0 + seed as f32 * 0.05, 31.0 - seed as f32 * 0.03);
            let img = GreyImage::from_fn(64, 64, |u, v| {
                let (x, y) = (u as f32 - cu, v as f32 - cv);
                // light where x y > 0, soft edges along both axes
                let l = soft(x) * soft(y) + (1.0 - soft(x)) * (1.0 - soft(y));
                30.0 + 190.0 * l + noise.sample(&mut rng)
            });
            passed += usize::from(is_x_junction(&img, cu, cv));
        }
        assert_eq!(passed, 20, "{passed} of 20 noisy junctions passed");
        let l_corner =
            GreyImage::from_fn(64, 64, |u, v| if u > 30 && v > 30 { 30.0 } else { 220.0 });
        assert!(!is_x_junction(&l_corner, 30.5, 30.5));
    }
}
