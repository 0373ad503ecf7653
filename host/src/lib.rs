//! `vservo`: the host side of the visual-servo control stack.
//!
//! Dependencies point one way (docs/architecture.md). Three of the layers are crates of their
//! own, so the compiler holds their direction, and are re-exported here:
//! - [`bus`] (`vservo-bus`) knows bytes and boards (transports, v2 and legacy clients, mock
//!   bus), not images or control laws;
//! - [`vision`] (`vservo-vision`) works on any grey frames (image primitives, AIS tracker,
//!   calibration) and knows nothing of control, the bus or the simulator;
//! - [`robot`] and [`control`] (`vservo-model`): the PUMA 560 model, and the laws that take
//!   features and joint states in and give torques or volts out, the same on the real arm and
//!   in [`sim`].
//!
//! This crate is the application on top: the camera sources, the renderer, the scenarios and
//! the simulated world they describe ([`scenario`]), the configuration files, the servo loop
//! and the operator's commands ([`servo`]), the simulator's studies ([`sim`]), the station; the
//! CLI (`main.rs`, [`cli`]) sits on top and holds no algorithm. Inside this crate the modules'
//! direction is held by a test (`layering_tests`), as docs/architecture.md describes.

pub mod camera;
pub mod cli;
pub mod config;
pub mod render;
pub mod scenario;
pub mod servo;
pub mod sim;
pub mod station;
pub use vservo_bus as bus;
pub use vservo_model::{control, robot};
pub use vservo_vision as vision;

#[cfg(test)]
mod layering_tests;
