//! Figures of a closed-loop run (like the reference's figures 5.8-5.25), frame overlays and an
//! animated GIF of the tracked view.
//!
//! Every figure is drawn once, generically over the plotters backend, and written both as SVG
//! (for documents) and PNG (for a quick look). PNG text needs a rasterised font: DejaVu Sans is
//! embedded in the binary (`assets/fonts/`, licence alongside) and registered with plotters as
//! "sans-serif", because the machines this runs on (CI) have no system fonts and a system font
//! lookup would fail there. The SVG text layout goes through the same font, so the font must be
//! registered before any chart is built ([`register_font`]).
//!
//! PNGs are encoded with the `image` crate the rest of the program uses, not plotters'
//! `bitmap_encoder` (which would pull in a second, older `image`).

use super::SimResult;
use crate::vision::GreyImage;
use anyhow::Context;
use nalgebra::Vector2;
use plotters::coord::Shift;
use plotters::prelude::*;
use std::path::{Path, PathBuf};

/// Image size the feature-path figure shows: the reference camera's 640x480 (docs/reference.md §1).
pub const IMAGE_SIZE: (f64, f64) = (640.0, 480.0);

/// The embedded font (DejaVu Sans, Bitstream Vera licence: assets/fonts/LICENSE-DejaVu.txt).
static FONT: &[u8] = include_bytes!("../../assets/fonts/DejaVuSans.ttf");

/// Colours of the three controllers (or of any short list of series).
pub(crate) const COLOURS: [RGBColor; 3] = [
    RGBColor(200, 60, 40),
    RGBColor(40, 110, 200),
    RGBColor(30, 150, 60),
];

/// A plotters error as an `anyhow` error.
pub(crate) fn plot_err<E: std::fmt::Debug>(e: E) -> anyhow::Error {
    anyhow::anyhow!("plotting failed: {e:?}")
}

/// Registers the embedded font as plotters' "sans-serif" (once per process). Every chart, SVG
/// or PNG, needs it: plotters lays text out with it.
pub fn register_font() -> anyhow::Result<()> {
    static DONE: std::sync::OnceLock<bool> = std::sync::OnceLock::new();
    let ok = *DONE.get_or_init(|| {
        plotters::style::register_font("sans-serif", FontStyle::Normal, FONT).is_ok()
    });
    anyhow::ensure!(
        ok,
        "the embedded font DejaVuSans.ttf is not a valid TrueType font"
    );
    Ok(())
}

/// Writes one figure as `<dir>/<stem>.svg` and `<dir>/<stem>.png`, drawn by `draw` on each
/// backend; returns both paths. Errors name the file.
pub(crate) fn write_figure(
    dir: &Path,
    stem: &str,
    size: (u32, u32),
    draw: &dyn Fn(Target<'_, '_>) -> anyhow::Result<()>,
) -> anyhow::Result<Vec<PathBuf>> {
    register_font()?;
    let svg_path = dir.join(format!("{stem}.svg"));
    let mut svg = String::new();
    {
        let root = SVGBackend::with_string(&mut svg, size).into_drawing_area();
        draw(Target::Svg(&root)).with_context(|| format!("drawing {}", svg_path.display()))?;
        root.present().map_err(plot_err)?;
    }
    std::fs::write(&svg_path, svg)
        .with_context(|| format!("cannot write {}", svg_path.display()))?;

    let png_path = dir.join(format!("{stem}.png"));
    let mut buf = vec![0u8; size.0 as usize * size.1 as usize * 3];
    {
        let root = BitMapBackend::with_buffer(&mut buf, size).into_drawing_area();
        draw(Target::Png(&root)).with_context(|| format!("drawing {}", png_path.display()))?;
        root.present().map_err(plot_err)?;
    }
    image::RgbImage::from_raw(size.0, size.1, buf)
        .expect("buffer is width * height * 3 by construction")
        .save(&png_path)
        .with_context(|| format!("cannot write {}", png_path.display()))?;
    Ok(vec![png_path, svg_path])
}

/// The drawing area a figure is drawn on: the same drawing code runs on both backends.
pub(crate) enum Target<'a, 'b> {
    /// SVG text.
    Svg(&'a DrawingArea<SVGBackend<'b>, Shift>),
    /// RGB pixel buffer.
    Png(&'a DrawingArea<BitMapBackend<'b>, Shift>),
}

/// Calls a function generic over the backend on whichever backend `target` holds.
macro_rules! on_target {
    ($target:expr, $f:ident ( $($arg:expr),* )) => {
        match $target {
            Target::Svg(root) => $f(root, $($arg),*),
            Target::Png(root) => $f(root, $($arg),*),
        }
    };
}

/// Writes the figures of one run into `dir` (which must exist), each as PNG and SVG:
/// `image_paths` (feature trajectories in the image, desired marked), `feature_error` (mean pixel
/// error over time, log scale, controlled stop marked), `joint_errors` (q - q_desired in
/// degrees) and `camera_path` (the camera's path in the base frame, 3D). Returns the paths.
pub fn write_run_plots(r: &SimResult, dir: &Path) -> anyhow::Result<Vec<PathBuf>> {
    anyhow::ensure!(
        !r.trace.is_empty(),
        "cannot plot {} / {}: the run recorded no trace",
        r.summary.scenario,
        r.summary.controller
    );
    let mut out = Vec::new();
    out.extend(write_figure(dir, "image_paths", (700, 560), &|t| {
        on_target!(t, draw_image_paths(r))
    })?);
    out.extend(write_figure(dir, "feature_error", (800, 450), &|t| {
        on_target!(t, draw_feature_error(r))
    })?);
    out.extend(write_figure(dir, "joint_errors", (800, 450), &|t| {
        on_target!(t, draw_joint_errors(r))
    })?);
    out.extend(write_figure(dir, "camera_path", (700, 600), &|t| {
        on_target!(t, draw_camera_path(r))
    })?);
    Ok(out)
}

fn title(r: &SimResult, what: &str) -> String {
    format!("{} / {}: {what}", r.summary.scenario, r.summary.controller)
}

fn t_max(r: &SimResult) -> f64 {
    r.trace.last().map_or(1.0, |s| s.t).max(1e-3)
}

/// Time of the first sample in the controlled stop.
fn stop_time(r: &SimResult) -> Option<f64> {
    r.trace.iter().find(|s| s.stopped).map(|s| s.t)
}

/// Runs of consecutive points for which `keep` holds: a path breaks where a feature was behind
/// the camera or outside the image rather than being joined across the gap.
fn segments(
    points: impl Iterator<Item = (f64, f64)>,
    keep: impl Fn(&(f64, f64)) -> bool,
) -> Vec<Vec<(f64, f64)>> {
    let mut out: Vec<Vec<(f64, f64)>> = vec![Vec::new()];
    for p in points {
        if keep(&p) {
            out.last_mut().expect("never empty").push(p);
        } else if !out.last().expect("never empty").is_empty() {
            out.push(Vec::new());
        }
    }
    out.retain(|s| !s.is_empty());
    out
}

fn in_image(p: &(f64, f64)) -> bool {
    p.0.is_finite()
        && p.1.is_finite()
        && (0.0..=IMAGE_SIZE.0).contains(&p.0)
        && (0.0..=IMAGE_SIZE.1).contains(&p.1)
}

fn draw_image_paths<DB: DrawingBackend>(
    root: &DrawingArea<DB, Shift>,
    r: &SimResult,
) -> anyhow::Result<()> {
    root.fill(&WHITE).map_err(plot_err)?;
    let mut c = ChartBuilder::on(root)
        .caption(
            title(r, "feature paths (square start, circle desired)"),
            ("sans-serif", 20),
        )
        .margin(15)
        .x_label_area_size(40)
        .y_label_area_size(50)
        // v grows downwards, as in the image.
        .build_cartesian_2d(0.0..IMAGE_SIZE.0, IMAGE_SIZE.1..0.0)
        .map_err(plot_err)?;
    c.configure_mesh()
        .x_desc("u (px)")
        .y_desc("v (px)")
        .draw()
        .map_err(plot_err)?;
    let nf = r
        .trace
        .iter()
        .map(|s| s.features.len())
        .min()
        .unwrap_or(0)
        .max(r.desired_px.len());
    for k in 0..nf {
        let col = Palette99::pick(k).to_rgba();
        let pts = r
            .trace
            .iter()
            .filter_map(|s| s.features.get(k).map(|p| (p[0], p[1])));
        let segs = segments(pts, in_image);
        for seg in &segs {
            c.draw_series(LineSeries::new(seg.iter().copied(), col.stroke_width(2)))
                .map_err(plot_err)?;
        }
        if let Some(&p) = segs.first().and_then(|s| s.first()) {
            c.draw_series(std::iter::once(
                EmptyElement::at(p) + Rectangle::new([(-4, -4), (4, 4)], col.filled()),
            ))
            .map_err(plot_err)?;
        }
        if let Some(d) = r.desired_px.get(k) {
            c.draw_series(std::iter::once(Circle::new(
                (d.x, d.y),
                7,
                col.stroke_width(2),
            )))
            .map_err(plot_err)?;
        }
    }
    root.present().map_err(plot_err)?;
    Ok(())
}

/// Smallest error shown on the log axis (px): a converged run's error falls far below a pixel,
/// and the interesting range is the approach down to the convergence band.
const ERROR_FLOOR_PX: f64 = 0.01;

fn draw_feature_error<DB: DrawingBackend>(
    root: &DrawingArea<DB, Shift>,
    r: &SimResult,
) -> anyhow::Result<()> {
    root.fill(&WHITE).map_err(plot_err)?;
    let tmax = t_max(r);
    let errs: Vec<(f64, f64)> = r
        .trace
        .iter()
        .filter(|s| s.error_px.is_finite())
        .map(|s| (s.t, s.error_px.max(ERROR_FLOOR_PX)))
        .collect();
    let ymax = errs.iter().map(|p| p.1).fold(10.0, f64::max) * 1.5;
    let ymin = errs
        .iter()
        .map(|p| p.1)
        .fold(1.0, f64::min)
        .max(ERROR_FLOOR_PX)
        * 0.7;
    let mut c = ChartBuilder::on(root)
        .caption(title(r, "mean feature error"), ("sans-serif", 20))
        .margin(15)
        .x_label_area_size(40)
        .y_label_area_size(60)
        .build_cartesian_2d(0.0..tmax, (ymin..ymax).log_scale())
        .map_err(plot_err)?;
    c.configure_mesh()
        .x_desc("time (s)")
        .y_desc("error (px, log)")
        .draw()
        .map_err(plot_err)?;
    let blue = COLOURS[1];
    c.draw_series(LineSeries::new(errs, blue.stroke_width(2)))
        .map_err(plot_err)?
        .label("mean |s - s*|")
        .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], blue.stroke_width(2)));
    let band = super::runner::CONVERGED_PX;
    let grey = RGBColor(120, 120, 120);
    c.draw_series(LineSeries::new(
        [(0.0, band), (tmax, band)],
        grey.stroke_width(1),
    ))
    .map_err(plot_err)?
    .label(format!("converged ({band} px)"))
    .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], grey));
    if let Some(ts) = r.summary.settling_time_s {
        let green = COLOURS[2];
        c.draw_series(LineSeries::new(
            [(ts, ymin), (ts, ymax)],
            green.stroke_width(1),
        ))
        .map_err(plot_err)?
        .label(format!("settled at {ts:.2} s"))
        .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], green));
    }
    if let Some(ts) = stop_time(r) {
        let red = COLOURS[0];
        c.draw_series(LineSeries::new(
            [(ts, ymin), (ts, ymax)],
            red.stroke_width(2),
        ))
        .map_err(plot_err)?
        .label(format!("controlled stop at {ts:.2} s"))
        .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], red.stroke_width(2)));
    }
    c.configure_series_labels()
        .background_style(WHITE.mix(0.8))
        .border_style(BLACK)
        .draw()
        .map_err(plot_err)?;
    root.present().map_err(plot_err)?;
    Ok(())
}

fn draw_joint_errors<DB: DrawingBackend>(
    root: &DrawingArea<DB, Shift>,
    r: &SimResult,
) -> anyhow::Result<()> {
    root.fill(&WHITE).map_err(plot_err)?;
    let tmax = t_max(r);
    let err = |q: &[f64; 6], j: usize| (q[j] - r.q_desired[j]).to_degrees();
    let (lo, hi) = r
        .trace
        .iter()
        .flat_map(|s| (0..6).map(move |j| err(&s.q, j)))
        .filter(|e| e.is_finite())
        .fold((-1.0f64, 1.0f64), |(a, b), x| (a.min(x), b.max(x)));
    let pad = 0.05 * (hi - lo);
    let mut c = ChartBuilder::on(root)
        .caption(title(r, "joint errors q - q*"), ("sans-serif", 20))
        .margin(15)
        .x_label_area_size(40)
        .y_label_area_size(60)
        .build_cartesian_2d(0.0..tmax, (lo - pad)..(hi + pad))
        .map_err(plot_err)?;
    c.configure_mesh()
        .x_desc("time (s)")
        .y_desc("joint error (deg)")
        .draw()
        .map_err(plot_err)?;
    for j in 0..6 {
        let col = Palette99::pick(j).to_rgba();
        c.draw_series(LineSeries::new(
            r.trace.iter().map(|s| (s.t, err(&s.q, j))),
            col.stroke_width(2),
        ))
        .map_err(plot_err)?
        .label(format!("q{}", j + 1))
        .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], col.stroke_width(2)));
    }
    if let Some(ts) = stop_time(r) {
        let red = COLOURS[0];
        c.draw_series(LineSeries::new([(ts, lo), (ts, hi)], red.stroke_width(1)))
            .map_err(plot_err)?
            .label("controlled stop")
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], red));
    }
    c.configure_series_labels()
        .background_style(WHITE.mix(0.8))
        .border_style(BLACK)
        .draw()
        .map_err(plot_err)?;
    root.present().map_err(plot_err)?;
    Ok(())
}

/// The camera path in 3D. Plotters' vertical axis is its y, so the base frame's z (up) is drawn
/// on it; all three axes span the same length so the path's shape is not distorted.
fn draw_camera_path<DB: DrawingBackend>(
    root: &DrawingArea<DB, Shift>,
    r: &SimResult,
) -> anyhow::Result<()> {
    root.fill(&WHITE).map_err(plot_err)?;
    // Plot coordinates (x, z, y) of a base-frame point.
    let to_plot = |p: &[f64; 3]| (p[0], p[2], p[1]);
    let path: Vec<(f64, f64, f64)> = r
        .trace
        .iter()
        .map(|s| to_plot(&s.camera_xyz))
        .filter(|p| p.0.is_finite() && p.1.is_finite() && p.2.is_finite())
        .collect();
    let desired = to_plot(&r.desired_camera_xyz);
    let all = path.iter().chain(std::iter::once(&desired));
    let (mut lo, mut hi) = ([f64::MAX; 3], [f64::MIN; 3]);
    for p in all {
        for (i, v) in [p.0, p.1, p.2].into_iter().enumerate() {
            if v.is_finite() {
                lo[i] = lo[i].min(v);
                hi[i] = hi[i].max(v);
            }
        }
    }
    let span = (0..3).map(|i| hi[i] - lo[i]).fold(0.02, f64::max) * 1.15;
    let range = |i: usize| {
        let mid = 0.5 * (lo[i] + hi[i]);
        (mid - 0.5 * span)..(mid + 0.5 * span)
    };
    let mut c = ChartBuilder::on(root)
        .caption(title(r, "camera path (base frame, m)"), ("sans-serif", 20))
        .margin(20)
        .build_cartesian_3d(range(0), range(1), range(2))
        .map_err(plot_err)?;
    c.with_projection(|mut p| {
        p.yaw = 0.6;
        p.pitch = 0.35;
        p.scale = 0.85;
        p.into_matrix()
    });
    // No axis titles in plotters' 3D axes: the tick labels name their axis instead.
    let fx = |v: &f64| format!("x {v:.2}");
    let fy = |v: &f64| format!("z {v:.2}");
    let fz = |v: &f64| format!("y {v:.2}");
    c.configure_axes()
        .light_grid_style(BLACK.mix(0.1))
        .max_light_lines(3)
        .x_labels(5)
        .y_labels(6)
        .z_labels(5)
        .x_formatter(&fx)
        .y_formatter(&fy)
        .z_formatter(&fz)
        .draw()
        .map_err(plot_err)?;
    let blue = COLOURS[1];
    c.draw_series(LineSeries::new(path.iter().copied(), blue.stroke_width(2)))
        .map_err(plot_err)?
        .label("camera")
        .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], blue.stroke_width(2)));
    // The desired position is a ring so that the end point shows inside it on convergence.
    let (green, red) = (COLOURS[2], COLOURS[0]);
    for (p, name, col) in [(path.first(), "start", green), (path.last(), "end", red)] {
        if let Some(&p) = p {
            c.draw_series(std::iter::once(Circle::new(p, 5, col.filled())))
                .map_err(plot_err)?
                .label(name)
                .legend(move |(x, y)| Circle::new((x + 10, y), 5, col.filled()));
        }
    }
    c.draw_series(std::iter::once(Circle::new(
        desired,
        9,
        BLACK.stroke_width(2),
    )))
    .map_err(plot_err)?
    .label("desired")
    .legend(|(x, y)| Circle::new((x + 10, y), 6, BLACK.stroke_width(2)));
    c.configure_series_labels()
        .background_style(WHITE.mix(0.8))
        .border_style(BLACK)
        .position(SeriesLabelPosition::UpperRight)
        .draw()
        .map_err(plot_err)?;
    root.present().map_err(plot_err)?;
    Ok(())
}

/// Colour of a tracked feature.
pub const TRACKED: image::Rgb<u8> = image::Rgb([0, 200, 0]);
/// Colour of a lost feature.
pub const LOST: image::Rgb<u8> = image::Rgb([230, 0, 0]);
/// Colour of a desired feature.
pub const DESIRED: image::Rgb<u8> = image::Rgb([40, 90, 255]);
/// Half-size of a feature's cross and box marks (px).
pub const MARK_HALF: i64 = 8;
/// Radius of a desired feature's circle (px).
pub const DESIRED_RADIUS: f64 = 10.0;

/// A grey camera frame in colour with the tracked features as crosses in boxes (green, red if
/// lost) and the desired features as blue circles. `tracked` is `(u, v, ok)`; `ok = false`
/// means the tracker lost the feature. Marks partly outside the frame are clipped.
pub fn overlay(
    frame: &GreyImage,
    tracked: &[(f64, f64, bool)],
    desired: &[Vector2<f64>],
) -> image::RgbImage {
    let g = frame.to_gray();
    let mut img = image::RgbImage::from_fn(g.width(), g.height(), |x, y| {
        let p = g.get_pixel(x, y).0[0];
        image::Rgb([p, p, p])
    });
    for d in desired {
        circle(&mut img, d.x, d.y, DESIRED_RADIUS, DESIRED);
    }
    for &(u, v, ok) in tracked {
        let col = if ok { TRACKED } else { LOST };
        if !(u.is_finite() && v.is_finite()) {
            continue;
        }
        let (cu, cv) = (u.round() as i64, v.round() as i64);
        let h = MARK_HALF;
        for d in -h..=h {
            put(&mut img, cu + d, cv, col);
            put(&mut img, cu, cv + d, col);
            put(&mut img, cu + d, cv - h, col);
            put(&mut img, cu + d, cv + h, col);
            put(&mut img, cu - h, cv + d, col);
            put(&mut img, cu + h, cv + d, col);
        }
    }
    img
}

fn put(img: &mut image::RgbImage, u: i64, v: i64, col: image::Rgb<u8>) {
    if u >= 0 && v >= 0 && (u as u32) < img.width() && (v as u32) < img.height() {
        img.put_pixel(u as u32, v as u32, col);
    }
}

/// A one-pixel circle outline, sampled finely enough that it has no gaps.
fn circle(img: &mut image::RgbImage, cu: f64, cv: f64, radius: f64, col: image::Rgb<u8>) {
    if !(cu.is_finite() && cv.is_finite()) {
        return;
    }
    let n = (8.0 * radius).ceil().max(8.0) as usize;
    for k in 0..n {
        let a = std::f64::consts::TAU * k as f64 / n as f64;
        let (u, v) = (cu + radius * a.cos(), cv + radius * a.sin());
        put(img, u.round() as i64, v.round() as i64, col);
    }
}

/// Largest frame an [`Animation`] stores (px); frames are scaled down to fit.
pub const ANIMATION_SIZE: (u32, u32) = (320, 240);
/// Most frames an [`Animation`] holds (at 320x240 RGB, about 69 MB).
pub const ANIMATION_MAX_FRAMES: usize = 300;

/// Overlaid frames of a run collected into an animated GIF. Keeps every `every`-th pushed frame,
/// scaled down to fit [`ANIMATION_SIZE`]; when [`ANIMATION_MAX_FRAMES`] are held it drops every
/// other one and doubles `every`, so memory stays bounded and the GIF still covers the whole run.
#[derive(Debug, Clone)]
pub struct Animation {
    every: usize,
    pushed: usize,
    delay_ms: u32,
    frames: Vec<image::RgbImage>,
}

impl Animation {
    /// Keeps every `every`-th frame (0 counts as 1); plays at 100 ms per kept frame.
    pub fn new(every: usize) -> Animation {
        Animation {
            every: every.max(1),
            pushed: 0,
            delay_ms: 100,
            frames: Vec::new(),
        }
    }

    /// Sets the playback time per kept frame (ms, at least 10: GIF counts hundredths).
    pub fn with_delay_ms(mut self, ms: u32) -> Animation {
        self.delay_ms = ms.max(10);
        self
    }

    /// Offers a frame; only every `every`-th is kept.
    pub fn push(&mut self, frame: &image::RgbImage) {
        let keep = self.pushed.is_multiple_of(self.every);
        self.pushed += 1;
        if !keep {
            return;
        }
        if self.frames.len() >= ANIMATION_MAX_FRAMES {
            let mut i = 0;
            self.frames.retain(|_| {
                i += 1;
                i % 2 == 1
            });
            self.every *= 2;
            if !(self.pushed - 1).is_multiple_of(self.every) {
                return;
            }
        }
        let (w, h) = (frame.width().max(1), frame.height().max(1));
        let s = (f64::from(ANIMATION_SIZE.0) / f64::from(w))
            .min(f64::from(ANIMATION_SIZE.1) / f64::from(h))
            .min(1.0);
        let (nw, nh) = (
            ((f64::from(w) * s).round() as u32).max(1),
            ((f64::from(h) * s).round() as u32).max(1),
        );
        let small = if (nw, nh) == (frame.width(), frame.height()) {
            frame.clone()
        } else {
            image::imageops::resize(frame, nw, nh, image::imageops::FilterType::Triangle)
        };
        self.frames.push(small);
    }

    /// Frames held.
    pub fn len(&self) -> usize {
        self.frames.len()
    }

    /// No frames held.
    pub fn is_empty(&self) -> bool {
        self.frames.is_empty()
    }

    /// Writes the animated GIF (looping). Errors name the file.
    pub fn write(&self, path: &Path) -> anyhow::Result<()> {
        use image::codecs::gif::{GifEncoder, Repeat};
        anyhow::ensure!(
            !self.frames.is_empty(),
            "no frames to write to {}",
            path.display()
        );
        let file = std::fs::File::create(path)
            .with_context(|| format!("cannot create {}", path.display()))?;
        // Speed 10 of 1..30: NeuQuant quantisation at speed 1 takes seconds per frame.
        let mut enc = GifEncoder::new_with_speed(std::io::BufWriter::new(file), 10);
        enc.set_repeat(Repeat::Infinite)
            .with_context(|| format!("cannot write {}", path.display()))?;
        let delay = image::Delay::from_numer_denom_ms(self.delay_ms, 1);
        for f in &self.frames {
            let rgba = image::DynamicImage::ImageRgb8(f.clone()).into_rgba8();
            enc.encode_frame(image::Frame::from_parts(rgba, 0, 0, delay))
                .with_context(|| format!("cannot write {}", path.display()))?;
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sim::runner::TraceSample;
    use crate::sim::Summary;

    /// Four features converging on a square from a rotated, larger square; the run ends in a
    /// controlled stop after 1.5 s. The camera moves along a helix.
    fn synthetic(stop: bool) -> SimResult {
        let desired: Vec<Vector2<f64>> = [(-1.0, -1.0), (1.0, -1.0), (1.0, 1.0), (-1.0, 1.0)]
            .iter()
            .map(|&(x, y)| Vector2::new(320.0 + 60.0 * x, 240.0 + 60.0 * y))
            .collect();
        let q_desired = [0.1, -0.4, 0.3, 0.0, 0.5, -0.2];
        let n = 100;
        let trace = (0..n)
            .map(|i| {
                let t = i as f64 * 0.02;
                let a = (-2.0 * t).exp();
                let features: Vec<[f64; 2]> = desired
                    .iter()
                    .map(|d| {
                        let (x, y) = (d.x - 320.0, d.y - 240.0);
                        let (c, s) = ((0.8 * a).cos(), (0.8 * a).sin());
                        let k = 1.0 + a;
                        [320.0 + k * (c * x - s * y), 240.0 + k * (s * x + c * y)]
                    })
                    .collect();
                let error_px = features
                    .iter()
                    .zip(&desired)
                    .map(|(f, d)| ((f[0] - d.x).powi(2) + (f[1] - d.y).powi(2)).sqrt())
                    .sum::<f64>()
                    / 4.0;
                let mut q = q_desired;
                for (j, qj) in q.iter_mut().enumerate() {
                    *qj += a * 0.1 * (j as f64 + 1.0);
                }
                TraceSample {
                    t,
                    error_px,
                    features,
                    q,
                    camera_xyz: [
                        0.5 + 0.1 * a * (5.0 * t).cos(),
                        0.1 * a * (5.0 * t).sin(),
                        0.6 + 0.2 * a,
                    ],
                    stopped: stop && t >= 1.5,
                    adaptation: None,
                }
            })
            .collect();
        SimResult {
            summary: Summary {
                scenario: "synthetic-helix".into(),
                controller: "robust".into(),
                converged: !stop,
                settling_time_s: Some(1.2),
                final_feature_error_px: 0.1,
                mean_feature_error_px: 5.0,
                rms_feature_error_px: 7.0,
                initial_feature_error_px: 100.0,
                features_lost: stop,
                lost_at_s: stop.then_some(1.5),
                final_pose_error_cm: 0.1,
                final_rotation_error_deg: 0.1,
                wrong_pose: false,
                max_torque_nm: 10.0,
                sim_time_s: 2.0,
                wall_time_s: 0.1,
                ..Default::default()
            },
            trace,
            desired_px: desired,
            q_desired,
            desired_camera_xyz: [0.5, 0.0, 0.6],
        }
    }

    fn non_white(img: &image::RgbImage) -> usize {
        img.pixels().filter(|p| p.0 != [255, 255, 255]).count()
    }

    #[test]
    fn run_plots_are_written_as_png_and_svg_with_titles() {
        let dir = tempfile::tempdir().unwrap();
        let r = synthetic(true);
        let paths = write_run_plots(&r, dir.path()).unwrap();
        let expected = [
            ("image_paths", (700, 560)),
            ("feature_error", (800, 450)),
            ("joint_errors", (800, 450)),
            ("camera_path", (700, 600)),
        ];
        assert_eq!(paths.len(), 2 * expected.len());
        for (stem, (w, h)) in expected {
            let png = dir.path().join(format!("{stem}.png"));
            let svg = dir.path().join(format!("{stem}.svg"));
            assert!(
                paths.contains(&png) && paths.contains(&svg),
                "{stem} not returned"
            );
            let img = image::open(&png).unwrap().into_rgb8();
            assert_eq!(img.dimensions(), (w, h), "{stem}.png size");
            // Axes, text and curves: well over a few per cent of the pixels are drawn.
            let drawn = non_white(&img);
            assert!(
                drawn > (w * h / 50) as usize,
                "{stem}.png nearly blank: {drawn} px"
            );
            let text = std::fs::read_to_string(&svg).unwrap();
            assert!(text.starts_with("<svg"), "{stem}.svg is not SVG");
            assert!(
                text.contains("synthetic-helix / robust"),
                "{stem}.svg lacks the title"
            );
        }
        let err = std::fs::read_to_string(dir.path().join("feature_error.svg")).unwrap();
        assert!(err.contains("controlled stop at 1.50 s"), "stop not marked");
        assert!(err.contains("settled at 1.20 s"));
        let joints = std::fs::read_to_string(dir.path().join("joint_errors.svg")).unwrap();
        for j in 1..=6 {
            assert!(
                joints.contains(&format!(">q{j}<")) || joints.contains(&format!("q{j}\n")),
                "q{j} legend"
            );
        }
    }

    #[test]
    fn text_is_rasterised_into_the_png() {
        // With the font missing, plotters' bitmap backend would draw no glyphs: compare the
        // caption strip of the error plot with and without a title.
        let dir = tempfile::tempdir().unwrap();
        let mut r = synthetic(false);
        write_run_plots(&r, dir.path()).unwrap();
        let with = image::open(dir.path().join("feature_error.png"))
            .unwrap()
            .into_rgb8();
        r.summary.scenario = String::new();
        r.summary.controller = String::new();
        write_run_plots(&r, dir.path()).unwrap();
        let without = image::open(dir.path().join("feature_error.png"))
            .unwrap()
            .into_rgb8();
        let strip = |img: &image::RgbImage| {
            (0..800)
                .flat_map(|x| (0..35).map(move |y| (x, y)))
                .filter(|&(x, y)| img.get_pixel(x, y).0 != [255, 255, 255])
                .count()
        };
        assert!(
            strip(&with) > strip(&without) + 200,
            "{} vs {}",
            strip(&with),
            strip(&without)
        );
    }

    #[test]
    fn image_paths_end_at_the_desired_features_with_v_down() {
        let dir = tempfile::tempdir().unwrap();
        let r = synthetic(false);
        write_run_plots(&r, dir.path()).unwrap();
        let img = image::open(dir.path().join("image_paths.png"))
            .unwrap()
            .into_rgb8();
        // Plot area: margin 15 + label area 50 on the left, caption on top; find where the
        // desired feature (260, 180) (top-left in the image) lands: it must be in the upper
        // left quadrant of the picture, so v is drawn downwards.
        let col = Palette99::pick(0).to_rgba();
        let rgb = [col.0, col.1, col.2];
        let hits: Vec<(u32, u32)> = img
            .enumerate_pixels()
            .filter(|(_, _, p)| p.0 == rgb)
            .map(|(x, y, _)| (x, y))
            .collect();
        assert!(!hits.is_empty(), "feature 0 not drawn");
        let (mx, my) = hits
            .iter()
            .fold((0u64, 0u64), |(a, b), &(x, y)| (a + x as u64, b + y as u64));
        let (mx, my) = (mx / hits.len() as u64, my / hits.len() as u64);
        assert!(mx < 350 && my < 280, "feature 0 centre at ({mx}, {my})");
    }

    #[test]
    fn no_trace_is_a_clear_error() {
        let dir = tempfile::tempdir().unwrap();
        let mut r = synthetic(false);
        r.trace.clear();
        let e = write_run_plots(&r, dir.path()).unwrap_err().to_string();
        assert!(
            e.contains("no trace") && e.contains("synthetic-helix"),
            "{e}"
        );
        let e = write_run_plots(&synthetic(false), &dir.path().join("missing")).unwrap_err();
        assert!(format!("{e:#}").contains("missing"), "{e:#}");
    }

    #[test]
    fn overlay_marks_features_and_desired_in_their_colours() {
        let frame = GreyImage::new(64, 48, 128.0);
        let tracked = [(20.0, 20.0, true), (45.0, 30.0, false), (-100.0, 5.0, true)];
        let desired = [Vector2::new(30.0, 24.0)];
        let img = overlay(&frame, &tracked, &desired);
        assert_eq!(img.dimensions(), (64, 48));
        assert_eq!(*img.get_pixel(20, 20), TRACKED);
        assert_eq!(
            *img.get_pixel(20 + MARK_HALF as u32, 20 + 3),
            TRACKED,
            "box edge"
        );
        assert_eq!(*img.get_pixel(45, 30), LOST);
        assert_eq!(*img.get_pixel(30 + DESIRED_RADIUS as u32, 24), DESIRED);
        assert_eq!(*img.get_pixel(30, 24 - DESIRED_RADIUS as u32), DESIRED);
        // The frame shows through elsewhere.
        assert_eq!(img.get_pixel(30, 24).0, [128, 128, 128]);
        assert_eq!(img.get_pixel(2, 45).0, [128, 128, 128]);
    }

    #[test]
    fn animation_keeps_every_kth_frame_and_writes_a_gif() {
        use image::AnimationDecoder;
        let dir = tempfile::tempdir().unwrap();
        let mut a = Animation::new(3).with_delay_ms(50);
        for i in 0..10u8 {
            a.push(&image::RgbImage::from_pixel(
                640,
                480,
                image::Rgb([i * 20, 0, 0]),
            ));
        }
        // Frames 0, 3, 6, 9.
        assert_eq!(a.len(), 4);
        let path = dir.path().join("run.gif");
        a.write(&path).unwrap();
        let dec = image::codecs::gif::GifDecoder::new(std::io::BufReader::new(
            std::fs::File::open(&path).unwrap(),
        ))
        .unwrap();
        let frames = dec.into_frames().collect_frames().unwrap();
        assert_eq!(frames.len(), 4);
        assert_eq!(frames[0].buffer().dimensions(), ANIMATION_SIZE);
        assert_eq!(frames[0].delay().numer_denom_ms(), (50, 1));
        // The last kept frame is the one pushed 10th (red 180), scaled but not recoloured much.
        let p = frames[3].buffer().get_pixel(100, 100).0;
        assert!((i32::from(p[0]) - 180).abs() < 12 && p[1] < 12, "{p:?}");
        assert!(Animation::new(1).write(&path).is_err());
    }

    #[test]
    fn animation_memory_is_bounded_and_covers_the_run() {
        let mut a = Animation::new(1);
        let f = image::RgbImage::new(8, 6);
        for _ in 0..(4 * ANIMATION_MAX_FRAMES) {
            a.push(&f);
        }
        assert!(a.len() <= ANIMATION_MAX_FRAMES && a.len() >= ANIMATION_MAX_FRAMES / 2);
        // Small frames are not scaled up.
        assert_eq!(a.frames[0].dimensions(), (8, 6));
    }
}
