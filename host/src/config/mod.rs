//! Configuration files of the live system: the arm (`arm.toml`), the taught goal
//! (`goal.toml`) and the joint path of `vservo servo play`. Errors name the file, the key and the
//! line.
//!
//! - [`arm`]: bus, joints (encoder and gear conversions, limits), camera, controller, safety;
//! - [`goal`]: the desired features and tracker settings saved by `vservo servo teach`;
//! - [`path`]: timed joint poses, linearly interpolated;
//! - [`toml_file`]: locating TOML errors (file, line, column, key path).

pub mod arm;
pub mod goal;
pub mod path;
pub mod toml_file;

#[cfg(test)]
mod arm_tests;

pub use arm::{ArmConfig, CameraKind, JointConfig, LimitError, Protocol};
pub use goal::Goal;
pub use path::JointPath;
pub use toml_file::ConfigError;
