//! A configured arm and what every command on it opens: its joints on the configured bus (one
//! set of simulated boards for `port = "mock"`), its camera and lens, the loop's settings, the
//! fault gate before a motion, and the records that tell a clean stop from a dead host.

use crate::camera::render::{RenderCamera, SharedJoints};
use crate::camera::{open_configured, CameraSource};
use crate::config::arm::{CameraKind, Protocol};
use crate::config::ArmConfig;
use crate::control::{proportional, quasi_newton, robust, Controller, Kind, VisualModel};
use crate::robot::camera::Camera;
use crate::robot::Robot;
use crate::servo::faults;
use crate::servo::live::{Hooks, StopFlag};
use crate::servo::{JointBus, JointScale, LegacyJoints, LoopConfig, LoopReport, V2Joints};
use anyhow::{bail, Context};
use nalgebra::Vector6;
use std::ops::Deref;
use std::path::Path;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;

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
                if let Some(arm) = crate::servo::coupled_arm::CoupledArm::for_config(&cfg, &bus) {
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

/// Each joint's board address (its `address`, or its `link` on a legacy bus), in joint order.
pub fn board_ids(cfg: &ArmConfig) -> anyhow::Result<Vec<u8>> {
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

/// Opens the configured bus and its joints (on `port = "mock"`, fresh simulated boards;
/// [`Arm::open_joints`] keeps one set for the process).
pub fn open_joints(cfg: &ArmConfig) -> anyhow::Result<Box<dyn JointBus>> {
    open_joints_on(cfg, None)
}

/// Opens the joints; a `mock` port talks to `mock`'s boards when given.
pub fn open_joints_on(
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

/// The servo loop's settings for `cfg`, ending after `duration` s at the latest.
pub fn loop_config(cfg: &ArmConfig, duration: f64) -> LoopConfig {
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
pub fn stop_flag() -> StopFlag {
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
pub fn robot() -> Robot {
    Robot::puma560()
}

/// The camera on the tool, from the configuration.
pub fn camera(cfg: &ArmConfig) -> anyhow::Result<Camera> {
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
    let s = crate::scenario::Scenario::load(name)?;
    let robot = robot();
    let world = crate::scenario::world::World::new(&s, &robot)?;
    let scene = crate::scenario::scenario_scene(s.target, &world, s.seed)?;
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

/// The fault gate before a motion: with `clear`, clears the boards' latched faults first.
/// Returns the lines saying what was cleared, or the error naming every board whose latch
/// blocks the start (the CLI prints the lines; the station shows them).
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
pub fn record_clean_stop(joints: &mut dyn JointBus, report: Option<&LoopReport>) {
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
pub fn record_start(joints: &mut dyn JointBus) -> anyhow::Result<()> {
    faults::record_start(joints, faults::StopLedger::default_location().as_ref())
}

/// The configured control law on `model`, with the configuration's gains.
pub fn controller(cfg: &ArmConfig, model: VisualModel) -> Box<dyn Controller> {
    let g = &cfg.controller.gains;
    match cfg.controller.kind {
        Kind::Robust => Box::new(robust::Robust::new(model, g.robust())),
        Kind::Proportional => Box::new(proportional::Proportional::new(model, g.proportional())),
        Kind::QuasiNewton => Box::new(quasi_newton::QuasiNewton::new(model, g.quasi_newton())),
    }
}

/// The joints that will sag once stopped: those configured without a brake (every joint on
/// legacy boards, which cannot drive one). Said after every run, on stderr.
pub fn warn_unbraked(cfg: &ArmConfig) {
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
