//! The simulated eye-in-hand camera: grey frames of a [`Scene`] by ray
//! casting through the pinhole.
//!
//! For every pixel (u, v) the ray through the optical centre along K^-1 (u, v, 1) (the inverse
//! of the projection [3.1-3.4], the same convention as [`Intrinsics::project`]: pixel (u, v) is
//! the centre of column u, row v) is intersected with every object; the nearest hit is shaded
//! by bilinear sampling of its pattern (and Lambert shading where the material asks for it).
//! Pixels where the visible object (or box face) changes are re-rendered with
//! `edge_samples`^2 sub-samples; markers are anti-aliased analytically. Then
//! [`sensor`] applies lighting, lens blur, noise and 8-bit quantisation.
//!
//! - [`scene`]: objects, shapes, materials, light (the scenario targets' scenes are built in
//!   [`crate::scenario::targets`]);
//! - `scanline`: the first pass through a pinhole, a row at a time, and the edge pass's
//!   sub-samples, with the tracer's results;
//! - [`sensor`]: render options and the camera's exposure model;
//! - [`camera_model`]: a real camera's imperfections frame by frame (noise, motion blur,
//!   defocus, drift, light), the simulation's default camera.
//!
//! Rows are rendered in parallel (rayon); the result does not depend on the thread count.

pub mod camera_model;
pub mod lens;
mod region;
mod scanline;
pub mod scene;
pub mod sensor;
mod trace;

pub use camera_model::{CameraModel, CameraRun, Exposure};
pub use region::Region;
pub use scene::{Attachment, Light, Marker, MarkerShape, Material, Object, Pattern, Scene, Shape};
pub use sensor::{Lighting, LightingChange, OptionError, RenderOptions};

use nalgebra::Isometry3;
use rayon::prelude::*;

use crate::robot::camera::Intrinsics;
use crate::vision::calib::Distortion;
use crate::vision::GreyImage;
use trace::Prepared;

/// Renders `scene` seen by a camera at `camera_pose` (camera frame in the world: z along the
/// optical axis, x right, y down) with intrinsics `k`. Geometry behind the camera or outside
/// the view is simply not seen; a camera with a non-positive or non-finite focal length sees
/// only the background. `rng` seeds the sensor noise (one `u64` is drawn per frame).
pub fn render(
    scene: &Scene,
    camera_pose: &Isometry3<f64>,
    k: &Intrinsics,
    opts: &RenderOptions,
    rng: &mut impl rand::Rng,
) -> GreyImage {
    let seed: u64 = rng.random();
    let mut img = radiance(scene, camera_pose, k, opts);
    sensor::expose(&mut img, opts, seed, None);
    img
}

/// Renders one exposure during which the camera moves: the mean radiance of the views from
/// `poses` (the camera at the middles of equal parts of the exposure; one pose: no motion
/// blur), then the sensor model of `opts` with pixel noise from stream `noise_seed`. The scene
/// itself is taken as still during the exposure. No poses: the background.
pub fn render_exposure(
    scene: &Scene,
    poses: &[Isometry3<f64>],
    k: &Intrinsics,
    opts: &RenderOptions,
    noise_seed: u64,
) -> GreyImage {
    render_exposure_within(scene, poses, k, opts, noise_seed, None)
}

/// [`render_exposure`] of the pixels of `within` alone (all of them: `None`): each comes out
/// with the bits it has in the whole frame ([`Region`]); every other pixel holds the
/// background's radiance, unexposed. What a camera simulated for a tracker that reads part
/// of each frame renders ([`crate::vision::AisTracker::reads`]).
pub fn render_exposure_within(
    scene: &Scene,
    poses: &[Isometry3<f64>],
    k: &Intrinsics,
    opts: &RenderOptions,
    noise_seed: u64,
    within: Option<&Region>,
) -> GreyImage {
    // the blur reads its kernel's radius around a pixel
    let blur_reach = if opts.blur_sigma_px > 0.0 && opts.blur_sigma_px.is_finite() {
        (3.0 * opts.blur_sigma_px).ceil() as usize
    } else {
        0
    };
    let lit = within.map(|r| r.grown(blur_reach));
    let lit = lit.as_ref();
    let mut views = poses
        .iter()
        .map(|p| radiance_with(scene, p, k, &opts.lens, opts, FirstPass::Fastest, lit));
    let mut img = views
        .next()
        .unwrap_or_else(|| GreyImage::new(k.width as usize, k.height as usize, opts.background));
    let mut n = 1.0f32;
    for v in views {
        for (a, b) in img.data_mut().iter_mut().zip(v.data()) {
            *a += *b;
        }
        n += 1.0;
    }
    if n > 1.0 {
        img.data_mut().iter_mut().for_each(|a| *a /= n);
    }
    sensor::expose(&mut img, opts, noise_seed, within);
    img
}

/// The scene's radiance image (before lighting gain, blur, noise and quantisation), through
/// the lens of `opts`.
pub fn radiance(
    scene: &Scene,
    camera_pose: &Isometry3<f64>,
    k: &Intrinsics,
    opts: &RenderOptions,
) -> GreyImage {
    radiance_through(scene, camera_pose, k, &opts.lens, opts)
}

/// [`radiance`] with every pixel's first ray cast by the tracer, as through a lens, and no
/// scanline pass: the reference the scanline pass is measured against (its tests, and the
/// `render` benchmark's baseline).
pub fn radiance_traced(
    scene: &Scene,
    camera_pose: &Isometry3<f64>,
    k: &Intrinsics,
    opts: &RenderOptions,
) -> GreyImage {
    radiance_with(
        scene,
        camera_pose,
        k,
        &opts.lens,
        opts,
        FirstPass::Traced,
        None,
    )
}

/// How pass 1 casts its rays.
#[derive(Clone, Copy, PartialEq, Eq)]
enum FirstPass {
    /// A row at a time through a pinhole ([`scanline`]); pixel by pixel through a lens.
    Fastest,
    /// Pixel by pixel.
    Traced,
}

/// [`radiance`] through a lens with distortion `lens` ([`lens`]).
pub(crate) fn radiance_through(
    scene: &Scene,
    camera_pose: &Isometry3<f64>,
    k: &Intrinsics,
    lens: &Distortion,
    opts: &RenderOptions,
) -> GreyImage {
    radiance_with(scene, camera_pose, k, lens, opts, FirstPass::Fastest, None)
}

/// The radiance pass; with `within`, right at its pixels only (the rest: the background).
fn radiance_with(
    scene: &Scene,
    camera_pose: &Isometry3<f64>,
    k: &Intrinsics,
    lens: &Distortion,
    opts: &RenderOptions,
    first: FirstPass,
    within: Option<&Region>,
) -> GreyImage {
    let (w, h) = (k.width as usize, k.height as usize);
    let bg = opts.background;
    let usable = k.fx.is_finite() && k.fy.is_finite() && k.fx > 0.0 && k.fy > 0.0;
    if w == 0 || h == 0 || !usable || !camera_pose.translation.vector.iter().all(|x| x.is_finite())
    {
        return GreyImage::new(w, h, bg);
    }
    let prepared = Prepared::with_steps(scene, camera_pose, k.fx, k.fy);
    // through a pinhole, the scanline pass (which also casts the edge pass's sub-samples)
    let scan = (lens.is_zero() && first == FirstPass::Fastest)
        .then(|| scanline::Scanline::new(&prepared, k, bg));
    let tracer = Tracer {
        prepared: &prepared,
        k,
        lens,
        background: bg,
    };
    let n = opts.edge_samples.clamp(1, 16);
    // the edge pass reads the surface ids of a pixel's 4-neighbours
    let first_region = within.map(|r| r.grown(usize::from(n > 1)));
    // a row's pixels the pass covers: all of them, or the region's spans
    let spans_of = |region: Option<&Region>, v: usize, spans: &mut Vec<(usize, usize)>| match region
    {
        None => {
            spans.clear();
            spans.push((0, w));
        }
        Some(r) => r.spans(v, spans),
    };

    // pass 1: one ray per pixel centre, remembering which surface it hit; through a pinhole
    // a row at a time ([`scanline`]), through a lens pixel by pixel
    let mut value = vec![if within.is_some() { bg } else { 0f32 }; w * h];
    // pass 1 writes every id it covers, and the edge pass reads no other, so the buffer of
    // the last frame on this thread will do: a fresh one cost a page fault per 4 KiB touched
    // (a frame rendered on this thread inside this one's parallel loop finds it taken, and
    // starts an empty one)
    let mut id = ID_BUFFER.take();
    id.resize(w * h, 0);
    let first_region = first_region.as_ref();
    // the rows a region touches (the others have no work)
    let touched = |r: Option<&Region>| r.map_or(0..h, Region::rows);
    let span = touched(first_region);
    let rows = value[span.start * w..span.end * w]
        .par_chunks_mut(w)
        .zip(id[span.start * w..span.end * w].par_chunks_mut(w))
        .enumerate()
        .map(|(i, row)| (span.start + i, row));
    if let Some(scan) = &scan {
        rows.for_each_init(
            || (scanline::RowScratch::new(w), Vec::new()),
            |(scratch, spans), (v, (vals, ids))| {
                spans_of(first_region, v, spans);
                for &(u0, u1) in spans.iter() {
                    scan.row(v, u0..u1, vals, ids, scratch);
                }
            },
        );
    } else {
        rows.for_each_init(Vec::new, |spans, (v, (vals, ids))| {
            spans_of(first_region, v, spans);
            for &(u0, u1) in spans.iter() {
                for u in u0..u1 {
                    (vals[u], ids[u]) = tracer.sample(u as f64, v as f64);
                }
            }
        });
    }

    // pass 2: pixels on a silhouette or face edge, supersampled
    if n > 1 {
        let id = &id;
        let span = touched(within);
        let rows = value[span.start * w..span.end * w]
            .par_chunks_mut(w)
            .enumerate()
            .map(|(i, row)| (span.start + i, row));
        rows.for_each_init(
            || (Vec::new(), Vec::new(), Vec::new()),
            |(edges, spans, objects), (v, vals)| {
                spans_of(within, v, spans);
                if spans.is_empty() {
                    return;
                }
                // a pixel is on an edge when a 4-neighbour sees another surface
                let row = &id[v * w..(v + 1) * w];
                let up = &id[v.saturating_sub(1) * w..][..w];
                let down = &id[(v + 1).min(h - 1) * w..][..w];
                let offset = |a: usize| (a as f64 + 0.5) / n as f64 - 0.5;
                // through a pinhole, the sub-rows' plane rays, stepped as pass 1 steps them
                let mut subs = None;
                for &(u0, u1) in spans.iter() {
                    // the span and its neighbours either side, where pass 1 ran
                    let (a, b) = (u0.saturating_sub(1), (u1 + 1).min(w));
                    let (row, up, down) = (&row[a..b], &up[a..b], &down[a..b]);
                    if row == up && row == down && row.windows(2).all(|p| p[0] == p[1]) {
                        continue;
                    }
                    // without branches, so that the compiler compares several pixels at a time
                    edges.clear();
                    edges.extend(
                        row.iter()
                            .zip(up)
                            .zip(down)
                            .map(|((c, a), b)| (c != a) | (c != b)),
                    );
                    for ((e, a), b) in edges.iter_mut().zip(row).zip(&row[1..]) {
                        *e |= a != b;
                    }
                    for ((e, a), b) in edges[1..].iter_mut().zip(row).zip(&row[1..]) {
                        *e |= a != b;
                    }
                    let subs = subs.get_or_insert_with(|| {
                        scan.as_ref().map(|scan| {
                            let rows: Vec<_> =
                                (0..n).map(|b| scan.sub_row(v as f64 + offset(b))).collect();
                            (scan, rows)
                        })
                    });
                    for u in u0..u1 {
                        if edges[u - a] {
                            // the objects a sub-sample can see, once for the pixel's n x n
                            if let Some((scan, _)) = &subs {
                                scan.candidates(u, v, objects);
                            }
                            let mut acc = 0.0;
                            for a in 0..n {
                                for b in 0..n {
                                    let (su, sv) = (u as f64 + offset(a), v as f64 + offset(b));
                                    acc += match &subs {
                                        Some((scan, rows)) => {
                                            scan.sub_sample(&rows[b], objects, su)
                                        }
                                        None => tracer.sample(su, sv).0,
                                    };
                                }
                            }
                            vals[u] = acc / (n * n) as f32;
                        }
                    }
                }
            },
        );
    }
    ID_BUFFER.set(id);
    GreyImage::from_vec(w, h, value).expect("w * h values")
}

thread_local! {
    /// Pass 1's surface ids, kept between frames rendered on this thread ([`radiance_with`]).
    static ID_BUFFER: std::cell::Cell<Vec<u32>> = const { std::cell::Cell::new(Vec::new()) };
}

/// Casts camera rays.
struct Tracer<'a, 'b> {
    prepared: &'a [Prepared<'b>],
    k: &'a Intrinsics,
    lens: &'a Distortion,
    background: f32,
}

impl Tracer<'_, '_> {
    /// Radiance and surface id (0: nothing; else 8 * (object + 1) + face) at real pixel (u, v).
    #[inline]
    fn sample(&self, u: f64, v: f64) -> (f32, u32) {
        let Some(d) = lens::ray(self.k, self.lens, u, v) else {
            return (self.background, 0);
        };
        let mut best: Option<(usize, trace::Hit)> = None;
        for (i, p) in self.prepared.iter().enumerate() {
            if let Some(hit) = p.intersect(&d) {
                if best.as_ref().is_none_or(|(_, b)| hit.t < b.t) {
                    best = Some((i, hit));
                }
            }
        }
        match best {
            None => (self.background, 0),
            Some((i, hit)) => (
                self.prepared[i].shade_near_markers(&hit, true),
                8 * (i as u32 + 1) + hit.face as u32,
            ),
        }
    }
}
