//! A simulated run: its settings, the controllers' model of a scenario, and the summary.
//!
//! Every run goes through the servo loop ([`crate::servo::run()`]) with the simulator as its
//! backend ([`super::exact_backend`]). Rates: the arm at `plant_dt` (1 kHz, RK4), the loop at
//! `rate_hz` (1 kHz by default: the whole chain's default and the rate of every exact-feature
//! table; the scenarios name no control rate), the camera at the scenario's frame rate with one
//! frame of latency. The error that counts is the true one: the mean pixel distance of the
//! (noise-free) projected features from the desired ones.

use super::feature_source::ExactProjection;
use crate::control::depth::DepthSource;
use crate::control::{
    proportional, quasi_newton, robust, Adaptation, Controller, Kind, VisualModel,
};
use crate::robot::camera::Camera;
use crate::robot::perturbed::SimArm;
use crate::robot::Robot;
use crate::scenario::world::World;
use crate::scenario::{DepthChoice, Scenario};
use nalgebra::Vector2;
use serde::Serialize;

/// Loop settings.
#[derive(Debug, Clone, Copy)]
pub struct RunOptions {
    /// Arm integration step (s).
    pub plant_dt: f64,
    /// The servo loop's rate (Hz).
    pub rate_hz: f64,
    /// Overrides the scenario's duration (s).
    pub duration_s: Option<f64>,
    /// End a static-target run once the error has stayed under the settling band this long (s).
    pub stop_when_settled_s: Option<f64>,
    /// Record a trace sample every this many camera frames (0: no trace).
    pub trace_every_frames: usize,
}

impl Default for RunOptions {
    fn default() -> Self {
        RunOptions {
            plant_dt: 1e-3,
            rate_hz: DEFAULT_RATE_HZ,
            duration_s: None,
            stop_when_settled_s: Some(3.0),
            trace_every_frames: 1,
        }
    }
}

/// The loop rate of a simulated run (Hz): the whole chain's default, at which every
/// exact-feature table of docs/reproduction.md is stated. The live loop's default is 200 Hz
/// (`vservo sim --rate 200` runs a scenario there).
pub const DEFAULT_RATE_HZ: f64 = 1000.0;

/// Features closer than this to the desired ones (mean, px) count as converged.
pub const CONVERGED_PX: f64 = 2.0;
/// Settling band: within max(CONVERGED_PX, this fraction of the initial error).
pub const SETTLING_FRACTION: f64 = 0.02;
/// The band a moving target's tracking error (mean, px) must enter and stay in to count as
/// followed. Chosen before measuring: the target's path (490 x 330 px at 80 cm, one lap in
/// 23-45 s) moves the features by about 1.2 px per camera frame, and a loop that trails it by
/// a few frames (the frame of latency, the tick's) is then 3-5 px behind; 5 px is that lag, a
/// fifth of the tracker's 25 px window.
pub const TRACKING_BAND_PX: f64 = 5.0;
/// A camera further than this from the desired pose at "convergence" settled at a wrong pose.
pub const WRONG_POSE_CM: f64 = 1.0;

/// The JSON summary of a run.
#[derive(Debug, Clone, Serialize, PartialEq, Default)]
pub struct Summary {
    /// Scenario name.
    pub scenario: String,
    /// Controller name.
    pub controller: String,
    /// The error entered the band (`band_px`) and stayed in it to the end, without a feature
    /// being lost: the features reached the desired ones (static target) or followed them
    /// (moving target).
    pub converged: bool,
    /// Time after which the error stayed in the band (`band_px`) to the end, for a static or a
    /// moving target (None if it did not end in the band).
    pub settling_time_s: Option<f64>,
    /// Mean feature error at the end (px).
    pub final_feature_error_px: f64,
    /// Time-averaged mean feature error over the scenario's duration (px); a run that settled
    /// and stopped early counts its final error for the remaining time.
    pub mean_feature_error_px: f64,
    /// Root of the time-averaged mean square feature error (px).
    pub rms_feature_error_px: f64,
    /// Initial mean feature error (px).
    pub initial_feature_error_px: f64,
    /// A feature was lost (left the view): the controller made its controlled stop.
    pub features_lost: bool,
    /// When the first feature was lost (s).
    pub lost_at_s: Option<f64>,
    /// Camera position error from the desired pose at the end (cm).
    pub final_pose_error_cm: f64,
    /// Camera orientation error at the end (deg).
    pub final_rotation_error_deg: f64,
    /// The image converged but the camera is elsewhere (an image-matching wrong pose).
    pub wrong_pose: bool,
    /// Largest joint torque commanded (N m), for the "no runaway torque" check.
    pub max_torque_nm: f64,
    /// Simulated time (s).
    pub sim_time_s: f64,
    /// Wall-clock time (s).
    pub wall_time_s: f64,
    /// The band (px) of `converged` and `settling_time_s`: max(2 px, 2 % of the initial error)
    /// for a static target, [`TRACKING_BAND_PX`] for a moving one.
    pub band_px: f64,
    /// RMS of the mean feature error after the settling time (px; None if it did not settle).
    pub rms_after_settling_px: Option<f64>,
    /// A moving target: how far the camera trails the pose that sees the target as desired
    /// (s, in whole camera frames), after settling or, if the error did not stay in the band,
    /// over the run's second half; None for a static target or a lost feature.
    pub lag_s: Option<f64>,
    /// Which loop and backend ran (the servo loop with the exact-feature simulator, or the
    /// whole chain).
    pub backend: String,
    /// Ticks the servo loop ran.
    pub loop_ticks: u64,
    /// Why the servo loop ended (its `EndReason`, kebab-case).
    pub loop_end: String,
}

impl Summary {
    /// Records which loop ran the run and how it ended.
    pub fn ran_through(&mut self, backend: &str, report: &crate::servo::LoopReport) {
        self.backend = backend.to_string();
        self.loop_ticks = report.ticks;
        self.loop_end = serde_json::to_value(&report.end)
            .ok()
            .and_then(|v| v.get("kind").and_then(|k| k.as_str().map(String::from)))
            .unwrap_or_default();
    }
}

/// One trace sample (per recorded camera frame).
#[derive(Debug, Clone, Serialize)]
pub struct TraceSample {
    /// Time (s).
    pub t: f64,
    /// Mean feature error (px).
    pub error_px: f64,
    /// True feature pixels.
    pub features: Vec<[f64; 2]>,
    /// Joint angles (rad).
    pub q: [f64; 6],
    /// True camera position in the base frame (m).
    pub camera_xyz: [f64; 3],
    /// Controller in its controlled stop.
    pub stopped: bool,
    /// The adaptive law's model at work at this frame (None for a law without one).
    #[serde(skip)]
    pub adaptation: Option<Adaptation>,
}

/// A finished run.
#[derive(Debug, Clone)]
pub struct SimResult {
    /// Summary.
    pub summary: Summary,
    /// Trace.
    pub trace: Vec<TraceSample>,
    /// Desired pixels.
    pub desired_px: Vec<Vector2<f64>>,
    /// Joint angles at the desired pose (rad), for joint-error plots.
    pub q_desired: [f64; 6],
    /// Desired camera position in the base frame (m) at t = 0.
    pub desired_camera_xyz: [f64; 3],
}

/// Why a run could not start.
pub type RunError = crate::scenario::world::WorldError;

/// The controller's model for a scenario: nominal robot, estimated camera (with the scenario's
/// intrinsic and mounting errors), depth source and Jacobian error.
pub fn controller_model(s: &Scenario, world: &World, robot: &Robot) -> VisualModel {
    let mut k = world.camera.intrinsics;
    let e = s.intrinsics_error;
    k.fx *= 1.0 + e;
    k.fy *= 1.0 + e;
    k.u0 += e * 0.1 * k.width as f64;
    k.v0 += e * 0.1 * k.height as f64;
    let camera = Camera {
        intrinsics: k,
        tool_to_camera: world.camera.tool_to_camera * hand_eye_error(s),
    };
    let depth = match (s.jacobian_depth_cm, s.depth_source) {
        (Some(z), _) => DepthSource::Fixed(z / 100.0),
        (None, DepthChoice::Desired) => DepthSource::Desired,
        (None, DepthChoice::Average) => DepthSource::Average,
        (None, DepthChoice::Online) => DepthSource::Online,
    };
    VisualModel::new(robot.clone(), camera, taught_depths(s, world), depth).with_jacobian_error(
        s.jacobian_error,
        s.seed,
        s.jacobian_error_mode,
    )
}

/// The depths the controller is given for the desired pose: the scenario's taught depth of the
/// target centre (`desired_depth_cm`) for every point, as the live arm gets its configured
/// `controller.desired_depth_cm` for every point (`vservo servo`). The true per-point depths of
/// the world (`World::desired_depths`) are the simulator's, not the controller's: the live arm
/// has no way to measure them.
pub fn taught_depths(s: &Scenario, world: &World) -> Vec<f64> {
    vec![s.desired_depth_cm / 100.0; world.desired_px.len()]
}

/// The scenario's error of the controller's camera mounting: a rotation by up to
/// `hand_eye_error_deg` about each camera axis, drawn once from the seed (its own stream, so
/// the Jacobian error of the same seed is unchanged).
pub fn hand_eye_error(s: &Scenario) -> nalgebra::Isometry3<f64> {
    use rand::{Rng, SeedableRng};
    let max = s.hand_eye_error_deg.to_radians();
    if max <= 0.0 {
        return nalgebra::Isometry3::identity();
    }
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(s.seed.wrapping_add(1000));
    let mut angle = || rng.random_range(-max..=max);
    let (rx, ry, rz) = (angle(), angle(), angle());
    nalgebra::Isometry3::from_parts(
        nalgebra::Translation3::identity(),
        nalgebra::UnitQuaternion::from_euler_angles(rx, ry, rz),
    )
}

/// The controllers' model of the arm for a scenario: the nominal PUMA 560 (rigid-body if the
/// scenario asks for the reference's simulation model). The simulated arm differs from it by the
/// scenario's `[plant]` table ([`sim_arm`]).
pub fn model_robot(s: &Scenario) -> Robot {
    let r = Robot::puma560();
    if s.rigid_body_arm {
        r.rigid_body()
    } else {
        r
    }
}

/// The simulated arm of a scenario: the nominal model perturbed by its `[plant]` table.
pub fn sim_arm(s: &Scenario) -> SimArm {
    SimArm::new(model_robot(s), &s.plant)
}

/// The robust law's gains for scenario `s`: the reference's simulation gains on the rigid-body
/// arm, its on-robot gains otherwise, with the scenario's joint-speed cap, least-squares
/// damping and target-velocity estimate.
pub fn robust_gains(s: &Scenario) -> robust::Gains {
    let base = if s.rigid_body_arm {
        robust::Gains::simulation()
    } else {
        robust::Gains::default()
    };
    robust::Gains {
        target_velocity: s.uses_target_velocity_estimate(),
        max_joint_speed: s.max_joint_speed_rad_s.unwrap_or(base.max_joint_speed),
        damping: s.pinv_damping.unwrap_or(0.0),
        ..base
    }
}

/// Builds the default controller of `kind` for scenario `s` on the nominal model (the robust
/// controller with [`robust_gains`]), with the scenario's joint-speed cap and least-squares
/// damping.
pub fn build_controller(kind: Kind, s: &Scenario, world: &World) -> Box<dyn Controller> {
    let model = controller_model(s, world, &model_robot(s));
    let cap = |default: f64| s.max_joint_speed_rad_s.unwrap_or(default);
    let damping = s.pinv_damping.unwrap_or(0.0);
    match kind {
        Kind::Robust => Box::new(robust::Robust::new(model, robust_gains(s))),
        Kind::Proportional => {
            let base = proportional::Gains::default();
            Box::new(proportional::Proportional::new(
                model,
                proportional::Gains {
                    max_joint_speed: cap(base.max_joint_speed),
                    damping,
                    friction_feedforward: s.joint_friction_feedforward,
                    ..base
                },
            ))
        }
        Kind::QuasiNewton => {
            let base = quasi_newton::Gains::default();
            Box::new(quasi_newton::QuasiNewton::new(
                model,
                quasi_newton::Gains {
                    max_joint_speed: cap(base.max_joint_speed),
                    damping,
                    friction_feedforward: s.joint_friction_feedforward,
                    ..base
                },
            ))
        }
    }
}

/// Runs scenario `s` with controller `kind`.
pub fn run(s: &Scenario, kind: Kind, opts: &RunOptions) -> Result<SimResult, RunError> {
    let plant = sim_arm(s);
    let world = World::new(s, &plant.model)?;
    let mut ctrl = build_controller(kind, s, &world);
    Ok(run_controller(s, &world, &plant, ctrl.as_mut(), opts))
}

/// Runs scenario `s` on `plant` with any controller (built on [`controller_model`]), the
/// scenario's exact features and the drives modelled directly, through the servo loop
/// ([`super::exact_backend`]).
pub fn run_controller(
    s: &Scenario,
    world: &World,
    plant: &SimArm,
    ctrl: &mut dyn Controller,
    opts: &RunOptions,
) -> SimResult {
    let model = controller_model(s, world, &model_robot(s));
    let mut source = ExactProjection::for_scenario(s, world);
    super::exact_backend::run(s, world, plant, ctrl, &model, &mut source, opts).0
}
