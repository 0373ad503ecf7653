//! `vservo servo`: the live servo loop on a real arm and camera (teach, run, jog, play).

/// Arguments of `vservo servo`.
#[derive(Debug, clap::Args)]
pub struct Args {}

/// Runs `vservo servo`.
pub fn run(_args: Args) -> anyhow::Result<()> {
    Err(super::not_yet("servo", 9))
}
