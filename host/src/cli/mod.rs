//! One module per `vservo` subcommand. Each parses its own arguments and calls the library; no
//! algorithm lives here.

pub mod board_config;
pub mod bus;
pub mod calibrate;
pub mod mock_bus;
pub mod robot;
pub mod servo;
pub mod sim;
pub mod station;
pub mod sweep;
pub mod track;
