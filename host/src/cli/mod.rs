//! One module per `vservo` subcommand. Each parses its own arguments and calls the library; no
//! algorithm lives here.

pub mod bus;
pub mod calibrate;
pub mod mock_bus;
pub mod robot;
pub mod servo;
pub mod sim;
pub mod sweep;
pub mod track;

/// The error a subcommand returns while the issue that implements it has not landed. It is an
/// error (non-zero exit), never made-up output.
pub fn not_yet(what: &str, issue: u32) -> anyhow::Error {
    anyhow::anyhow!("`vservo {what}` is not implemented yet (issue #{issue}); nothing was done")
}
