//! Teaching by showing on a live arm: a view of the camera at the arm's pose, corners to
//! suggest as features, and the goal file saved from the picked features.

use super::arm::*;
use crate::camera::render::SharedJoints;
use crate::config::goal::{utc_datetime, TrackerSettings};
use crate::config::{ArmConfig, Goal};
use crate::vision::{AisTracker, AisTrackerConfig, GreyImage};
use anyhow::bail;
use nalgebra::Vector6;
use std::path::Path;
use std::sync::{Arc, Mutex};

/// The arm's pose and one camera frame taken there.
pub fn view(cfg: &Arm) -> anyhow::Result<(Vector6<f64>, GreyImage)> {
    let q = read_pose(cfg)?;
    let shared: SharedJoints = Arc::new(Mutex::new(q));
    let mut cam = open_camera(cfg, &shared)?;
    Ok((q, cam.grab()?.image))
}

/// The `n` strongest corners of `frame` whose tracker windows fit inside it, each moved to
/// the centre of the contrast around it ([`contrast_centre`]).
///
/// The corner response is smoothed over 4 px (the Harris sigma), so that a small dot, the
/// usual fiducial, answers on it rather than on its rim: at 1.5 px the rehearsal arm's 7 px
/// dots gave corners 5 px off their centres, on the dots' edges, and a run from 51 px away
/// hunted to a joint limit instead of coming back. At 4 px they still came 2-3 px up and left
/// of the centres, where a round dot's template matches as well a little turned, and a run
/// settled near the goal, then drifted away from it to a joint limit.
pub fn suggest_features(frame: &GreyImage, n: usize) -> Vec<(f64, f64)> {
    let margin = AisTrackerConfig::default().size as f32;
    crate::vision::features::harris_corners(frame, 4.0, 60, 0.05, 64)
        .into_iter()
        .map(|c| contrast_centre(frame, c.u as f64, c.v as f64, 12))
        .filter(|&(u, v)| {
            let (u, v) = (u as f32, v as f32);
            u > margin
                && v > margin
                && u < frame.width() as f32 - margin
                && v < frame.height() as f32 - margin
        })
        .take(n)
        .map(|(u, v)| ((u * 100.0).round() / 100.0, (v * 100.0).round() / 100.0))
        .collect()
}

/// The centroid of the contrast (squared difference from the window's mean) in the window of
/// radius `r` around (u, v), iterated until it moves less than 0.05 px (at most 10 times): the
/// centre of a dot or blob that the window holds whole, and a point a few pixels inside a
/// corner.
pub fn contrast_centre(img: &GreyImage, u: f64, v: f64, r: isize) -> (f64, f64) {
    let (mut u, mut v) = (u, v);
    for _ in 0..10 {
        let (cu, cv) = (u.round() as isize, v.round() as isize);
        let mut px = Vec::with_capacity(((2 * r + 1) * (2 * r + 1)) as usize);
        for y in cv - r..=cv + r {
            for x in cu - r..=cu + r {
                px.push((x, y, img.get_clamped(x, y) as f64));
            }
        }
        let mean = px.iter().map(|p| p.2).sum::<f64>() / px.len() as f64;
        let (mut w, mut su, mut sv) = (0.0, 0.0, 0.0);
        for (x, y, i) in px {
            let c = (i - mean) * (i - mean);
            w += c;
            su += c * x as f64;
            sv += c * y as f64;
        }
        if w <= 0.0 {
            break;
        }
        let (nu, nv) = (su / w, sv / w);
        let moved = (nu - u).hypot(nv - v);
        (u, v) = (nu, nv);
        if moved < 0.05 {
            break;
        }
    }
    (u, v)
}

/// Writes the goal of `picked` features in `frame`, taken at joints `q`, to `out` (the image
/// beside it, as a PNG). Refuses fewer than three features, or one the tracker cannot start on.
pub fn save_goal(
    cfg: &ArmConfig,
    q: &Vector6<f64>,
    frame: &GreyImage,
    picked: &[(f64, f64)],
    out: &Path,
) -> anyhow::Result<Goal> {
    if picked.len() < 3 {
        bail!(
            "only {} usable features in the image (need at least 3): point the camera at a \
             textured target or give --feature U,V",
            picked.len()
        );
    }
    let tracker_cfg = AisTrackerConfig::default();
    // The tracker must be able to start on them (windows inside the frame).
    let seeds: Vec<(f32, f32)> = picked.iter().map(|&(u, v)| (u as f32, v as f32)).collect();
    AisTracker::new(frame, &seeds, tracker_cfg.clone())?;
    let image_name = format!(
        "{}.png",
        out.file_stem().and_then(|s| s.to_str()).unwrap_or("goal")
    );
    let dir = out
        .parent()
        .filter(|p| !p.as_os_str().is_empty())
        .unwrap_or(Path::new("."));
    frame.save(&dir.join(&image_name))?;
    let goal = Goal {
        taught_at: utc_datetime(std::time::SystemTime::now()),
        image: image_name,
        joints_deg: q
            .iter()
            .take(cfg.joints.len())
            .map(|x| x.to_degrees())
            .collect(),
        features_px: picked.iter().map(|&(u, v)| [u, v]).collect(),
        tracker: TrackerSettings::of(&tracker_cfg),
    };
    goal.save(out)?;
    Ok(goal)
}
