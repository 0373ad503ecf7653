//! `[camera]`: the frame source, its intrinsics and lens, and the camera's mounting on the tool.

use super::*;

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
    /// `intrinsics_file` as [`ArmConfig::load`](super::ArmConfig::load) read it, with the path
    /// it read: every later use takes this one reading, not the file as it is by then.
    #[serde(skip)]
    pub(crate) intrinsics_read: Option<(PathBuf, FileIntrinsics)>,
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
/// What an intrinsics file gives: fx, fy, u0, v0, the skew and the distortion.
pub(crate) type FileIntrinsics = (f64, f64, f64, f64, f64, Distortion);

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
                (Some(file), ..) => match &self.intrinsics_read {
                    Some((read_from, k)) if read_from == file => *k,
                    _ => read_intrinsics_file(file)?,
                },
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

    /// Reads `intrinsics_file`, if there is one, and keeps what it gave for every later
    /// [`CameraConfig::intrinsics`]. An unreadable file is left for the check to report.
    pub(crate) fn read_intrinsics_once(&mut self) {
        self.intrinsics_read = self
            .intrinsics_file
            .as_ref()
            .and_then(|f| read_intrinsics_file(f).ok().map(|k| (f.clone(), k)));
    }
}

/// The intrinsics of the JSON file of `vservo calibrate --json` at `file`.
fn read_intrinsics_file(file: &std::path::Path) -> Result<FileIntrinsics, ConfigError> {
    let text = read(file)?;
    let j: CalibrationJson = serde_json::from_str(&text).map_err(|e| {
        ConfigError::io(
            file,
            format!("not the JSON of `vservo calibrate --json`: {e}"),
        )
    })?;
    let d = j.distortion.unwrap_or_default();
    Ok((j.fx, j.fy, j.u0, j.v0, j.skew, d))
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
    /// The simulator's rig (`robot::camera::default_tool_to_camera`).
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
