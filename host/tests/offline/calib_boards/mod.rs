//! A lab's calibration set, rendered: 14 views of a 9x7 checkerboard (inner corners) of
//! 27.5 mm squares at 640x480, tilted 10-40 degrees about varied axes, 0.65-1.2 m away,
//! including the steep near views (37-39 degrees at 0.7 m), through the renderer's lens
//! model, with lens blur and sensor noise.

use nalgebra::{Isometry3, Matrix3, Rotation3, Translation3, UnitQuaternion, Vector2, Vector3};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use vservo::render::lens::{k_matrix, render_distorted};
use vservo::render::{
    Attachment, Marker, MarkerShape, Material, Object, RenderOptions, Scene, Shape,
};
use vservo::robot::camera::Intrinsics;
use vservo::vision::calib::Distortion;
use vservo::vision::GreyImage;

/// Inner corners along X and Y, and the square's side (m).
pub const COLS: usize = 9;
pub const ROWS: usize = 7;
pub const SQUARE: f64 = 0.0275;

/// The camera: 640x480, f = 800 px, principal point off centre.
pub fn camera() -> Intrinsics {
    Intrinsics {
        fx: 800.0,
        fy: 796.0,
        u0: 324.0,
        v0: 236.5,
        width: 640,
        height: 480,
    }
}

/// The lab lens: barrel distortion with a little tangential.
pub fn lab_lens() -> Distortion {
    Distortion::from_array([-0.12, 0.05, 0.0012, -0.0008, 0.0])
}

/// One view: tilt (deg), the tilt axis's direction in the board plane (deg), in-plane turn
/// (deg), distance of the board centre (m), and its offset across the view (fractions of the
/// half-frame at that distance, so boards reach the frame's corners).
#[derive(Debug, Clone, Copy)]
pub struct Pose {
    pub tilt: f64,
    pub axis: f64,
    pub turn: f64,
    pub z: f64,
    pub off: (f64, f64),
}

/// The 14 views; 3 and 4 are the steep near ones. A view with an offset is pushed along it
/// until its nearest inner corner is [`EDGE_PX`] from the frame's edge, so that the set
/// covers the frame out to its corners, as a calibration of a lens's distortion must.
pub fn poses() -> Vec<Pose> {
    let k = camera();
    base_poses()
        .into_iter()
        .map(|p| {
            if p.off == (0.0, 0.0) || p.tilt >= 37.0 && p.z <= 0.7 {
                return p;
            }
            let at = |s: f64| Pose {
                off: (p.off.0 * s, p.off.1 * s),
                ..p
            };
            let (mut lo, mut hi) = (1.0, 4.0);
            for _ in 0..40 {
                let mid = 0.5 * (lo + hi);
                if edge_distance(&at(mid), &k) > EDGE_PX {
                    lo = mid;
                } else {
                    hi = mid;
                }
            }
            at(lo)
        })
        .collect()
}

/// How close a view's inner corners come to the frame's edge (px).
pub const EDGE_PX: f64 = 25.0;

/// The nearest any inner corner of view `p` comes to the frame's edge (px).
pub fn edge_distance(p: &Pose, k: &Intrinsics) -> f64 {
    true_corners(p, &lab_lens())
        .iter()
        .map(|q| {
            q.x.min(q.y)
                .min(f64::from(k.width) - 1.0 - q.x)
                .min(f64::from(k.height) - 1.0 - q.y)
        })
        .fold(f64::MAX, f64::min)
}

/// The views as first chosen: tilt, tilt axis, turn, distance, offset direction.
fn base_poses() -> Vec<Pose> {
    let p = |tilt, axis, turn, z, ox, oy| Pose {
        tilt,
        axis,
        turn,
        z,
        off: (ox, oy),
    };
    vec![
        p(10.0, 0.0, 3.0, 0.9, 0.0, 0.0),
        p(25.0, 90.0, -6.0, 1.0, 0.35, 0.3),
        p(30.0, 45.0, 5.0, 0.8, -0.25, 0.2),
        p(37.0, 0.0, -4.0, 0.7, 0.05, -0.05),
        p(39.0, 90.0, 8.0, 0.7, -0.05, 0.05),
        p(20.0, 135.0, -10.0, 1.2, -0.45, -0.4),
        p(35.0, 200.0, 6.0, 0.85, 0.2, 0.25),
        p(15.0, 270.0, -3.0, 0.65, 0.1, -0.1),
        p(40.0, 300.0, 10.0, 1.1, 0.4, -0.35),
        p(28.0, 30.0, -8.0, 0.75, -0.2, -0.25),
        p(33.0, 120.0, 4.0, 0.95, -0.4, 0.35),
        p(22.0, 160.0, -5.0, 1.05, 0.45, 0.4),
        p(38.0, 250.0, 7.0, 0.9, 0.3, -0.3),
        p(12.0, 330.0, -7.0, 0.7, -0.15, 0.15),
    ]
}

/// World-to-camera (R, t) of a pose; the world is the board frame: inner corner (i, j) at
/// (i s, j s, 0), X across the image.
pub fn extrinsics(p: &Pose, k: &Intrinsics) -> (Matrix3<f64>, Vector3<f64>) {
    let a = p.axis.to_radians();
    let tilt = Rotation3::from_axis_angle(
        &nalgebra::Unit::new_normalize(Vector3::new(a.cos(), a.sin(), 0.0)),
        p.tilt.to_radians(),
    );
    let turn = Rotation3::from_axis_angle(&Vector3::z_axis(), p.turn.to_radians());
    let r = (tilt * turn).into_inner();
    let centre = Vector3::new(
        (COLS - 1) as f64 * SQUARE / 2.0,
        (ROWS - 1) as f64 * SQUARE / 2.0,
        0.0,
    );
    // board centre at the offset's ray, distance z
    let off = Vector3::new(
        p.off.0 * (k.width as f64 / 2.0) / k.fx,
        p.off.1 * (k.height as f64 / 2.0) / k.fy,
        1.0,
    ) * p.z;
    (r, off - r * centre)
}

/// The board: a light card with one square of margin, its dark squares analytically
/// anti-aliased markers.
pub fn board_scene() -> Scene {
    let (cols, rows, s) = (COLS as i64, ROWS as i64, SQUARE);
    // the card's centre in board coordinates
    let cx = (COLS - 1) as f64 * s / 2.0;
    let cy = (ROWS - 1) as f64 * s / 2.0;
    let mut markers = Vec::new();
    for b in -1..rows {
        for a in -1..cols {
            if (a + b).rem_euclid(2) == 0 {
                markers.push(Marker {
                    centre: [(a as f64 + 0.5) * s - cx, (b as f64 + 0.5) * s - cy],
                    size: s / 2.0,
                    grey: 30.0,
                    shape: MarkerShape::Square,
                });
            }
        }
    }
    let mut scene = Scene::new();
    scene.push(Object {
        shape: Shape::MarkerBoard {
            half_size: [(COLS as f64 + 3.0) * s / 2.0, (ROWS as f64 + 3.0) * s / 2.0],
            markers,
        },
        material: Material::flat(225.0),
        pose: Isometry3::from_parts(Translation3::new(cx, cy, 0.0), UnitQuaternion::identity()),
        attachment: Attachment::World,
    });
    scene
}

/// Renders view `p` through `lens` with `blur` (px) and `noise` (grey levels), seeded.
pub fn render_view(p: &Pose, lens: &Distortion, blur: f32, noise: f32, seed: u64) -> GreyImage {
    let k = camera();
    let (r, t) = extrinsics(p, &k);
    // camera frame in the world: the inverse of X_c = R X_w + t
    let rot = UnitQuaternion::from_matrix(&r.transpose());
    let pose = Isometry3::from_parts(Translation3::from(-(r.transpose() * t)), rot);
    let opts = RenderOptions {
        blur_sigma_px: blur,
        noise_sigma: noise,
        ..RenderOptions::default()
    };
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    render_distorted(&board_scene(), &pose, &k, lens, &opts, &mut rng)
}

/// True pixels of the inner corners of view `p` through `lens`, row-major.
pub fn true_corners(p: &Pose, lens: &Distortion) -> Vec<Vector2<f64>> {
    let k = camera();
    let (r, t) = extrinsics(p, &k);
    (0..COLS * ROWS)
        .map(|j| {
            let pw = Vector3::new((j % COLS) as f64 * SQUARE, (j / COLS) as f64 * SQUARE, 0.0);
            let pc = r * pw + t;
            lens.pixel(&k_matrix(&k), Vector2::new(pc.x / pc.z, pc.y / pc.z))
        })
        .collect()
}
