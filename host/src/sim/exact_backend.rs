//! The exact-feature simulation as a backend of the servo loop ([`crate::servo::run()`]): the
//! loop the live arm runs, with its latency compensation [4.20] and its safety checks, drives a
//! simulated arm instead of boards. Every study of §7 (the scenarios, the sweeps, the model-error
//! study, the ablation) runs through here, so no second loop decides a table.
//!
//! - **Plant**: the scenario's simulated arm ([`SimArm`]: the nominal model perturbed by its
//!   `[plant]` table), integrated by RK4 at `plant_dt` between the loop's ticks
//!   ([`Backend::wait_until`]).
//! - **Joints**: [`SimDrives`], the arm's own drives and encoders: the loop's volts become
//!   duties, the arm's angles come back quantised.
//! - **Camera**: a [`FeatureSource`] (the scenario's exact projection: its frame rate, its
//!   latency, its pixel noise), delivering each measurement with its exposure time.
//! - **Judge**: [`Evaluator`] on the true projection, the same as the whole chain's.

use super::actuation::SimDrives;
use super::evaluate::Evaluator;
use super::feature_source::{FeatureSource, SceneView};
use super::runner::{RunOptions, SimResult};
use crate::control::{Adaptation, Controller, Recorder, VisualModel};
use crate::robot::fkine;
use crate::robot::perturbed::SimArm;
use crate::scenario::world::World;
use crate::scenario::Scenario;
use crate::servo::{self, Backend, EndReason, JointBus, LoopConfig, LoopReport, Measurement};
use crate::servo::{Prediction, Stage, Tick};
use nalgebra::Vector6;
use std::sync::{Arc, Mutex};
use std::time::Instant;

/// What [`crate::sim::Summary::backend`] says of a run through this backend.
pub const BACKEND: &str = "servo::run, exact features, simulated drives";

/// The servo loop's settings for a simulated run of `s`: the rate asked for, the scenario's
/// duration, the arm's joint limits and the live loop's other checks; the frame-age limit is
/// three frame periods of the scenario's camera (the live default assumes 30 frames/s). The
/// end of a run is the evaluator's (on the true error), not the loop's settling rule (on the
/// measured one).
pub fn loop_config(s: &Scenario, model: &VisualModel, rate_hz: f64, duration_s: f64) -> LoopConfig {
    LoopConfig {
        rate_hz,
        duration_s,
        limits: model.robot.joint_limits(),
        settle_s: None,
        velocity_limit: Vector6::repeat(4.0),
        max_frame_age_s: 3.0 / s.camera_fps,
        ..LoopConfig::default()
    }
}

/// The simulator as the loop's backend.
pub struct ExactBackend<'a> {
    world: &'a World,
    joints: SimDrives,
    plant_t: f64,
    plant_dt: f64,
    source: &'a mut dyn FeatureSource,
    /// The true-error evaluation.
    pub eval: Evaluator,
    adaptation: Arc<Mutex<Option<Adaptation>>>,
    plant_s: f64,
}

impl<'a> ExactBackend<'a> {
    /// A backend on `plant` starting at the world's start pose.
    pub fn new(
        world: &'a World,
        plant: &SimArm,
        source: &'a mut dyn FeatureSource,
        eval: Evaluator,
        plant_dt: f64,
        adaptation: Arc<Mutex<Option<Adaptation>>>,
    ) -> ExactBackend<'a> {
        ExactBackend {
            world,
            joints: SimDrives::new(plant.arm(world.q_start)),
            plant_t: 0.0,
            plant_dt,
            source,
            eval,
            adaptation,
            plant_s: 0.0,
        }
    }

    fn camera_pose(&self) -> nalgebra::Isometry3<f64> {
        let arm = &self.joints.arm;
        self.world.camera.pose(&fkine(&arm.robot, &arm.state.q))
    }
}

impl Backend for ExactBackend<'_> {
    fn now(&self) -> f64 {
        self.plant_t
    }

    fn wait_until(&mut self, t: f64) {
        let wall = Instant::now();
        while self.plant_t + self.plant_dt <= t + 1e-12 {
            self.joints.step(self.plant_dt);
            self.plant_t += self.plant_dt;
            if !self.joints.arm.state.q.iter().all(|x| x.is_finite()) {
                break;
            }
        }
        // Between plant steps (a tick period that is not a multiple of plant_dt) the clock
        // still reads the tick's time.
        self.plant_t = self.plant_t.max(t);
        self.plant_s += wall.elapsed().as_secs_f64();
    }

    fn joints(&mut self) -> &mut dyn JointBus {
        &mut self.joints
    }

    fn poll_features(
        &mut self,
        t: f64,
        _q: &Vector6<f64>,
        _prediction: &Prediction,
    ) -> Option<Measurement> {
        let cam = self.camera_pose();
        let pts = self.world.points_at(t);
        let latency = self.source.latency_s();
        let features = self.source.poll(&SceneView {
            t,
            camera_pose: &cam,
            points: &pts,
        })?;
        Some(Measurement {
            features,
            exposure_t: t - latency,
        })
    }

    fn observe(&mut self, tick: &Tick) -> bool {
        let cam = self.camera_pose();
        let adaptation = self.adaptation.lock().ok().and_then(|a| *a);
        let q = self.joints.arm.state.q;
        self.eval.observe(self.world, tick, &cam, &q, adaptation)
    }

    fn stage_times(&self) -> Vec<(Stage, f64)> {
        vec![(Stage::Plant, self.plant_s)]
    }
}

/// Runs scenario `s` on `plant` with controller `ctrl` (on `model`, the controller's model),
/// features from `source`, through the servo loop at `opts.rate_hz`.
pub fn run(
    s: &Scenario,
    world: &World,
    plant: &SimArm,
    ctrl: &mut dyn Controller,
    model: &VisualModel,
    source: &mut dyn FeatureSource,
    opts: &RunOptions,
) -> (SimResult, LoopReport) {
    let wall = Instant::now();
    let duration = opts.duration_s.unwrap_or(s.duration_s);
    let (mut rec, adaptation) = Recorder::new(ctrl);
    let eval = Evaluator::new(
        s,
        duration,
        opts.stop_when_settled_s,
        opts.trace_every_frames,
    );
    let mut backend = ExactBackend::new(world, plant, source, eval, opts.plant_dt, adaptation);
    let cfg = loop_config(s, model, opts.rate_hz, duration);
    let drives = plant.model_drives();
    let report = servo::run(
        &mut backend,
        &mut rec,
        model,
        &drives,
        &world.desired_px,
        &cfg,
        None,
    );
    let cam = backend.camera_pose();
    let mut summary = backend
        .eval
        .finish(s, world, rec.name(), &cam, wall.elapsed().as_secs_f64());
    // A run the loop ended on a fault has not converged, whatever the image says.
    if report.end.is_fault() && !matches!(report.end, EndReason::FeaturesLost) {
        summary.converged = false;
    }
    summary.ran_through(BACKEND, &report);
    let trace = std::mem::take(&mut backend.eval.trace);
    (
        SimResult {
            summary,
            trace,
            desired_px: world.desired_px.clone(),
            q_desired: world.q_desired.into(),
            desired_camera_xyz: world.desired_camera.translation.vector.into(),
        },
        report,
    )
}
