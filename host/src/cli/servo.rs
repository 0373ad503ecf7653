//! `vservo servo`: the live servo loop on a real arm and camera (teach, run, jog, play).
//!
//! Every subcommand runs the servo loop the simulator runs ([`crate::servo::run`]), with the
//! live backend: the wall clock, the joints on the configured bus, and the camera and tracker in
//! their own threads. Ctrl-C (or Enter on a terminal) stops every joint.

use crate::camera::render::{RenderCamera, SharedJoints};
use crate::camera::{open_configured, CameraSource};
use crate::config::arm::{CameraKind, Protocol};
use crate::config::goal::{utc_datetime, TrackerSettings};
use crate::config::{ArmConfig, Goal, JointPath};
use crate::control::depth::DepthSource;
use crate::control::joint_move::JointMove;
use crate::control::{proportional, quasi_newton, robust, Controller, Kind, VisualModel};
use crate::robot::camera::Camera;
use crate::robot::Robot;
use crate::servo::faults;
use crate::servo::live::{Hooks, LiveBackend, StopFlag};
use crate::servo::run::Backend;
use crate::servo::{self, JointBus, JointScale, LegacyJoints, LoopConfig, LoopReport, V2Joints};
use crate::vision::{GreyImage, Tracker, TrackerConfig};
use anyhow::{bail, Context};
use nalgebra::{Vector2, Vector6};
use std::ops::Deref;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};

/// Arguments of `vservo servo`.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// What to do.
    #[command(subcommand)]
    pub command: Command,
}

/// `vservo servo` subcommands.
#[derive(Debug, clap::Subcommand)]
pub enum Command {
    /// Record the desired image and pick the features at the current pose.
    Teach {
        /// The arm configuration.
        #[arg(long)]
        config: PathBuf,
        /// Where to write the goal (the desired image goes beside it, as a PNG).
        #[arg(long)]
        out: PathBuf,
        /// A feature to track, U,V in pixels (repeatable; default: the strongest corners).
        #[arg(long = "feature", value_parser = parse_uv)]
        features: Vec<(f64, f64)>,
        /// How many corners to pick when no --feature is given.
        #[arg(long, default_value_t = 4)]
        corners: usize,
    },
    /// Servo back to a taught goal.
    Run {
        /// The arm configuration.
        #[arg(long)]
        config: PathBuf,
        /// The goal written by `teach`.
        #[arg(long)]
        goal: PathBuf,
        /// Longest run (s).
        #[arg(long, default_value_t = 60.0)]
        duration: f64,
        /// The run log (CSV, flushed line by line).
        #[arg(long, default_value = "servo-run.csv")]
        log: PathBuf,
        /// Print the report as JSON.
        #[arg(long)]
        json: bool,
        /// Rehearse losing the view: from T s into the run (the clock of the report's times;
        /// for D s, default to the end) the frames are black, as if a hand covered the lens. The loop must hold, then
        /// stop every joint.
        #[arg(long, value_name = "T[+D]")]
        occlude: Option<crate::camera::cover::CoverWindow>,
        /// Rehearse a stalled camera: from T s into the run (for D s, default to the end) no
        /// frame arrives. The loop must hold, then stop every joint (`camera-stalled`).
        #[arg(long, value_name = "T[+D]")]
        stall: Option<crate::camera::cover::CoverWindow>,
        /// Clear the boards' latched faults before starting (printing what was cleared).
        #[arg(long)]
        clear_faults: bool,
    },
    /// Move one joint to an angle (deg), or by an angle with --by.
    Jog {
        /// The arm configuration.
        #[arg(long)]
        config: PathBuf,
        /// Joint number (1-based).
        #[arg(long)]
        joint: usize,
        /// Target angle (deg), or the step with --by.
        #[arg(long, allow_hyphen_values = true)]
        value: f64,
        /// Move by --value instead of to it.
        #[arg(long)]
        by: bool,
        /// Print the report as JSON.
        #[arg(long)]
        json: bool,
        /// Also write the run log (CSV, one line per tick), as `run` does.
        #[arg(long)]
        log: Option<PathBuf>,
        /// Clear the boards' latched faults before starting (printing what was cleared).
        #[arg(long)]
        clear_faults: bool,
    },
    /// Follow a joint path file (one pose per line: t_s q1 .. q6 in degrees).
    Play {
        /// The arm configuration.
        #[arg(long)]
        config: PathBuf,
        /// The path file.
        path: PathBuf,
        /// Print the report as JSON.
        #[arg(long)]
        json: bool,
        /// Also write the run log (CSV, one line per tick), as `run` does.
        #[arg(long)]
        log: Option<PathBuf>,
        /// Clear the boards' latched faults before starting (printing what was cleared).
        #[arg(long)]
        clear_faults: bool,
    },
}

fn parse_uv(s: &str) -> Result<(f64, f64), String> {
    let (u, v) = s
        .split_once(',')
        .ok_or_else(|| format!("bad feature {s:?}: expected U,V"))?;
    let p = |x: &str| {
        x.trim()
            .parse::<f64>()
            .map_err(|_| format!("bad feature {s:?}"))
    };
    Ok((p(u)?, p(v)?))
}

/// An arm configuration and what every connection a process opens to it shares: on
/// `port = "mock"`, one set of simulated boards (so the pose a command reads is the pose its
/// run starts from, and the station's jog is still in place for its next run), and the hooks
/// of an operator front end. Reads as its [`ArmConfig`].
#[derive(Clone)]
pub struct Arm {
    cfg: ArmConfig,
    mock: Option<crate::bus::MockBus>,
    /// What an operator front end attaches to every run (none for the CLI).
    pub hooks: Hooks,
}

impl Deref for Arm {
    type Target = ArmConfig;
    fn deref(&self) -> &ArmConfig {
        &self.cfg
    }
}

impl Arm {
    /// The arm of `cfg`; for `port = "mock"`, its simulated boards, at the configured
    /// addresses, counting as the configured encoders.
    pub fn new(cfg: ArmConfig) -> anyhow::Result<Arm> {
        let mock = match crate::bus::PortSpec::parse(&cfg.bus.port)? {
            crate::bus::PortSpec::Mock => {
                let joints: Vec<(u8, u32)> = board_ids(&cfg)?
                    .into_iter()
                    .zip(&cfg.joints)
                    .map(|(a, j)| (a, j.counts_per_rev))
                    .collect();
                let bus =
                    crate::bus::MockBus::for_joints(cfg.bus.protocol.mock(), cfg.bus.baud, &joints);
                // `[simulated_arm]`: the boards drive a simulated PUMA, not their bare motors.
                if let Some(arm) = crate::sim::coupled_arm::CoupledArm::for_config(&cfg, &bus) {
                    bus.attach_plant(Box::new(arm));
                }
                Some(bus)
            }
            _ => None,
        };
        Ok(Arm {
            cfg,
            mock,
            hooks: Hooks::default(),
        })
    }

    /// Loads the configuration at `path`.
    pub fn load(path: &Path) -> anyhow::Result<Arm> {
        Arm::new(ArmConfig::load(path)?)
    }

    /// The simulated boards of a `port = "mock"` arm (their applied duties, positions, faults).
    pub fn mock_bus(&self) -> Option<&crate::bus::MockBus> {
        self.mock.as_ref()
    }

    /// The configuration.
    pub fn config(&self) -> &ArmConfig {
        &self.cfg
    }

    /// Opens the configured bus and its joints.
    pub fn open_joints(&self) -> anyhow::Result<Box<dyn JointBus>> {
        let j = open_joints_on(&self.cfg, self.mock.as_ref())?;
        Ok(match &self.hooks.joints {
            Some(wrap) => wrap(j),
            None => j,
        })
    }
}

fn board_ids(cfg: &ArmConfig) -> anyhow::Result<Vec<u8>> {
    cfg.joints
        .iter()
        .enumerate()
        .map(|(i, j)| {
            j.address
                .or(j.link)
                .ok_or_else(|| anyhow::anyhow!("joint[{i}] has neither an address nor a link"))
        })
        .collect()
}

/// Runs `vservo servo`.
pub fn run(args: Args) -> anyhow::Result<()> {
    match args.command {
        Command::Teach {
            config,
            out,
            features,
            corners,
        } => {
            let cfg = load(&config)?;
            check_faults(&cfg, false)?;
            teach(&cfg, &out, &features, corners)
        }
        Command::Run {
            config,
            goal,
            duration,
            log,
            json,
            occlude,
            stall,
            clear_faults,
        } => {
            let cfg = load(&config)?;
            check_faults(&cfg, clear_faults)?;
            let rehearse = Rehearsal { occlude, stall };
            servo_run(&cfg, &goal, duration, &log, json, rehearse)
        }
        Command::Jog {
            config,
            joint,
            value,
            by,
            json,
            log,
            clear_faults,
        } => {
            let cfg = load(&config)?;
            check_faults(&cfg, clear_faults)?;
            jog(&cfg, joint, value, by, json, log.as_deref())
        }
        Command::Play {
            config,
            path,
            json,
            log,
            clear_faults,
        } => {
            let cfg = load(&config)?;
            check_faults(&cfg, clear_faults)?;
            play(&cfg, &path, json, log.as_deref())
        }
    }
}

fn load(path: &Path) -> anyhow::Result<Arm> {
    Arm::load(path)
}

/// Opens the configured bus and its joints (on `port = "mock"`, fresh simulated boards;
/// [`Arm::open_joints`] keeps one set for the process).
pub fn open_joints(cfg: &ArmConfig) -> anyhow::Result<Box<dyn JointBus>> {
    open_joints_on(cfg, None)
}

/// Opens the joints; a `mock` port talks to `mock`'s boards when given.
fn open_joints_on(
    cfg: &ArmConfig,
    mock: Option<&crate::bus::MockBus>,
) -> anyhow::Result<Box<dyn JointBus>> {
    let opts = crate::bus::OpenOptions {
        baud: cfg.bus.baud,
        protocol: cfg.bus.protocol.mock(),
        mock_boards: cfg.joints.len() as u8,
        latency: cfg
            .bus
            .latency_ms
            .map(|ms| std::time::Duration::from_secs_f64(ms / 1000.0)),
    };
    let ids = board_ids(cfg)?;
    let t = match crate::bus::PortSpec::parse(&cfg.bus.port)? {
        // simulated boards at the configured addresses, counting as the configured encoders
        crate::bus::PortSpec::Mock => {
            let bus = match mock {
                Some(b) => b.clone(),
                None => Arm::new(cfg.clone())?
                    .mock
                    .expect("a mock port has mock boards"),
            };
            Box::new(bus.paced_port()) as Box<dyn crate::bus::Transport>
        }
        _ => crate::bus::open_port(&cfg.bus.port, &opts)?,
    };
    let s = JointScale::for_config(cfg);
    Ok(match cfg.bus.protocol {
        Protocol::V2 => {
            let j = V2Joints::new(crate::bus::v2::V2Client::new(t), &s);
            match cfg.bus.sync_slot_us {
                Some(us) => Box::new(j.with_sync_slot(us)),
                None => Box::new(j),
            }
        }
        Protocol::Legacy => Box::new(
            LegacyJoints::new(
                crate::bus::legacy::LegacyClient::new(t),
                &s,
                joint_fw::board::LEGACY_PWM_FULL as f64,
            )
            .with_links(&ids),
        ),
    })
}

fn loop_config(cfg: &ArmConfig, duration: f64) -> LoopConfig {
    let mut limits = [(-f64::INFINITY, f64::INFINITY); 6];
    let mut vmax = Vector6::repeat(f64::INFINITY);
    for (i, j) in cfg.joints.iter().enumerate().take(6) {
        limits[i] = j.limits_rad();
        vmax[i] = j.max_velocity_deg_s.to_radians() * 1.5;
    }
    LoopConfig {
        rate_hz: cfg.controller.rate_hz,
        duration_s: duration,
        watchdog_ms: cfg.safety.watchdog_ms.clamp(1, 10_000) as u16,
        max_missed_in_row: cfg.safety.max_missed_deadlines,
        max_failed_cycles_in_row: cfg.safety.max_bus_errors,
        max_frame_age_s: cfg.safety.frame_age_limit_s(cfg.camera.rate_hz),
        limits,
        limit_margin_rad: 0.0,
        velocity_limit: vmax,
        settle_s: Some(1.0),
        // Silent for as long as the boards' own watchdog: by then an unheard board has stopped
        // its joint by itself, and the host stops the rest.
        max_silent_s: cfg.safety.watchdog_ms.clamp(1, 10_000) as f64 / 1000.0,
        ..LoopConfig::default()
    }
}

/// Ctrl-C, and Enter on a terminal, set the stop flag.
fn stop_flag() -> StopFlag {
    let stop: StopFlag = Arc::new(AtomicBool::new(false));
    let s = stop.clone();
    // A second handler cannot be installed in one process; then Ctrl-C keeps its default
    // (killing the host, which the boards' watchdogs turn into a stop).
    let _ = ctrlc::set_handler(move || s.store(true, Ordering::Relaxed));
    if std::io::IsTerminal::is_terminal(&std::io::stdin()) {
        let s = stop.clone();
        std::thread::spawn(move || {
            let mut line = String::new();
            if std::io::stdin().read_line(&mut line).is_ok_and(|n| n > 0) {
                s.store(true, Ordering::Relaxed);
            }
        });
    }
    stop
}

/// The robot model of the arm (the PUMA 560; a bench of fewer joints uses its first joints).
fn robot() -> Robot {
    Robot::puma560()
}

/// The camera on the tool, from the configuration.
fn camera(cfg: &ArmConfig) -> anyhow::Result<Camera> {
    let k = cfg.camera.intrinsics()?;
    let mut intrinsics = k.intrinsics;
    intrinsics.width = cfg.camera.width;
    intrinsics.height = cfg.camera.height;
    Ok(Camera {
        intrinsics,
        tool_to_camera: cfg.tool_to_camera.isometry(),
    })
}

/// The configured camera's lens: its intrinsics (with skew) and the distortion of its
/// intrinsics file (none inline).
pub fn lens(cfg: &ArmConfig) -> anyhow::Result<crate::vision::calib::Lens> {
    let c = cfg.camera.intrinsics()?;
    let k = c.intrinsics;
    Ok(crate::vision::calib::Lens::new(
        crate::vision::calib::intrinsics(k.fx, k.fy, c.skew, k.u0, k.v0),
        c.distortion,
    ))
}

/// Opens the configured camera; a `render` camera renders the configured scene from `joints`.
pub fn open_camera(
    cfg: &ArmConfig,
    joints: &SharedJoints,
) -> anyhow::Result<Box<dyn CameraSource>> {
    if cfg.camera.source != CameraKind::Render {
        return Ok(open_configured(&cfg.camera)?);
    }
    let name = cfg.camera.scene.as_deref().unwrap_or("planar-translation");
    let s = crate::sim::Scenario::load(name)?;
    let robot = robot();
    let world = crate::sim::world::World::new(&s, &robot)?;
    let scene = crate::render::scenario_scene(s.target, &world, s.seed)?;
    // A rendered camera is the configured one, lens included.
    let distortion = cfg.camera.intrinsics()?.distortion;
    Ok(Box::new(
        RenderCamera::new(
            scene,
            robot,
            camera(cfg)?,
            joints.clone(),
            cfg.camera.rate_hz,
            s.seed,
        )?
        .with_lens(distortion),
    ))
}

/// Reads every board's faults before anything moves ([`faults::gate`]): a latched fault stops
/// the command unless `clear` (the operator's `--clear-faults`); prints what was cleared.
fn check_faults(cfg: &Arm, clear: bool) -> anyhow::Result<()> {
    for line in gate_faults(cfg, clear)? {
        println!("{line}");
    }
    Ok(())
}

/// [`check_faults`] for a front end: the lines saying what was cleared, or the error naming
/// every board whose latch blocks the start.
pub fn gate_faults(cfg: &Arm, clear: bool) -> anyhow::Result<Vec<String>> {
    let mut j = cfg.open_joints()?;
    let names: Vec<String> = cfg.joints.iter().map(|j| j.name.clone()).collect();
    let hint = format!(
        "`vservo bus --port {} --baud {} clear --all`, or rerun with --clear-faults",
        cfg.bus.port, cfg.bus.baud
    );
    let ledger = faults::StopLedger::default_location();
    faults::gate(j.as_mut(), &names, ledger.as_ref(), clear, &hint)
}

/// After a run that ended with every joint stopped normally: records the boards' state, so
/// the watchdog latch the pause leaves does not block the next start ([`faults`]).
fn record_clean_stop(joints: &mut dyn JointBus, report: Option<&LoopReport>) {
    if report.is_none_or(|r| r.joints_stopped && !r.end.is_fault()) {
        faults::record_clean_stop(joints, faults::StopLedger::default_location().as_ref());
    }
}

/// Starts the joints (watchdogs, limits), reads the pose, stops them again.
pub fn read_pose(cfg: &Arm) -> anyhow::Result<Vector6<f64>> {
    let mut j = cfg.open_joints()?;
    let r = j
        .start(cfg.safety.watchdog_ms.clamp(1, 10_000) as u16, None)
        .with_context(|| format!("starting the joints on {}", j.describe()))?;
    j.stop(false)?;
    if let Some((i, fault)) = r.latched_fault {
        bail!(
            "{}: joint {} ({}) latched {fault}: nothing moved",
            j.describe(),
            i + 1,
            cfg.joints.get(i).map_or("?", |j| j.name.as_str())
        );
    }
    record_clean_stop(j.as_mut(), None);
    Ok(r.q)
}

/// Where the arm is, changing nothing on the boards ([`JointBus::read_positions`]): for a
/// front end opening on an arm, which must not clear what the last host left latched.
pub fn peek_pose(cfg: &Arm) -> anyhow::Result<Vector6<f64>> {
    let mut j = cfg.open_joints()?;
    j.read_positions(cfg.safety.watchdog_ms.clamp(1, 10_000) as u16)
        .with_context(|| format!("reading the joints on {}", j.describe()))
}

/// Right before the loop drives: records that this host holds the boards, so that if it dies
/// mid-motion the next start does not take its watchdog latch for the last clean stop's
/// ([`faults::record_start`]).
fn record_start(joints: &mut dyn JointBus) -> anyhow::Result<()> {
    faults::record_start(joints, faults::StopLedger::default_location().as_ref())
}

fn teach(cfg: &Arm, out: &Path, given: &[(f64, f64)], corners: usize) -> anyhow::Result<()> {
    let (q, frame) = view(cfg)?;
    let picked: Vec<(f64, f64)> = if given.is_empty() {
        suggest_features(&frame, corners)
    } else {
        given.to_vec()
    };
    let goal = save_goal(cfg, &q, &frame, &picked, out)?;
    println!(
        "taught {} features (raw image pixels) at joints {:?} deg; wrote {}",
        goal.features_px.len(),
        goal.joints_deg
            .iter()
            .map(|x| (x * 100.0).round() / 100.0)
            .collect::<Vec<_>>(),
        out.display()
    );
    Ok(())
}

/// The arm's pose and one camera frame taken there.
pub fn view(cfg: &Arm) -> anyhow::Result<(Vector6<f64>, GreyImage)> {
    let q = read_pose(cfg)?;
    let shared: SharedJoints = Arc::new(Mutex::new(q));
    let mut cam = open_camera(cfg, &shared)?;
    Ok((q, cam.grab()?.image))
}

/// The `n` strongest corners of `frame` whose tracker windows fit inside it, each moved to
/// the centre of the contrast around it ([`contrast_centre`]).
///
/// The corner response is smoothed over 4 px (the Harris sigma), so that a small dot, the
/// usual fiducial, answers on it rather than on its rim: at 1.5 px the rehearsal arm's 7 px
/// dots gave corners 5 px off their centres, on the dots' edges, and a run from 51 px away
/// hunted to a joint limit instead of coming back. At 4 px they still came 2-3 px up and left
/// of the centres, where a round dot's template matches as well a little turned, and a run
/// settled near the goal, then drifted away from it to a joint limit.
pub fn suggest_features(frame: &GreyImage, n: usize) -> Vec<(f64, f64)> {
    let margin = TrackerConfig::default().size as f32;
    crate::vision::features::harris_corners(frame, 4.0, 60, 0.05, 64)
        .into_iter()
        .map(|c| contrast_centre(frame, c.u as f64, c.v as f64, 12))
        .filter(|&(u, v)| {
            let (u, v) = (u as f32, v as f32);
            u > margin
                && v > margin
                && u < frame.width() as f32 - margin
                && v < frame.height() as f32 - margin
        })
        .take(n)
        .map(|(u, v)| ((u * 100.0).round() / 100.0, (v * 100.0).round() / 100.0))
        .collect()
}

/// The centroid of the contrast (squared difference from the window's mean) in the window of
/// radius `r` around (u, v), iterated until it moves less than 0.05 px (at most 10 times): the
/// centre of a dot or blob that the window holds whole, and a point a few pixels inside a
/// corner.
pub fn contrast_centre(img: &GreyImage, u: f64, v: f64, r: isize) -> (f64, f64) {
    let (mut u, mut v) = (u, v);
    for _ in 0..10 {
        let (cu, cv) = (u.round() as isize, v.round() as isize);
        let mut px = Vec::with_capacity(((2 * r + 1) * (2 * r + 1)) as usize);
        for y in cv - r..=cv + r {
            for x in cu - r..=cu + r {
                px.push((x, y, img.get_clamped(x, y) as f64));
            }
        }
        let mean = px.iter().map(|p| p.2).sum::<f64>() / px.len() as f64;
        let (mut w, mut su, mut sv) = (0.0, 0.0, 0.0);
        for (x, y, i) in px {
            let c = (i - mean) * (i - mean);
            w += c;
            su += c * x as f64;
            sv += c * y as f64;
        }
        if w <= 0.0 {
            break;
        }
        let (nu, nv) = (su / w, sv / w);
        let moved = (nu - u).hypot(nv - v);
        (u, v) = (nu, nv);
        if moved < 0.05 {
            break;
        }
    }
    (u, v)
}

/// Writes the goal of `picked` features in `frame`, taken at joints `q`, to `out` (the image
/// beside it, as a PNG). Refuses fewer than three features, or one the tracker cannot start on.
pub fn save_goal(
    cfg: &ArmConfig,
    q: &Vector6<f64>,
    frame: &GreyImage,
    picked: &[(f64, f64)],
    out: &Path,
) -> anyhow::Result<Goal> {
    if picked.len() < 3 {
        bail!(
            "only {} usable features in the image (need at least 3): point the camera at a \
             textured target or give --feature U,V",
            picked.len()
        );
    }
    let tracker_cfg = TrackerConfig::default();
    // The tracker must be able to start on them (windows inside the frame).
    let seeds: Vec<(f32, f32)> = picked.iter().map(|&(u, v)| (u as f32, v as f32)).collect();
    Tracker::new(frame, &seeds, tracker_cfg.clone())?;
    let image_name = format!(
        "{}.png",
        out.file_stem().and_then(|s| s.to_str()).unwrap_or("goal")
    );
    let dir = out
        .parent()
        .filter(|p| !p.as_os_str().is_empty())
        .unwrap_or(Path::new("."));
    frame.save(&dir.join(&image_name))?;
    let goal = Goal {
        taught_at: utc_datetime(std::time::SystemTime::now()),
        image: image_name,
        joints_deg: q
            .iter()
            .take(cfg.joints.len())
            .map(|x| x.to_degrees())
            .collect(),
        features_px: picked.iter().map(|&(u, v)| [u, v]).collect(),
        tracker: TrackerSettings::of(&tracker_cfg),
    };
    goal.save(out)?;
    Ok(goal)
}

fn controller(cfg: &ArmConfig, model: VisualModel) -> Box<dyn Controller> {
    let g = &cfg.controller.gains;
    match cfg.controller.kind {
        Kind::Robust => Box::new(robust::Robust::new(model, g.robust())),
        Kind::Proportional => Box::new(proportional::Proportional::new(model, g.proportional())),
        Kind::QuasiNewton => Box::new(quasi_newton::QuasiNewton::new(model, g.quasi_newton())),
    }
}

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

fn servo_run(
    cfg: &Arm,
    goal_path: &Path,
    duration: f64,
    log: &Path,
    json: bool,
    rehearse: Rehearsal,
) -> anyhow::Result<()> {
    let out = servo_to_goal(cfg, goal_path, duration, log, rehearse)?;
    print_report(&out, json)?;
    if let Some(p) = &out.log {
        println!("run log {}", p.display());
    }
    if out.report.end.is_fault() {
        bail!(
            "the run ended on {:?}; every joint was stopped",
            out.report.end
        );
    }
    Ok(())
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
    Tracker::new(&goal_img, &seeds, tcfg.clone())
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
fn acquire(
    goal: &GreyImage,
    desired: &[Vector2<f64>],
    frame: &GreyImage,
    cfg: TrackerConfig,
) -> anyhow::Result<Tracker> {
    let found = servo::acquire::acquire(
        goal,
        desired,
        frame,
        cfg.size,
        &servo::acquire::AcquireConfig::default(),
    )?;
    Ok(Tracker::new(frame, &found, cfg)?)
}

/// The joints that will sag once stopped: those configured without a brake (every joint on
/// legacy boards, which cannot drive one). Said after every run, on stderr.
fn warn_unbraked(cfg: &ArmConfig) {
    let free: Vec<String> = cfg
        .joints
        .iter()
        .enumerate()
        .filter(|(_, j)| !j.brake || cfg.bus.protocol == Protocol::Legacy)
        .map(|(i, j)| format!("{} ({})", i + 1, j.name))
        .collect();
    if !free.is_empty() {
        eprintln!(
            "warning: joints {} have no brake: stopped, they sag under gravity (`brake = true` \
             marks a joint whose board drives one)",
            free.join(", ")
        );
    }
}

fn print_report(out: &Outcome, json: bool) -> anyhow::Result<()> {
    let r = &out.report;
    let dropped = out.frames_dropped;
    if json {
        let mut v = serde_json::to_value(r)?;
        v["frames_dropped"] = dropped.into();
        println!("{}", serde_json::to_string_pretty(&v)?);
        return Ok(());
    }
    let t = &r.timings;
    println!("ended          {}", serde_json::to_string(&r.end)?);
    println!(
        "control        {} ticks in {:.2} s ({:.0} Hz; asked {:.0} Hz)",
        r.ticks,
        r.t_end,
        r.ticks as f64 / r.t_end.max(1e-9),
        1.0 / t.period_s
    );
    println!(
        "jitter         tick start late by mean {:.3} ms, p99 {:.3} ms, max {:.3} ms; {} missed deadlines",
        t.lateness.mean_s * 1e3,
        t.lateness.p99_s * 1e3,
        t.lateness.max_s * 1e3,
        t.missed_deadlines
    );
    if r.frames > 0 {
        println!(
            "camera         {} frames used, {} dropped; exposure to control: mean {:.1} ms, p99 {:.1} ms",
            r.frames,
            dropped,
            t.latency.mean_s * 1e3,
            t.latency.p99_s * 1e3
        );
        println!(
            "features       error {:.2} px at the end (initial {:.1} px)",
            r.final_error_px, r.initial_error_px
        );
    }
    println!(
        "joints         stopped at the end: {}; {} bus errors",
        r.joints_stopped, r.bus_errors
    );
    Ok(())
}

/// Runs a joint move through the loop; ends when the joints have followed it to its end.
fn run_move(
    cfg: &Arm,
    mv: JointMove,
    end_target: Vector6<f64>,
    duration: f64,
    json: bool,
    log: Option<&Path>,
) -> anyhow::Result<()> {
    let out = move_joints(cfg, mv, end_target, duration, log)?;
    print_report(&out, json)?;
    if let Some(p) = &out.log {
        println!("run log {}", p.display());
    }
    let report = out.report;
    if report.end.is_fault() {
        bail!(
            "the move ended on {:?}; every joint was stopped",
            report.end
        );
    }
    if report.end != servo::EndReason::Finished {
        bail!("the joints did not reach the target within {duration:.1} s");
    }
    Ok(())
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

fn jog(
    cfg: &Arm,
    joint: usize,
    value: f64,
    by: bool,
    json: bool,
    log: Option<&Path>,
) -> anyhow::Result<()> {
    let j = plan_jog(cfg, joint, value, by)?;
    run_move(cfg, j.motion, j.target, j.duration_s, json, log)
}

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
    let speed = j.max_velocity_deg_s.to_radians() * 0.5;
    let drives = cfg.drives(&robot());
    let gains = cfg.controller.gains.proportional().pid;
    let mv = JointMove::straight(from, to, speed, gains, &drives).with_gravity(robot());
    let duration = (to - from).amax() / speed + 10.0;
    Ok(Jog {
        motion: mv,
        target: to,
        duration_s: duration,
    })
}

fn play(cfg: &Arm, path: &Path, json: bool, log: Option<&Path>) -> anyhow::Result<()> {
    let p = JointPath::load(path)?;
    p.check(path, cfg)?;
    let from = read_pose(cfg)?;
    let n = cfg.joints.len();
    let start: Vec<f64> = p.at_rad(p.start());
    let far = (0..n).any(|i| (start[i] - from[i]).abs() > 2f64.to_radians());
    if far {
        bail!(
            "{}: the path starts {:.1} deg away from where the arm is; jog there first",
            path.display(),
            (0..n)
                .map(|i| (start[i] - from[i]).abs().to_degrees())
                .fold(0.0, f64::max)
        );
    }
    let (t0, t1) = (p.start(), p.end());
    let end: Vec<f64> = p.at_rad(t1);
    let mut end_v = from;
    for i in 0..n {
        end_v[i] = end[i];
    }
    let drives = cfg.drives(&robot());
    let gains = cfg.controller.gains.proportional().pid;
    let mv = JointMove::with_gains(
        Box::new(move |t| {
            let q = p.at_rad(t0 + t);
            let mut v = from;
            for i in 0..n {
                v[i] = q[i];
            }
            v
        }),
        gains,
        &drives,
    )
    .with_gravity(robot());
    run_move(cfg, mv, end_v, t1 - t0 + 10.0, json, log)
}
