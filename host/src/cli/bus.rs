//! `vservo bus`: talk to joint boards on a bus (scan, read, duty, zero, estop, watch).

/// Arguments of `vservo bus`.
#[derive(Debug, clap::Args)]
pub struct Args {}

/// Runs `vservo bus`.
pub fn run(_args: Args) -> anyhow::Result<()> {
    Err(super::not_yet("bus", 4))
}
