//! The scenes of the three scenario targets ([`TargetKind`]), built around a [`World`]'s
//! target points so that a tracker seeded at the exact projections of those points finds its
//! features there:
//!
//! - planar-square: a light board with a dark disc centred on each point;
//! - planar-texture: a value-noise texture ([`value_noise`]) covering the target plane, so
//!   every point has texture around it;
//! - scene-3d: a textured ground plate at the target plane; each point above it is the centre
//!   of the top face of a textured box of that height, except the one nearest the centre,
//!   which is the top of a textured ball resting on the plate; points on the plane are on
//!   the plate. Everything Lambert-shaded by the scene's light.
//!
//! The target's objects are attached to the target frame ([`Scene::follow`] moves them as the
//! world's target moves); a low-contrast table, fixed in the world just below the target
//! plane, fills the rest of the view. Sizes are chosen in pixels at the taught pose (the
//! world's desired depths and focal length) so that features fit a 25x25 tracker window.

use nalgebra::{Isometry3, Translation3, Vector3};

use super::world::World;
use super::TargetKind;
use crate::render::scene::{
    Attachment, Marker, MarkerShape, Material, Object, Pattern, Scene, Shape,
};
use crate::vision::synth::value_noise;
use crate::vision::GreyImage;

/// Radius of a planar-square marker disc at the taught pose (px): a 14 px disc leaves a light
/// ring inside a 25x25 tracker window, so the window has contrast on every side.
pub const MARKER_RADIUS_PX: f64 = 7.0;
/// Board grey level (planar-square).
pub const BOARD_GREY: f32 = 210.0;
/// Marker ink grey level (planar-square).
pub const MARKER_GREY: f32 = 35.0;
/// How far the table lies below the target plane (m): far enough that the two never fight
/// over a pixel, near enough that the gap cannot be seen.
pub const TABLE_DROP_M: f64 = 0.002;
/// Largest texture side (texels), to bound memory and set-up time.
const MAX_TEXTURE: usize = 1024;

/// A world whose points do not fit the target kind.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum TargetError {
    /// No points.
    #[error("the {kind} target has no points")]
    NoPoints {
        /// Target kind.
        kind: &'static str,
    },
    /// A planar target with a point off its plane.
    #[error("the {kind} target is planar but point {point} is {z_m} m off its plane")]
    OffPlane {
        /// Target kind.
        kind: &'static str,
        /// 1-based point number.
        point: usize,
        /// Its local z (m).
        z_m: f64,
    },
}

fn kind_name(kind: TargetKind) -> &'static str {
    match kind {
        TargetKind::PlanarSquare => "planar-square",
        TargetKind::PlanarTexture => "planar-texture",
        TargetKind::Scene3d => "scene-3d",
    }
}

/// The scene of a scenario's target in `world`; `seed` picks the textures.
pub fn scenario_scene(kind: TargetKind, world: &World, seed: u64) -> Result<Scene, TargetError> {
    let name = kind_name(kind);
    let pts = &world.local_points;
    if pts.is_empty() {
        return Err(TargetError::NoPoints { kind: name });
    }
    if kind != TargetKind::Scene3d {
        if let Some((i, p)) = pts.iter().enumerate().find(|(_, p)| p.z.abs() > 1e-9) {
            return Err(TargetError::OffPlane {
                kind: name,
                point: i + 1,
                z_m: p.z,
            });
        }
    }
    let g = Geometry::of(world);
    let mut scene = Scene::new();
    scene.target_frame = world.target_frame;
    scene.push(table(world, seed));
    match kind {
        TargetKind::PlanarSquare => planar_square(&mut scene, world, &g),
        TargetKind::PlanarTexture => planar_texture(&mut scene, &g, seed),
        TargetKind::Scene3d => scene_3d(&mut scene, world, &g, seed),
    }
    Ok(scene)
}

impl Scene {
    /// Moves the target's objects to where `world`'s target is at time `t` (s), the frame
    /// [`World::points_at`] uses.
    pub fn follow(&mut self, world: &World, t: f64) {
        let o = world.motion_offset(t);
        self.target_frame = world.target_frame * Translation3::new(o.x, o.y, 0.0);
    }
}

/// Scale of the taught view.
struct Geometry {
    /// Largest |x| or |y| of the target points (m).
    span: f64,
    /// Pixels per metre on the target plane at the taught pose.
    px_per_m: f64,
    /// Focal length (px).
    f: f64,
}

impl Geometry {
    fn of(world: &World) -> Geometry {
        let span = world
            .local_points
            .iter()
            .map(|p| p.x.abs().max(p.y.abs()))
            .fold(0.0, f64::max)
            .max(1e-3);
        let k = world.camera.intrinsics;
        let f = k.fx.min(k.fy);
        let depth = (world.desired_camera.inverse() * world.target_frame)
            .translation
            .vector
            .z
            .abs()
            .max(0.05);
        Geometry {
            span,
            px_per_m: f / depth,
            f,
        }
    }

    /// A value-noise texture for a face `size_m` across, about one texel per pixel at the
    /// taught pose (capped at [`MAX_TEXTURE`]); returns it with its texels per metre.
    fn texture(&self, size_m: f64, px_per_m: f64, seed: u64) -> (GreyImage, f64) {
        let side = ((size_m * px_per_m).ceil() as usize + 2).clamp(8, MAX_TEXTURE);
        (value_noise(side, side, seed), side as f64 / size_m)
    }
}

fn target_object(shape: Shape, material: Material, pose: Isometry3<f64>) -> Object {
    Object {
        shape,
        material,
        pose,
        attachment: Attachment::Target,
    }
}

/// The table: 2 m x 2 m of low-contrast texture (grey 65..115), fixed in the world
/// [`TABLE_DROP_M`] below the target plane at t = 0.
fn table(world: &World, seed: u64) -> Object {
    let tex = value_noise(512, 512, seed.wrapping_add(7_777));
    let soft = GreyImage::from_fn(512, 512, |u, v| 90.0 + (tex.get(u, v) - 127.5) * 0.23);
    Object {
        shape: Shape::Quad {
            half_size: [1.0, 1.0],
        },
        material: Material {
            pattern: Pattern::covering(soft, 1.0),
            lambert: false,
        },
        pose: world.target_frame * Translation3::new(0.0, 0.0, TABLE_DROP_M),
        attachment: Attachment::World,
    }
}

/// A light board twice the square's size with a dark disc on each point, radius
/// [`MARKER_RADIUS_PX`] at the point's taught depth.
fn planar_square(scene: &mut Scene, world: &World, g: &Geometry) {
    let markers = world
        .local_points
        .iter()
        .zip(&world.desired_depths)
        .map(|(p, z)| Marker {
            centre: [p.x, p.y],
            size: MARKER_RADIUS_PX * z / g.f,
            grey: MARKER_GREY,
            shape: MarkerShape::Disc,
        })
        .collect();
    let half = 2.0 * g.span;
    scene.push(target_object(
        Shape::MarkerBoard {
            half_size: [half, half],
            markers,
        },
        Material::flat(BOARD_GREY),
        Isometry3::identity(),
    ));
}

/// A textured plate 3.5 times the points' span each way (the taught view and the scenarios'
/// start views lie inside it).
fn planar_texture(scene: &mut Scene, g: &Geometry, seed: u64) {
    let half = 3.5 * g.span;
    let (tex, _) = g.texture(2.0 * half, g.px_per_m, seed);
    scene.push(target_object(
        Shape::Quad {
            half_size: [half, half],
        },
        Material {
            pattern: Pattern::covering(tex, half),
            lambert: false,
        },
        Isometry3::identity(),
    ));
}

/// Ground plate, boxes and a ball (see the module documentation).
fn scene_3d(scene: &mut Scene, world: &World, g: &Geometry, seed: u64) {
    let pts = &world.local_points;
    let shaded = |pattern| Material {
        pattern,
        lambert: true,
    };
    let half = 3.0 * g.span;
    let (tex, _) = g.texture(2.0 * half, g.px_per_m, seed);
    scene.push(target_object(
        Shape::Quad {
            half_size: [half, half],
        },
        shaded(Pattern::covering(tex, half)),
        Isometry3::identity(),
    ));
    // the raised point nearest the centre is the top of the ball
    let ball = pts
        .iter()
        .enumerate()
        .filter(|(_, p)| p.z < -1e-9)
        .min_by(|a, b| a.1.xy().coords.norm().total_cmp(&b.1.xy().coords.norm()))
        .map(|(i, _)| i);
    for (i, p) in pts.iter().enumerate() {
        if p.z >= -1e-9 {
            continue; // on the plate
        }
        let height = -p.z;
        // texel density for this height: closer to the camera, more pixels per metre
        let depth = world.desired_depths[i].max(0.05);
        let ppm = g.f / depth;
        let tex_seed = seed.wrapping_add(1 + i as u64);
        if Some(i) == ball {
            let r = height / 2.0;
            let (tex, tpm) = g.texture(2.0 * r, ppm, tex_seed);
            scene.push(target_object(
                Shape::Sphere { radius: r },
                shaded(Pattern::Texture {
                    image: tex.into(),
                    texels_per_metre: tpm,
                }),
                Isometry3::translation(p.x, p.y, -r),
            ));
        } else {
            // a footprint that stays clear of every other point
            let clear = pts
                .iter()
                .enumerate()
                .filter(|(j, _)| *j != i)
                .map(|(_, q)| (q.xy() - p.xy()).abs().max())
                .fold(f64::INFINITY, f64::min);
            let w = (0.3 * g.span).min(0.45 * clear);
            let (tex, tpm) = g.texture((2.0 * w).max(height), ppm, tex_seed);
            scene.push(target_object(
                Shape::Cuboid {
                    half_extents: Vector3::new(w, w, height / 2.0),
                },
                shaded(Pattern::Texture {
                    image: tex.into(),
                    texels_per_metre: tpm,
                }),
                Isometry3::translation(p.x, p.y, -height / 2.0),
            ));
        }
    }
}
