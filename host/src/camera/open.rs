//! Opening the camera an arm configuration's `[camera]` names.

use super::{CameraError, CameraSource, ReplayCamera};
use crate::config::arm::{CameraConfig, CameraKind};

/// Opens a `v4l2` or `replay` camera as configured and checks that its frames have the
/// configured size (the intrinsics are for that size). A `render` camera needs the arm's
/// joint positions and is built by the servo loop, so it is an error here.
pub fn open_configured(cfg: &CameraConfig) -> Result<Box<dyn CameraSource>, CameraError> {
    let cam: Box<dyn CameraSource> =
        match cfg.source {
            CameraKind::Replay => {
                let frames = cfg.frames.as_deref().unwrap_or("frames");
                Box::new(ReplayCamera::open(frames, cfg.rate_hz, cfg.loop_frames)?)
            }
            #[cfg(target_os = "linux")]
            CameraKind::V4l2 => Box::new(super::V4l2Camera::open(&super::V4l2Settings {
                device: cfg.device.clone().unwrap_or_else(|| "/dev/video0".into()),
                width: cfg.width,
                height: cfg.height,
                rate_hz: cfg.rate_hz,
            })?),
            #[cfg(not(target_os = "linux"))]
            CameraKind::V4l2 => {
                return Err(CameraError::Failed {
                    source_name: cfg.device.clone().unwrap_or_default(),
                    reason: "V4L2 cameras are Linux only".into(),
                })
            }
            CameraKind::Render => return Err(CameraError::Failed {
                source_name: "render".into(),
                reason:
                    "the rendered camera is driven by the arm's joints; the servo loop builds it"
                        .into(),
            }),
        };
    if cam.size() != (cfg.width, cfg.height) {
        return Err(CameraError::Failed {
            source_name: cam.name(),
            reason: format!(
                "frames are {}x{}, [camera] says {}x{}",
                cam.size().0,
                cam.size().1,
                cfg.width,
                cfg.height
            ),
        });
    }
    Ok(cam)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::ArmConfig;
    use crate::vision::GreyImage;

    #[test]
    fn opens_a_configured_replay_and_checks_its_size() {
        let dir = tempfile::tempdir().unwrap();
        for k in 0..2 {
            GreyImage::new(640, 480, 50.0 * k as f32)
                .save(&dir.path().join(format!("f{k}.png")))
                .unwrap();
        }
        let mut cfg = ArmConfig::bench_default().camera;
        cfg.frames = Some(dir.path().to_string_lossy().into_owned());
        cfg.rate_hz = 1000.0;
        let mut cam = open_configured(&cfg).unwrap();
        assert_eq!(cam.grab().unwrap().image.get(3, 3), 0.0);
        assert_eq!(cam.grab().unwrap().image.get(3, 3), 50.0);
        assert_eq!(cam.grab().unwrap().image.get(3, 3), 0.0); // `loop = true`
        cfg.width = 320;
        let e = open_configured(&cfg).err().unwrap().to_string();
        assert!(
            e.contains("frames are 640x480, [camera] says 320x480"),
            "{e}"
        );
    }

    #[test]
    fn render_and_missing_devices_are_clear_errors() {
        let mut cfg = ArmConfig::puma_default().camera;
        cfg.source = CameraKind::Render;
        let e = open_configured(&cfg).err().unwrap().to_string();
        assert!(e.starts_with("render: "), "{e}");
        cfg.source = CameraKind::V4l2;
        cfg.device = Some("/dev/video99".into());
        let e = open_configured(&cfg).err().unwrap().to_string();
        assert!(e.starts_with("/dev/video99: "), "{e}");
    }
}
