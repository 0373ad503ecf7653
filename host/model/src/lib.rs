//! The arm's model and its control laws, with nothing of the bus, the camera drivers, images or
//! the simulator:
//! - [`robot`]: the PUMA 560 as data (named link parameters), its kinematics, rigid-body
//!   dynamics and regressor, motors and drives, and the camera on the tool;
//! - [`control`]: the visual-servo laws (robust adaptive, proportional, quasi-Newton), their
//!   joint servo and the controlled stop: features and joint states in, torques out, the same
//!   on the real arm and in simulation.
//!
//! Equation numbers in brackets, such as [4.31], are those of docs/reference.md.

pub mod control;
pub mod robot;
