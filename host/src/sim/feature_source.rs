//! Where the controller's features come from.

use crate::control::Feature;
use crate::robot::camera::Camera;
use nalgebra::{Isometry3, Point3};
use rand::SeedableRng;
use rand_distr::{Distribution, Normal};

/// What the camera looks at, at one instant.
#[derive(Debug, Clone, Copy)]
pub struct SceneView<'a> {
    /// Simulated time (s).
    pub t: f64,
    /// True camera pose in the base frame.
    pub camera_pose: &'a Isometry3<f64>,
    /// Target points in the base frame, in feature order.
    pub points: &'a [Point3<f64>],
}

/// A camera plus feature extraction. Polled every plant step; returns features when a new
/// measurement becomes available to the controller.
pub trait FeatureSource {
    /// Features available at `view.t`, if a new measurement arrived.
    fn poll(&mut self, view: &SceneView) -> Option<Vec<Feature>>;
    /// Delay from a frame's exposure to its delivery (s): the loop dates each measurement by
    /// its exposure, to predict from the joints at that instant [4.20].
    fn latency_s(&self) -> f64;
}

/// Exact projection of the target points by the true camera, sampled at the frame rate,
/// delivered after a processing latency, with optional Gaussian pixel noise. A point outside
/// the image (less a tracker-window margin) or behind the camera is reported lost.
#[derive(Debug, Clone)]
pub struct ExactProjection {
    camera: Camera,
    /// Frame period (s).
    pub period_s: f64,
    /// Delay from exposure to delivery (s).
    pub latency_s: f64,
    /// Pixels a feature must stay inside the border (half a 25x25 tracker window).
    pub margin_px: f64,
    noise: Option<Normal<f64>>,
    rng: rand_chacha::ChaCha8Rng,
    next_exposure: f64,
    pending: std::collections::VecDeque<(f64, Vec<Feature>)>,
}

impl ExactProjection {
    /// A camera at `fps` frames per second with `latency_s` delay and pixel noise sigma (px).
    pub fn new(
        camera: Camera,
        fps: f64,
        latency_s: f64,
        noise_px: f64,
        seed: u64,
    ) -> ExactProjection {
        ExactProjection {
            camera,
            period_s: 1.0 / fps,
            latency_s,
            margin_px: 12.0,
            noise: (noise_px > 0.0)
                .then(|| Normal::new(0.0, noise_px).expect("noise sigma is finite")),
            rng: rand_chacha::ChaCha8Rng::seed_from_u64(seed),
            next_exposure: 0.0,
            pending: Default::default(),
        }
    }

    /// The camera of scenario `s` in `world`: its frame rate, one frame of latency, its pixel
    /// noise, and no view margin when the scenario has no view limits.
    pub fn for_scenario(
        s: &crate::scenario::Scenario,
        world: &crate::scenario::world::World,
    ) -> ExactProjection {
        let mut src = ExactProjection::new(
            world.camera,
            s.camera_fps,
            1.0 / s.camera_fps,
            s.pixel_noise_px,
            s.seed.wrapping_add(7),
        );
        if !s.view_limits {
            src.margin_px = -1e9;
        }
        src
    }

    fn expose(&mut self, view: &SceneView) -> Vec<Feature> {
        let px = self.camera.project_world(view.camera_pose, view.points);
        px.into_iter()
            .map(|p| match p {
                Some(mut p) => {
                    if let Some(n) = &self.noise {
                        p.x += n.sample(&mut self.rng);
                        p.y += n.sample(&mut self.rng);
                    }
                    let lost = !self.camera.intrinsics.in_view(&p, self.margin_px);
                    Feature { px: p, lost }
                }
                None => Feature {
                    px: nalgebra::Vector2::zeros(),
                    lost: true,
                },
            })
            .collect()
    }
}

impl FeatureSource for ExactProjection {
    fn latency_s(&self) -> f64 {
        self.latency_s
    }

    fn poll(&mut self, view: &SceneView) -> Option<Vec<Feature>> {
        if view.t + 1e-9 >= self.next_exposure {
            let f = self.expose(view);
            self.pending
                .push_back((self.next_exposure + self.latency_s, f));
            self.next_exposure += self.period_s;
        }
        let mut out = None;
        while self
            .pending
            .front()
            .is_some_and(|(t, _)| *t <= view.t + 1e-9)
        {
            out = self.pending.pop_front().map(|(_, f)| f);
        }
        out
    }
}
