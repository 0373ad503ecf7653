//! `vservo calibrate`: camera calibration (DLT from correspondences, or checkerboard).

/// Arguments of `vservo calibrate`.
#[derive(Debug, clap::Args)]
pub struct Args {}

/// Runs `vservo calibrate`.
pub fn run(_args: Args) -> anyhow::Result<()> {
    Err(super::not_yet("calibrate", 6))
}
