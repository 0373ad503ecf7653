//! `vservo robot`: evaluate the PUMA 560 model (fkine, jacob0, rne).

/// Arguments of `vservo robot`.
#[derive(Debug, clap::Args)]
pub struct Args {}

/// Runs `vservo robot`.
pub fn run(_args: Args) -> anyhow::Result<()> {
    Err(super::not_yet("robot", 7))
}
