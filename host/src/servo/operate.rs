//! The operator's motions on a live arm, each through the servo loop: a servo run back to a
//! taught goal, a joint move (a jog or a path), and the planning of a jog. Every ending stops
//! every joint.

use super::arm::*;
use crate::camera::render::SharedJoints;
use crate::config::Goal;
use crate::control::depth::DepthSource;
use crate::control::joint_move::{JointMove, Trapezoidal};
use crate::control::VisualModel;
use crate::servo::live::LiveBackend;
use crate::servo::run::Backend;
use crate::servo::{self, LoopConfig, LoopReport};
use crate::vision::{AisTracker, AisTrackerConfig, GreyImage};
use anyhow::{bail, Context};
use nalgebra::{Vector2, Vector6};
use std::path::{Path, PathBuf};
use std::sync::atomic::Ordering;
use std::sync::{Arc, Mutex};

/// The faults `servo run` can rehearse on the bench.
#[derive(Debug, Default)]
pub struct Rehearsal {
    /// Black frames from T s for D s (`--occlude`).
    pub occlude: Option<crate::camera::cover::CoverWindow>,
    /// No frames from T s for D s (`--stall`).
    pub stall: Option<crate::camera::cover::CoverWindow>,
}

/// How a run through the loop ended.
pub struct Outcome {
    /// The loop's report.
    pub report: LoopReport,
    /// Frames the tracker was too busy to take.
    pub frames_dropped: u64,
    /// The run log, when one was written.
    pub log: Option<PathBuf>,
}

/// Servos back to the goal at `goal_path` through the loop (at most `duration` s), logging to
/// `log`; every ending stops every joint.
pub fn servo_to_goal(
    cfg: &Arm,
    goal_path: &Path,
    duration: f64,
    log: &Path,
    rehearse: Rehearsal,
) -> anyhow::Result<Outcome> {
    let goal = Goal::load(goal_path)?;
    let img_path = goal.image_path(goal_path);
    let goal_img = GreyImage::load(&img_path)?;
    let desired: Vec<Vector2<f64>> = goal
        .features_px
        .iter()
        .map(|p| Vector2::new(p[0], p[1]))
        .collect();
    let tcfg = goal.tracker.config();
    // The goal's windows must fit its image (a goal file edited by hand may not).
    let seeds: Vec<(f32, f32)> = desired.iter().map(|p| (p.x as f32, p.y as f32)).collect();
    AisTracker::new(&goal_img, &seeds, tcfg.clone())
        .with_context(|| format!("the goal's features in {}", img_path.display()))?;
    // The goal holds raw image pixels (where the tracker found the features); the controller
    // works in ideal (undistorted) ones, with the calibrated lens of the configuration.
    let lens = lens(cfg)?;
    let raw_desired = desired;
    let desired = servo::lens::desired_to_ideal(&lens, &raw_desired).map_err(|i| {
        anyhow::anyhow!(
            "{}: feature {} at {:.1},{:.1} px lies where the camera's distortion model cannot \
             be inverted",
            goal_path.display(),
            i + 1,
            raw_desired[i].x,
            raw_desired[i].y
        )
    })?;
    let robot = robot();
    let cam = camera(cfg)?;
    let z = cfg.controller.desired_depth_cm / 100.0;
    let mut model = VisualModel::new(
        robot.clone(),
        cam,
        vec![z; desired.len()],
        DepthSource::Desired,
    );
    model.drives = cfg.drives(&robot);
    let mut ctrl = controller(cfg, model.clone());
    // The render camera needs the pose before the loop's first tick (read on a connection of
    // its own, closed before the loop's: a bus has one host).
    let shared: SharedJoints = Arc::new(Mutex::new(read_pose(cfg)?));
    let joints = cfg.open_joints()?;
    let mut camera = open_camera(cfg, &shared)?;
    let first = camera.grab()?;
    let tracker = acquire(&goal_img, &raw_desired, &first.image, tcfg)?;
    let backend = LiveBackend::new(joints, stop_flag())
        .publish_joints(shared)
        .with_hooks(cfg.hooks.clone());
    // The cover window counts on the loop's clock, so `--occlude T` and the report's
    // `lost_at_s` share one origin however long the acquisition above took.
    if let Some(w) = rehearse.occlude {
        camera = Box::new(crate::camera::cover::Covered::new(
            camera,
            w,
            backend.epoch(),
        ));
    }
    if let Some(w) = rehearse.stall {
        camera = Box::new(crate::camera::stall::Stalled::new(
            camera,
            w,
            backend.epoch(),
        ));
    }
    let mut backend = backend.with_vision(camera, tracker, lens);
    let mut runlog = servo::log::RunLog::create(log, desired.len())?;
    record_start(backend.joints())?;
    let report = servo::run(
        &mut backend,
        ctrl.as_mut(),
        &model,
        &model.drives,
        &desired,
        &loop_config(cfg, duration),
        Some(&mut runlog),
    );
    record_clean_stop(backend.joints(), Some(&report));
    warn_unbraked(cfg);
    let log_path = runlog.finish()?;
    Ok(Outcome {
        report,
        frames_dropped: backend.pipeline().dropped.load(Ordering::Relaxed),
        log: Some(log_path),
    })
}

/// Finds the goal's features in the first live frame, jointly ([`servo::acquire`]), and starts
/// the tracker there with templates from the live frame (its appearance now, not at the goal).
pub fn acquire(
    goal: &GreyImage,
    desired: &[Vector2<f64>],
    frame: &GreyImage,
    cfg: AisTrackerConfig,
) -> anyhow::Result<AisTracker> {
    let found = servo::acquire::acquire(
        goal,
        desired,
        frame,
        cfg.size,
        &servo::acquire::AcquireConfig::default(),
    )?;
    Ok(AisTracker::new(frame, &found, cfg)?)
}

/// Runs a joint move through the loop; ends ([`servo::EndReason::Finished`]) when the joints
/// have followed it to `end_target` and stay there, or at the latest after `duration` s.
pub fn move_joints(
    cfg: &Arm,
    mv: JointMove,
    end_target: Vector6<f64>,
    duration: f64,
    log: Option<&Path>,
) -> anyhow::Result<Outcome> {
    let robot = robot();
    let drives = cfg.drives(&robot);
    let model = VisualModel::new(robot, camera(cfg)?, vec![], DepthSource::Desired);
    let n = cfg.joints.len();
    let tol = 0.3f64.to_radians();
    let mut settled_since: Option<f64> = None;
    let move_time = duration;
    let backend_end = move |tick: &servo::Tick| {
        let close = (0..n).all(|i| (tick.q[i] - end_target[i]).abs() < tol);
        let slow = (0..n).all(|i| tick.qd[i].abs() < 0.02);
        if close && slow {
            let s = *settled_since.get_or_insert(tick.t);
            tick.t - s > 0.3
        } else {
            settled_since = None;
            false
        }
    };
    let mut backend = LiveBackend::new(cfg.open_joints()?, stop_flag())
        .end_when(backend_end)
        .with_hooks(cfg.hooks.clone());
    let mut mv = mv;
    let lc = LoopConfig {
        vision: false,
        settle_s: None,
        ..loop_config(cfg, move_time)
    };
    let mut runlog = log.map(|p| servo::log::RunLog::create(p, 0)).transpose()?;
    record_start(backend.joints())?;
    let report = servo::run(
        &mut backend,
        &mut mv,
        &model,
        &drives,
        &[],
        &lc,
        runlog.as_mut(),
    );
    record_clean_stop(backend.joints(), Some(&report));
    warn_unbraked(cfg);
    let log_path = runlog.map(|l| l.finish()).transpose()?;
    Ok(Outcome {
        report,
        frames_dropped: backend.pipeline().dropped.load(Ordering::Relaxed),
        log: log_path,
    })
}

/// A jog moves at this fraction of the joint's speed limit (`max_velocity_deg_s`; the loop
/// stops the arm at 1.5 times that limit).
const JOG_SPEED_FRACTION: f64 = 0.5;

/// A jog reaches its speed in this time (s), at constant acceleration, and stops the same way.
const JOG_RAMP_S: f64 = 0.1;

/// A jog, checked and planned: the move, where it ends, and how long it may take.
pub struct Jog {
    /// The joint move.
    pub motion: JointMove,
    /// The pose it ends at (rad).
    pub target: Vector6<f64>,
    /// Longest run (s).
    pub duration_s: f64,
}

/// Plans a move of joint `joint` (1-based) to `value` deg, or by it when `by`, from where the
/// arm is; refuses an unknown joint or a target outside the joint's limits before anything
/// moves.
pub fn plan_jog(cfg: &Arm, joint: usize, value: f64, by: bool) -> anyhow::Result<Jog> {
    let n = cfg.joints.len();
    if !value.is_finite() {
        bail!("the jog's angle must be a finite number of degrees, got {value}");
    }
    if joint == 0 || joint > n {
        bail!("--joint must be 1..={n} (the configuration has {n} joints), got {joint}");
    }
    let from = read_pose(cfg)?;
    let j = &cfg.joints[joint - 1];
    let target_deg = if by {
        from[joint - 1].to_degrees() + value
    } else {
        value
    };
    let (lo, hi) = (j.limits_deg[0], j.limits_deg[1]);
    if !(lo..=hi).contains(&target_deg) {
        bail!(
            "joint {joint} ({}): {target_deg:.2} deg is outside its limits [{lo}, {hi}] deg",
            j.name
        );
    }
    let mut to = from;
    to[joint - 1] = target_deg.to_radians();
    let speed = j.max_velocity_deg_s.to_radians() * JOG_SPEED_FRACTION;
    let accel = speed / JOG_RAMP_S;
    let drives = cfg.drives(&robot());
    let gains = cfg.controller.gains.proportional().pid;
    let duration = Trapezoidal::between(&from, &to, speed, accel).duration() + 10.0;
    let mv = JointMove::straight(from, to, speed, accel, gains, &drives).with_gravity(robot());
    Ok(Jog {
        motion: mv,
        target: to,
        duration_s: duration,
    })
}
