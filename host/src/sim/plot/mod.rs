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

mod figures;
mod overlay;
#[cfg(test)]
mod tests;

use figures::*;
pub use overlay::*;

/// Image size the feature-path figure shows: the reference camera's 640x480 (docs/reference.md §1).
pub const IMAGE_SIZE: (f64, f64) = (640.0, 480.0);
/// The embedded font (DejaVu Sans, Bitstream Vera licence: assets/fonts/LICENSE-DejaVu.txt).
static FONT: &[u8] = include_bytes!("../../../assets/fonts/DejaVuSans.ttf");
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
