//! `vservo sim`: closed-loop visual-servo simulation.

/// Arguments of `vservo sim`.
#[derive(Debug, clap::Args)]
pub struct Args {}

/// Runs `vservo sim`.
pub fn run(_args: Args) -> anyhow::Result<()> {
    Err(super::not_yet("sim", 7))
}
