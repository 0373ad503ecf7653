//! The arm configuration file (`arm.toml`): the bus, the joints (addresses, encoders, gears,
//! limits, drive scale), the camera and its mounting, the controller and the safety limits.
//! Examples: `configs/puma560.toml`, `configs/puma560-legacy.toml`, `configs/bench-one-motor.toml`.
//!
//! Joint convention (stated once): with `sign` s, gear ratio G (motor turns per joint turn,
//! positive), N encoder counts per motor revolution and home offset q0 (the joint angle at
//! which the encoder reads 0),
//!
//!   q = q0 + s * 2 pi * counts / (N G),      duty = s * volts / volts_per_duty.
//!
//! `sign` is -1 when positive duty and rising counts turn the joint negative. With q0 = 0 and
//! s * G equal to the simulator's signed gear, the conversion is the simulator's
//! (`robot::Drives::encoder_counts`), which the tests check.

use std::f64::consts::TAU;
use std::path::{Path, PathBuf};

use nalgebra::{Isometry3, Translation3, UnitQuaternion};
use serde::{Deserialize, Serialize};

use super::toml_file::{read, ConfigError, TomlDoc};
use crate::bus::{MockProtocol, PortSpec};
use crate::control::Kind;
use crate::robot::camera::Intrinsics;
use crate::vision::calib::Distortion;

mod bus;
mod camera;
mod controller;
mod defaults;
mod joints;
mod safety;
mod validate;

pub use bus::*;
pub use camera::*;
pub use controller::*;
pub use joints::*;
pub use safety::*;

/// The whole arm configuration.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ArmConfig {
    /// The joint bus.
    pub bus: BusConfig,
    /// The joints, in kinematic order (joint 1 first); 1..=6 of them.
    #[serde(rename = "joint")]
    pub joints: Vec<JointConfig>,
    /// The camera.
    pub camera: CameraConfig,
    /// Where the camera sits on the tool flange.
    #[serde(default)]
    pub tool_to_camera: ToolToCamera,
    /// Which control law, how fast.
    #[serde(default)]
    pub controller: ControllerConfig,
    /// When to stop.
    #[serde(default)]
    pub safety: SafetyConfig,
    /// `[simulated_arm]`, for `port = "mock"` only: the simulated boards drive a simulated
    /// PUMA 560 (its dynamics, gravity, friction, drives and brakes, RK4 at 1 kHz) instead of
    /// their bare motors, and it differs from the nominal model every controller is built on
    /// as this table says (payload, mass, friction and motor errors: the keys of a scenario's
    /// `[plant]`). The joints must then be the PUMA's: six of them, `sign` x `gear_ratio` its
    /// gears, its 24 V bridges. Absent: the boards' bare motors.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub simulated_arm: Option<crate::robot::perturbed::PlantError>,
}

impl ArmConfig {
    /// Reads and checks `path`. Every error names the file, the key and the line.
    pub fn load(path: &Path) -> Result<ArmConfig, ConfigError> {
        let text = read(path)?;
        let doc = TomlDoc::new(path, &text);
        let mut cfg: ArmConfig = doc.parse()?;
        cfg.resolve_paths(path.parent().unwrap_or(Path::new("")));
        cfg.camera.read_intrinsics_once();
        cfg.validate(&doc)?;
        Ok(cfg)
    }

    /// Makes the relative file names (`camera.frames`, `camera.intrinsics_file`) relative to
    /// `dir`, the config file's directory ([`ArmConfig::load`] does this).
    pub fn resolve_paths(&mut self, dir: &Path) {
        if let Some(file) = &self.camera.intrinsics_file {
            if file.is_relative() {
                self.camera.intrinsics_file = Some(dir.join(file));
            }
        }
        if let Some(frames) = &self.camera.frames {
            if Path::new(frames).is_relative() {
                self.camera.frames = Some(dir.join(frames).to_string_lossy().into_owned());
            }
        }
    }

    /// Parses TOML text as if read from `path` (for tests and embedded defaults); relative
    /// paths stay as written.
    pub fn from_toml(path: &Path, text: &str) -> Result<ArmConfig, ConfigError> {
        let doc = TomlDoc::new(path, text);
        let cfg: ArmConfig = doc.parse()?;
        cfg.validate(&doc)?;
        Ok(cfg)
    }

    /// Joint angles (rad) from encoder counts, joint by joint.
    pub fn counts_to_rad(&self, counts: &[i64]) -> Vec<f64> {
        self.joints
            .iter()
            .zip(counts)
            .map(|(j, &c)| j.counts_to_rad(c))
            .collect()
    }

    /// Encoder counts for joint angles (rad), joint by joint.
    pub fn rad_to_counts(&self, q: &[f64]) -> Vec<i64> {
        self.joints
            .iter()
            .zip(q)
            .map(|(j, &q)| j.rad_to_counts(q))
            .collect()
    }

    /// The drives the joint controllers assume ([5.3] with the PUMA's motor constants), with
    /// each joint's `armature_kg_m2` where the configuration gives one (and none at all, so
    /// nothing bounds the gains, with `gain_bound = false`).
    pub fn drives(&self, robot: &crate::robot::Robot) -> crate::robot::Drives {
        let mut d = crate::robot::Drives::puma(robot);
        for (i, j) in self.joints.iter().enumerate().take(6) {
            if let Some(jm) = j.armature_kg_m2 {
                d.armature[i] = jm * j.gear_ratio * j.gear_ratio;
            }
        }
        if !self.controller.gain_bound {
            d.armature = nalgebra::Vector6::zeros();
        }
        d
    }

    /// The first joint of `q` (rad) outside its soft limits.
    pub fn check_limits(&self, q: &[f64]) -> Result<(), LimitError> {
        for (i, (j, &q)) in self.joints.iter().zip(q).enumerate() {
            let (lo, hi) = j.limits_rad();
            if !(lo..=hi).contains(&q) {
                return Err(LimitError {
                    index: i + 1,
                    name: j.name.clone(),
                    q_deg: q.to_degrees(),
                    lo_deg: j.limits_deg[0],
                    hi_deg: j.limits_deg[1],
                });
            }
        }
        Ok(())
    }
}
