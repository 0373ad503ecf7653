//! The simulator's renderer as a camera, driven by the arm's measured joint angles: what the
//! eye-in-hand camera would see with the arm where its boards say it is. It closes the loop for
//! hardware-in-the-loop runs (the real firmware under QEMU, or boards on a bench) without a
//! physical camera.

use super::{CameraError, CameraSource, Frame};
use crate::render::{self, RenderOptions, Scene};
use crate::robot::camera::Camera;
use crate::robot::{fkine, Robot};
use nalgebra::Vector6;
use rand::SeedableRng;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

/// Joint angles shared between the servo loop (writer) and the render camera (reader).
pub type SharedJoints = Arc<Mutex<Vector6<f64>>>;

/// A rendered camera.
pub struct RenderCamera {
    scene: Scene,
    robot: Robot,
    camera: Camera,
    joints: SharedJoints,
    opts: RenderOptions,
    period: Duration,
    next: Instant,
    index: u64,
    rng: rand_chacha::ChaCha8Rng,
}

impl RenderCamera {
    /// A camera `camera` on `robot`'s tool looking at `scene`, at `rate_hz`, rendering from the
    /// joint angles in `joints`.
    pub fn new(
        scene: Scene,
        robot: Robot,
        camera: Camera,
        joints: SharedJoints,
        rate_hz: f64,
        seed: u64,
    ) -> Result<RenderCamera, CameraError> {
        if !(rate_hz.is_finite() && rate_hz > 0.0 && rate_hz <= 1000.0) {
            return Err(CameraError::Failed {
                source_name: "render".into(),
                reason: format!("frame rate must be in (0, 1000] Hz, got {rate_hz}"),
            });
        }
        Ok(RenderCamera {
            scene,
            robot,
            camera,
            joints,
            opts: RenderOptions::default(),
            period: Duration::from_secs_f64(1.0 / rate_hz),
            next: Instant::now(),
            index: 0,
            rng: rand_chacha::ChaCha8Rng::seed_from_u64(seed),
        })
    }

    /// Renders through a lens with distortion `d` (the configured camera's calibration).
    pub fn with_lens(mut self, d: crate::vision::calib::Distortion) -> RenderCamera {
        self.opts.lens = d;
        self
    }

    /// Renders the view at joint angles `q` now (no pacing).
    pub fn render_at(&mut self, q: &Vector6<f64>) -> crate::vision::GreyImage {
        let pose = self.camera.pose(&fkine(&self.robot, q));
        render::render(
            &self.scene,
            &pose,
            &self.camera.intrinsics,
            &self.opts,
            &mut self.rng,
        )
    }
}

impl CameraSource for RenderCamera {
    fn name(&self) -> String {
        "render".into()
    }

    fn size(&self) -> (u32, u32) {
        (self.camera.intrinsics.width, self.camera.intrinsics.height)
    }

    fn rate_hz(&self) -> f64 {
        1.0 / self.period.as_secs_f64()
    }

    fn grab(&mut self) -> Result<Frame, CameraError> {
        let now = Instant::now();
        if self.next > now {
            std::thread::sleep(self.next - now);
        }
        // Keep the rate; after falling behind, start again from now rather than burst.
        self.next = (self.next + self.period).max(Instant::now());
        let captured = Instant::now();
        let q = *self.joints.lock().unwrap_or_else(|e| e.into_inner());
        let image = self.render_at(&q);
        let frame = Frame {
            image,
            captured,
            index: self.index,
        };
        self.index += 1;
        Ok(frame)
    }
}
