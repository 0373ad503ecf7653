//! `vservo`: the host side of the visual-servo control stack.
//!
//! Dependencies point one way (docs/architecture.md):
//! - [`bus`] knows bytes and boards (transports, v2 and legacy clients, mock bus), not images
//!   or control laws;
//! - [`vision`] works on any grey frames (image primitives, AIS tracker, calibration) and knows
//!   nothing of control, the bus or the simulator;
//! - [`robot`] is the PUMA 560 model (kinematics, dynamics, motors, camera on the tool);
//! - [`control`] uses [`robot`], takes features and joint states in and gives torques or volts
//!   out, the same on the real arm and in [`sim`];
//! - [`sim`] composes all of them; the CLI (`main.rs`, [`cli`]) sits on top and holds no
//!   algorithm.

pub mod camera;
pub mod cli;
pub mod config;
pub mod control;
pub mod render;
pub mod robot;
pub mod servo;
pub mod sim;
pub mod station;
pub use vservo_bus as bus;
pub use vservo_vision as vision;
