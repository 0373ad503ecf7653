//! The shipped configurations as values: six v2 boards, the original PIC boards and one bench
//! motor, with the reference camera (`configs/*.toml` are these, written out).

use super::*;

impl ArmConfig {
    /// `configs/puma560.toml`: six v2 boards (addresses 1..=6) on `/dev/ttyUSB0`, the PUMA 560
    /// gears of the simulator's model, 250-line encoders counted x4, the reference camera.
    pub fn puma_default() -> ArmConfig {
        ArmConfig {
            bus: BusConfig {
                port: "/dev/ttyUSB0".into(),
                baud: 1_000_000,
                protocol: Protocol::V2,
                sync_slot_us: None,
                latency_ms: None,
            },
            joints: puma_joints(Protocol::V2),
            camera: reference_camera(),
            tool_to_camera: ToolToCamera::default(),
            controller: ControllerConfig::default(),
            safety: SafetyConfig::default(),
            simulated_arm: None,
        }
    }

    /// `configs/puma560-legacy.toml`: the original PIC boards (links 1..=6) at 115200 baud,
    /// encoders counted on one edge of channel A (250 per motor turn, as the simulator).
    pub fn puma_legacy_default() -> ArmConfig {
        ArmConfig {
            bus: BusConfig {
                port: "/dev/ttyUSB0".into(),
                baud: 115_200,
                protocol: Protocol::Legacy,
                sync_slot_us: None,
                latency_ms: None,
            },
            joints: puma_joints(Protocol::Legacy),
            controller: ControllerConfig {
                rate_hz: 100.0,
                ..ControllerConfig::default()
            },
            ..ArmConfig::puma_default()
        }
    }

    /// `configs/bench-one-motor.toml`: one v2 board (address 1) with the PUMA waist drive on a
    /// bench, frames replayed from disk, proportional control.
    pub fn bench_default() -> ArmConfig {
        let mut joint = puma_joints(Protocol::V2).swap_remove(0);
        joint.name = "bench".into();
        joint.limits_deg = [-90.0, 90.0];
        // a motor on a bench, no brake
        joint.brake = false;
        ArmConfig {
            bus: BusConfig {
                port: "mock".into(),
                baud: 1_000_000,
                protocol: Protocol::V2,
                sync_slot_us: None,
                latency_ms: None,
            },
            joints: vec![joint],
            camera: CameraConfig {
                source: CameraKind::Replay,
                device: None,
                frames: Some("frames".into()),
                loop_frames: true,
                scene: None,
                ..reference_camera()
            },
            tool_to_camera: ToolToCamera::default(),
            controller: ControllerConfig {
                kind: Kind::Proportional,
                // a motor on a bench moves no arm: joint 1 of `sim::hil::bench_pid`, the
                // friction feed-forward on this file's 24 V duty scale
                gains: GainOverrides {
                    pid_kp: Some(vec![100.0]),
                    pid_kd: Some(vec![2.0]),
                    pid_ki: Some(vec![10.0]),
                    pid_friction_v: Some(vec![2.2]),
                    ..GainOverrides::default()
                },
                ..ControllerConfig::default()
            },
            safety: SafetyConfig::default(),
            simulated_arm: None,
        }
    }
}

/// The reference camera of docs/reference.md §1 on /dev/video0.
fn reference_camera() -> CameraConfig {
    let k = Intrinsics::reference_camera();
    CameraConfig {
        source: CameraKind::V4l2,
        device: Some("/dev/video0".into()),
        width: k.width,
        height: k.height,
        rate_hz: 30.0,
        frames: None,
        loop_frames: false,
        scene: None,
        fx: Some(k.fx),
        fy: Some(k.fy),
        u0: Some(k.u0),
        v0: Some(k.v0),
        skew: Some(0.0),
        intrinsics_file: None,
        intrinsics_read: None,
    }
}
/// The six PUMA 560 joints: gears and limits of `robot::Robot::puma560` (docs/reference.md §1), 24 V
/// drives.
fn puma_joints(protocol: Protocol) -> Vec<JointConfig> {
    // (name, |G|, sign of G, limits deg, speed limit deg/s)
    const JOINTS: [(&str, f64, i8, [f64; 2], f64); 6] = [
        ("waist", 62.6111, -1, [-160.0, 160.0], 60.0),
        ("shoulder", 107.815, 1, [-45.0, 225.0], 60.0),
        ("elbow", 53.7063, -1, [-225.0, 45.0], 60.0),
        ("wrist-roll", 76.0364, 1, [-110.0, 170.0], 90.0),
        ("wrist-bend", 71.923, 1, [-100.0, 100.0], 90.0),
        ("flange", 76.686, 1, [-266.0, 266.0], 90.0),
    ];
    let full = f64::from(protocol.duty_full_scale());
    JOINTS
        .iter()
        .enumerate()
        .map(|(i, &(name, gear, sign, limits, speed))| JointConfig {
            name: name.into(),
            address: (protocol == Protocol::V2).then_some(i as u8 + 1),
            link: (protocol == Protocol::Legacy).then_some(i as u8 + 1),
            counts_per_rev: match protocol {
                Protocol::V2 => 1000,
                Protocol::Legacy => 250,
            },
            gear_ratio: gear,
            sign,
            limits_deg: limits,
            max_velocity_deg_s: speed,
            volts_per_duty: 24.0 / full,
            home_offset_deg: 0.0,
            armature_kg_m2: None,
            // The PUMA 560's joints have power-off brakes; the legacy PIC boards cannot drive
            // one.
            brake: protocol == Protocol::V2,
        })
        .collect()
}
