//! What the renderer draws: objects (a shape, a surface and a pose), a light, and the frame
//! the target's objects ride on.
//!
//! Every shape is defined in its own local frame, centred on the origin; an [`Object`]'s pose
//! places that frame either in the world (base) frame or in the target frame, so that a moving
//! target slides over a fixed table by updating one isometry ([`Scene::target_frame`]) per frame
//! instead of rebuilding the scene.

use std::sync::Arc;

use nalgebra::{Isometry3, Point3, Vector3};

use super::trace::Prepared;
use crate::vision::GreyImage;

/// The grey levels of a surface, as a function of its 2D surface coordinates (metres).
#[derive(Debug, Clone)]
pub enum Pattern {
    /// One grey level.
    Uniform(f32),
    /// A texture image: surface point (s, t) metres from the face centre maps to texel
    /// `(s * texels_per_metre + (W - 1) / 2, t * texels_per_metre + (H - 1) / 2)`, sampled
    /// bilinearly ([`GreyImage::sample`]); the border texels are replicated beyond the image.
    Texture {
        /// The texture (shared between scenes and objects).
        image: Arc<GreyImage>,
        /// Texels per metre of surface.
        texels_per_metre: f64,
    },
}

impl Pattern {
    /// A texture that exactly covers a `2 half_width` metres wide face along the texture's u.
    pub fn covering(image: GreyImage, half_width: f64) -> Pattern {
        let tpm = image.width() as f64 / (2.0 * half_width);
        Pattern::Texture {
            image: Arc::new(image),
            texels_per_metre: tpm,
        }
    }

    /// Grey level at surface coordinates (s, t) in metres from the face centre.
    #[inline(always)]
    pub fn at(&self, s: f64, t: f64) -> f32 {
        match self {
            Pattern::Uniform(g) => *g,
            Pattern::Texture {
                image,
                texels_per_metre,
            } => {
                let cu = (image.width() as f64 - 1.0) * 0.5;
                let cv = (image.height() as f64 - 1.0) * 0.5;
                image.sample(
                    (s * texels_per_metre + cu) as f32,
                    (t * texels_per_metre + cv) as f32,
                )
            }
        }
    }
}

/// How a surface looks: its pattern (the albedo, in grey levels) and whether the scene's light
/// shades it.
#[derive(Debug, Clone)]
pub struct Material {
    /// Albedo pattern.
    pub pattern: Pattern,
    /// Lambert shading by the scene's [`Light`]; false: the pattern is the radiance (a flat,
    /// evenly lit print, which is what the planar targets are).
    pub lambert: bool,
}

impl Material {
    /// An unshaded uniform grey.
    pub fn flat(grey: f32) -> Material {
        Material {
            pattern: Pattern::Uniform(grey),
            lambert: false,
        }
    }
}

/// Shape of a marker printed on a [`Shape::MarkerBoard`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum MarkerShape {
    /// A disc of radius `size`.
    Disc,
    /// An axis-aligned square of half-side `size`.
    Square,
}

/// One marker printed on a board.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Marker {
    /// Centre in the board's local x, y (m).
    pub centre: [f64; 2],
    /// Radius (disc) or half-side (square), m.
    pub size: f64,
    /// Grey level of the ink.
    pub grey: f32,
    /// Disc or square.
    pub shape: MarkerShape,
}

/// A primitive in its local frame.
#[derive(Debug, Clone)]
pub enum Shape {
    /// A two-sided rectangle in the local z = 0 plane, `|x| <= half_size[0]`, `|y| <= half_size[1]`;
    /// surface coordinates (s, t) = (x, y).
    Quad {
        /// Half width and half height (m).
        half_size: [f64; 2],
    },
    /// A [`Shape::Quad`] with markers printed on it, drawn with analytic anti-aliasing (the
    /// pixel's coverage of the marker from its signed distance to the edge in pixels), so their
    /// rendered centroids are unbiased to well under a tenth of a pixel.
    MarkerBoard {
        /// Half width and half height (m).
        half_size: [f64; 2],
        /// The markers (on top of the board's pattern).
        markers: Vec<Marker>,
    },
    /// A box `|x| <= h[0]`, `|y| <= h[1]`, `|z| <= h[2]`. Face k (0..6: -x, +x, -y, +y, -z, +z) has
    /// surface coordinates in the two other axes, each face with a different mirror/transpose
    /// of the pattern so that no two faces look alike.
    Cuboid {
        /// Half extents (m).
        half_extents: Vector3<f64>,
    },
    /// A sphere about the local origin; surface coordinates (s, t) = (x, y) of the surface point
    /// (the pattern is projected along the local z axis, so it is undistorted around the poles
    /// ±z, where a feature on a ball would be picked).
    Sphere {
        /// Radius (m).
        radius: f64,
    },
}

/// Which frame an object's pose is expressed in.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Attachment {
    /// The world (base) frame: fixed furniture such as the table.
    World,
    /// The [`Scene::target_frame`]: moves with the target.
    Target,
}

/// One thing in the scene.
#[derive(Debug, Clone)]
pub struct Object {
    /// Geometry in the local frame.
    pub shape: Shape,
    /// Surface.
    pub material: Material,
    /// Local frame in the frame named by `attachment`.
    pub pose: Isometry3<f64>,
    /// World or target.
    pub attachment: Attachment,
}

/// A directional light for Lambert shading: radiance = albedo * (ambient + (1 - ambient)
/// * max(0, n . l)).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Light {
    /// Unit vector from the surface towards the light, world frame.
    pub direction: Vector3<f64>,
    /// Fraction of the albedo a surface facing away from the light still shows (0..1).
    pub ambient: f32,
}

impl Default for Light {
    /// From above (world +z, the base frame's up), slightly to the side, 30 % ambient.
    fn default() -> Self {
        Light {
            direction: Vector3::new(0.35, 0.25, 1.0).normalize(),
            ambient: 0.3,
        }
    }
}

/// A scene: objects, a light, and the target frame.
#[derive(Debug, Clone)]
pub struct Scene {
    /// The objects.
    pub objects: Vec<Object>,
    /// The light (for materials with `lambert`).
    pub light: Light,
    /// The target frame in the world; objects attached to the target move with it.
    pub target_frame: Isometry3<f64>,
}

impl Default for Scene {
    fn default() -> Self {
        Scene::new()
    }
}

impl Scene {
    /// An empty scene with the default light and the target frame at the world origin.
    pub fn new() -> Scene {
        Scene {
            objects: Vec::new(),
            light: Light::default(),
            target_frame: Isometry3::identity(),
        }
    }

    /// Adds an object.
    pub fn push(&mut self, object: Object) -> &mut Self {
        self.objects.push(object);
        self
    }

    /// The object's local frame in the world.
    pub fn world_pose(&self, object: &Object) -> Isometry3<f64> {
        match object.attachment {
            Attachment::World => object.pose,
            Attachment::Target => self.target_frame * object.pose,
        }
    }

    /// Distance along the ray from `origin` in unit direction `dir` (world frame) to the
    /// nearest surface, if any.
    pub fn first_hit(&self, origin: &Point3<f64>, dir: &Vector3<f64>) -> Option<f64> {
        let frame = Isometry3::translation(origin.x, origin.y, origin.z);
        let prepared = Prepared::all(self, &frame);
        prepared
            .iter()
            .filter_map(|p| p.intersect(dir).map(|h| h.t))
            .min_by(f64::total_cmp)
    }

    /// Whether the world point `p` is seen from the camera centre at `camera_pose` (nothing in
    /// the scene lies between them; a point on a surface counts as seen). Occlusion of a
    /// feature by the scene itself, e.g. a box hiding a point at an oblique view.
    pub fn visible(&self, camera_pose: &Isometry3<f64>, p: &Point3<f64>) -> bool {
        let origin = Point3::from(camera_pose.translation.vector);
        let d = p - origin;
        let dist = d.norm();
        if dist < 1e-9 {
            return true;
        }
        match self.first_hit(&origin, &(d / dist)) {
            None => true,
            Some(t) => t >= dist - 1e-6 * dist.max(1.0),
        }
    }
}
