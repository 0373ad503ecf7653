//! The lens between the tracker and the controller. The tracker works on the raw image, where
//! the lens has bent every ray; the controllers' image Jacobians [4.6] are written for a
//! pinhole camera. So a backend hands the loop ideal (undistorted) feature positions and
//! turns the loop's predictions back into raw pixels for the tracker's search. With a pinhole
//! lens both maps are the identity.

use crate::control::Feature;
use crate::vision::calib::Lens;
use nalgebra::Vector2;

/// Features measured on the raw image, made ideal; a feature the lens model cannot invert
/// (far outside the frame) is lost.
pub fn to_ideal(lens: &Lens, features: &mut [Feature]) {
    for f in features.iter_mut().filter(|f| !f.lost) {
        match lens.ideal(f.px) {
            Some(p) => f.px = p,
            None => f.lost = true,
        }
    }
}

/// The tracker's search centres (ideal pixels, from the loop's prediction) on the raw image.
pub fn hints_to_raw(lens: &Lens, hints: Vec<Option<(f32, f32)>>) -> Vec<Option<(f32, f32)>> {
    hints
        .into_iter()
        .map(|h| {
            h.map(|(u, v)| {
                let r = lens.raw(Vector2::new(f64::from(u), f64::from(v)));
                (r.x as f32, r.y as f32)
            })
        })
        .collect()
}

/// Taught features (raw pixels, as the tracker found them in the goal image) made ideal, for
/// the controller's desired features; the index of one the lens model cannot invert.
pub fn desired_to_ideal(lens: &Lens, raw: &[Vector2<f64>]) -> Result<Vec<Vector2<f64>>, usize> {
    raw.iter()
        .enumerate()
        .map(|(i, &p)| lens.ideal(p).ok_or(i))
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::vision::calib::{intrinsics, Distortion};

    #[test]
    fn raw_and_ideal_round_trip_and_a_pinhole_changes_nothing() {
        let k = intrinsics(1300.0, 1300.0, 0.0, 320.0, 240.0);
        let lens = Lens::new(
            k,
            Distortion::from_array([-0.12, 0.05, 0.001, -0.0008, 0.0]),
        );
        let corner = Vector2::new(600.0, 440.0);
        let ideal = lens.ideal(corner).unwrap();
        // k1 < 0 (barrel): the raw corner sits closer to the centre than the ideal one.
        assert!(
            ideal.x > corner.x + 1.0 && ideal.y > corner.y + 0.5,
            "{ideal}"
        );
        assert!((lens.raw(ideal) - corner).norm() < 1e-6);
        let mut f = [Feature {
            px: corner,
            lost: false,
        }];
        to_ideal(&lens, &mut f);
        assert!((f[0].px - ideal).norm() < 1e-9);
        let h = hints_to_raw(&lens, vec![Some((ideal.x as f32, ideal.y as f32)), None]);
        let (u, v) = h[0].unwrap();
        assert!((f64::from(u) - corner.x).abs() < 1e-2 && (f64::from(v) - corner.y).abs() < 1e-2);
        assert_eq!(h[1], None);
        let pinhole = Lens::new(k, Distortion::default());
        assert_eq!(pinhole.ideal(corner), Some(corner));
        assert_eq!(desired_to_ideal(&pinhole, &[corner]), Ok(vec![corner]));
    }
}
