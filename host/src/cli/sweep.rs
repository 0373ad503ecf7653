//! `vservo sweep`: the reference's parameter sweeps as tables and plots.

/// Arguments of `vservo sweep`.
#[derive(Debug, clap::Args)]
pub struct Args {}

/// Runs `vservo sweep`.
pub fn run(_args: Args) -> anyhow::Result<()> {
    Err(super::not_yet("sweep", 7))
}
