//! Robot model: PUMA 560 kinematics and dynamics (standard DH, docs/reference.md §1),
//! motors and H-bridges, the simulated arm, and the camera on the tool (docs/reference.md §1, §5, §6).
//!
//! Conventions, stated once: SI units; base frame z up, gravity (0, 0, -9.81); standard DH
//! (frame i on link i, joint i about z_{i-1}); Jacobian rows are (linear; angular) velocity;
//! the camera frame has z along the optical axis, x to the right and y down the image, so that
//! pixel u grows with x and v with y.

pub mod camera;
pub mod dynamics;
pub mod kinematics;
pub mod motor;
pub mod perturbed;
pub mod plant;
pub mod puma560;
pub mod regressor;

pub use dynamics::{accel, coriolis, gravload, inertia, rne};
pub use kinematics::{fkine, ikine, jacob0, jacobe, Frames};
pub use motor::Drives;
pub use plant::{Arm, Drive, JointState};
pub use puma560::{Link, Robot, QN, QR, QZ};
pub use regressor::{regressor, theta_nominal, Regressor, Theta, N_PARAMS};
