//! Vision: grey images and their primitives, the AIS feature tracker (docs/reference.md §4) and
//! camera calibration (§3).
//!
//! - [`image`]: the grey image type, PNG/PGM input and output, bilinear sampling;
//!   [`frames`]: which files make up a frame sequence; [`rect`]: rectangles of pixels;
//! - [`integral`]: summed-area tables for O(1) window statistics;
//! - [`similarity`]: zero-mean NCC, SSD, 15-bin histograms (Bhattacharyya, Hellinger);
//! - [`features`]: Gaussian smoothing, Sobel gradients, Harris corners, sub-pixel refinement;
//! - [`ais`]: the artificial-immune-system tracker [3.22-3.30], with [`contour`] for the
//!   contour representation and [`align`] for its drift correction;
//! - [`calib`]: DLT, K/R/t decomposition, Levenberg-Marquardt, Zhang's planar calibration;
//! - [`synth`]: rendered test frames (moving textured targets, checkerboards) for tests,
//!   benchmarks and the `vservo track` reproduction command; not used by the tracker itself.
//!
//! Convention (stated once): pixel (u, v) = (column, row), origin at the centre of the
//! top-left pixel, v pointing down.

pub mod ais;
pub mod align;
pub mod calib;
pub mod contour;
pub mod features;
pub mod frames;
pub mod image;
pub mod integral;
pub mod rect;
pub mod similarity;
pub mod synth;

pub use ais::{AisTracker, AisTrackerConfig, FeatureState, Representation};
pub use image::GreyImage;
pub use rect::PixelRect;

use std::path::PathBuf;

/// Everything that can go wrong in the vision module, each naming the file or feature at fault.
#[derive(Debug, thiserror::Error)]
pub enum VisionError {
    /// An image could not be read, decoded or written.
    #[error("image {}: {reason}", path.display())]
    Image {
        /// The file.
        path: PathBuf,
        /// What went wrong.
        reason: String,
    },
    /// A feature's window does not fit in the frame.
    #[error("feature {index} at ({u:.1}, {v:.1}): its {size}x{size} window is outside the {width}x{height} frame")]
    WindowOutside {
        /// Feature number (from 0).
        index: usize,
        /// Requested column.
        u: f32,
        /// Requested row.
        v: f32,
        /// Window side.
        size: usize,
        /// Frame width.
        width: usize,
        /// Frame height.
        height: usize,
    },
    /// A frame's size differs from the first frame's.
    #[error("frame is {got_w}x{got_h} but the tracker was started on {want_w}x{want_h} frames")]
    FrameSize {
        /// Width of the offending frame.
        got_w: usize,
        /// Height of the offending frame.
        got_h: usize,
        /// Width of the first frame.
        want_w: usize,
        /// Height of the first frame.
        want_h: usize,
    },
    /// A configuration value is unusable.
    #[error("invalid tracker configuration: {0}")]
    Config(String),
    /// Calibration input is insufficient or degenerate.
    #[error("calibration: {0}")]
    Calibration(String),
}
