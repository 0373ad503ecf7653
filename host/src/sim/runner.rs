//! The simulation loop and its summary.
//!
//! Rates: the arm at `plant_dt` (1 kHz, RK4), the controller every `control_every` plant steps
//! (1 kHz by default; the loop accepts anything down to 200 Hz), the camera at the scenario's
//! frame rate with one frame of latency. The error that counts is the true one: the mean pixel
//! distance of the (noise-free) projected features from the desired ones.

use super::actuation::{Actuation, DirectDrives};
use super::evaluate::Evaluator;
use super::feature_source::{ExactProjection, FeatureSource, SceneView};
use super::plant_error::SimArm;
use super::scenario::{DepthChoice, Scenario};
use super::world::World;
use crate::control::depth::DepthSource;
use crate::control::{
    proportional, quasi_newton, robust, Adaptation, ControlInput, Controller, Feature, Kind,
    VisualModel,
};
use crate::robot::camera::Camera;
use crate::robot::{fkine, Robot};
use nalgebra::Vector2;
use serde::Serialize;

/// Loop settings.
#[derive(Debug, Clone, Copy)]
pub struct RunOptions {
    /// Arm integration step (s).
    pub plant_dt: f64,
    /// Controller period in plant steps.
    pub control_every: usize,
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
            control_every: 1,
            duration_s: None,
            stop_when_settled_s: Some(3.0),
            trace_every_frames: 1,
        }
    }
}

/// Features closer than this to the desired ones (mean, px) count as converged.
pub const CONVERGED_PX: f64 = 2.0;
/// Settling band: within max(CONVERGED_PX, this fraction of the initial error).
pub const SETTLING_FRACTION: f64 = 0.02;
/// A camera further than this from the desired pose at "convergence" settled at a wrong pose.
pub const WRONG_POSE_CM: f64 = 1.0;

/// The JSON summary of a run.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct Summary {
    /// Scenario name.
    pub scenario: String,
    /// Controller name.
    pub controller: String,
    /// Features reached the desired ones (static target) or followed it (moving target) without
    /// any being lost.
    pub converged: bool,
    /// Time after which the error stayed in the settling band (None if it never did).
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
pub type RunError = super::world::WorldError;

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
    VisualModel::new(robot.clone(), camera, world.desired_depths.clone(), depth)
        .with_jacobian_error(s.jacobian_error, s.seed, s.jacobian_error_mode)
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
    SimArm::new(s, model_robot(s))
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
        target_velocity: s.target_velocity_estimate,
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

/// Runs scenario `s` on `plant` with any controller, exact features and the drives modelled
/// directly (the host converting torques to volts with the nominal drives).
pub fn run_controller(
    s: &Scenario,
    world: &World,
    plant: &SimArm,
    ctrl: &mut dyn Controller,
    opts: &RunOptions,
) -> SimResult {
    let mut source = ExactProjection::for_scenario(s, world);
    run_with(
        s,
        world,
        plant,
        ctrl,
        &mut source,
        &mut DirectDrives::with_model(plant.model_drives()),
        opts,
    )
}

/// The loop, with any controller, feature source and actuation, on the simulated arm `plant`.
pub fn run_with(
    s: &Scenario,
    world: &World,
    plant: &SimArm,
    ctrl: &mut dyn Controller,
    source: &mut dyn FeatureSource,
    act: &mut dyn Actuation,
    opts: &RunOptions,
) -> SimResult {
    let wall = std::time::Instant::now();
    let duration = opts.duration_s.unwrap_or(s.duration_s);
    let mut arm = plant.arm(world.q_start);
    let dt = opts.plant_dt;
    let ctrl_dt = dt * opts.control_every as f64;
    let mut measured = act.measure(&arm, dt);
    ctrl.reset(&measured.q);
    let mut features: Vec<Feature> = vec![];
    let mut new_frame = false;
    let mut eval = Evaluator::new(
        s,
        duration,
        opts.stop_when_settled_s,
        opts.trace_every_frames,
    );
    let mut stopped = false;
    let steps = (duration / dt).round() as usize;
    for step in 0..steps {
        let t = step as f64 * dt;
        let cam = world.camera.pose(&fkine(&arm.robot, &arm.state.q));
        let pts = world.points_at(t);
        if let Some(f) = source.poll(&SceneView {
            t,
            camera_pose: &cam,
            points: &pts,
        }) {
            features = f;
            new_frame = true;
        }
        if step % opts.control_every == 0 && !features.is_empty() {
            let desired = &world.desired_px;
            let out = ctrl.step(&ControlInput {
                features: &features,
                new_frame,
                desired,
                q: measured.q,
                qd: measured.qd,
                dt: ctrl_dt,
            });
            new_frame = false;
            eval.control(t, &out.tau, out.stopped);
            eval.adapt(ctrl.adaptation());
            stopped = out.stopped;
            act.command(&arm, &out.tau, &measured);
        } else if features.is_empty() {
            // Before the first frame arrives the arm holds still under gravity compensation (the
            // host's, from the nominal model).
            let g = crate::robot::gravload(&plant.model, &measured.q);
            act.command(&arm, &g, &measured);
        }
        if eval.sample(world, t, &cam, &pts, &arm.state.q, stopped) {
            break;
        }
        act.step(&mut arm, dt);
        measured = act.measure(&arm, dt);
    }
    let cam = world.camera.pose(&fkine(&arm.robot, &arm.state.q));
    let summary = eval.finish(s, world, ctrl.name(), &cam, wall.elapsed().as_secs_f64());
    SimResult {
        summary,
        trace: eval.trace,
        desired_px: world.desired_px.clone(),
        q_desired: world.q_desired.into(),
        desired_camera_xyz: world.desired_camera.translation.vector.into(),
    }
}
