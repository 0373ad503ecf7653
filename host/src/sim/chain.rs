//! The whole chain in simulation: rendered frames, the AIS tracker, the controller,
//! and six simulated boards running the firmware's board core on the mock bus, driven through
//! the same servo loop ([`crate::servo::run`]) and bus code as the live arm.
//!
//! The simulator is the loop's backend: waiting for the next tick integrates the arm (RK4 at
//! 1 kHz) on the duties the boards apply and feeds the boards' encoders from the joint angles;
//! polling features renders the camera's view at its frame rate and tracks it, delivering the
//! result one frame period after the exposure. Faults (a silent board, bit errors, occluded
//! features) are injected at set times; the loop's safety checks decide what happens.

use super::coupled_arm::{CoupledArm, PLANT_DT_S};
use super::evaluate::Evaluator;
use super::feature_source::{ExactProjection, FeatureSource, SceneView};
use super::runner::{build_controller, controller_model, model_robot, sim_arm, SimResult};
use super::scenario::Scenario;
use super::world::World;
use crate::bus::legacy::LegacyClient;
use crate::bus::mock::{JointHandle, LineFaults, MockBus};
use crate::bus::v2::V2Client;
use crate::bus::BusStats;
use crate::control::{Adaptation, Controller, Feature, Kind, Recorder};
use crate::render::{self, CameraRun, RenderOptions, Scene};
use crate::robot::fkine;
use crate::servo::{self, Backend, EndReason, JointBus, JointScale, LoopConfig, Measurement};
use crate::servo::{LoopReport, Prediction, Stage, Tick};
use crate::vision::calib::{intrinsics, Distortion, Lens};
use crate::vision::{GreyImage, Tracker, TrackerConfig};
use nalgebra::Vector6;
use std::collections::VecDeque;
use std::time::Instant;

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

/// A fault injected during a run.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
#[serde(tag = "kind", rename_all = "kebab-case")]
pub enum Fault {
    /// Joint `joint` (1-based) stops answering from `at_s`.
    SilentBoard {
        /// Joint (1-based).
        joint: u8,
        /// From (s).
        at_s: f64,
    },
    /// Joint `joint`'s board (1-based) resets at `at_s`, as at power-up (a brown-out).
    BoardReset {
        /// Joint (1-based).
        joint: u8,
        /// At (s).
        at_s: f64,
    },
    /// Bit errors on the line from `at_s` (probability per bit).
    BitErrors {
        /// Bit error rate.
        ber: f64,
        /// From (s).
        at_s: f64,
    },
    /// Something passes in front of the features from `at_s` for `for_s`.
    Occlusion {
        /// The feature (0-based), or every feature.
        feature: Option<usize>,
        /// From (s).
        at_s: f64,
        /// For (s).
        for_s: f64,
    },
    /// Something covers the features in the desired image while the goal is taught (a bad
    /// teach to rehearse): the teach must fail.
    TeachOcclusion {
        /// The feature (0-based), or every feature.
        feature: Option<usize>,
    },
}

impl Fault {
    /// Parses `silent:J@T`, `reset:J@T`, `ber:RATE@T`, `occlude[:F]@T[+D]` (D defaults to
    /// 5 s) and `occlude[:F]@teach`.
    pub fn parse(s: &str) -> Result<Fault, String> {
        let bad = || {
            format!(
                "bad fault {s:?}: expected silent:JOINT@SECONDS, reset:JOINT@SECONDS, \
                 ber:RATE@SECONDS, occlude[:FEATURE]@SECONDS[+DURATION] or \
                 occlude[:FEATURE]@teach"
            )
        };
        let (what, when) = s.split_once('@').ok_or_else(bad)?;
        if when.trim() == "teach" {
            return match what.split_once(':') {
                None if what == "occlude" => Ok(Fault::TeachOcclusion { feature: None }),
                Some(("occlude", f)) => Ok(Fault::TeachOcclusion {
                    feature: Some(f.trim().parse::<usize>().map_err(|_| bad())?),
                }),
                _ => Err(bad()),
            };
        }
        let (at, dur) = match when.split_once('+') {
            Some((a, d)) => (a, Some(d)),
            None => (when, None),
        };
        let num = |x: &str| -> Result<f64, String> {
            x.trim()
                .parse::<f64>()
                .ok()
                .filter(|v| v.is_finite() && *v >= 0.0)
                .ok_or_else(bad)
        };
        let at_s = num(at)?;
        let (kind, arg) = match what.split_once(':') {
            Some((k, a)) => (k, Some(a)),
            None => (what, None),
        };
        let joint = |j: &str| {
            j.trim()
                .parse::<u8>()
                .ok()
                .filter(|j| (1..=6).contains(j))
                .ok_or_else(|| format!("bad fault {s:?}: joint must be 1..=6"))
        };
        match (kind, arg) {
            ("silent", Some(j)) => Ok(Fault::SilentBoard {
                joint: joint(j)?,
                at_s,
            }),
            ("reset", Some(j)) => Ok(Fault::BoardReset {
                joint: joint(j)?,
                at_s,
            }),
            ("ber", Some(r)) => {
                let ber = num(r)?;
                if ber > 0.5 {
                    return Err(format!("bad fault {s:?}: a bit error rate is at most 0.5"));
                }
                Ok(Fault::BitErrors { ber, at_s })
            }
            ("occlude", f) => Ok(Fault::Occlusion {
                feature: match f {
                    Some(f) => Some(f.trim().parse::<usize>().map_err(|_| bad())?),
                    None => None,
                },
                at_s,
                for_s: dur.map(num).transpose()?.unwrap_or(5.0),
            }),
            _ => Err(bad()),
        }
    }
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
    /// Tracker settings.
    pub tracker: TrackerConfig,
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
            tracker: TrackerConfig::default(),
            trace_every_frames: 1,
            brakes: [false; 6],
            after_stop_s: 0.0,
            raw_features: false,
        }
    }
}

/// Why a whole-chain run could not start.
#[derive(Debug, thiserror::Error)]
pub enum ChainError {
    /// The scenario is out of reach.
    #[error(transparent)]
    World(#[from] super::world::WorldError),
    /// The scene cannot be built.
    #[error(transparent)]
    Scene(#[from] render::TargetError),
    /// The tracker cannot start on the first frame.
    #[error("the tracker cannot start on the first rendered frame: {0}")]
    Tracker(crate::vision::VisionError),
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
pub type FrameHook<'h> = &'h mut dyn FnMut(f64, &GreyImage, &[Feature]);
/// Called with the simulated time at every tick (a progress bar).
pub type ProgressHook<'h> = &'h mut dyn FnMut(f64);

/// One per run, so the size of its variants does not matter.
#[allow(clippy::large_enum_variant)]
enum Vision {
    Exact(ExactProjection),
    Tracked {
        tracker: Tracker,
        scene: Scene,
        next_exposure: f64,
        period: f64,
        pending: VecDeque<(f64, Measurement)>,
        camera: CameraRun,
        /// Where the camera's lens puts each ray (for the occluder).
        image_lens: Lens,
        /// Raw (tracker) pixels to the controller's ideal ones and back.
        lens: Lens,
    },
}

/// How long the joint history for motion blur reaches back (s): longer than any exposure.
const HISTORY_S: f64 = 0.15;
/// Largest image motion of a feature between two sub-views of a blurred exposure (px).
const BLUR_STEP_PX: f64 = 1.0;
/// Most sub-views of one exposure.
const BLUR_MAX_VIEWS: usize = 8;

struct SimChain<'a, 'h> {
    world: &'a World,
    opts: &'a ChainOptions,
    /// The simulated arm wired to the boards.
    plant: CoupledArm,
    bus: MockBus,
    joints: Box<dyn JointBus>,
    vision: Vision,
    eval: Evaluator,
    faults: Vec<(Fault, bool)>,
    render_s: f64,
    track_s: f64,
    plant_s: f64,
    progress: Option<ProgressHook<'h>>,
    frame_hook: Option<FrameHook<'h>>,
    adaptation: std::sync::Arc<std::sync::Mutex<Option<Adaptation>>>,
    /// The arm's joint angles at every plant step of the last [`HISTORY_S`], for the camera's
    /// motion during an exposure.
    history: VecDeque<(f64, Vector6<f64>)>,
}

impl SimChain<'_, '_> {
    fn inject_faults(&mut self, t: f64) {
        for (f, done) in self.faults.iter_mut() {
            if *done {
                continue;
            }
            match *f {
                Fault::SilentBoard { joint, at_s } if t >= at_s => {
                    self.bus.set_silent(joint, true);
                    *done = true;
                }
                Fault::BoardReset { joint, at_s } if t >= at_s => {
                    self.bus.reset(joint);
                    *done = true;
                }
                Fault::BitErrors { ber, at_s } if t >= at_s => {
                    self.bus.set_line_faults(LineFaults {
                        bit_error_rate: ber,
                        drop_rate: 0.0,
                    });
                    *done = true;
                }
                _ => {}
            }
        }
    }

    fn occlusions(&self, t: f64) -> Vec<Option<usize>> {
        self.faults
            .iter()
            .filter_map(|(f, _)| match *f {
                Fault::Occlusion {
                    feature,
                    at_s,
                    for_s,
                } if t >= at_s && t < at_s + for_s => Some(feature),
                _ => None,
            })
            .collect()
    }

    fn camera_pose(&self) -> nalgebra::Isometry3<f64> {
        self.world
            .camera
            .pose(&fkine(&self.plant.arm.robot, &self.plant.arm.state.q))
    }
}

/// The joint angles at time `t`, linearly between the recorded plant steps (before the
/// history: its oldest sample; after it: `now`).
fn joints_at(history: &VecDeque<(f64, Vector6<f64>)>, now: &Vector6<f64>, t: f64) -> Vector6<f64> {
    let i = history.partition_point(|(th, _)| *th < t);
    match (
        i.checked_sub(1).and_then(|j| history.get(j)),
        history.get(i),
    ) {
        (Some((ta, qa)), Some((tb, qb))) if tb > ta => qa + (qb - qa) * ((t - ta) / (tb - ta)),
        (_, Some((_, q))) | (Some((_, q)), None) => *q,
        (None, None) => *now,
    }
}

/// The camera poses of an exposure of `exposure_s` ending at `t`: the middles of as many equal
/// parts as keep every target point's image motion between two of them within
/// [`BLUR_STEP_PX`] (at most [`BLUR_MAX_VIEWS`]; a still camera: one view).
fn exposure_poses(
    world: &World,
    robot: &crate::robot::Robot,
    history: &VecDeque<(f64, Vector6<f64>)>,
    now: &Vector6<f64>,
    t: f64,
    exposure_s: f64,
    points: &[nalgebra::Point3<f64>],
) -> Vec<nalgebra::Isometry3<f64>> {
    let pose = |tq: f64| {
        world
            .camera
            .pose(&fkine(robot, &joints_at(history, now, tq)))
    };
    if exposure_s <= 0.0 {
        return vec![pose(t)];
    }
    let (a, b) = (pose(t - exposure_s), pose(t));
    let (pa, pb) = (
        world.camera.project_world(&a, points),
        world.camera.project_world(&b, points),
    );
    let travel = pa
        .iter()
        .zip(&pb)
        .filter_map(|(x, y)| Some((x.as_ref()? - y.as_ref()?).norm()))
        .fold(0.0f64, f64::max);
    let n = ((travel / BLUR_STEP_PX).ceil() as usize).clamp(1, BLUR_MAX_VIEWS);
    (0..n)
        .map(|i| pose(t - exposure_s + (i as f64 + 0.5) * exposure_s / n as f64))
        .collect()
}

/// Paints a flat occluder (a hand, a cable) over the features it hides.
fn occlude(img: &mut GreyImage, centres: &[nalgebra::Vector2<f64>], half: isize) {
    let (w, h) = (img.width() as isize, img.height() as isize);
    for c in centres {
        let (cu, cv) = (c.x.round() as isize, c.y.round() as isize);
        for v in (cv - half).max(0)..(cv + half).min(h) {
            for u in (cu - half).max(0)..(cu + half).min(w) {
                img.set(u as usize, v as usize, 0.08);
            }
        }
    }
}

impl Backend for SimChain<'_, '_> {
    fn now(&self) -> f64 {
        self.bus.now().as_secs_f64()
    }

    fn wait_until(&mut self, t: f64) {
        let wall = Instant::now();
        while self.plant.time() + PLANT_DT_S <= t + 1e-12 {
            if !self.plant.step() {
                break;
            }
            let tp = self.plant.time();
            self.history.push_back((tp, self.plant.arm.state.q));
            while self
                .history
                .front()
                .is_some_and(|(th, _)| *th < tp - HISTORY_S)
            {
                self.history.pop_front();
            }
            let tb = std::time::Duration::from_secs_f64(tp);
            if self.bus.now() < tb {
                self.bus.advance_to(tb);
            }
        }
        let tb = std::time::Duration::from_secs_f64(t.max(0.0));
        if self.bus.now() < tb {
            self.bus.advance_to(tb);
        }
        self.inject_faults(t);
        if let Some(p) = self.progress.as_deref_mut() {
            p(t);
        }
        self.plant_s += wall.elapsed().as_secs_f64();
    }

    fn joints(&mut self) -> &mut dyn JointBus {
        self.joints.as_mut()
    }

    fn poll_features(
        &mut self,
        t: f64,
        q: &Vector6<f64>,
        prediction: &Prediction,
    ) -> Option<Measurement> {
        let cam = self.camera_pose();
        let pts = self.world.points_at(t);
        let occluded = self.occlusions(t);
        match &mut self.vision {
            Vision::Exact(src) => {
                let latency = src.latency_s;
                let mut f = src.poll(&SceneView {
                    t,
                    camera_pose: &cam,
                    points: &pts,
                })?;
                for (i, f) in f.iter_mut().enumerate() {
                    if occluded.iter().any(|o| o.is_none_or(|k| k == i)) {
                        f.lost = true;
                    }
                }
                Some(Measurement {
                    features: f,
                    exposure_t: t - latency,
                })
            }
            Vision::Tracked {
                tracker,
                scene,
                next_exposure,
                period,
                pending,
                camera,
                image_lens,
                lens,
            } => {
                if t + 1e-9 >= *next_exposure {
                    let shutter = *next_exposure;
                    *next_exposure += *period;
                    let wall = Instant::now();
                    let frame = camera.frame(t, &self.opts.render);
                    // The image is timed at the middle of its exposure.
                    let exposure = shutter - frame.exposure_s / 2.0;
                    scene.follow(self.world, exposure);
                    let k = self.world.camera.intrinsics;
                    let q_now = self.plant.arm.state.q;
                    let poses = exposure_poses(
                        self.world,
                        &self.plant.arm.robot,
                        &self.history,
                        &q_now,
                        t,
                        frame.exposure_s,
                        &pts,
                    );
                    let mut img =
                        render::render_exposure(scene, &poses, &k, &frame.opts, frame.noise_seed);
                    if !occluded.is_empty() {
                        let px = self.world.camera.project_world(&cam, &pts);
                        let hidden: Vec<_> = px
                            .iter()
                            .enumerate()
                            .filter(|(i, _)| occluded.iter().any(|o| o.is_none_or(|k| k == *i)))
                            .filter_map(|(_, p)| p.map(|p| image_lens.raw(p)))
                            .collect();
                        occlude(&mut img, &hidden, 30);
                    }
                    self.render_s += wall.elapsed().as_secs_f64();
                    let wall = Instant::now();
                    // The loop's clock is the exposure time here: predict at the joints it read.
                    let hints = crate::servo::lens::hints_to_raw(lens, prediction.hints_at(q));
                    let states = tracker.update_with_hints(&img, &hints);
                    self.track_s += wall.elapsed().as_secs_f64();
                    let features: Vec<Feature> = match states {
                        Ok(st) => st
                            .iter()
                            .map(|s| Feature {
                                px: nalgebra::Vector2::new(s.u as f64, s.v as f64),
                                lost: s.lost
                                    || !k.in_view(
                                        &nalgebra::Vector2::new(s.u as f64, s.v as f64),
                                        12.0,
                                    ),
                            })
                            .collect(),
                        // Frame sizes never change in the simulator; count it as all lost.
                        Err(_) => vec![
                            Feature {
                                px: nalgebra::Vector2::zeros(),
                                lost: true
                            };
                            tracker.len()
                        ],
                    };
                    if let Some(hook) = self.frame_hook.as_deref_mut() {
                        hook(exposure, &img, &features);
                    }
                    let mut features = features;
                    crate::servo::lens::to_ideal(lens, &mut features);
                    pending.push_back((
                        shutter + *period,
                        Measurement {
                            features,
                            exposure_t: exposure,
                        },
                    ));
                }
                let mut out = None;
                while pending.front().is_some_and(|(td, _)| *td <= t + 1e-9) {
                    out = pending.pop_front().map(|(_, m)| m);
                }
                out
            }
        }
    }

    fn observe(&mut self, tick: &Tick) -> bool {
        self.eval.control(tick.t, &tick.tau, tick.holding);
        self.eval
            .adapt(self.adaptation.lock().ok().and_then(|a| *a));
        let cam = self.camera_pose();
        let pts = self.world.points_at(tick.t);
        let q = self.plant.arm.state.q;
        let done = self
            .eval
            .sample(self.world, tick.t, &cam, &pts, &q, tick.holding);
        // After a loss the loop's own hold-then-stop decides the end.
        done && self.eval.lost_at.is_none()
    }

    fn stage_times(&self) -> Vec<(Stage, f64)> {
        vec![
            (Stage::Render, self.render_s),
            (Stage::Track, self.track_s),
            (Stage::Plant, self.plant_s),
        ]
    }
}

/// The scenario camera's lens: where its frames put each ray (the renderer's distortion).
fn camera_lens(s: &Scenario, world: &World) -> Lens {
    let k = world.camera.intrinsics;
    Lens::new(
        intrinsics(k.fx, k.fy, 0.0, k.u0, k.v0),
        s.camera_model.distortion,
    )
}

/// The lens the controller's features go through: the camera's, as a calibration would give
/// it, or none with [`ChainOptions::raw_features`].
fn controller_lens(camera: &Lens, opts: &ChainOptions) -> Lens {
    if opts.raw_features {
        Lens::new(camera.k, Distortion::default())
    } else {
        *camera
    }
}

/// Teaching by showing. The user points the features out in the first frame, at the starting
/// pose (the target points' projections, as a user would click them), and the tracker takes its
/// templates there; the desired features are where that tracker finds them in the desired image,
/// rendered with the arm at the desired pose. So at the goal the controller asks for what the
/// tracker will measure there, not for exact projections it cannot see. A feature the tracker
/// cannot find there is an error ([`ChainError::Teach`]): no exact projection stands in for it.
/// Occlusions of the run do not apply to the teach, except [`Fault::TeachOcclusion`].
fn teach(
    world: &World,
    scene: &mut Scene,
    opts: &ChainOptions,
    robot: &crate::robot::Robot,
    camera: &mut CameraRun,
    (image_lens, lens): (&Lens, &Lens),
) -> Result<(Tracker, Vec<nalgebra::Vector2<f64>>), ChainError> {
    scene.follow(world, 0.0);
    let k = world.camera.intrinsics;
    // The arm stands still for both pictures: one view each, no motion blur.
    let mut still = |pose: &nalgebra::Isometry3<f64>| {
        let f = camera.frame(0.0, &opts.render);
        render::render_exposure(scene, std::slice::from_ref(pose), &k, &f.opts, f.noise_seed)
    };
    let start = world.camera.pose(&fkine(robot, &world.q_start));
    let first = still(&start);
    let seeds: Vec<(f32, f32)> = world
        .camera
        .project_world(&start, &world.points_at(0.0))
        .iter()
        .map(|p| {
            p.map_or((f32::NAN, f32::NAN), |p| {
                let r = image_lens.raw(p);
                (r.x as f32, r.y as f32)
            })
        })
        .collect();
    let tracker =
        Tracker::new(&first, &seeds, opts.tracker.clone()).map_err(ChainError::Tracker)?;
    let goal = world.camera.pose(&fkine(robot, &world.q_desired));
    let mut desired_img = still(&goal);
    let hidden: Vec<_> = world
        .desired_px
        .iter()
        .enumerate()
        .filter(|(i, _)| {
            opts.faults.iter().any(|f| {
                matches!(f, Fault::TeachOcclusion { feature } if feature.is_none_or(|k| k == *i))
            })
        })
        .map(|(_, p)| image_lens.raw(*p))
        .collect();
    occlude(&mut desired_img, &hidden, 30);
    let hints: Vec<Option<(f32, f32)>> = world
        .desired_px
        .iter()
        .map(|p| {
            let r = image_lens.raw(*p);
            Some((r.x as f32, r.y as f32))
        })
        .collect();
    let taught = tracker
        .clone()
        .update_with_hints(&desired_img, &hints)
        .map_err(ChainError::Tracker)?;
    let desired = taught
        .iter()
        .zip(&world.desired_px)
        .enumerate()
        .map(|(i, (s, exact))| {
            let raw = nalgebra::Vector2::new(s.u as f64, s.v as f64);
            // The controller's desired features are ideal (undistorted) pixels.
            match lens.ideal(raw) {
                Some(ideal) if !s.lost && k.in_view(&raw, 12.0) => Ok(ideal),
                _ => Err(ChainError::Teach {
                    feature: i + 1,
                    u: exact.x,
                    v: exact.y,
                }),
            }
        })
        .collect::<Result<Vec<_>, _>>()?;
    Ok((tracker, desired))
}

/// Runs scenario `s` through the whole chain with controller `kind`. `progress` is called with
/// the simulated time at every tick; `frame_hook` with every rendered frame and its features.
pub fn run_chain<'h>(
    s: &Scenario,
    kind: Kind,
    opts: &ChainOptions,
    progress: Option<ProgressHook<'h>>,
    frame_hook: Option<FrameHook<'h>>,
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
            let mut scene = render::scenario_scene(s.target, &world, s.seed)?;
            let mut camera = s.camera_model.start(s.seed.wrapping_add(11));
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
                tracker,
                scene,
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
