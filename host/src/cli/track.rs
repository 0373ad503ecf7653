//! `vservo track`: track features through a sequence of frames with the AIS tracker.

/// Arguments of `vservo track`.
#[derive(Debug, clap::Args)]
pub struct Args {}

/// Runs `vservo track`.
pub fn run(_args: Args) -> anyhow::Result<()> {
    Err(super::not_yet("track", 6))
}
