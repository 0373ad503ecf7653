//! The first pass of a pinhole frame, a row at a time: one ray through every pixel centre, the
//! nearest hit, its radiance and surface id; and the edge pass's sub-samples. It gives what
//! [`super::Tracer::sample`] gives at each pixel centre, and is cheaper in these ways:
//!
//! - **Culling.** Each object is intersected only over the pixels of its screen bounding box
//!   (the projections of its bounding corners, when all lie in front of the camera; else the
//!   whole frame). A box or a ball of the 3D scene covers a few per cent of the frame.
//! - **Planes by rows.** Along an image row the ray direction in a plane's local frame is
//!   affine in u, `d(u) = d(0) + u R^T K^-1 e_u`, so its hit needs three additions, one
//!   division and two products per pixel instead of a matrix product.
//! - **Markers near them.** A marker board is shaded with its markers only inside their pixel
//!   boxes ([`marker_boxes`]), elsewhere as its plain pattern.
//! - **Edge sub-samples the same way.** The edge pass's sub-samples ([`Scanline::sub_sample`])
//!   use the same boxes, and step a plane's rays along each sub-row.
//! - **Runs and SIMD.** Pixels are shaded a run of one object at a time, with the shape's and
//!   material's branches decided once per run; on a CPU with AVX2 or AVX-512 the row runs a
//!   build of the same code for it (four or eight plane rays at a time), which gives the same
//!   bits: Rust neither fuses nor reorders floating-point operations, and a test compares the
//!   builds.
//!
//! The stepped directions can round differently from the tracer's matrix product, by a few
//! units in the last place; a hit on a plane moves by as much (about 1e-16 m). What could
//! change is a pixel centre (or an edge sub-sample) that lies on an edge to within that
//! distance, which would then see the other side, and a texel coordinate's last bit. The
//! tests below and `scenario_targets::the_scanline_pass_draws_the_tracers_frames` compare the
//! frames with the tracer's: no pixel of the scenario targets differed, and they allow one in
//! 10,000.
//!
//! Written by hand: this is the renderer's inner loop over the scene types of [`super::scene`],
//! which no rasteriser crate knows.

use std::ops::Range;

use nalgebra::Vector3;

use super::scene::{Pattern, Shape};
use super::trace::{marker_reach, plane_hit, plane_hit_on, Hit, Prepared};
use crate::robot::camera::Intrinsics;
#[cfg(target_arch = "x86_64")]
use crate::vision::GreyImage;

/// The pixels an object can cover: rows `v0..v1`, columns `u0..u1` (exclusive ends).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) struct ScreenBox {
    pub u0: usize,
    pub u1: usize,
    pub v0: usize,
    pub v1: usize,
}

impl ScreenBox {
    /// The whole frame.
    fn frame(k: &Intrinsics) -> ScreenBox {
        ScreenBox {
            u0: 0,
            u1: k.width as usize,
            v0: 0,
            v1: k.height as usize,
        }
    }
}

/// The corners of a shape's local bounding box.
fn corners(shape: &Shape) -> [Vector3<f64>; 8] {
    let h = match shape {
        Shape::Quad { half_size } | Shape::MarkerBoard { half_size, .. } => {
            Vector3::new(half_size[0], half_size[1], 0.0)
        }
        Shape::Cuboid { half_extents } => *half_extents,
        Shape::Sphere { radius } => Vector3::repeat(*radius),
    };
    std::array::from_fn(|i| {
        let s = |bit: usize| if i & bit == 0 { -1.0 } else { 1.0 };
        Vector3::new(s(1) * h.x, s(2) * h.y, s(4) * h.z)
    })
}

/// Where `p`'s object can be seen in a `k.width` x `k.height` pinhole frame: the box of its
/// projected bounding corners, one pixel wider each way (pixel centres sit at integers, and the
/// box must hold every centre whose ray can hit the object). A corner at or behind the camera
/// makes it the whole frame.
pub(crate) fn screen_box(p: &Prepared, k: &Intrinsics) -> ScreenBox {
    project_box(p, k, &corners(&p.object.shape))
}

/// The pixel box of the local points `pts` of `p`'s object, one pixel wider each way; the
/// whole frame if one lies at or behind the camera.
fn project_box(p: &Prepared, k: &Intrinsics, pts: &[Vector3<f64>]) -> ScreenBox {
    let (w, h) = (k.width as usize, k.height as usize);
    let all = ScreenBox::frame(k);
    let (mut umin, mut umax, mut vmin, mut vmax) = (f64::MAX, f64::MIN, f64::MAX, f64::MIN);
    for c in pts {
        // local = R^T ray + o, so ray = R (local - o)
        let r = p.rot_t.transpose() * (c - p.origin);
        if !r.iter().all(|x| x.is_finite()) || r.z <= 1e-6 {
            return all;
        }
        let (u, v) = (k.fx * r.x / r.z + k.u0, k.fy * r.y / r.z + k.v0);
        umin = umin.min(u);
        umax = umax.max(u);
        vmin = vmin.min(v);
        vmax = vmax.max(v);
    }
    let lo = |x: f64| (x.floor() - 1.0).max(0.0) as usize;
    let hi = |x: f64, n: usize| ((x.ceil() + 2.0).max(0.0) as usize).min(n);
    let b = ScreenBox {
        u0: lo(umin).min(w),
        u1: hi(umax, w),
        v0: lo(vmin).min(h),
        v1: hi(vmax, h),
    };
    if b.u0 >= b.u1 || b.v0 >= b.v1 {
        ScreenBox {
            u0: 0,
            u1: 0,
            v0: 0,
            v1: 0,
        }
    } else {
        b
    }
}

/// Where a marker board's markers can tint a pixel: for each marker, the pixel box of the
/// square around its centre that reaches `size + 3 reach` on the board, `reach` being
/// [`marker_reach`] at the marker's centre. Outside every box the board is shaded without its
/// markers. Empty for other shapes.
///
/// Why that is the full shading there: a marker tints a pixel only when the pixel's centre
/// lies within half a footprint of its edge, and half a footprint is at most a quarter of the
/// pixel's `reach`. Outside the box the edge is more than `3 reach` (at the centre) away, so
/// the marker could tint the pixel only if that pixel's reach were 12 times the one at the
/// marker's centre: a board seen so obliquely that its depth changes several-fold across
/// a few marker sizes. The scenario targets and the tests' tilted boards are far inside that.
fn marker_boxes(p: &Prepared, k: &Intrinsics) -> Vec<ScreenBox> {
    let Shape::MarkerBoard { markers, .. } = &p.object.shape else {
        return Vec::new();
    };
    markers
        .iter()
        .map(|mk| {
            let c = Vector3::new(mk.centre[0], mk.centre[1], 0.0);
            let r = p.rot_t.transpose() * (c - p.origin);
            if !r.iter().all(|x| x.is_finite()) || r.z <= 1e-6 {
                return ScreenBox::frame(k);
            }
            // the camera ray through the centre (z = 1, as pixel rays are) and its hit
            let d = r / r.z;
            let hit = Hit {
                t: r.z,
                p: c,
                dl: p.rot_t * d,
                face: 0,
            };
            let (ju, jv) = p.footprint(&hit);
            let half = mk.size + 3.0 * marker_reach(&ju, &jv);
            let sq = [(-1.0, -1.0), (1.0, -1.0), (-1.0, 1.0), (1.0, 1.0)]
                .map(|(sx, sy)| c + Vector3::new(sx * half, sy * half, 0.0));
            project_box(p, k, &sq)
        })
        .collect()
}

/// What a row keeps per pixel while the objects are intersected in turn: the nearest hit's
/// ray parameter and object (`NONE`: nothing yet). The hit itself is recomputed for the winner
/// only, by the same arithmetic, so it is the one the intersection found.
pub(crate) struct RowScratch {
    t: Vec<f64>,
    obj: Vec<u32>,
    /// Per object, its [`PlaneRow`] on this row (planes only).
    planes: Vec<Option<PlaneRow>>,
}

const NONE: u32 = u32::MAX;

impl RowScratch {
    pub fn new(w: usize) -> RowScratch {
        RowScratch {
            t: vec![f64::INFINITY; w],
            obj: vec![NONE; w],
            planes: Vec::new(),
        }
    }
}

/// A plane's ray directions along one row, in its local frame: `d(u) = base + u step`.
#[derive(Clone, Copy)]
struct PlaneRow {
    base: Vector3<f64>,
    step: Vector3<f64>,
}

impl PlaneRow {
    fn new(p: &Prepared, k: &Intrinsics, y: f64) -> PlaneRow {
        // d(u) = R^T ((u - u0) / fx, y, 1)
        PlaneRow {
            base: p.rot_t * Vector3::new(-k.u0 / k.fx, y, 1.0),
            step: p.rot_t.column(0) / k.fx,
        }
    }

    /// The row of `p`'s object at normalised image y = `y` if it is a plane, else `None`.
    fn of(p: &Prepared, k: &Intrinsics, y: f64) -> Option<PlaneRow> {
        match p.object.shape {
            Shape::Quad { .. } | Shape::MarkerBoard { .. } => Some(PlaneRow::new(p, k, y)),
            _ => None,
        }
    }

    /// The direction at pixel `u`.
    #[inline(always)]
    fn dir(&self, u: f64) -> Vector3<f64> {
        self.base + self.step * u
    }
}

/// Which build of [`Scanline::row`] runs: the same code, compiled for what this CPU has.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum RowBuild {
    Portable,
    /// Four f64 lanes.
    Avx2,
    /// Eight f64 lanes where the compiler vectorises (a row's plane rays); off with
    /// `VSERVO_NO_AVX512=1`, as the tracker's kernels. Textured runs stay the AVX2 run
    /// ([`texture_run_avx2`]): an eight-pixel version of it measured no faster.
    Avx512,
}

impl RowBuild {
    /// The widest build this CPU runs.
    fn detect() -> RowBuild {
        #[cfg(target_arch = "x86_64")]
        {
            if crate::vision::similarity::avx512_enabled() {
                return RowBuild::Avx512;
            }
            if std::arch::is_x86_feature_detected!("avx2") {
                return RowBuild::Avx2;
            }
        }
        RowBuild::Portable
    }
}

/// One sub-row of the edge pass: its normalised image y and each plane's [`PlaneRow`].
pub(crate) struct SubRow {
    y: f64,
    planes: Vec<Option<PlaneRow>>,
}

/// A `Scanline` method `$name` that runs [`Scanline::row`]'s code compiled with CPU feature
/// `$feature` (the caller makes sure the CPU has it).
macro_rules! row_built_for {
    ($name:ident, $feature:literal) => {
        #[cfg(target_arch = "x86_64")]
        #[target_feature(enable = $feature)]
        unsafe fn $name(
            &self,
            v: usize,
            span: Range<usize>,
            vals: &mut [f32],
            ids: &mut [u32],
            s: &mut RowScratch,
        ) {
            self.row_with(v, span, vals, ids, s)
        }
    };
}

/// One frame's objects, ready for rows.
pub(crate) struct Scanline<'a, 'b> {
    prepared: &'a [Prepared<'b>],
    boxes: Vec<ScreenBox>,
    /// Per object, [`marker_boxes`].
    markers: Vec<Vec<ScreenBox>>,
    k: &'a Intrinsics,
    background: f32,
    /// Which build of the same code rows run ([`Scanline::row`]).
    build: RowBuild,
}

impl<'a, 'b> Scanline<'a, 'b> {
    pub fn new(prepared: &'a [Prepared<'b>], k: &'a Intrinsics, background: f32) -> Self {
        Scanline {
            boxes: prepared.iter().map(|p| screen_box(p, k)).collect(),
            markers: prepared.iter().map(|p| marker_boxes(p, k)).collect(),
            prepared,
            k,
            background,
            build: RowBuild::detect(),
        }
    }

    /// The same, with rows run by `build`, one this CPU has (for the tests that compare the
    /// builds).
    #[cfg(test)]
    fn with_build(mut self, build: RowBuild) -> Self {
        self.build = build;
        self
    }

    /// The camera ray through pixel centre `u` of the row at normalised image y = `y`, as
    /// [`super::lens::ray`] gives it through a pinhole.
    #[inline]
    fn ray(&self, u: usize, y: f64) -> Vector3<f64> {
        Vector3::new((u as f64 - self.k.u0) / self.k.fx, y, 1.0)
    }

    /// The sub-row at real image row `v` (within half a pixel of a pixel row), for
    /// [`Scanline::sub_sample`].
    pub fn sub_row(&self, v: f64) -> SubRow {
        let y = (v - self.k.v0) / self.k.fy;
        SubRow {
            y,
            planes: self
                .prepared
                .iter()
                .map(|p| PlaneRow::of(p, self.k, y))
                .collect(),
        }
    }

    /// The objects whose screen boxes hold pixel (u, v), each with whether one of its marker
    /// boxes holds it too: all that [`Scanline::sub_sample`] looks at of the objects, for every
    /// sub-sample of the pixel. Replaces the contents of `out`.
    pub fn candidates(&self, u: usize, v: usize, out: &mut Vec<(usize, bool)>) {
        let holds = |b: &ScreenBox| (b.u0..b.u1).contains(&u) && (b.v0..b.v1).contains(&v);
        out.clear();
        out.extend(
            self.boxes
                .iter()
                .enumerate()
                .filter(|(_, b)| holds(b))
                .map(|(i, _)| (i, self.markers[i].iter().any(holds))),
        );
    }

    /// The radiance at real column `u_real` of sub-row `sub`, a sample within half a pixel of
    /// the centre of pixel (u, v) whose [`Scanline::candidates`] are `objects`: what
    /// [`super::Tracer::sample`] gives there, with the objects whose screen boxes hold the
    /// pixel, a plane's ray stepped along the sub-row as [`Scanline::row`] steps it, and a
    /// marker board's markers only inside their boxes (the boxes are one pixel wider than the
    /// projections, so they hold every such sample).
    pub fn sub_sample(&self, sub: &SubRow, objects: &[(usize, bool)], u_real: f64) -> f32 {
        let k = self.k;
        let mut best: Option<(usize, bool, Hit)> = None;
        for &(i, near) in objects {
            let p = &self.prepared[i];
            let hit = match (&p.object.shape, sub.planes[i]) {
                (Shape::Quad { half_size } | Shape::MarkerBoard { half_size, .. }, Some(row)) => {
                    plane_hit_on(&p.origin, &row.dir(u_real), *half_size)
                }
                _ => p.intersect(&Vector3::new((u_real - k.u0) / k.fx, sub.y, 1.0)),
            };
            if let Some(hit) = hit {
                if best.as_ref().is_none_or(|(_, _, b)| hit.t < b.t) {
                    best = Some((i, near, hit));
                }
            }
        }
        match best {
            None => self.background,
            Some((i, near, hit)) => self.prepared[i].shade_near_markers(&hit, near),
        }
    }

    /// Row `v`: radiance and surface id (as [`super::Tracer::sample`]) at the pixel centres
    /// of columns `span` (the whole row's `vals` and `ids`; the others are left as they are).
    /// A pixel's results do not depend on the span it is rendered in: a plane's ray at column
    /// u is `base + u step` wherever the span starts.
    pub fn row(
        &self,
        v: usize,
        span: Range<usize>,
        vals: &mut [f32],
        ids: &mut [u32],
        s: &mut RowScratch,
    ) {
        #[cfg(target_arch = "x86_64")]
        match self.build {
            // SAFETY: `build` names only what the CPU has (`RowBuild::detect`)
            RowBuild::Avx512 => return unsafe { self.row_avx512(v, span, vals, ids, s) },
            RowBuild::Avx2 => return unsafe { self.row_avx2(v, span, vals, ids, s) },
            RowBuild::Portable => {}
        }
        self.row_with(v, span, vals, ids, s)
    }

    // [`Scanline::row`] compiled for AVX2 and for AVX-512F: the same operations in the same
    // order, four or eight rays at a time where the compiler can (no fused multiply-add: Rust
    // never contracts), so the same bits as the portable build.
    row_built_for!(row_avx2, "avx2");
    row_built_for!(row_avx512, "avx512f");

    #[inline(always)]
    fn row_with(
        &self,
        v: usize,
        span: Range<usize>,
        vals: &mut [f32],
        ids: &mut [u32],
        s: &mut RowScratch,
    ) {
        let k = self.k;
        let y = (v as f64 - k.v0) / k.fy;
        let span = span.start.min(vals.len())..span.end.min(vals.len());
        s.t[span.clone()].fill(f64::INFINITY);
        s.obj[span.clone()].fill(NONE);
        s.planes.clear();
        s.planes
            .extend(self.prepared.iter().map(|p| PlaneRow::of(p, k, y)));
        let planes = &s.planes;
        for (i, (p, b)) in self.prepared.iter().zip(&self.boxes).enumerate() {
            let (u0, u1) = (b.u0.max(span.start), b.u1.min(span.end));
            if v < b.v0 || v >= b.v1 || u0 >= u1 {
                continue;
            }
            let (ts, objs) = (&mut s.t[u0..u1], &mut s.obj[u0..u1]);
            match (&p.object.shape, planes[i]) {
                (Shape::Quad { half_size } | Shape::MarkerBoard { half_size, .. }, Some(row)) => {
                    plane_span(p, i as u32, &row, u0, *half_size, ts, objs)
                }
                _ => {
                    for (j, (t, obj)) in ts.iter_mut().zip(objs.iter_mut()).enumerate() {
                        if let Some(hit) = p.intersect(&self.ray(u0 + j, y)) {
                            if hit.t < *t {
                                (*t, *obj) = (hit.t, i as u32);
                            }
                        }
                    }
                }
            }
        }
        // shading, a run of pixels on one object at a time
        let w = span.end;
        let mut u = span.start;
        while u < w {
            let i = s.obj[u];
            let end = s.obj[u..w]
                .iter()
                .position(|&o| o != i)
                .map_or(w, |n| u + n);
            if i == NONE {
                vals[u..end].fill(self.background);
                ids[u..end].fill(0);
            } else {
                let run = u..end;
                self.shade_run(v, y, i as usize, planes[i as usize], &s.t, run, vals, ids);
            }
            u = end;
        }
    }

    /// Shades pixels `run` of row `v` (normalised y = `y`), whose nearest hit is on object `i`
    /// at ray parameters `ts`: the hit the intersection found (a plane's from its stepped
    /// direction and `ts`, which is the parameter it computed; other shapes' by intersecting
    /// again), shaded as [`Prepared::shade_near_markers`] does.
    #[allow(clippy::too_many_arguments)]
    #[inline(always)]
    fn shade_run(
        &self,
        v: usize,
        y: f64,
        i: usize,
        plane: Option<PlaneRow>,
        ts: &[f64],
        run: std::ops::Range<usize>,
        vals: &mut [f32],
        ids: &mut [u32],
    ) {
        let p = &self.prepared[i];
        let markers = &self.markers[i];
        let near = |u: usize| {
            markers
                .iter()
                .any(|b| (b.v0..b.v1).contains(&v) && (b.u0..b.u1).contains(&u))
        };
        let Some(row) = plane else {
            for u in run {
                let hit = p
                    .intersect(&self.ray(u, y))
                    .expect("the object hit this pixel's ray a moment ago");
                vals[u] = p.shade_near_markers(&hit, near(u));
                ids[u] = 8 * (i as u32 + 1) + hit.face as u32;
            }
            return;
        };
        ids[run.clone()].fill(8 * (i as u32 + 1));
        let material = &p.object.material;
        let o = p.origin;
        let mut run = run;
        #[cfg(target_arch = "x86_64")]
        if let (
            true,
            true,
            Pattern::Texture {
                image,
                texels_per_metre,
            },
        ) = (
            self.build != RowBuild::Portable,
            markers.is_empty(),
            &material.pattern,
        ) {
            // a lit plane's normal faces the camera, (0, 0, -sign dl.z): dl.z is affine in u
            // and rounding keeps it monotone, so one sign at both ends of the run is the sign
            // all along it, and the Lambert factor is one number
            let dz = |u: usize| row.dir(u as f64).z;
            let (a, b) = (dz(run.start), dz(run.end.max(run.start + 1) - 1));
            let gain = if !material.lambert {
                Some(None)
            } else if a.signum() == b.signum() && a != 0.0 && b != 0.0 {
                Some(Some(p.lambert(&Vector3::new(0.0, 0.0, -a.signum()))))
            } else {
                None
            };
            if let Some(gain) = gain {
                // SAFETY: a build other than the portable one runs only where the CPU has AVX2
                // (`RowBuild::detect`)
                let done = unsafe {
                    texture_run_avx2(
                        image,
                        *texels_per_metre,
                        gain,
                        &o,
                        &row,
                        ts,
                        run.clone(),
                        vals,
                    )
                };
                run.start += done;
            }
        }
        // An unlit plane of one grey away from its markers is that grey: such pixels are
        // filled up to the next marker box of this row (what the loop below gives them).
        let flat = match material.pattern {
            Pattern::Uniform(g) if !material.lambert => Some(g),
            _ => None,
        };
        let mut u = run.start;
        while u < run.end {
            if let Some(g) = flat {
                if !near(u) {
                    let next = markers
                        .iter()
                        .filter(|b| (b.v0..b.v1).contains(&v) && b.u0 > u)
                        .map(|b| b.u0)
                        .fold(run.end, usize::min);
                    vals[u..next].fill(g);
                    u = next;
                    continue;
                }
            }
            let t = ts[u];
            let dl = row.dir(u as f64);
            let near = near(u);
            vals[u] = if material.lambert || near {
                let hit = Hit {
                    t,
                    p: o + dl * t,
                    dl,
                    face: 0,
                };
                p.shade_near_markers(&hit, near)
            } else {
                // what `shade_near_markers` gives an unlit plane away from markers
                material.pattern.at(o.x + dl.x * t, o.y + dl.y * t)
            };
            u += 1;
        }
    }
}

/// A textured plane's pixels `run` (no markers), four at a time: what the scalar loop of
/// [`Scanline::shade_run`] and [`Pattern::at`] compute, lane by lane with the same operations
/// in the same order (the f64 hit, its texel coordinates rounded to f32, the bilinear blend of
/// [`GreyImage::sample`] with gathered texels, times the Lambert factor `gain` of a lit
/// plane), so the same bits. Four pixels whose 2x2 texels are not all inside the texture go to
/// `GreyImage::sample` (its border rule). Returns how many pixels it shaded, from the start of
/// `run` (a multiple of 4).
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
#[allow(clippy::too_many_arguments)]
unsafe fn texture_run_avx2(
    image: &GreyImage,
    tpm: f64,
    gain: Option<f32>,
    o: &Vector3<f64>,
    row: &PlaneRow,
    ts: &[f64],
    run: std::ops::Range<usize>,
    vals: &mut [f32],
) -> usize {
    use std::arch::x86_64::*;
    let (w, h) = (image.width(), image.height());
    let n = run.len() / 4 * 4;
    // every index below stays inside these bounds
    assert!(run.start + n <= ts.len() && run.start + n <= vals.len());
    if w < 2 || h < 2 || w * h > i32::MAX as usize {
        return 0;
    }
    let data = image.data().as_ptr();
    let cu = _mm256_set1_pd((w as f64 - 1.0) * 0.5);
    let cv = _mm256_set1_pd((h as f64 - 1.0) * 0.5);
    let tpm = _mm256_set1_pd(tpm);
    let (bx, by) = (_mm256_set1_pd(row.base.x), _mm256_set1_pd(row.base.y));
    let (sx, sy) = (_mm256_set1_pd(row.step.x), _mm256_set1_pd(row.step.y));
    let (ox, oy) = (_mm256_set1_pd(o.x), _mm256_set1_pd(o.y));
    let lanes = _mm256_set_pd(3.0, 2.0, 1.0, 0.0);
    let (wi, below) = (_mm_set1_epi32(w as i32), _mm_set1_epi32(-1));
    let (last_u, last_v) = (_mm_set1_epi32(w as i32 - 1), _mm_set1_epi32(h as i32 - 1));
    for u in (run.start..run.start + n).step_by(4) {
        // SAFETY: u + 4 <= run.start + n, within `ts` and `vals` (asserted); a gathered index
        // is (iv w + iu) + {0, 1, w, w + 1} with 0 <= iu < w - 1 and 0 <= iv < h - 1 (checked
        // before the gathers), so inside the texture's w h texels.
        unsafe {
            let uf = _mm256_add_pd(_mm256_set1_pd(u as f64), lanes);
            let t = _mm256_loadu_pd(ts.as_ptr().add(u));
            // dl = base + step u; hit = o + dl t; texel = hit tpm + centre
            let x = _mm256_add_pd(
                ox,
                _mm256_mul_pd(_mm256_add_pd(bx, _mm256_mul_pd(sx, uf)), t),
            );
            let y = _mm256_add_pd(
                oy,
                _mm256_mul_pd(_mm256_add_pd(by, _mm256_mul_pd(sy, uf)), t),
            );
            let su = _mm256_cvtpd_ps(_mm256_add_pd(_mm256_mul_pd(x, tpm), cu));
            let sv = _mm256_cvtpd_ps(_mm256_add_pd(_mm256_mul_pd(y, tpm), cv));
            let (fl_u, fl_v) = (_mm_floor_ps(su), _mm_floor_ps(sv));
            // out of i32's range (and NaN) converts to i32::MIN, which fails the test below
            let (iu, iv) = (_mm_cvttps_epi32(fl_u), _mm_cvttps_epi32(fl_v));
            let inside = _mm_and_si128(
                _mm_and_si128(_mm_cmpgt_epi32(iu, below), _mm_cmpgt_epi32(last_u, iu)),
                _mm_and_si128(_mm_cmpgt_epi32(iv, below), _mm_cmpgt_epi32(last_v, iv)),
            );
            let out = vals.as_mut_ptr().add(u);
            if _mm_movemask_ps(_mm_castsi128_ps(inside)) != 0xF {
                let (mut a, mut b) = ([0f32; 4], [0f32; 4]);
                _mm_storeu_ps(a.as_mut_ptr(), su);
                _mm_storeu_ps(b.as_mut_ptr(), sv);
                for k in 0..4 {
                    let albedo = image.sample(a[k], b[k]);
                    *out.add(k) = gain.map_or(albedo, |g| albedo * g);
                }
                continue;
            }
            let (fu, fv) = (_mm_sub_ps(su, fl_u), _mm_sub_ps(sv, fl_v));
            let idx = _mm_add_epi32(_mm_mullo_epi32(iv, wi), iu);
            let p00 = _mm_i32gather_ps::<4>(data, idx);
            let p10 = _mm_i32gather_ps::<4>(data.add(1), idx);
            let p01 = _mm_i32gather_ps::<4>(data.add(w), idx);
            let p11 = _mm_i32gather_ps::<4>(data.add(w + 1), idx);
            let top = _mm_add_ps(p00, _mm_mul_ps(fu, _mm_sub_ps(p10, p00)));
            let bottom = _mm_add_ps(p01, _mm_mul_ps(fu, _mm_sub_ps(p11, p01)));
            let albedo = _mm_add_ps(top, _mm_mul_ps(fv, _mm_sub_ps(bottom, top)));
            _mm_storeu_ps(
                out,
                gain.map_or(albedo, |g| _mm_mul_ps(albedo, _mm_set1_ps(g))),
            );
        }
    }
    n
}

/// The hits of object `i`, the plane z = 0 of its local frame within `half_size`, on one row,
/// pixels `u_start..u_start + ts.len()`: each replaces the pixel's nearest hit if nearer. The
/// tests of [`Prepared::intersect`], with the direction stepped along the row, and selects
/// instead of branches, so that the loop runs four pixels at a time with AVX2.
#[inline(always)]
fn plane_span(
    p: &Prepared,
    i: u32,
    row: &PlaneRow,
    u_start: usize,
    half_size: [f64; 2],
    ts: &mut [f64],
    objs: &mut [u32],
) {
    let o = p.origin;
    for (j, (t_best, obj)) in ts.iter_mut().zip(objs.iter_mut()).enumerate() {
        // the pixel index as a float, through i32 (frames are far narrower than 2^31), which
        // converts four at a time
        let u = f64::from((u_start + j) as i32);
        let (t, on) = plane_hit(&o, &row.dir(u), half_size);
        let hit = on & (t < *t_best);
        *t_best = if hit { t } else { *t_best };
        *obj = if hit { i } else { *obj };
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::render::scene::{Attachment, Marker, MarkerShape, Material, Object, Pattern, Scene};
    use crate::render::Tracer;
    use crate::vision::calib::Distortion;
    use crate::vision::GreyImage;
    use nalgebra::{Isometry3, Translation3, UnitQuaternion};

    fn object(shape: Shape, material: Material, pose: Isometry3<f64>) -> Object {
        Object {
            shape,
            material,
            pose,
            attachment: Attachment::World,
        }
    }

    fn texture(side: usize, seed: u32) -> Pattern {
        let img = GreyImage::from_fn(side, side, |u, v| {
            let x = (u as u32).wrapping_mul(2_654_435_761) ^ (v as u32).wrapping_mul(40_503) ^ seed;
            (x % 200) as f32 + 20.0
        });
        Pattern::covering(img, 0.4)
    }

    /// A table, a tilted marker board over it, two boxes (one lit), a ball, a steep plate and a
    /// lit textured poster.
    fn scene() -> Scene {
        let mut s = Scene::new();
        s.push(object(
            Shape::Quad {
                half_size: [1.0, 1.0],
            },
            Material {
                pattern: texture(300, 1),
                lambert: false,
            },
            Isometry3::translation(0.0, 0.0, -0.002),
        ));
        s.push(object(
            Shape::MarkerBoard {
                half_size: [0.15, 0.1],
                markers: (0..4)
                    .map(|i| Marker {
                        centre: [-0.09 + 0.06 * i as f64, 0.02 * i as f64 - 0.03],
                        size: 0.012,
                        grey: 30.0,
                        shape: if i % 2 == 0 {
                            MarkerShape::Disc
                        } else {
                            MarkerShape::Square
                        },
                    })
                    .collect(),
            },
            Material::flat(210.0),
            Isometry3::from_parts(
                Translation3::new(0.05, -0.03, 0.01),
                UnitQuaternion::from_euler_angles(0.3, -0.2, 0.4),
            ),
        ));
        for (x, lambert) in [(-0.2, true), (0.22, false)] {
            s.push(object(
                Shape::Cuboid {
                    half_extents: Vector3::new(0.03, 0.04, 0.05),
                },
                Material {
                    pattern: texture(64, 2),
                    lambert,
                },
                Isometry3::from_parts(
                    Translation3::new(x, 0.12, 0.05),
                    UnitQuaternion::from_euler_angles(0.0, 0.0, 0.5),
                ),
            ));
        }
        s.push(object(
            Shape::Sphere { radius: 0.04 },
            Material {
                pattern: texture(64, 3),
                lambert: true,
            },
            Isometry3::translation(0.1, 0.15, 0.04),
        ));
        s.push(object(
            Shape::Quad {
                half_size: [0.3, 0.08],
            },
            Material::flat(120.0),
            Isometry3::from_parts(
                Translation3::new(-0.08, -0.2, 0.3),
                UnitQuaternion::from_euler_angles(0.0, 1.2, 0.0),
            ),
        ));
        s.push(object(
            Shape::Quad {
                half_size: [0.1, 0.07],
            },
            Material {
                pattern: texture(128, 4),
                lambert: true,
            },
            Isometry3::from_parts(
                Translation3::new(-0.18, 0.02, 0.03),
                UnitQuaternion::from_euler_angles(0.25, 0.4, 0.1),
            ),
        ));
        s
    }

    /// Camera poses `(x, y, tilt)` of [`camera`]; the last looks past the table's edge, at the
    /// background.
    const POSES: [(f64, f64, f64); 4] = [
        (0.0, 0.0, 0.0),
        (0.1, -0.05, 0.35),
        (-0.3, 0.1, -0.6),
        (0.0, 0.0, 1.1),
    ];

    /// The camera 0.8 m above the table at `(x, y)`, looking down and tilted by `tilt` rad.
    fn camera(x: f64, y: f64, tilt: f64) -> Isometry3<f64> {
        let down = UnitQuaternion::from_euler_angles(std::f64::consts::PI + tilt, 0.0, 0.3 * tilt);
        Isometry3::from_parts(Translation3::new(x, y, 0.8), down)
    }

    /// The scanline pass gives the tracer's pixels: the same surface everywhere but at pixel
    /// centres that lie on an edge to within rounding, and the same radiance to within
    /// 1e-3 grey levels where the surface is the same.
    #[test]
    fn rows_give_the_tracers_pixels() {
        let k = Intrinsics::reference_camera();
        let (w, h) = (k.width as usize, k.height as usize);
        let scene = scene();
        let lens = Distortion::default();
        let mut checked = 0usize;
        let mut other_surface = 0usize;
        let mut seen = std::collections::BTreeSet::new();
        for (x, y, tilt) in POSES {
            let pose = camera(x, y, tilt);
            let prepared = Prepared::with_steps(&scene, &pose, k.fx, k.fy);
            let tracer = Tracer {
                prepared: &prepared,
                k: &k,
                lens: &lens,
                background: 60.0,
            };
            let scan = Scanline::new(&prepared, &k, 60.0);
            // every build this CPU runs besides its own
            let others: Vec<_> = [RowBuild::Portable, RowBuild::Avx2]
                .into_iter()
                .filter(|&b| {
                    b != scan.build && (b != RowBuild::Avx2 || scan.build == RowBuild::Avx512)
                })
                .map(|b| Scanline::new(&prepared, &k, 60.0).with_build(b))
                .collect();
            let mut scratch = RowScratch::new(w);
            let (mut vals, mut ids) = (vec![0f32; w], vec![0u32; w]);
            let (mut vals_p, mut ids_p) = (vec![0f32; w], vec![0u32; w]);
            let (mut vals_s, mut ids_s) = (vec![0f32; w], vec![0u32; w]);
            for v in 0..h {
                scan.row(v, 0..w, &mut vals, &mut ids, &mut scratch);
                // the AVX-512 and AVX2 builds (where the CPU has them) give the portable
                // build's bits
                for other in &others {
                    other.row(v, 0..w, &mut vals_p, &mut ids_p, &mut scratch);
                    assert_eq!(ids, ids_p, "row {v}, {:?} build", other.build);
                    assert!(
                        vals.iter()
                            .zip(&vals_p)
                            .all(|(a, b)| a.to_bits() == b.to_bits()),
                        "row {v}, {:?} build",
                        other.build
                    );
                }
                // and the row in three spans cut anywhere, the bits of the whole row
                let cut = (v * 37) % w;
                let short = (cut + 7).min(w);
                for span in [0..cut, cut..short, short..w] {
                    scan.row(v, span, &mut vals_s, &mut ids_s, &mut scratch);
                }
                assert_eq!(ids, ids_s, "row {v} in spans cut at {cut}");
                assert!(
                    vals.iter()
                        .zip(&vals_s)
                        .all(|(a, b)| a.to_bits() == b.to_bits()),
                    "row {v} in spans cut at {cut}"
                );
                for u in 0..w {
                    let (g, id) = tracer.sample(u as f64, v as f64);
                    checked += 1;
                    seen.insert(id / 8);
                    if id != ids[u] {
                        other_surface += 1;
                    } else {
                        assert!(
                            (g - vals[u]).abs() <= 1e-3,
                            "pose ({x}, {y}, {tilt}), pixel ({u}, {v}): {g} vs {}",
                            vals[u]
                        );
                    }
                }
            }
        }
        // every object and the background were in view somewhere
        assert_eq!(seen, (0..=7).collect(), "{seen:?}");
        eprintln!("{other_surface} of {checked} pixels see another surface");
        assert!(
            other_surface * 10_000 <= checked,
            "{other_surface} of {checked} pixels see another surface"
        );
    }

    /// An edge-pass sub-sample anywhere in the frame, with the pixel's candidate objects, is
    /// the tracer's sample there: the same surface and marker tint to within 1e-3 grey levels
    /// but where the sample lies on an edge to within rounding (at most one in 10,000). The
    /// frames' test alone would miss a wrong marker flag, which matters only where a marker
    /// meets a silhouette.
    #[test]
    fn sub_samples_with_their_candidates_are_the_tracers_samples() {
        let k = Intrinsics::reference_camera();
        let (w, h) = (k.width as usize, k.height as usize);
        let scene = scene();
        let lens = Distortion::default();
        let (mut n, mut off) = (0usize, 0usize);
        let mut objects = Vec::new();
        for (x, y, tilt) in POSES {
            let pose = camera(x, y, tilt);
            let prepared = Prepared::with_steps(&scene, &pose, k.fx, k.fy);
            let tracer = Tracer {
                prepared: &prepared,
                k: &k,
                lens: &lens,
                background: 60.0,
            };
            let scan = Scanline::new(&prepared, &k, 60.0);
            for v in (0..h).step_by(3) {
                let sub = scan.sub_row(v as f64 - 0.375);
                for u in 0..w {
                    let su = u as f64 + 0.125;
                    scan.candidates(u, v, &mut objects);
                    let got = scan.sub_sample(&sub, &objects, su);
                    let (want, _) = tracer.sample(su, v as f64 - 0.375);
                    n += 1;
                    off += usize::from((got - want).abs() > 1e-3);
                }
            }
        }
        eprintln!("{off} of {n} sub-samples differ");
        assert!(off * 10_000 <= n, "{off} of {n} sub-samples differ");
    }

    /// Both passes, the edge pass's stepped sub-samples included, against the tracer's frames:
    /// a pixel may differ by more than 1e-3 grey levels only where a sample lies on an edge to
    /// within rounding (at most one in 10,000).
    #[test]
    fn frames_are_the_tracers_frames() {
        let k = Intrinsics::reference_camera();
        let scene = scene();
        let opts = crate::render::RenderOptions {
            quantise: false,
            ..Default::default()
        };
        let (mut off, mut n, mut worst) = (0usize, 0usize, 0f32);
        for (x, y, tilt) in POSES {
            let pose = camera(x, y, tilt);
            let fast = crate::render::radiance(&scene, &pose, &k, &opts);
            let traced = crate::render::radiance_traced(&scene, &pose, &k, &opts);
            for (a, b) in fast.data().iter().zip(traced.data()) {
                n += 1;
                off += usize::from((a - b).abs() > 1e-3);
                worst = worst.max((a - b).abs());
            }
        }
        eprintln!("{off} of {n} pixels differ, by at most {worst}");
        assert!(off * 10_000 <= n, "{off} of {n} pixels differ");
    }

    #[test]
    fn a_box_in_front_is_bounded_and_one_across_the_camera_plane_is_everywhere() {
        let k = Intrinsics::reference_camera();
        let mut s = Scene::new();
        s.push(object(
            Shape::Cuboid {
                half_extents: Vector3::new(0.01, 0.01, 0.01),
            },
            Material::flat(10.0),
            Isometry3::translation(0.0, 0.0, 0.5),
        ));
        let frame = Isometry3::identity();
        let p = Prepared::with_steps(&s, &frame, k.fx, k.fy);
        let b = screen_box(&p[0], &k);
        // 2 cm at 0.49-0.51 m: about fx * 0.02 / 0.49 px across, centred on the principal point
        let span = k.fx * 0.02 / 0.49;
        assert!(
            (b.u1 - b.u0) as f64 <= span + 4.0 && (b.u1 - b.u0) as f64 >= span,
            "{b:?}"
        );
        assert!(
            b.u0 as f64 <= k.u0 - span / 2.0 && b.u1 as f64 >= k.u0 + span / 2.0,
            "{b:?}"
        );
        // straddling the camera plane: the whole frame
        s.objects[0].pose = Isometry3::translation(0.0, 0.0, 0.005);
        let p = Prepared::with_steps(&s, &frame, k.fx, k.fy);
        let b = screen_box(&p[0], &k);
        assert_eq!(
            (b.u0, b.u1, b.v0, b.v1),
            (0, k.width as usize, 0, k.height as usize)
        );
    }
}
