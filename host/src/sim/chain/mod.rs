//! The whole chain in simulation: rendered frames, the AIS tracker, the controller,
//! and six simulated boards running the firmware's board core on the mock bus, driven through
//! the same servo loop ([`crate::servo::run()`]) and bus code as the live arm.
//!
//! The simulator is the loop's backend: waiting for the next tick integrates the arm (RK4 at
//! 1 kHz) on the duties the boards apply and feeds the boards' encoders from the joint angles;
//! polling features renders the camera's view at its frame rate and tracks it, delivering the
//! result one frame period after the exposure. Faults (a silent board, bit errors, occluded
//! features) are injected at set times; the loop's safety checks decide what happens.

use super::evaluate::Evaluator;
use super::feature_source::{ExactProjection, FeatureSource, SceneView};
use super::runner::{build_controller, controller_model, model_robot, sim_arm, SimResult};
use crate::bus::legacy::LegacyClient;
use crate::bus::mock::{JointHandle, LineFaults, MockBus};
use crate::bus::v2::V2Client;
use crate::bus::BusStats;
use crate::control::{Adaptation, Controller, Feature, Kind, Recorder};
use crate::render::{self, CameraRun, RenderOptions, Scene};
use crate::robot::fkine;
use crate::scenario::world::World;
use crate::scenario::Scenario;
use crate::servo::coupled_arm::{CoupledArm, PLANT_DT_S};
use crate::servo::{self, Backend, EndReason, JointBus, JointScale, LoopConfig, Measurement};
use crate::servo::{LoopReport, Prediction, Stage, Tick};
use crate::vision::calib::{intrinsics, Distortion, Lens};
use crate::vision::{AisTracker, AisTrackerConfig, GreyImage};
use nalgebra::Vector6;
use std::collections::VecDeque;
use std::time::Instant;

mod backend;
mod fault;
mod frames;
mod teach;

use backend::*;
pub use fault::Fault;
use frames::*;
use teach::*;

/// Where the controller's features come from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, clap::ValueEnum)]
#[serde(rename_all = "kebab-case")]
pub enum FeatureMode {
    /// Rendered frames tracked by the AIS tracker.
    Tracked,
    /// The exact projection of the target points (for comparison).
    Exact,
}
/// Which simulated boards sit on the bus.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, clap::ValueEnum)]
#[serde(rename_all = "kebab-case")]
pub enum BusKind {
    /// v2 boards running the firmware's board core.
    V2,
    /// The firmware's board core in legacy (PIC-protocol) mode.
    Legacy,
}
/// Settings of a whole-chain run.
#[derive(Debug, Clone)]
pub struct ChainOptions {
    /// Tracked (rendered) or exact features.
    pub features: FeatureMode,
    /// Boards on the bus.
    pub bus: BusKind,
    /// Bus baud rate.
    pub baud: u32,
    /// Control (bus) rate (Hz).
    pub rate_hz: f64,
    /// Overrides the scenario's duration (s).
    pub duration_s: Option<f64>,
    /// End a static-target run this long after its error settled (s).
    pub stop_when_settled_s: Option<f64>,
    /// Faults to inject.
    pub faults: Vec<Fault>,
    /// Renderer settings.
    pub render: RenderOptions,
    /// AisTracker settings.
    pub tracker: AisTrackerConfig,
    /// Record a trace sample every this many camera frames.
    pub trace_every_frames: usize,
    /// Joints with a power-off brake (the arm's [`crate::robot::plant::Brakes`], engaged while
    /// their board's brake output is not released).
    pub brakes: [bool; 6],
    /// After the loop's stop, go on simulating the stopped arm this long and report how far
    /// each joint moved ([`ChainResult::sag_deg`]); 0: not at all.
    pub after_stop_s: f64,
    /// Hand the controller the raw (distorted) pixels the tracker measures instead of
    /// undistorting them with the camera's distortion: what undistortion buys, measured.
    pub raw_features: bool,
    /// Render every pixel of every frame. Otherwise a frame is rendered only where the
    /// tracker will read it ([`crate::vision::AisTracker::reads`]), which gives the same
    /// run; frames handed to a frame hook are always whole.
    pub whole_frames: bool,
}
impl Default for ChainOptions {
    fn default() -> Self {
        ChainOptions {
            features: FeatureMode::Tracked,
            bus: BusKind::V2,
            baud: 1_000_000,
            rate_hz: 1000.0,
            duration_s: None,
            stop_when_settled_s: Some(3.0),
            faults: Vec::new(),
            render: RenderOptions::default(),
            tracker: AisTrackerConfig::default(),
            trace_every_frames: 1,
            brakes: [false; 6],
            after_stop_s: 0.0,
            raw_features: false,
            whole_frames: false,
        }
    }
}
/// Why a whole-chain run could not start.
#[derive(Debug, thiserror::Error)]
pub enum ChainError {
    /// The scenario is out of reach.
    #[error(transparent)]
    World(#[from] crate::scenario::world::WorldError),
    /// The scene cannot be built.
    #[error(transparent)]
    Scene(#[from] crate::scenario::TargetError),
    /// The tracker cannot start on the first frame.
    #[error("the tracker cannot start on the first rendered frame: {0}")]
    AisTracker(crate::vision::VisionError),
    /// The tracker cannot find a feature in the desired image: the teach fails, as the live
    /// `vservo servo teach` does, rather than hand the controller a goal nobody measured.
    #[error(
        "teach: the tracker cannot find feature {feature} in the desired image (near \
         {u:.0},{v:.0}): it is covered, out of view, or changed since the first frame"
    )]
    Teach {
        /// The feature (1-based).
        feature: usize,
        /// Where the exact projection puts it (px).
        u: f64,
        /// See `u`.
        v: f64,
    },
    /// Bad option.
    #[error("{0}")]
    Option(String),
}
/// What a whole-chain run produced.
#[derive(Debug, Clone)]
pub struct ChainResult {
    /// The true-error evaluation (same as the exact-feature runner's) and trace.
    pub sim: SimResult,
    /// The loop's own report (end reason, timings, frames, bus errors).
    pub report: LoopReport,
    /// The client's bus statistics.
    pub bus: BusStats,
    /// Whether every board's applied duty was 0 at the end (checked on the simulated boards).
    pub boards_stopped: bool,
    /// How far each joint moved (deg) in the `after_stop_s` after the stop: the sag of the
    /// joints without a brake.
    pub sag_deg: Option<[f64; 6]>,
}
/// Called with every frame the chain's camera rendered and its tracked features (overlays,
/// animations).
pub type FrameHook<'h> = &'h mut (dyn FnMut(f64, &GreyImage, &[Feature]) + Send);
/// Called with the simulated time at every tick (a progress bar).
pub type ProgressHook<'h> = &'h mut (dyn FnMut(f64) + Send);
/// Runs scenario `s` through the whole chain with controller `kind`. `progress` is called with
/// the simulated time at every tick; `frame_hook` with every rendered frame and its features.
pub fn run_chain<'h>(
    s: &Scenario,
    kind: Kind,
    opts: &ChainOptions,
    progress: Option<ProgressHook<'h>>,
    frame_hook: Option<FrameHook<'h>>,
) -> Result<ChainResult, ChainError> {
    // On one of rayon's threads: the renderer's and the tracker's parallel loops, a dozen a
    // frame, then start without handing their work to the pool and sleeping on a lock until
    // it is done, which cost a fifth of a run's time. A run started outside any pool gets one
    // of its own, as many threads as the global pool, and renders its frames beside the loop
    // ([`frames`]); a run on a pool's thread (a sweep's) renders in line.
    if rayon::current_thread_index().is_none() {
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(rayon::current_num_threads())
            .thread_name(|i| format!("chain-{i}"))
            .build();
        if let Ok(pool) = pool {
            return pool
                .install(|| run_chain_on_this_thread(s, kind, opts, progress, frame_hook, true));
        }
    }
    rayon::scope(|_| run_chain_on_this_thread(s, kind, opts, progress, frame_hook, false))
}

/// [`run_chain`] on a thread of a rayon pool; `frames_beside`: frames are rendered and tracked
/// beside the loop, on the pool's other threads (a pool that is the run's own).
fn run_chain_on_this_thread<'h>(
    s: &Scenario,
    kind: Kind,
    opts: &ChainOptions,
    progress: Option<ProgressHook<'h>>,
    frame_hook: Option<FrameHook<'h>>,
    frames_beside: bool,
) -> Result<ChainResult, ChainError> {
    if !(opts.rate_hz.is_finite() && (50.0..=5000.0).contains(&opts.rate_hz)) {
        return Err(ChainError::Option(format!(
            "the control rate must be in [50, 5000] Hz, got {}",
            opts.rate_hz
        )));
    }
    let wall = Instant::now();
    let robot = model_robot(s);
    let plant = sim_arm(s);
    let world = World::new(s, &robot)?;
    let mut ctrl = build_controller(kind, s, &world);
    let model = controller_model(s, &world, &robot);
    let mut desired = world.desired_px.clone();
    let vision = match opts.features {
        FeatureMode::Exact => Vision::Exact(ExactProjection::for_scenario(s, &world)),
        FeatureMode::Tracked => {
            let mut scene = crate::scenario::scenario_scene(s.target, &world, s.seed)?;
            let mut camera = s.camera_model.start(s.camera_seed());
            // The user clicks (and the occluder covers) the features where the camera's lens
            // puts them; the controller sees them through its own.
            let image_lens = camera_lens(s, &world);
            let lens = controller_lens(&image_lens, opts);
            let (tracker, taught) = teach(
                &world,
                &mut scene,
                opts,
                &robot,
                &mut camera,
                (&image_lens, &lens),
            )?;
            desired = taught;
            Vision::Tracked {
                work: Some(FrameWork { tracker, scene }),
                in_flight: None,
                threads: FrameThreads::new(frames_beside),
                next_exposure: 0.0,
                period: 1.0 / s.camera_fps,
                pending: VecDeque::new(),
                camera,
                image_lens,
                lens,
            }
        }
    };
    let mut arm = plant.arm(world.q_start);
    // Brakes sized from the nominal arm, as a lab sizes them from the data sheet.
    arm.brakes = crate::robot::plant::Brakes::sized_for(&robot, opts.brakes);
    let mut scale = JointScale::from_drives(&arm.drives, &robot.joint_limits());
    for (s, &b) in scale.iter_mut().zip(&opts.brakes) {
        s.brake = b;
    }
    let (bus, joints): (MockBus, Box<dyn JointBus>) = match opts.bus {
        BusKind::V2 => {
            let bus = MockBus::v2(6, opts.baud).with_seed(s.seed);
            let c = V2Client::new(bus.port());
            (bus, Box::new(servo::V2Joints::new(c, &scale)))
        }
        BusKind::Legacy => {
            let bus = MockBus::legacy(6, opts.baud).with_seed(s.seed);
            let c = LegacyClient::new(bus.port());
            let full = joint_fw::board::LEGACY_PWM_FULL as f64;
            (bus, Box::new(servo::LegacyJoints::new(c, &scale, full)))
        }
    };
    let handles: Vec<JointHandle> = bus
        .addresses()
        .iter()
        .filter_map(|a| bus.joint(*a))
        .collect();
    let duration = opts.duration_s.unwrap_or(s.duration_s);
    let (mut ctrl, adaptation) = Recorder::new(ctrl.as_mut());
    let mut backend = SimChain {
        world: &world,
        opts,
        plant: CoupledArm::new(arm, handles, scale.to_vec()),
        bus: bus.clone(),
        joints,
        vision,
        eval: Evaluator::new(
            s,
            duration,
            opts.stop_when_settled_s,
            opts.trace_every_frames,
        ),
        faults: opts.faults.iter().map(|f| (*f, false)).collect(),
        render_s: 0.0,
        track_s: 0.0,
        plant_s: 0.0,
        progress,
        frame_hook,
        adaptation,
        history: VecDeque::new(),
    };
    let cfg = LoopConfig {
        rate_hz: opts.rate_hz,
        duration_s: duration,
        limits: robot.joint_limits(),
        home: Some(world.q_start),
        settle_s: None,
        velocity_limit: Vector6::repeat(4.0),
        max_frame_age_s: 3.0 / s.camera_fps,
        ..LoopConfig::default()
    };
    let report = servo::run(
        &mut backend,
        &mut ctrl,
        &model,
        &model.drives,
        &desired,
        &cfg,
        None,
    );
    backend.flush_frames();
    let boards_stopped = backend.plant.boards_stopped();
    let sag_deg = (opts.after_stop_s > 0.0).then(|| {
        let q0 = backend.plant.arm.state.q;
        let t = backend.now() + opts.after_stop_s;
        backend.wait_until(t);
        let d = (backend.plant.arm.state.q - q0).abs();
        std::array::from_fn(|i| d[i].to_degrees())
    });
    let bus_stats = backend.joints.stats();
    let cam = backend.camera_pose();
    let mut summary =
        backend
            .eval
            .finish(s, &world, ctrl.name(), &cam, wall.elapsed().as_secs_f64());
    // A run the loop ended on a fault has not converged, whatever the image says.
    if report.end.is_fault() && !matches!(report.end, EndReason::FeaturesLost) {
        summary.converged = false;
    }
    summary.ran_through(
        &format!(
            "servo::run, whole chain ({:?} features, {:?} bus)",
            opts.features, opts.bus
        ),
        &report,
    );
    let trace = std::mem::take(&mut backend.eval.trace);
    drop(backend);
    Ok(ChainResult {
        sim: SimResult {
            summary,
            trace,
            desired_px: world.desired_px.clone(),
            q_desired: world.q_desired.into(),
            desired_camera_xyz: world.desired_camera.translation.vector.into(),
        },
        report,
        bus: bus_stats,
        boards_stopped,
        sag_deg,
    })
}
