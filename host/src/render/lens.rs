//! Lens distortion in the renderer: each pixel's ray leaves the camera along the *ideal*
//! direction of that (distorted) pixel, `K^-1` followed by the inverse of the Brown–Conrady
//! model ([`Distortion`], OpenCV's k1, k2, p1, p2, k3). A point of the scene therefore lands
//! exactly where [`Distortion::pixel`] puts it, which lets tests render boards whose
//! distortion is known. A pixel whose distortion cannot be inverted (past the model's fold)
//! sees the background.
//!
//! The marker anti-aliasing keeps the pinhole pixel footprint; over a lab lens (a few per
//! cent of scale change across the frame) that only widens or narrows the one-pixel edge ramp
//! by as much, symmetrically, so it does not move an edge.

use nalgebra::{Isometry3, Vector2, Vector3};

use crate::robot::camera::Intrinsics;
use crate::vision::calib::{intrinsics, Distortion};
use crate::vision::GreyImage;

use super::{sensor, RenderOptions, Scene};

/// As [`super::render`], through a lens with distortion `lens`.
pub fn render_distorted(
    scene: &Scene,
    camera_pose: &Isometry3<f64>,
    k: &Intrinsics,
    lens: &Distortion,
    opts: &RenderOptions,
    rng: &mut impl rand::Rng,
) -> GreyImage {
    let seed: u64 = rng.random();
    let mut img = super::radiance_through(scene, camera_pose, k, lens, opts);
    sensor::expose(&mut img, opts, seed, None);
    img
}

/// Camera-frame ray direction (z = 1) of real pixel (u, v) through `lens`; None where the
/// distortion cannot be inverted.
#[inline]
pub(crate) fn ray(k: &Intrinsics, lens: &Distortion, u: f64, v: f64) -> Option<Vector3<f64>> {
    let xd = Vector2::new((u - k.u0) / k.fx, (v - k.v0) / k.fy);
    if lens.is_zero() {
        return Some(Vector3::new(xd.x, xd.y, 1.0));
    }
    lens.undistort(xd).map(|p| Vector3::new(p.x, p.y, 1.0))
}

/// The calibration module's K of the renderer's intrinsics (no skew).
pub fn k_matrix(k: &Intrinsics) -> nalgebra::Matrix3<f64> {
    intrinsics(k.fx, k.fy, 0.0, k.u0, k.v0)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::render::{Material, Object, Shape};
    use nalgebra::{Translation3, UnitQuaternion};

    /// A small dark square on a light board, seen through a strong barrel lens near the frame
    /// corner, lands where the distortion model puts its centre, not where the pinhole does.
    #[test]
    fn a_point_lands_where_the_distortion_model_puts_it() {
        let k = Intrinsics {
            fx: 500.0,
            fy: 500.0,
            u0: 320.0,
            v0: 240.0,
            width: 640,
            height: 480,
        };
        let lens = Distortion::from_array([-0.2, 0.05, 0.002, -0.001, 0.0]);
        // a marker at normalised (0.45, 0.32), 1 m away
        let ideal = Vector2::new(0.45, 0.32);
        let mut scene = Scene::new();
        scene.push(Object {
            shape: Shape::MarkerBoard {
                half_size: [2.0, 2.0],
                markers: vec![crate::render::Marker {
                    centre: [ideal.x, ideal.y],
                    size: 0.01,
                    grey: 0.0,
                    shape: crate::render::MarkerShape::Square,
                }],
            },
            material: Material::flat(200.0),
            pose: Isometry3::from_parts(
                Translation3::new(0.0, 0.0, 1.0),
                UnitQuaternion::identity(),
            ),
            attachment: crate::render::Attachment::World,
        });
        let opts = RenderOptions {
            quantise: false,
            ..RenderOptions::default()
        };
        let centroid = |img: &GreyImage| {
            let (mut su, mut sv, mut sw) = (0.0, 0.0, 0.0);
            for v in 0..img.height() {
                for u in 0..img.width() {
                    let w = f64::from((200.0 - img.get(u, v)).max(0.0));
                    su += w * u as f64;
                    sv += w * v as f64;
                    sw += w;
                }
            }
            Vector2::new(su / sw, sv / sw)
        };
        let pose = Isometry3::identity();
        let mut rng = rand::rng();
        let img = render_distorted(&scene, &pose, &k, &lens, &opts, &mut rng);
        let want = lens.pixel(&k_matrix(&k), ideal);
        let pinhole = Distortion::default().pixel(&k_matrix(&k), ideal);
        let got = centroid(&img);
        assert!((got - want).norm() < 0.1, "centroid {got}, model {want}");
        assert!(
            (pinhole - want).norm() > 10.0,
            "the lens must move it: {pinhole} {want}"
        );
        // no distortion is the plain renderer, pixel for pixel
        let plain = super::super::render(&scene, &pose, &k, &opts, &mut rng);
        let zero = render_distorted(&scene, &pose, &k, &Distortion::default(), &opts, &mut rng);
        assert_eq!(plain, zero);
        assert!((centroid(&plain) - pinhole).norm() < 0.1);
    }
}
