//! Camera sources behind one trait: a V4L2 camera, a directory of frames replayed at
//! a rate, and the simulator's renderer driven by the arm's measured joint positions; and a
//! covered lens over any of them ([`cover`]), to rehearse losing the view.
//!
//! The servo loop runs the source in its own capture thread and hands frames to the tracker
//! through a bounded queue, so a source may block in [`CameraSource::grab`] until its next frame.

pub mod cover;
pub mod open;
pub mod render;
pub mod replay;
pub mod stall;
#[cfg(target_os = "linux")]
pub mod v4l2;

pub use open::open_configured;
pub use replay::ReplayCamera;
#[cfg(target_os = "linux")]
pub use v4l2::{V4l2Camera, V4l2Settings};

use crate::vision::GreyImage;
use std::time::Instant;

/// One captured frame.
#[derive(Debug, Clone)]
pub struct Frame {
    /// The grey image.
    pub image: GreyImage,
    /// When the exposure happened (or the best estimate: the driver's timestamp, or the time
    /// `grab` returned minus nothing if the source cannot tell).
    pub captured: Instant,
    /// Frame number from the source, from 0.
    pub index: u64,
}

/// Why a source gave no frame.
#[derive(Debug, thiserror::Error)]
pub enum CameraError {
    /// The source has no more frames (a replay ran out).
    #[error("{source_name}: end of frames")]
    Exhausted {
        /// The source.
        source_name: String,
    },
    /// Opening, configuring or reading the device or file failed.
    #[error("{source_name}: {reason}")]
    Failed {
        /// The source (device path, file name).
        source_name: String,
        /// What went wrong.
        reason: String,
    },
}

/// A source of grey frames.
pub trait CameraSource: Send {
    /// A name for messages and the run log (device path, directory, "render").
    fn name(&self) -> String;
    /// Frame size (width, height) in pixels; every frame has this size.
    fn size(&self) -> (u32, u32);
    /// Nominal frame rate (Hz).
    fn rate_hz(&self) -> f64;
    /// Blocks until the next frame and returns it.
    fn grab(&mut self) -> Result<Frame, CameraError>;
}
