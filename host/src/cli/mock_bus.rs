//! `vservo mock-bus`: serve simulated joint boards to other programs.

/// Arguments of `vservo mock-bus`.
#[derive(Debug, clap::Args)]
pub struct Args {}

/// Runs `vservo mock-bus`.
pub fn run(_args: Args) -> anyhow::Result<()> {
    Err(super::not_yet("mock-bus", 4))
}
