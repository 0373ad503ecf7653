//! Hardware-in-the-loop set-ups: the arm configuration for six joint boards whose motors are
//! the firmware's own simulated motors (the mock bus's boards, or the firmware under QEMU),
//! seen through the rendered camera. The PUMA's kinematics and gears, the boards' motors
//! (`joint_fw::MotorParams::default()`: 4096-count encoders, 40 V bridges), the home pose at a
//! scenario's taught pose, and the camera looking at that scenario's target.

use crate::config::arm::{CameraKind, ControllerConfig, GainOverrides, Protocol, SafetyConfig};
use crate::config::ArmConfig;
use crate::control::Kind;
use crate::robot::Robot;
use crate::scenario::world::World;
use crate::scenario::Scenario;

/// Gains for the boards' bare motors, for a control loop at `rate_hz`. Joint PID: stiffer
/// than the PUMA's [5.2] (their Coulomb friction is a larger share of what the gains must
/// overcome) and with more integral action. The six motors are alike, but [5.3] turns torque
/// into volts with the PUMA's wrist constants on joints 4-6 (about six times the volts per N m),
/// so their gains are six times smaller.
///
/// From 100 Hz up, a friction feed-forward of 90 % of the volts that break a motor free
/// ([`breakaway_volts`]): without it the joints stick and slip around the goal, several pixels
/// either way, for as long as the run lasts. Below 100 Hz there is none: one tick of delay is
/// then too long for these gains on a friction-free motor (KP gives a natural frequency of
/// about 53 rad/s, so omega dt is 1.1 at 50 Hz), and the friction is what damps them. A jog at
/// 50 Hz with the feed-forward swings ±30 V and trips the velocity limit; with the gains
/// scaled down to suit 50 Hz it no longer settles within 120 s.
pub fn bench_pid(rate_hz: f64) -> GainOverrides {
    let friction = 0.9 * breakaway_volts(&joint_fw::MotorParams::default());
    let per_joint = |arm: f64, wrist: f64| Some(vec![arm, arm, arm, wrist, wrist, wrist]);
    GainOverrides {
        pid_kp: per_joint(100.0, 17.0),
        pid_kd: per_joint(2.0, 0.35),
        pid_ki: per_joint(10.0, 1.75),
        pid_friction_v: (rate_hz >= 100.0).then(|| vec![friction; 6]),
        // Slow enough that the rendered camera (tens of ms behind on a loaded machine) keeps
        // the features within the tracker's search region.
        max_joint_speed_deg_s: Some(10.0),
        // The four taught points leave two camera motions the image hardly sees (singular
        // values 17 px per unit against 354-3697). Undamped, a slip of the motors' friction or
        // tracker noise along them asked for up to 30 deg/s (2 px; capped at 10 above), and
        // the joints that moved slipped again: six QEMU boards at 50 Hz settled after 6 to
        // 43 s, hunting 1-15 px; with this damping in 2.0-5.7 s (8 runs).
        pinv_damping: Some(30.0),
        ..GainOverrides::default()
    }
}

/// The smaller of the volts at which a simulated motor at rest starts to turn either way:
/// Coulomb friction x R / Kt.
pub fn breakaway_volts(m: &joint_fw::MotorParams) -> f64 {
    f64::from(m.coulomb_pos.min(m.coulomb_neg) * m.resistance_ohm / m.torque_constant)
}

/// The configuration of six simulated-motor boards speaking `protocol` on `port` for scenario
/// `scenario`, controlled at `rate_hz`, and the scenario's world (its taught pose and features). The board core counts
/// the simulated encoder the same way in both protocols; only the duty scale differs.
pub fn simulated_arm(
    port: &str,
    baud: u32,
    scenario: &str,
    protocol: Protocol,
    rate_hz: f64,
) -> anyhow::Result<(ArmConfig, World)> {
    let s = Scenario::load(scenario)?;
    let robot = Robot::puma560();
    let world = World::new(&s, &robot)?;
    let mut cfg = match protocol {
        Protocol::V2 => ArmConfig::puma_default(),
        Protocol::Legacy => ArmConfig::puma_legacy_default(),
    };
    cfg.bus.port = port.to_string();
    cfg.bus.baud = baud;
    let motor = joint_fw::MotorParams::default();
    for (i, j) in cfg.joints.iter_mut().enumerate() {
        j.counts_per_rev = motor.counts_per_rev;
        j.volts_per_duty = motor.supply_v as f64 / protocol.duty_full_scale() as f64;
        j.home_offset_deg = world.q_desired[i].to_degrees();
        j.armature_kg_m2 = Some(f64::from(motor.inertia));
        // the boards' bare motors carry no arm and have no brake
        j.brake = false;
    }
    let k = world.camera.intrinsics;
    cfg.camera.source = CameraKind::Render;
    cfg.camera.scene = Some(s.name.clone());
    cfg.camera.width = k.width;
    cfg.camera.height = k.height;
    cfg.camera.rate_hz = 30.0;
    cfg.camera.fx = Some(k.fx);
    cfg.camera.fy = Some(k.fy);
    cfg.camera.u0 = Some(k.u0);
    cfg.camera.v0 = Some(k.v0);
    cfg.camera.skew = Some(0.0);
    cfg.camera.intrinsics_file = None;
    cfg.controller = ControllerConfig {
        kind: Kind::Proportional,
        rate_hz,
        gains: bench_pid(rate_hz),
        // Below 200 Hz the bench gains run past what the sampled loop can apply (at 100 Hz
        // the arm joints' KP dt^2 / I is 0.49, at 50 Hz 1.9 and their damping a = 1.9,
        // `Drives::sampled_damping`) and the motors' Coulomb friction is what damps them.
        // Bounded, a 50 Hz jog swings until the velocity limit trips, and a 100 Hz servo run
        // ends 3.7 px from the goal after 40 s.
        gain_bound: rate_hz >= 200.0,
        desired_depth_cm: s.desired_depth_cm,
    };
    let safety = SafetyConfig::default();
    cfg.safety = SafetyConfig {
        // Real time on a shared machine: lateness is reported, not a reason to stop here.
        max_missed_deadlines: 200,
        // Nor is a server thread descheduled for a few cycles (3 failed cycles in a row came
        // up at 200 Hz on a loaded 2-core machine): the cycles of one watchdog period, after
        // which the boards stop by themselves anyway.
        max_bus_errors: ((safety.watchdog_ms as f64 * rate_hz / 1000.0).ceil() as u32).max(3),
        // The rendered camera renders and tracks on the machine that runs the boards: with
        // six QEMU boards its exposure-to-control latency was 178 ms on average, 346 ms at the
        // 99th percentile, past three 30 Hz periods. Stale frames still stop the run here,
        // at 0.6 s.
        max_frame_age_ms: Some(600.0),
        ..safety
    };
    Ok((cfg, world))
}
