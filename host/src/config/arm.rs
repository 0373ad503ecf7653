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

/// `[bus]`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BusConfig {
    /// A serial device (`/dev/ttyUSB0`), `tcp://HOST:PORT` (QEMU boards, `vservo mock-bus`) or
    /// `mock` (the in-process mock bus): whatever [`PortSpec::parse`] accepts.
    pub port: String,
    /// Baud rate.
    pub baud: u32,
    /// What the boards speak.
    pub protocol: Protocol,
    /// v2: the sync reply slot the boards use (µs; default: derived from the baud rate). Boards
    /// behind an emulator or a USB bridge need a long one (QEMU: 65000), so that a board never
    /// answers in its slot before the previous board's reply has reached it.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub sync_slot_us: Option<u16>,
    /// Latency the port adds to each exchange (ms), on top of the wire time, before a reply
    /// counts as missing (default: 20 ms for a serial port, 50 ms for TCP). A USB adapter with a
    /// long latency timer, or emulated boards on a loaded machine, need more.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub latency_ms: Option<f64>,
}

/// The joint boards' protocol.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Protocol {
    /// Bus protocol v2 (the new boards): joints have an `address`; duty in per mille.
    V2,
    /// The PIC byte protocol: joints have a `link`; PWM magnitude with 800 = full duty.
    Legacy,
}

impl Protocol {
    /// What a `mock` port simulates for this protocol.
    pub fn mock(self) -> MockProtocol {
        match self {
            Protocol::V2 => MockProtocol::V2,
            Protocol::Legacy => MockProtocol::Legacy,
        }
    }

    /// Duty command of full (100 %) drive: 1000 (v2, per mille), 800 (legacy: the PIC's
    /// Timer2 period, `joint_fw::board::LEGACY_PWM_FULL`; the PC clamps at 900, which
    /// saturates).
    pub fn duty_full_scale(self) -> i32 {
        match self {
            Protocol::V2 => 1000,
            Protocol::Legacy => 800,
        }
    }
}

/// One `[[joint]]`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct JointConfig {
    /// Name for messages ("waist", "J1").
    pub name: String,
    /// v2 board address (1..=15); required with protocol "v2".
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub address: Option<u8>,
    /// Legacy link number (1..=15); required with protocol "legacy".
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub link: Option<u8>,
    /// Encoder counts per motor revolution as the board counts them (after any quadrature
    /// multiplication: a 250-line encoder gives 1000 in x4 mode, 250 on one edge of A).
    pub counts_per_rev: u32,
    /// Gear ratio, motor turns per joint turn (positive; the direction is `sign`).
    pub gear_ratio: f64,
    /// +1, or -1 when positive duty and rising counts turn the joint negative.
    pub sign: i8,
    /// Soft joint limits [lo, hi] (deg).
    pub limits_deg: [f64; 2],
    /// Joint speed limit (deg/s).
    pub max_velocity_deg_s: f64,
    /// Volts at the motor per unit of duty command (supply / full-scale duty: 24 V / 1000 for
    /// the v2 boards, 24 V / 800 for the PIC boards).
    pub volts_per_duty: f64,
    /// Joint angle (deg) at which the encoder reads 0 (where the count is preset at homing).
    #[serde(default)]
    pub home_offset_deg: f64,
    /// Rotor inertia of the joint's motor (kg m^2, motor side). It bounds the damping the
    /// joint controllers apply at the control rate (`Drives::sampled_damping`). Unset: the PUMA
    /// 560's Jm of that joint.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub armature_kg_m2: Option<f64>,
    /// The joint has a power-off holding brake wired to its board's brake output (v2 boards):
    /// the board releases it only while it drives the joint, so every stop engages it. A
    /// description of the arm, not a switch: a joint without one sags under gravity once its
    /// drive lets go, and the run report says so.
    #[serde(default)]
    pub brake: bool,
}

impl JointConfig {
    /// The board's bus id: the v2 address or the legacy link.
    pub fn board_id(&self) -> u8 {
        self.address.or(self.link).unwrap_or(0)
    }

    /// Signed gear s G (the simulator's `Link::gear`).
    fn signed_gear(&self) -> f64 {
        f64::from(self.sign) * self.gear_ratio
    }

    /// Joint angle (rad) for an encoder count. Evaluated in the same order as
    /// `robot::Drives::angles_from_counts`, so that with home 0 the results are identical.
    pub fn counts_to_rad(&self, counts: i64) -> f64 {
        counts as f64 * TAU / (self.signed_gear() * f64::from(self.counts_per_rev))
            + self.home_offset_deg.to_radians()
    }

    /// The count an encoder reads at joint angle `q` (rad): rounded down, as a counter counts
    /// the edges passed (and as `robot::Drives::encoder_counts` does).
    pub fn rad_to_counts(&self, q: f64) -> i64 {
        ((q - self.home_offset_deg.to_radians())
            * self.signed_gear()
            * f64::from(self.counts_per_rev)
            / TAU)
            .floor() as i64
    }

    /// Joint velocity (rad/s) for a count rate (counts/s), e.g. a v2 board's estimate.
    pub fn counts_per_s_to_rad_s(&self, counts_per_s: f64) -> f64 {
        counts_per_s * TAU / (self.signed_gear() * f64::from(self.counts_per_rev))
    }

    /// Duty command for motor volts (joint-positive volts), rounded and clamped to the full
    /// scale `full` ([`Protocol::duty_full_scale`]).
    pub fn volts_to_duty(&self, volts: f64, full: i32) -> i32 {
        let d = (f64::from(self.sign) * volts / self.volts_per_duty).round();
        d.clamp(-f64::from(full), f64::from(full)) as i32
    }

    /// Limits (rad).
    pub fn limits_rad(&self) -> (f64, f64) {
        (
            self.limits_deg[0].to_radians(),
            self.limits_deg[1].to_radians(),
        )
    }
}

/// Which camera source.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum CameraKind {
    /// A V4L2 device (`device`).
    V4l2,
    /// Frames from disk (`frames`).
    Replay,
    /// The simulator's renderer driven by the measured joint angles.
    Render,
}

/// `[camera]`. Intrinsics are given inline (`fx`, `fy`, `u0`, `v0`, optional `skew`) or as
/// `intrinsics_file`, the JSON of `vservo calibrate --json` (relative to the config file).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CameraConfig {
    /// Source kind.
    pub source: CameraKind,
    /// V4L2 device path.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub device: Option<String>,
    /// Frame width (px).
    pub width: u32,
    /// Frame height (px).
    pub height: u32,
    /// Frame rate (Hz).
    pub rate_hz: f64,
    /// Replay: a directory of PNG/PGM frames or a glob (relative to the config file).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub frames: Option<String>,
    /// Replay: start over after the last frame.
    #[serde(default, rename = "loop")]
    pub loop_frames: bool,
    /// Render: the built-in scenario whose target the rendered camera sees (placed as in that
    /// scenario, in front of the PUMA), default `planar-translation`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub scene: Option<String>,
    /// Focal length along u (px).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub fx: Option<f64>,
    /// Focal length along v (px).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub fy: Option<f64>,
    /// Principal point u0 (px).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub u0: Option<f64>,
    /// Principal point v0 (px).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub v0: Option<f64>,
    /// Skew (px); the controllers' pinhole model assumes 0.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub skew: Option<f64>,
    /// JSON written by `vservo calibrate --json`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub intrinsics_file: Option<PathBuf>,
}

/// The fields of `vservo calibrate --json` that make the intrinsics (the rest is ignored).
/// `distortion` is absent or null in a DLT calibration, which does not model it.
#[derive(Debug, Deserialize)]
struct CalibrationJson {
    fx: f64,
    fy: f64,
    u0: f64,
    v0: f64,
    skew: f64,
    #[serde(default)]
    distortion: Option<Distortion>,
}

/// Intrinsics with the skew and the lens distortion the pinhole model of [`Intrinsics`]
/// leaves out.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CameraIntrinsics {
    /// fx, fy, u0, v0 and the image size.
    pub intrinsics: Intrinsics,
    /// Skew (px).
    pub skew: f64,
    /// Lens distortion from the intrinsics file (all zero when it has none or the intrinsics
    /// are inline).
    pub distortion: Distortion,
}

impl CameraConfig {
    /// The intrinsics, inline or read from `intrinsics_file` (a relative path is taken from
    /// the current directory; [`ArmConfig::load`] makes it relative to the config file).
    pub fn intrinsics(&self) -> Result<CameraIntrinsics, ConfigError> {
        let (fx, fy, u0, v0, skew, distortion) =
            match (&self.intrinsics_file, self.fx, self.fy, self.u0, self.v0) {
                (Some(file), ..) => {
                    let text = read(file)?;
                    let j: CalibrationJson = serde_json::from_str(&text).map_err(|e| {
                        ConfigError::io(
                            file,
                            format!("not the JSON of `vservo calibrate --json`: {e}"),
                        )
                    })?;
                    let d = j.distortion.unwrap_or_default();
                    (j.fx, j.fy, j.u0, j.v0, j.skew, d)
                }
                (None, Some(fx), Some(fy), Some(u0), Some(v0)) => (
                    fx,
                    fy,
                    u0,
                    v0,
                    self.skew.unwrap_or(0.0),
                    Distortion::default(),
                ),
                _ => {
                    return Err(ConfigError::Io {
                        file: PathBuf::from("[camera]"),
                        reason: "give fx, fy, u0, v0 or intrinsics_file".into(),
                    })
                }
            };
        Ok(CameraIntrinsics {
            intrinsics: Intrinsics {
                fx,
                fy,
                u0,
                v0,
                width: self.width,
                height: self.height,
            },
            skew,
            distortion,
        })
    }
}

/// `[tool_to_camera]`: the camera frame in the tool frame.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ToolToCamera {
    /// Camera origin in the tool frame (cm).
    pub translation_cm: [f64; 3],
    /// Roll, pitch, yaw (deg) about the tool's x, y, z: R = Rz(yaw) Ry(pitch) Rx(roll)
    /// (nalgebra's `from_euler_angles`).
    pub rotation_deg: [f64; 3],
}

impl Default for ToolToCamera {
    /// The simulator's rig (`sim::world::default_tool_to_camera`).
    fn default() -> Self {
        ToolToCamera {
            translation_cm: [0.0, 3.0, 6.0],
            rotation_deg: [0.0, -0.55f64.to_degrees(), 0.0],
        }
    }
}

impl ToolToCamera {
    /// As an isometry (metres, radians).
    pub fn isometry(&self) -> Isometry3<f64> {
        let [x, y, z] = self.translation_cm.map(|c| c / 100.0);
        let [r, p, w] = self.rotation_deg.map(f64::to_radians);
        Isometry3::from_parts(
            Translation3::new(x, y, z),
            UnitQuaternion::from_euler_angles(r, p, w),
        )
    }
}

/// `[controller]`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ControllerConfig {
    /// Control law.
    #[serde(default = "default_kind")]
    pub kind: Kind,
    /// Control rate (Hz).
    #[serde(default = "default_rate")]
    pub rate_hz: f64,
    /// Gains that differ from the controller's reference gains.
    #[serde(default)]
    pub gains: GainOverrides,
    /// Depth of the features at the taught pose (cm), for the image Jacobian (the camera cannot
    /// measure it; the robust controller tolerates +-50 % error in it).
    #[serde(default = "default_depth_cm")]
    pub desired_depth_cm: f64,
    /// Lower any joint damping or stiffness the sampled loop cannot apply at `rate_hz`
    /// (`Drives::sampled_damping`, `Drives::sampled_stiffness`); false applies the gains as
    /// given, for drives whose own friction damps them.
    #[serde(default = "default_gain_bound")]
    pub gain_bound: bool,
}

fn default_gain_bound() -> bool {
    true
}

fn default_depth_cm() -> f64 {
    80.0
}

fn default_kind() -> Kind {
    Kind::Robust
}

fn default_rate() -> f64 {
    200.0
}

impl Default for ControllerConfig {
    fn default() -> Self {
        ControllerConfig {
            kind: default_kind(),
            rate_hz: default_rate(),
            gains: GainOverrides::default(),
            desired_depth_cm: default_depth_cm(),
            gain_bound: default_gain_bound(),
        }
    }
}

/// `[controller.gains]`: each key left out keeps the controller's reference value.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GainOverrides {
    /// Visual gain (per second): K of [4.23] (robust) or kp (proportional, quasi-Newton).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub visual: Option<f64>,
    /// Robust: joint Kp, one per joint.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub kp: Option<Vec<f64>>,
    /// Robust: joint Kd, one per joint.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub kd: Option<Vec<f64>>,
    /// Robust: rho of [4.31].
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub rho: Option<f64>,
    /// Robust: Lambda^-1 of [4.32].
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub lambda_inv: Option<f64>,
    /// Joint speed cap of the control law (deg/s).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub max_joint_speed_deg_s: Option<f64>,
    /// Damping mu of every law's least-squares inverse (`control::model::dls_solve`): of the
    /// image Jacobian in the proportional and quasi-Newton laws (px per m/s or rad/s), of the
    /// system Jacobian J in the robust law (px per rad). Unset: 0, the reference's
    /// pseudo-inverse. Tens of px keep tracker noise from moving the arm along the motions the
    /// image hardly sees.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub pinv_damping: Option<f64>,
    /// Joint PID [5.2] of the proportional and quasi-Newton laws and of `jog`/`play`: KP per
    /// joint (motor-side N m per rad of joint error).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub pid_kp: Option<Vec<f64>>,
    /// Joint PID: KD per joint (N m s/rad).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub pid_kd: Option<Vec<f64>>,
    /// Joint PID: KI per joint (N m per rad s).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub pid_ki: Option<Vec<f64>>,
    /// Joint PID: Coulomb-friction feed-forward per joint (volts, in the direction of the joint
    /// error; `control::pid`). Set it a little below the volts that break the joint free at
    /// rest; unset: 0, as in the reference.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub pid_friction_v: Option<Vec<f64>>,
}

impl GainOverrides {
    /// The joint PID [5.2]: the reference's gains with these overrides (joints 1..n).
    pub fn pid(&self) -> crate::control::pid::PidGains {
        let mut g = crate::control::pid::PidGains::default();
        for (dst, src) in [
            (&mut g.kp, &self.pid_kp),
            (&mut g.kd, &self.pid_kd),
            (&mut g.ki, &self.pid_ki),
            (&mut g.friction_v, &self.pid_friction_v),
        ] {
            if let Some(v) = src {
                for (d, s) in dst.iter_mut().zip(v) {
                    *d = *s;
                }
            }
        }
        g
    }

    /// The robust controller's reference gains with these overrides (`kp`/`kd` fill joints
    /// 1..n of a bench with fewer than six).
    pub fn robust(&self) -> crate::control::robust::Gains {
        let mut g = crate::control::robust::Gains::default();
        if let Some(k) = self.visual {
            g.k = crate::control::gain::AdaptiveGain::constant(k);
        }
        for (dst, src) in [(&mut g.kp, &self.kp), (&mut g.kd, &self.kd)] {
            if let Some(v) = src {
                for (d, s) in dst.iter_mut().zip(v) {
                    *d = *s;
                }
            }
        }
        if let Some(rho) = self.rho {
            g.rho = rho;
        }
        if let Some(l) = self.lambda_inv {
            g.lambda_inv = l;
        }
        if let Some(v) = self.max_joint_speed_deg_s {
            g.max_joint_speed = v.to_radians();
        }
        if let Some(m) = self.pinv_damping {
            g.damping = m;
        }
        g
    }

    /// The proportional controller's reference gains with these overrides.
    pub fn proportional(&self) -> crate::control::proportional::Gains {
        let mut g = crate::control::proportional::Gains {
            pid: self.pid(),
            ..Default::default()
        };
        if let Some(k) = self.visual {
            g.kp = crate::control::gain::AdaptiveGain::constant(k);
        }
        if let Some(v) = self.max_joint_speed_deg_s {
            g.max_joint_speed = v.to_radians();
        }
        if let Some(m) = self.pinv_damping {
            g.damping = m;
        }
        g
    }

    /// The quasi-Newton controller's reference gains with these overrides.
    pub fn quasi_newton(&self) -> crate::control::quasi_newton::Gains {
        let mut g = crate::control::quasi_newton::Gains {
            pid: self.pid(),
            ..Default::default()
        };
        if let Some(k) = self.visual {
            g.kp = crate::control::gain::AdaptiveGain::constant(k);
        }
        if let Some(v) = self.max_joint_speed_deg_s {
            g.max_joint_speed = v.to_radians();
        }
        if let Some(m) = self.pinv_damping {
            g.damping = m;
        }
        g
    }
}

/// `[safety]`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SafetyConfig {
    /// Board watchdog period (ms): no valid command for this long -> duty 0, latched fault.
    #[serde(default = "default_watchdog")]
    pub watchdog_ms: u32,
    /// Consecutive failed bus cycles (a dropped or corrupted reply, a joint that did not
    /// answer) at which the loop makes a controlled stop (1 or more).
    #[serde(default = "default_bus_errors")]
    pub max_bus_errors: u32,
    /// Oldest feature measurement the controller may command motion from (ms, from the
    /// frame's exposure to the control tick). Older: the arm holds, and a camera or tracker
    /// that stays stalled ends the run (`camera-stalled`). Default: three frame periods of the
    /// camera ([`SafetyConfig::frame_age_limit_s`]).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub max_frame_age_ms: Option<f64>,
    /// Removed: a lost feature always ends in the controlled stop (hold, then every joint
    /// stopped), since the controllers' stop is latched and there is nothing a `false` could
    /// mean but keeping a powered arm without a view. Refused with that reason when given.
    #[serde(default, skip_serializing)]
    pub lost_feature_stop: Option<bool>,
    /// Consecutive missed control deadlines before a controlled stop.
    #[serde(default = "default_missed")]
    pub max_missed_deadlines: u32,
}

fn default_watchdog() -> u32 {
    100
}
fn default_bus_errors() -> u32 {
    3
}
fn default_missed() -> u32 {
    5
}

impl Default for SafetyConfig {
    fn default() -> Self {
        SafetyConfig {
            watchdog_ms: default_watchdog(),
            max_bus_errors: default_bus_errors(),
            max_frame_age_ms: None,
            lost_feature_stop: None,
            max_missed_deadlines: default_missed(),
        }
    }
}

impl SafetyConfig {
    /// The oldest measurement the controller may act on (s): `max_frame_age_ms`, or three
    /// periods of a camera at `camera_rate_hz` (one late frame is jitter, three are a stall).
    pub fn frame_age_limit_s(&self, camera_rate_hz: f64) -> f64 {
        match self.max_frame_age_ms {
            Some(ms) => ms / 1000.0,
            None => 3.0 / camera_rate_hz,
        }
    }
}

/// A joint angle outside its soft limits.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("joint {index} ({name}) at {q_deg:.2} deg is outside its limits [{lo_deg}, {hi_deg}] deg")]
pub struct LimitError {
    /// Joint number (from 1).
    pub index: usize,
    /// Joint name.
    pub name: String,
    /// The angle (deg).
    pub q_deg: f64,
    /// Lower limit (deg).
    pub lo_deg: f64,
    /// Upper limit (deg).
    pub hi_deg: f64,
}

impl ArmConfig {
    /// Reads and checks `path`. Every error names the file, the key and the line.
    pub fn load(path: &Path) -> Result<ArmConfig, ConfigError> {
        let text = read(path)?;
        let doc = TomlDoc::new(path, &text);
        let mut cfg: ArmConfig = doc.parse()?;
        cfg.resolve_paths(path.parent().unwrap_or(Path::new("")));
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

    /// `[simulated_arm]` is only for the mock bus, whose boards it can drive, and only for joints
    /// wired as the simulated PUMA's: the key at fault and what is wrong.
    fn check_simulated_arm(
        &self,
        p: &crate::robot::perturbed::PlantError,
    ) -> Result<(), (String, String)> {
        if !matches!(PortSpec::parse(&self.bus.port), Ok(PortSpec::Mock)) {
            return Err((
                "simulated_arm".into(),
                format!(
                    "a simulated arm drives simulated boards: it needs port = \"mock\", not {:?}",
                    self.bus.port
                ),
            ));
        }
        if let Err((key, msg)) = p.validate() {
            let key = key.replacen("plant.", "simulated_arm.", 1);
            return Err((key, msg));
        }
        if self.joints.len() != 6 {
            return Err((
                "simulated_arm".into(),
                format!(
                    "the simulated PUMA 560 has six joints; {} [[joint]] tables given",
                    self.joints.len()
                ),
            ));
        }
        let robot = crate::robot::Robot::puma560();
        let gears = robot.gears();
        let supply = crate::robot::Drives::puma(&robot).supply_v;
        let full = f64::from(self.bus.protocol.duty_full_scale());
        for (i, j) in self.joints.iter().enumerate() {
            let wired = f64::from(j.sign) * j.gear_ratio;
            if (wired - gears[i]).abs() > 1e-6 * gears[i].abs() {
                return Err((
                    format!("joint[{i}].gear_ratio"),
                    format!(
                        "the simulated PUMA's joint {} turns its motor {} times per turn \
                         (sign {}, gear_ratio {}); this joint says sign {} x {}",
                        i + 1,
                        gears[i],
                        gears[i].signum(),
                        gears[i].abs(),
                        j.sign,
                        j.gear_ratio
                    ),
                ));
            }
            let volts = j.volts_per_duty * full;
            if (volts - supply).abs() > 1e-6 * supply {
                return Err((
                    format!("joint[{i}].volts_per_duty"),
                    format!(
                        "the simulated PUMA's bridges run at {supply} V: volts_per_duty must be \
                         {} for this protocol, not {}",
                        supply / full,
                        j.volts_per_duty
                    ),
                ));
            }
        }
        Ok(())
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

    /// The semantic checks serde cannot do, each error located at its key.
    fn validate(&self, doc: &TomlDoc<'_>) -> Result<(), ConfigError> {
        let err = |key: &str, msg: String| Err(doc.key_error(key, msg));
        if let Err(e) = PortSpec::parse(&self.bus.port) {
            return err("bus.port", e.to_string());
        }
        if let Err(e) = crate::bus::transport::check_baud(&self.bus.port, self.bus.baud) {
            return err("bus.baud", e.to_string());
        }
        if self.joints.is_empty() || self.joints.len() > 6 {
            return err(
                "joint",
                format!(
                    "{} joints given; give 1 to 6 [[joint]] tables",
                    self.joints.len()
                ),
            );
        }
        let mut ids = Vec::new();
        for (i, j) in self.joints.iter().enumerate() {
            let key = |k: &str| format!("joint[{i}].{k}");
            let (id_key, id, other) = match self.bus.protocol {
                Protocol::V2 => ("address", j.address, j.link.map(|_| "link")),
                Protocol::Legacy => ("link", j.link, j.address.map(|_| "address")),
            };
            if let Some(other) = other {
                return err(
                    &key(other),
                    format!(
                        "protocol {:?} joints have an `{id_key}`, not a `{other}`",
                        self.bus.protocol
                    ),
                );
            }
            match id {
                None => {
                    return err(
                        &format!("joint[{i}]"),
                        format!("missing `{id_key}` (1..=15)"),
                    )
                }
                Some(a) if !(1..=15).contains(&a) => {
                    return err(&key(id_key), format!("{a} is outside 1..=15"))
                }
                Some(a) if ids.contains(&a) => {
                    return err(&key(id_key), format!("{a} is used by another joint"))
                }
                // The sync cycle gives the board at address k the k-th duty and reply slot.
                Some(a) if self.bus.protocol == Protocol::V2 && usize::from(a) != i + 1 => {
                    return err(
                        &key(id_key),
                        format!(
                            "{a} must be {}: v2 joints are listed in address order, joint k at \
                             address k (the sync cycle's k-th slot)",
                            i + 1
                        ),
                    )
                }
                Some(a) => ids.push(a),
            }
            if j.counts_per_rev == 0 {
                return err(&key("counts_per_rev"), "must be positive".into());
            }
            if !(j.gear_ratio.is_finite() && j.gear_ratio > 0.0) {
                return err(
                    &key("gear_ratio"),
                    format!(
                        "{} must be positive (the direction is `sign`)",
                        j.gear_ratio
                    ),
                );
            }
            if j.sign != 1 && j.sign != -1 {
                return err(&key("sign"), format!("{} must be +1 or -1", j.sign));
            }
            let [lo, hi] = j.limits_deg;
            if !(lo.is_finite() && hi.is_finite() && lo < hi) {
                return err(
                    &key("limits_deg"),
                    format!("[{lo}, {hi}] must be [lo, hi] with lo < hi"),
                );
            }
            if !(lo..=hi).contains(&j.home_offset_deg) {
                return err(
                    &key("home_offset_deg"),
                    format!("{} is outside limits_deg [{lo}, {hi}]", j.home_offset_deg),
                );
            }
            if !(j.max_velocity_deg_s.is_finite() && j.max_velocity_deg_s > 0.0) {
                return err(&key("max_velocity_deg_s"), "must be positive".into());
            }
            if let Some(a) = j.armature_kg_m2 {
                if !(a.is_finite() && a > 0.0 && a < 1.0) {
                    return err(
                        &key("armature_kg_m2"),
                        format!("{a} is not a motor's rotor inertia in kg m^2 (PUMA: 2e-4)"),
                    );
                }
            }
            if !(j.volts_per_duty.is_finite() && j.volts_per_duty > 0.0 && j.volts_per_duty < 1.0) {
                return err(
                    &key("volts_per_duty"),
                    format!(
                        "{} is not volts per duty count (e.g. 24 V / {} = {})",
                        j.volts_per_duty,
                        self.bus.protocol.duty_full_scale(),
                        24.0 / f64::from(self.bus.protocol.duty_full_scale())
                    ),
                );
            }
        }
        if let Some(p) = &self.simulated_arm {
            if let Err((key, msg)) = self.check_simulated_arm(p) {
                return err(&key, msg);
            }
        }
        let c = &self.camera;
        if c.width == 0 || c.height == 0 {
            return err(
                if c.width == 0 {
                    "camera.width"
                } else {
                    "camera.height"
                },
                "must be positive".into(),
            );
        }
        if !(c.rate_hz.is_finite() && c.rate_hz > 0.0) {
            return err("camera.rate_hz", "must be positive".into());
        }
        match c.source {
            CameraKind::V4l2 if c.device.is_none() => {
                return err(
                    "camera.device",
                    "source \"v4l2\" needs a device (e.g. /dev/video0)".into(),
                )
            }
            CameraKind::Replay if c.frames.is_none() => {
                return err(
                    "camera.frames",
                    "source \"replay\" needs frames (a directory or a glob)".into(),
                )
            }
            _ => {}
        }
        let inline = [("fx", c.fx), ("fy", c.fy), ("u0", c.u0), ("v0", c.v0)];
        let given = inline.iter().filter(|(_, v)| v.is_some()).count();
        match (&c.intrinsics_file, given) {
            (Some(_), 0) => {
                if let Err(e) = c.intrinsics() {
                    return err("camera.intrinsics_file", e.to_string());
                }
            }
            (Some(_), _) => {
                return err(
                    "camera.intrinsics_file",
                    "give intrinsics_file or fx, fy, u0, v0, not both".into(),
                )
            }
            (None, 4) => {
                for (k, v) in inline {
                    let v = v.unwrap_or_default();
                    if k.starts_with('f') && !(v.is_finite() && v > 0.0) {
                        return err(&format!("camera.{k}"), format!("{v} must be positive"));
                    }
                }
            }
            (None, _) => {
                let missing: Vec<_> = inline
                    .iter()
                    .filter(|(_, v)| v.is_none())
                    .map(|(k, _)| *k)
                    .collect();
                return err(
                    &format!("camera.{}", missing[0]),
                    format!("missing {} (or give intrinsics_file)", missing.join(", ")),
                );
            }
        }
        let ctl = &self.controller;
        if !(ctl.rate_hz.is_finite() && (1.0..=10_000.0).contains(&ctl.rate_hz)) {
            return err(
                "controller.rate_hz",
                format!("{} is outside 1..=10000 Hz", ctl.rate_hz),
            );
        }
        let g = &ctl.gains;
        for (k, v) in [
            ("kp", &g.kp),
            ("kd", &g.kd),
            ("pid_kp", &g.pid_kp),
            ("pid_kd", &g.pid_kd),
            ("pid_ki", &g.pid_ki),
            ("pid_friction_v", &g.pid_friction_v),
        ] {
            let Some(v) = v else { continue };
            let key = format!("controller.gains.{k}");
            if v.len() != self.joints.len() {
                return err(
                    &key,
                    format!("{} values for {} joints", v.len(), self.joints.len()),
                );
            }
            if let Some(x) = v.iter().find(|x| !(x.is_finite() && **x >= 0.0)) {
                return err(&key, format!("{x} is not a finite gain >= 0"));
            }
        }
        if let Some(m) = g.pinv_damping.filter(|m| !(m.is_finite() && *m >= 0.0)) {
            return err(
                "controller.gains.pinv_damping",
                format!("{m} is not a finite damping >= 0"),
            );
        }
        if let Some(v) = &g.pid_friction_v {
            // A feed-forward at the bridge's supply would drive the joint on its own.
            let full = self.bus.protocol.duty_full_scale() as f64;
            for (i, (fv, j)) in v.iter().zip(&self.joints).enumerate() {
                let supply = j.volts_per_duty * full;
                if *fv >= supply {
                    return err(
                        "controller.gains.pid_friction_v",
                        format!(
                            "{fv} V for joint {} is not below its {supply} V supply",
                            i + 1
                        ),
                    );
                }
            }
        }
        if self.safety.watchdog_ms == 0 || self.safety.watchdog_ms > 60_000 {
            return err(
                "safety.watchdog_ms",
                format!("{} is outside 1..=60000", self.safety.watchdog_ms),
            );
        }
        if self.safety.max_bus_errors == 0 {
            return err(
                "safety.max_bus_errors",
                "0 failed cycles would stop on the first cycle; give 1 or more".into(),
            );
        }
        if let Some(ms) = self.safety.max_frame_age_ms {
            if !(ms.is_finite() && ms > 0.0 && ms <= 10_000.0) {
                return err(
                    "safety.max_frame_age_ms",
                    format!("{ms} is outside (0, 10000] ms"),
                );
            }
        }
        if self.safety.lost_feature_stop.is_some() {
            return err(
                "safety.lost_feature_stop",
                "this key was removed: a lost feature always ends in the controlled stop (hold \
                 under gravity compensation, then every joint stopped); delete the line"
                    .into(),
            );
        }
        if let Some(l) = self.bus.latency_ms {
            if !(l > 0.0 && l <= 10_000.0) {
                return err("bus.latency_ms", format!("{l} is outside (0, 10000] ms"));
            }
        }
        Ok(())
    }

    /// `configs/puma560.toml`: six v2 boards (addresses 1..=6) on `/dev/ttyUSB0`, the PUMA 560
    /// gears of the simulator's model, 250-line encoders counted x4, the reference camera.
    pub fn puma_default() -> ArmConfig {
        ArmConfig {
            bus: BusConfig {
                port: "/dev/ttyUSB0".into(),
                baud: 1_000_000,
                protocol: Protocol::V2,
                sync_slot_us: None,
                latency_ms: None,
            },
            joints: puma_joints(Protocol::V2),
            camera: reference_camera(),
            tool_to_camera: ToolToCamera::default(),
            controller: ControllerConfig::default(),
            safety: SafetyConfig::default(),
            simulated_arm: None,
        }
    }

    /// `configs/puma560-legacy.toml`: the original PIC boards (links 1..=6) at 115200 baud,
    /// encoders counted on one edge of channel A (250 per motor turn, as the simulator).
    pub fn puma_legacy_default() -> ArmConfig {
        ArmConfig {
            bus: BusConfig {
                port: "/dev/ttyUSB0".into(),
                baud: 115_200,
                protocol: Protocol::Legacy,
                sync_slot_us: None,
                latency_ms: None,
            },
            joints: puma_joints(Protocol::Legacy),
            controller: ControllerConfig {
                rate_hz: 100.0,
                ..ControllerConfig::default()
            },
            ..ArmConfig::puma_default()
        }
    }

    /// `configs/bench-one-motor.toml`: one v2 board (address 1) with the PUMA waist drive on a
    /// bench, frames replayed from disk, proportional control.
    pub fn bench_default() -> ArmConfig {
        let mut joint = puma_joints(Protocol::V2).swap_remove(0);
        joint.name = "bench".into();
        joint.limits_deg = [-90.0, 90.0];
        // a motor on a bench, no brake
        joint.brake = false;
        ArmConfig {
            bus: BusConfig {
                port: "mock".into(),
                baud: 1_000_000,
                protocol: Protocol::V2,
                sync_slot_us: None,
                latency_ms: None,
            },
            joints: vec![joint],
            camera: CameraConfig {
                source: CameraKind::Replay,
                device: None,
                frames: Some("frames".into()),
                loop_frames: true,
                scene: None,
                ..reference_camera()
            },
            tool_to_camera: ToolToCamera::default(),
            controller: ControllerConfig {
                kind: Kind::Proportional,
                // a motor on a bench moves no arm: joint 1 of `servo::hil::bench_pid`, the
                // friction feed-forward on this file's 24 V duty scale
                gains: GainOverrides {
                    pid_kp: Some(vec![100.0]),
                    pid_kd: Some(vec![2.0]),
                    pid_ki: Some(vec![10.0]),
                    pid_friction_v: Some(vec![2.2]),
                    ..GainOverrides::default()
                },
                ..ControllerConfig::default()
            },
            safety: SafetyConfig::default(),
            simulated_arm: None,
        }
    }
}

/// The reference camera of docs/reference.md §1 on /dev/video0.
fn reference_camera() -> CameraConfig {
    let k = Intrinsics::reference_camera();
    CameraConfig {
        source: CameraKind::V4l2,
        device: Some("/dev/video0".into()),
        width: k.width,
        height: k.height,
        rate_hz: 30.0,
        frames: None,
        loop_frames: false,
        scene: None,
        fx: Some(k.fx),
        fy: Some(k.fy),
        u0: Some(k.u0),
        v0: Some(k.v0),
        skew: Some(0.0),
        intrinsics_file: None,
    }
}

/// The six PUMA 560 joints: gears and limits of `robot::Robot::puma560` (docs/reference.md §1), 24 V
/// drives.
fn puma_joints(protocol: Protocol) -> Vec<JointConfig> {
    // (name, |G|, sign of G, limits deg, speed limit deg/s)
    const JOINTS: [(&str, f64, i8, [f64; 2], f64); 6] = [
        ("waist", 62.6111, -1, [-160.0, 160.0], 60.0),
        ("shoulder", 107.815, 1, [-45.0, 225.0], 60.0),
        ("elbow", 53.7063, -1, [-225.0, 45.0], 60.0),
        ("wrist-roll", 76.0364, 1, [-110.0, 170.0], 90.0),
        ("wrist-bend", 71.923, 1, [-100.0, 100.0], 90.0),
        ("flange", 76.686, 1, [-266.0, 266.0], 90.0),
    ];
    let full = f64::from(protocol.duty_full_scale());
    JOINTS
        .iter()
        .enumerate()
        .map(|(i, &(name, gear, sign, limits, speed))| JointConfig {
            name: name.into(),
            address: (protocol == Protocol::V2).then_some(i as u8 + 1),
            link: (protocol == Protocol::Legacy).then_some(i as u8 + 1),
            counts_per_rev: match protocol {
                Protocol::V2 => 1000,
                Protocol::Legacy => 250,
            },
            gear_ratio: gear,
            sign,
            limits_deg: limits,
            max_velocity_deg_s: speed,
            volts_per_duty: 24.0 / full,
            home_offset_deg: 0.0,
            armature_kg_m2: None,
            // The PUMA 560's joints have power-off brakes; the legacy PIC boards cannot drive
            // one.
            brake: protocol == Protocol::V2,
        })
        .collect()
}
