//! Scenarios: what the simulated experiment is (target, poses, errors injected, duration).
//! They are TOML files (documented in `host/scenarios/example.toml`) or built-ins named after
//! the rows of docs/reference.md §7. Unknown keys and bad values are errors that name the key.
//!
//! A scenario is also the simulated world it describes: [`world`] places the target and the
//! taught camera and solves the taught pose; [`targets`] builds the target's scene for the
//! renderer. The live arm's rendered camera and the rehearsal arm show these scenes, so this
//! layer sits below `servo`, and `sim` (which runs the loop) above it.

use crate::control::model::ErrorMode;
use crate::render::CameraModel;
use crate::robot::perturbed::PlantError;
use serde::{Deserialize, Serialize};

mod builtin;
pub mod targets;
pub mod world;

pub use builtin::{
    builtin, builtin_names, initial_depth, initial_rotation, jacobian_depth, loaded_arm_plant,
    target_position, LOADED_ARM, TARGET_POSITIONS,
};
pub use targets::{scenario_scene, TargetError};
pub use world::World;

/// The target in front of the camera.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum TargetKind {
    /// Four coplanar points on a square (the reference's planar target and Table 4.1).
    PlanarSquare,
    /// Eight features spread over a textured plane.
    PlanarTexture,
    /// Five features at different heights (box, ball, mask).
    #[serde(rename = "scene-3d")]
    Scene3d,
}
/// The camera the scenario simulates.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum CameraKind {
    /// The reference's calibrated camera (§1).
    Reference,
    /// The camera of the reference's simulation (Table 4.1).
    #[serde(rename = "table-4-1")]
    Table41,
}
/// How the target moves in its plane.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum MotionKind {
    /// At rest.
    None,
    /// Around a rectangle at constant speed, starting at a corner.
    Rectangle,
    /// Around an ellipse at constant angular rate, starting on it.
    Ellipse,
}
/// Target motion.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TargetMotion {
    /// Path shape.
    pub kind: MotionKind,
    /// Width and height of the path (cm), along the camera's x and y at the taught pose.
    #[serde(default = "default_motion_size")]
    pub size_cm: [f64; 2],
    /// Time for one lap (s).
    #[serde(default = "default_motion_period")]
    pub period_s: f64,
}
fn default_motion_size() -> [f64; 2] {
    [30.0, 20.0]
}
fn default_motion_period() -> f64 {
    45.0
}
impl Default for TargetMotion {
    fn default() -> Self {
        TargetMotion {
            kind: MotionKind::None,
            size_cm: default_motion_size(),
            period_s: default_motion_period(),
        }
    }
}
/// Displacement of the starting camera from the taught (desired) pose.
///
/// *Reading* of §7's dP: the reference does not say which way its z points; the built-ins take
/// the sign that starts the camera farther from the target (negative z here), because starting
/// closer would put the +-125 px target partly outside the 640x480 view.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CameraOffset {
    /// Translation in the desired camera frame (cm): x right, y down the image, z along the view.
    #[serde(default)]
    pub translation_cm: [f64; 3],
    /// Rotation about the desired camera's x, y, z axes (deg), applied about the target centre
    /// (the point on the desired optical axis at the desired depth), so the target stays in view
    /// as it did when the reference's operator displaced the arm.
    #[serde(default)]
    pub rotation_deg: [f64; 3],
}
/// Where the depths of the image Jacobian come from, when `jacobian_depth_cm` is not given.
/// The controller is told one depth for the desired pose, the taught depth of the target centre
/// (`desired_depth_cm`), for every point, as the live arm is (`sim::runner::taught_depths`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum DepthChoice {
    /// The taught depth for every point.
    Desired,
    /// Their average: the same one depth (kept so that scenario files naming it still load).
    Average,
    /// Estimated online from the camera motion.
    Online,
}
/// One simulated experiment. See `host/scenarios/example.toml` for the documented format.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Scenario {
    /// Name (defaults to the file stem).
    #[serde(default)]
    pub name: String,
    /// One line saying what the scenario reproduces.
    #[serde(default)]
    pub description: String,
    /// The target.
    pub target: TargetKind,
    /// Depth of the target centre at the desired pose (cm).
    pub desired_depth_cm: f64,
    /// Start pose relative to the desired one.
    #[serde(default)]
    pub camera_offset: CameraOffset,
    /// Fixed depth used in the Jacobian (cm); unset: `depth_source`.
    #[serde(default)]
    pub jacobian_depth_cm: Option<f64>,
    /// Depth source when `jacobian_depth_cm` is unset.
    #[serde(default = "default_depth_source")]
    pub depth_source: DepthChoice,
    /// Largest relative error injected into each image-Jacobian entry (0.25 = 25 %).
    #[serde(default)]
    pub jacobian_error: f64,
    /// Whether that error is drawn once for the run (`fixed`, the default: the reference's
    /// reading, docs/readings.md) or anew at every frame (`per-frame`, a study).
    #[serde(default)]
    pub jacobian_error_mode: ErrorMode,
    /// Relative error of the controller's focal lengths (its principal point is off by the same
    /// fraction of a tenth of the image size).
    #[serde(default)]
    pub intrinsics_error: f64,
    /// Error of the controller's camera mounting (tool to camera): up to this many degrees
    /// about each of the camera's axes, drawn once from `seed`. A camera mount measured by hand
    /// rather than hand-eye calibrated is off by a few degrees.
    #[serde(default)]
    pub hand_eye_error_deg: f64,
    /// Gaussian pixel noise (px, standard deviation).
    #[serde(default)]
    pub pixel_noise_px: f64,
    /// Simulated time (s).
    #[serde(default = "default_duration")]
    pub duration_s: f64,
    /// Camera intrinsics.
    #[serde(default = "default_camera")]
    pub camera: CameraKind,
    /// Camera frame rate (frames/s): the reference grabbed 30 of its camera's 60.
    #[serde(default = "default_fps")]
    pub camera_fps: f64,
    /// False: an unbounded image plane, as in the reference's simulation (features never leave).
    #[serde(default = "default_true")]
    pub view_limits: bool,
    /// Target position on the table relative to the default place (cm, along the desired
    /// camera's x and y) and its yaw (deg): the six target positions of Table 5.3.
    #[serde(default)]
    pub target_place_cm: [f64; 2],
    /// Yaw of the target (and the taught pose) about the vertical (deg).
    #[serde(default)]
    pub target_yaw_deg: f64,
    /// Where the taught (desired) camera sits in the arm's base frame before `target_place_cm`
    /// (cm); unset: `scenario::world::DESIRED_CAMERA_XY` and `DESIRED_CAMERA_Z`, 30 cm above the base
    /// frame. A row whose start is far below the taught pose needs it higher, or the arm cannot
    /// reach the start.
    #[serde(default)]
    pub taught_camera_cm: Option<[f64; 3]>,
    /// Target motion.
    #[serde(default)]
    pub target_motion: TargetMotion,
    /// Simulate the rigid-body arm without motor friction (the reference's simulation model).
    #[serde(default)]
    pub rigid_body_arm: bool,
    /// Seed of the injected errors and noise.
    #[serde(default = "default_seed")]
    pub seed: u64,
    /// Let the robust controller estimate and feed forward the target's motion (beyond the
    /// reference); unset: on for a moving target, off for a static one
    /// ([`Scenario::uses_target_velocity_estimate`]).
    #[serde(default)]
    pub target_velocity_estimate: Option<bool>,
    /// Cap on the joint speeds the controller's joint reference may ask for (rad/s); unset:
    /// the controllers' default of 1 rad/s. The reference names no cap; the P and quasi-Newton
    /// outcomes of §7 depend on it (README, "§7 in simulation").
    #[serde(default)]
    pub max_joint_speed_rad_s: Option<f64>,
    /// Damping of every law's least-squares inverse of the image or system Jacobian
    /// (`control::model::dls_solve`; px per unit of motion); unset: 0, the reference's
    /// pseudo-inverse.
    #[serde(default)]
    pub pinv_damping: Option<f64>,
    /// The P and quasi-Newton laws' joint servo adds the nominal model's friction at the joint
    /// reference's velocity to its PID ([`crate::control::pid::reference_friction`]); false:
    /// the reference's PID [5.2] alone, as in the §7 tables.
    #[serde(default)]
    pub joint_friction_feedforward: bool,
    /// How the simulated arm differs from the nominal model the controllers use (payload,
    /// mass, friction and motor errors; [`PlantError`]). Omitted: the plant is the model.
    #[serde(default)]
    pub plant: PlantError,
    /// The rendered camera's imperfections in whole-chain runs (noise, motion blur, defocus,
    /// drift, light; [`CameraModel`]). Omitted: the realistic default; `ideal = true`: clean
    /// frames.
    #[serde(default)]
    pub camera_model: CameraModel,
}
fn default_depth_source() -> DepthChoice {
    DepthChoice::Desired
}
fn default_duration() -> f64 {
    30.0
}
fn default_camera() -> CameraKind {
    CameraKind::Reference
}
fn default_fps() -> f64 {
    30.0
}
fn default_true() -> bool {
    true
}
fn default_seed() -> u64 {
    1
}
/// A scenario that cannot be used, naming the key at fault.
#[derive(Debug, thiserror::Error)]
pub enum ScenarioError {
    /// Not readable.
    #[error("cannot read scenario file {path}: {source}")]
    Io {
        /// File.
        path: String,
        /// Cause.
        source: std::io::Error,
    },
    /// Not valid TOML or not a scenario (unknown key, wrong type).
    #[error("scenario file {path}: {message}")]
    Parse {
        /// File.
        path: String,
        /// The parser's message (names the key and line).
        message: String,
    },
    /// A value out of range.
    #[error("scenario {name}: `{key}` {problem}")]
    Value {
        /// Scenario.
        name: String,
        /// Key.
        key: &'static str,
        /// What is wrong.
        problem: String,
    },
    /// No built-in of that name.
    #[error("no built-in scenario named `{0}` (see `vservo sim --list`), and no such file")]
    Unknown(String),
}
impl Scenario {
    /// The seed of the rendered camera's streams: `[camera_model] seed`, or unset, the
    /// scenario's `seed` + 11.
    pub fn camera_seed(&self) -> u64 {
        self.camera_model.seed.unwrap_or(self.seed.wrapping_add(11))
    }

    /// Whether the robust law estimates the target's motion: as the scenario says, or, unset,
    /// when the target moves (with exact features it takes the robust law's tracking error on
    /// the moving rows from tens of pixels to a few: docs/reproduction.md).
    pub fn uses_target_velocity_estimate(&self) -> bool {
        self.target_velocity_estimate
            .unwrap_or(self.target_motion.kind != MotionKind::None)
    }

    /// A scenario with defaults for everything but target and depth.
    pub fn new(name: &str, target: TargetKind, desired_depth_cm: f64) -> Scenario {
        Scenario {
            name: name.to_string(),
            description: String::new(),
            target,
            desired_depth_cm,
            camera_offset: CameraOffset::default(),
            jacobian_depth_cm: None,
            depth_source: default_depth_source(),
            jacobian_error: 0.0,
            jacobian_error_mode: ErrorMode::default(),
            intrinsics_error: 0.0,
            hand_eye_error_deg: 0.0,
            pixel_noise_px: 0.0,
            duration_s: default_duration(),
            camera: default_camera(),
            camera_fps: default_fps(),
            view_limits: true,
            target_place_cm: [0.0; 2],
            target_yaw_deg: 0.0,
            taught_camera_cm: None,
            target_motion: TargetMotion::default(),
            rigid_body_arm: false,
            seed: default_seed(),
            target_velocity_estimate: None,
            max_joint_speed_rad_s: None,
            pinv_damping: None,
            joint_friction_feedforward: false,
            plant: PlantError::default(),
            camera_model: CameraModel::default(),
        }
    }

    /// Parses TOML text; `path` names the source in errors.
    pub fn from_toml(text: &str, path: &str) -> Result<Scenario, ScenarioError> {
        let mut s: Scenario = toml::from_str(text).map_err(|e| ScenarioError::Parse {
            path: path.to_string(),
            message: e.to_string(),
        })?;
        if s.name.is_empty() {
            s.name = std::path::Path::new(path)
                .file_stem()
                .map(|x| x.to_string_lossy().into_owned())
                .unwrap_or_default();
        }
        s.validate()?;
        Ok(s)
    }

    /// Reads a scenario file.
    pub fn from_file(path: &std::path::Path) -> Result<Scenario, ScenarioError> {
        let p = path.display().to_string();
        let text = std::fs::read_to_string(path).map_err(|source| ScenarioError::Io {
            path: p.clone(),
            source,
        })?;
        Scenario::from_toml(&text, &p)
    }

    /// A built-in by name, or a file path.
    pub fn load(name_or_path: &str) -> Result<Scenario, ScenarioError> {
        if let Some(s) = builtin(name_or_path) {
            return Ok(s);
        }
        let p = std::path::Path::new(name_or_path);
        if p.exists() {
            return Scenario::from_file(p);
        }
        Err(ScenarioError::Unknown(name_or_path.to_string()))
    }

    /// The scenario on an arm whose model is wrong by a fixed amount, drawn once from draw
    /// number `draw` (the seed): up to `jacobian` of error in every image-Jacobian entry
    /// (`jacobian_error_mode = "fixed"`) and a camera mounting off by up to `hand_eye_deg` about
    /// each axis. The reference injected "up to 25 % random error in every entry of J" in its
    /// simulation; on its arm the model was wrong by an unknown, constant amount, which is what
    /// a fixed draw stands for. Several draws give each law's success rate over such arms.
    pub fn with_model_error(
        mut self,
        jacobian: f64,
        hand_eye_deg: f64,
        draw: u64,
    ) -> Result<Scenario, ScenarioError> {
        self.jacobian_error = jacobian;
        self.jacobian_error_mode = ErrorMode::Fixed;
        self.hand_eye_error_deg = hand_eye_deg;
        self.seed = draw;
        self.validate()?;
        Ok(self)
    }

    /// Caps the controllers' joint reference speeds at `cap` rad/s, checked as the
    /// `max_joint_speed_rad_s` key; none leaves the scenario as it is.
    pub fn cap_joint_speed(&mut self, cap: Option<f64>) -> Result<(), ScenarioError> {
        if let Some(w) = cap {
            self.max_joint_speed_rad_s = Some(w);
            self.validate()?;
        }
        Ok(())
    }

    /// Checks every value's range.
    pub fn validate(&self) -> Result<(), ScenarioError> {
        let bad = |key: &'static str, problem: String| {
            Err(ScenarioError::Value {
                name: self.name.clone(),
                key,
                problem,
            })
        };
        let finite = |v: &[f64]| v.iter().all(|x| x.is_finite());
        if !(self.desired_depth_cm.is_finite()
            && self.desired_depth_cm >= 20.0
            && self.desired_depth_cm <= 300.0)
        {
            return bad(
                "desired_depth_cm",
                format!("must be in 20..300 cm, got {}", self.desired_depth_cm),
            );
        }
        if !finite(&self.camera_offset.translation_cm)
            || self
                .camera_offset
                .translation_cm
                .iter()
                .any(|x| x.abs() > 100.0)
        {
            return bad(
                "camera_offset.translation_cm",
                "must be finite and within +-100 cm".into(),
            );
        }
        if !finite(&self.camera_offset.rotation_deg)
            || self
                .camera_offset
                .rotation_deg
                .iter()
                .any(|x| x.abs() > 180.0)
        {
            return bad(
                "camera_offset.rotation_deg",
                "must be finite and within +-180 deg".into(),
            );
        }
        if let Some(z) = self.jacobian_depth_cm {
            if !(z.is_finite() && z > 5.0 && z < 1000.0) {
                return bad(
                    "jacobian_depth_cm",
                    format!("must be in 5..1000 cm, got {z}"),
                );
            }
        }
        if !(self.jacobian_error.is_finite() && (0.0..1.0).contains(&self.jacobian_error)) {
            return bad(
                "jacobian_error",
                format!("must be a fraction in [0, 1), got {}", self.jacobian_error),
            );
        }
        if !(self.intrinsics_error.is_finite() && self.intrinsics_error.abs() < 0.5) {
            return bad(
                "intrinsics_error",
                format!(
                    "must be a fraction within +-0.5, got {}",
                    self.intrinsics_error
                ),
            );
        }
        if !(self.pixel_noise_px.is_finite() && (0.0..=20.0).contains(&self.pixel_noise_px)) {
            return bad(
                "pixel_noise_px",
                format!("must be in 0..20 px, got {}", self.pixel_noise_px),
            );
        }
        if !(self.duration_s.is_finite() && self.duration_s > 0.0 && self.duration_s <= 600.0) {
            return bad(
                "duration_s",
                format!("must be in (0, 600] s, got {}", self.duration_s),
            );
        }
        if !(self.camera_fps.is_finite() && (1.0..=1000.0).contains(&self.camera_fps)) {
            return bad(
                "camera_fps",
                format!("must be in 1..1000, got {}", self.camera_fps),
            );
        }
        if !(self.hand_eye_error_deg.is_finite() && (0.0..=45.0).contains(&self.hand_eye_error_deg))
        {
            return bad(
                "hand_eye_error_deg",
                format!("must be in 0..45 deg, got {}", self.hand_eye_error_deg),
            );
        }
        if let Some(m) = self.pinv_damping {
            if !(m.is_finite() && m >= 0.0) {
                return bad("pinv_damping", format!("must be finite and >= 0, got {m}"));
            }
        }
        if let Some(w) = self.max_joint_speed_rad_s {
            if !(w.is_finite() && w > 0.0 && w <= 10.0) {
                return bad(
                    "max_joint_speed_rad_s",
                    format!("must be in (0, 10] rad/s, got {w}"),
                );
            }
        }
        if !finite(&self.target_place_cm) || self.target_place_cm.iter().any(|x| x.abs() > 40.0) {
            return bad(
                "target_place_cm",
                "must be finite and within +-40 cm".into(),
            );
        }
        if let Some(c) = self.taught_camera_cm {
            if !finite(&c) || c.iter().any(|x| x.abs() > 100.0) {
                return bad(
                    "taught_camera_cm",
                    "must be three finite coordinates within +-100 cm".into(),
                );
            }
        }
        if !(self.target_yaw_deg.is_finite() && self.target_yaw_deg.abs() <= 180.0) {
            return bad("target_yaw_deg", "must be within +-180 deg".into());
        }
        if let Err((key, problem)) = self.plant.validate() {
            return bad(key, problem);
        }
        if let Err((key, problem)) = self.camera_model.validate() {
            return bad(key, problem);
        }
        let m = &self.target_motion;
        if m.kind != MotionKind::None {
            if !finite(&m.size_cm) || m.size_cm.iter().any(|x| *x <= 0.0 || *x > 100.0) {
                return bad(
                    "target_motion.size_cm",
                    "must be two sizes in (0, 100] cm".into(),
                );
            }
            if !(m.period_s.is_finite() && m.period_s >= 1.0) {
                return bad(
                    "target_motion.period_s",
                    format!("must be at least 1 s, got {}", m.period_s),
                );
            }
        }
        Ok(())
    }
}
