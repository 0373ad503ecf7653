//! Ray casting: each object moved once per frame into the ray frame (the camera), then
//! ray/primitive intersection and shading per sample.
//!
//! Rays leave the frame origin along `d`; for camera rays `d = K^-1 (u, v, 1)` = ((u - u0)/fx,
//! (v - v0)/fy, 1), so the ray parameter `t` of a hit is its depth along the optical axis.
//! Intersection works in each object's local frame (ray origin `o`, direction `R^T d`), where
//! every shape is axis-aligned and centred.

use nalgebra::{Isometry3, Matrix3, Vector3};

use super::scene::{Attachment, MarkerShape, Object, Pattern, Scene, Shape};

/// Nearest accepted ray parameter: geometry closer than this to the ray origin is not drawn.
pub(crate) const NEAR: f64 = 1e-6;

/// A ray/object intersection, in the object's local frame.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Hit {
    /// Ray parameter (depth, for camera rays).
    pub t: f64,
    /// Hit point, local frame.
    pub p: Vector3<f64>,
    /// Ray direction, local frame.
    pub dl: Vector3<f64>,
    /// Face (boxes: 0..6; other shapes 0).
    pub face: u8,
}

/// One object moved into the ray frame.
#[derive(Debug)]
pub(crate) struct Prepared<'a> {
    pub object: &'a Object,
    /// Rotation taking ray-frame vectors into the local frame.
    pub rot_t: Matrix3<f64>,
    /// Ray origin in the local frame.
    pub origin: Vector3<f64>,
    /// Light direction in the local frame.
    light: Vector3<f64>,
    ambient: f32,
    /// Local-frame change of the ray direction per pixel along u and v (K^-1 columns rotated),
    /// for the analytic marker anti-aliasing; zero when not rendering an image.
    step_u: Vector3<f64>,
    step_v: Vector3<f64>,
}

impl<'a> Prepared<'a> {
    /// Every object of `scene` seen from rays leaving the origin of `frame` (world pose).
    pub fn all(scene: &'a Scene, frame: &Isometry3<f64>) -> Vec<Prepared<'a>> {
        Self::with_steps(scene, frame, 0.0, 0.0)
    }

    /// As [`Prepared::all`], for camera rays of focal lengths `fx`, `fy` (px).
    pub fn with_steps(
        scene: &'a Scene,
        frame: &Isometry3<f64>,
        fx: f64,
        fy: f64,
    ) -> Vec<Prepared<'a>> {
        scene
            .objects
            .iter()
            .map(|object| {
                let world = match object.attachment {
                    Attachment::World => object.pose,
                    Attachment::Target => scene.target_frame * object.pose,
                };
                let local_from_ray = world.inverse() * frame;
                let rot_t = local_from_ray.rotation.to_rotation_matrix().into_inner();
                let inv = |f: f64| if f > 0.0 { 1.0 / f } else { 0.0 };
                Prepared {
                    object,
                    rot_t,
                    origin: local_from_ray.translation.vector,
                    light: world.rotation.inverse() * scene.light.direction,
                    ambient: scene.light.ambient,
                    step_u: rot_t.column(0) * inv(fx),
                    step_v: rot_t.column(1) * inv(fy),
                }
            })
            .collect()
    }

    /// The nearest intersection of the ray along `d` (ray frame) in front of the origin.
    /// Always inlined: returned through memory, the hit was copied out right after it was
    /// stored, and that stall was a quarter of the edge pass's time.
    #[inline(always)]
    pub fn intersect(&self, d: &Vector3<f64>) -> Option<Hit> {
        let o = self.origin;
        let dl = self.rot_t * d;
        match &self.object.shape {
            Shape::Quad { half_size } | Shape::MarkerBoard { half_size, .. } => {
                plane_hit_on(&o, &dl, *half_size)
            }
            Shape::Cuboid { half_extents: h } => {
                // slab method; faces 2 * axis + (0 for the -side, 1 for the +side)
                let (mut tn, mut tf) = (f64::NEG_INFINITY, f64::INFINITY);
                let (mut fn_, mut ff) = (0u8, 0u8);
                for i in 0..3 {
                    if dl[i].abs() < 1e-15 {
                        if o[i].abs() > h[i] {
                            return None;
                        }
                        continue;
                    }
                    let inv = 1.0 / dl[i];
                    let (ta, tb) = ((-h[i] - o[i]) * inv, (h[i] - o[i]) * inv);
                    // entering through the -side when travelling +, and vice versa
                    let (t0, f0, t1, f1) = if ta < tb {
                        (ta, 2 * i as u8, tb, 2 * i as u8 + 1)
                    } else {
                        (tb, 2 * i as u8 + 1, ta, 2 * i as u8)
                    };
                    if t0 > tn {
                        tn = t0;
                        fn_ = f0;
                    }
                    if t1 < tf {
                        tf = t1;
                        ff = f1;
                    }
                }
                if tn > tf || tf <= NEAR {
                    return None;
                }
                // from inside the box the far (inner) face is what is seen
                let (t, face) = if tn > NEAR { (tn, fn_) } else { (tf, ff) };
                Some(Hit {
                    t,
                    p: o + dl * t,
                    dl,
                    face,
                })
            }
            Shape::Sphere { radius } => {
                let a = dl.norm_squared();
                let b = o.dot(&dl);
                let c = o.norm_squared() - radius * radius;
                let disc = b * b - a * c;
                if disc < 0.0 {
                    return None;
                }
                let sq = disc.sqrt();
                let mut t = (-b - sq) / a;
                if t <= NEAR {
                    t = (-b + sq) / a;
                    if t <= NEAR {
                        return None;
                    }
                }
                Some(Hit {
                    t,
                    p: o + dl * t,
                    dl,
                    face: 0,
                })
            }
        }
    }

    /// Radiance (grey level) at a hit. With `near_markers` false, a marker board's markers
    /// are left out (for a hit that the caller knows lies farther from every marker than its
    /// reach, where they add nothing). Always inlined: the scanline pass shades a run of
    /// pixels of one object in a loop, where the shape's and material's branches are then
    /// decided once.
    #[inline(always)]
    pub fn shade_near_markers(&self, hit: &Hit, near_markers: bool) -> f32 {
        let m = &self.object.material;
        let (albedo, normal) = match &self.object.shape {
            Shape::Quad { .. } => (
                m.pattern.at(hit.p.x, hit.p.y),
                Vector3::new(0.0, 0.0, -hit.dl.z.signum()),
            ),
            Shape::MarkerBoard { markers, .. } => (
                if near_markers {
                    self.board(hit, &m.pattern, markers)
                } else {
                    m.pattern.at(hit.p.x, hit.p.y)
                },
                Vector3::new(0.0, 0.0, -hit.dl.z.signum()),
            ),
            Shape::Cuboid { .. } => {
                let axis = (hit.face / 2) as usize;
                let mut n = Vector3::zeros();
                n[axis] = if hit.face % 2 == 1 { 1.0 } else { -1.0 };
                let (s, t) = face_coords(hit.face, &hit.p);
                (m.pattern.at(s, t), n)
            }
            Shape::Sphere { radius } => (m.pattern.at(hit.p.x, hit.p.y), hit.p / *radius),
        };
        if m.lambert {
            albedo * self.lambert(&normal)
        } else {
            albedo
        }
    }

    /// The Lambert factor of a lit surface of normal `normal` (local frame): ambient plus the
    /// rest times the cosine to the light, clamped at 0.
    #[inline(always)]
    pub fn lambert(&self, normal: &Vector3<f64>) -> f32 {
        let lit = normal.dot(&self.light).max(0.0) as f32;
        self.ambient + (1.0 - self.ambient) * lit
    }

    /// d(local hit)/d(pixel) along u and v on the plane z = 0: t (a - dl a_z / dl_z).
    #[inline]
    pub fn footprint(&self, hit: &Hit) -> (Vector3<f64>, Vector3<f64>) {
        let ju = (self.step_u - hit.dl * (self.step_u.z / hit.dl.z)) * hit.t;
        let jv = (self.step_v - hit.dl * (self.step_v.z / hit.dl.z)) * hit.t;
        (ju, jv)
    }

    /// A marker board's grey level: the pattern, with each marker blended in by its coverage
    /// of the pixel. Coverage = clamp(1/2 - sd_px, 0, 1), sd_px the signed distance to the
    /// marker edge in pixels (negative inside): the plane's signed distance (m) divided by
    /// the length of its image gradient (m per px), which is the exact area coverage of a
    /// straight edge across an axis-aligned pixel and symmetric about the edge, so it does not
    /// shift a marker's centroid.
    fn board(&self, hit: &Hit, pattern: &Pattern, markers: &[super::scene::Marker]) -> f32 {
        let mut g = pattern.at(hit.p.x, hit.p.y);
        let (ju, jv) = self.footprint(hit);
        // a bound on the pixel's footprint (m): farther than 2 footprints from a marker's edge
        // the coverage is exactly 0 or 1, which skips the gradient for most board pixels
        let reach = marker_reach(&ju, &jv);
        for mk in markers {
            let (dx, dy) = (hit.p.x - mk.centre[0], hit.p.y - mk.centre[1]);
            let far = mk.size + reach;
            if dx.abs() > far || dy.abs() > far {
                continue;
            }
            let (sd, gx, gy) = match mk.shape {
                MarkerShape::Disc => {
                    let r = (dx * dx + dy * dy).sqrt();
                    if r < 1e-15 {
                        (-mk.size, 1.0, 0.0)
                    } else {
                        (r - mk.size, dx / r, dy / r)
                    }
                }
                MarkerShape::Square => {
                    let (qx, qy) = (dx.abs() - mk.size, dy.abs() - mk.size);
                    let (ox, oy) = (qx.max(0.0), qy.max(0.0));
                    let out = (ox * ox + oy * oy).sqrt();
                    if out > 0.0 {
                        (out, dx.signum() * ox / out, dy.signum() * oy / out)
                    } else if qx > qy {
                        (qx, dx.signum(), 0.0)
                    } else {
                        (qy, 0.0, dy.signum())
                    }
                }
            };
            // metres of signed distance per pixel step
            let su = gx * ju.x + gy * ju.y;
            let sv = gx * jv.x + gy * jv.y;
            let per_px = (su * su + sv * sv).sqrt();
            let cov = if per_px > 0.0 {
                (0.5 - sd / per_px).clamp(0.0, 1.0)
            } else if sd < 0.0 {
                1.0
            } else {
                0.0
            } as f32;
            if cov > 0.0 {
                g += cov * (mk.grey - g);
            }
        }
        g
    }
}

/// The ray parameter where the ray from `o` along `dl` (local frame) meets the plane z = 0,
/// and whether that is a hit: the ray not parallel to the plane, the point in front and
/// within `half_size`. Without branches, so that the scanline's row loop runs four rays at a
/// time.
#[inline(always)]
pub(crate) fn plane_hit(o: &Vector3<f64>, dl: &Vector3<f64>, half_size: [f64; 2]) -> (f64, bool) {
    let t = -o.z / dl.z;
    let (x, y) = (o.x + dl.x * t, o.y + dl.y * t);
    let inside = (x.abs() <= half_size[0]) & (y.abs() <= half_size[1]);
    (t, (dl.z.abs() >= 1e-15) & (t > NEAR) & inside)
}

/// [`plane_hit`] as a [`Hit`].
#[inline(always)]
pub(crate) fn plane_hit_on(
    o: &Vector3<f64>,
    dl: &Vector3<f64>,
    half_size: [f64; 2],
) -> Option<Hit> {
    let (t, hit) = plane_hit(o, dl, half_size);
    hit.then(|| Hit {
        t,
        p: o + dl * t,
        dl: *dl,
        face: 0,
    })
}

/// How far from a marker's edge (m, on the board) a pixel of footprint `ju`, `jv` can still be
/// partly covered by it, with a factor 2 to spare.
#[inline]
pub(crate) fn marker_reach(ju: &Vector3<f64>, jv: &Vector3<f64>) -> f64 {
    2.0 * (ju.x.abs() + ju.y.abs() + jv.x.abs() + jv.y.abs())
}

/// Surface coordinates of a box face: the two other axes, mirrored or swapped per face (the 8
/// symmetries of the square, 6 of them used) so that faces sharing one texture differ.
#[inline]
fn face_coords(face: u8, p: &Vector3<f64>) -> (f64, f64) {
    let (a, b) = match face / 2 {
        0 => (p.y, p.z),
        1 => (p.x, p.z),
        _ => (p.x, p.y),
    };
    match face {
        0 => (a, b),
        1 => (-a, b),
        2 => (b, a),
        3 => (a, -b),
        4 => (a, b),
        _ => (-b, -a),
    }
}
