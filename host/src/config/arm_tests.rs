//! Tests of the arm configuration: the example files, the conversions against hand values and
//! the simulator's drives, and error locations.

use std::f64::consts::PI;
use std::path::{Path, PathBuf};

use nalgebra::Vector6;

use super::arm::*;
use super::ConfigError;
use crate::robot::{Drives, Robot};

fn example(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../configs")
        .join(name)
}

#[test]
fn example_files_equal_the_defaults() {
    for (file, default) in [
        ("puma560.toml", ArmConfig::puma_default()),
        ("puma560-legacy.toml", ArmConfig::puma_legacy_default()),
        ("bench-one-motor.toml", ArmConfig::bench_default()),
    ] {
        let loaded = ArmConfig::load(&example(file)).unwrap_or_else(|e| panic!("{e}"));
        let mut default = default;
        default.resolve_paths(example(file).parent().unwrap());
        assert_eq!(loaded, default, "{file}");
    }
}

#[test]
fn puma_joints_are_the_simulator_model() {
    let robot = Robot::puma560();
    let cfg = ArmConfig::puma_default();
    for (j, link) in cfg.joints.iter().zip(&robot.links) {
        assert_eq!(f64::from(j.sign) * j.gear_ratio, link.gear, "{}", j.name);
        let (lo, hi) = j.limits_rad();
        assert!(
            (lo - link.qlim.0).abs() < 1e-6 && (hi - link.qlim.1).abs() < 1e-6,
            "{}",
            j.name
        );
    }
    let tool = cfg.tool_to_camera.isometry();
    let sim = crate::robot::camera::default_tool_to_camera();
    assert!((tool.to_homogeneous() - sim.to_homogeneous()).abs().max() < 1e-12);
}

#[test]
fn legacy_counts_agree_with_the_simulated_encoders() {
    // The simulator's drives count 250 per motor turn through the signed gear: with home 0
    // the legacy config must give exactly the same counts and angles.
    let robot = Robot::puma560();
    let drives = Drives::puma(&robot);
    let cfg = ArmConfig::puma_legacy_default();
    let q = Vector6::new(0.3, -0.2, 0.5, -1.0, 0.7, 2.0);
    let sim = drives.encoder_counts(&q);
    let ours = cfg.rad_to_counts(q.as_slice());
    assert_eq!(ours, sim.to_vec());
    let back = cfg.counts_to_rad(&ours);
    let sim_back = drives.angles_from_counts(&sim);
    for i in 0..6 {
        assert!((back[i] - sim_back[i]).abs() < 1e-12);
    }
}

#[test]
fn conversions_against_hand_values() {
    let mut j = ArmConfig::puma_default().joints.remove(0);
    // Waist: 1000 counts/rev, G = 62.6111, sign -1. One joint turn = 62611.1 counts.
    assert_eq!(j.rad_to_counts(2.0 * PI), -62612); // -62611.1 rounded down
    assert_eq!(j.rad_to_counts(PI / 2.0), -15653); // -15652.775
    assert!((j.counts_to_rad(-62611) - 2.0 * PI * 62611.0 / 62611.1).abs() < 1e-12);
    // Home offset: the encoder reads 0 at 10 deg.
    j.home_offset_deg = 10.0;
    assert_eq!(j.rad_to_counts(10f64.to_radians()), 0);
    assert!((j.counts_to_rad(0) - 10f64.to_radians()).abs() < 1e-15);
    // 10 deg further is 1/36 turn: 62611.1 / 36 = 1739.197.. counts, negative by the sign.
    assert_eq!(j.rad_to_counts(20f64.to_radians()), -1740);
    assert_eq!(j.rad_to_counts(0.0), 1739); // -10 deg: +1739.197..
                                            // Velocity: 62611.1 counts/s is one joint turn per second, backwards.
    assert!((j.counts_per_s_to_rad_s(62_611.1) + 2.0 * PI).abs() < 1e-12);
    // Duty: 12 V at 0.024 V per count is 500 per mille, inverted by the sign; clamped.
    assert_eq!(j.volts_to_duty(12.0, 1000), -500);
    assert_eq!(j.volts_to_duty(-100.0, 1000), 1000);
    let legacy = ArmConfig::puma_legacy_default().joints.remove(1);
    assert_eq!(
        legacy.volts_to_duty(12.0, Protocol::Legacy.duty_full_scale()),
        400
    );
}

#[test]
fn check_limits_names_the_joint() {
    let cfg = ArmConfig::puma_default();
    let mut q = vec![0.0; 6];
    assert!(cfg.check_limits(&q).is_ok());
    q[2] = 46f64.to_radians();
    let e = cfg.check_limits(&q).unwrap_err();
    assert_eq!((e.index, e.name.as_str()), (3, "elbow"));
    assert!(
        e.to_string().contains("46.00 deg") && e.to_string().contains("[-225, 45]"),
        "{e}"
    );
    q[2] = 45f64.to_radians();
    assert!(cfg.check_limits(&q).is_ok());
}

/// Loads the puma example with `from` replaced by `to`; returns the error and the 1-based line
/// of the first line containing `at` in the modified text.
fn broken(from: &str, to: &str, at: &str) -> (ConfigError, usize) {
    let text = std::fs::read_to_string(example("puma560.toml")).unwrap();
    assert!(text.contains(from), "{from}");
    let text = text.replacen(from, to, 1);
    let line = 1 + text.lines().position(|l| l.contains(at)).unwrap();
    let e = ArmConfig::from_toml(Path::new("arm.toml"), &text).unwrap_err();
    (e, line)
}

fn assert_error(e: &ConfigError, line: usize, key: &str, what: &str) {
    let msg = e.to_string();
    assert!(
        msg.starts_with(&format!("arm.toml:{line}:")),
        "line {line}: {msg}"
    );
    assert!(msg.contains(&format!("`{key}`")), "key {key}: {msg}");
    assert!(msg.contains(what), "{what}: {msg}");
}

#[test]
fn wrong_type_names_key_and_line() {
    let (e, line) = broken("baud = 1000000", "baud = \"fast\"", "baud =");
    assert_error(&e, line, "bus.baud", "invalid type");
    let (e, line) = broken(
        "gear_ratio = 53.7063",
        "gear_ratio = \"53\"",
        "gear_ratio = \"53\"",
    );
    assert_error(&e, line, "joint[2].gear_ratio", "invalid type");
}

#[test]
fn unknown_key_names_key_and_line() {
    let (e, line) = broken(
        "sign = 1\nlimits_deg = [-45.0",
        "sing = 1\nlimits_deg = [-45.0",
        "sing",
    );
    assert_error(&e, line, "joint[1].sing", "unknown field");
    let (e, line) = broken("[safety]\n", "[safety]\nwatchdog = 5\n", "watchdog = 5");
    assert_error(&e, line, "safety.watchdog", "unknown field");
}

#[test]
fn missing_key_names_key_and_its_table() {
    let (e, line) = broken("baud = 1000000", "", "[bus]");
    assert_error(&e, line, "bus.baud", "missing field");
    let (e, line) = broken(
        "name = \"elbow\"\naddress = 3",
        "name = \"elbow\"",
        "name = \"elbow\"",
    );
    assert_error(&e, line - 1, "joint[2]", "missing `address`");
}

#[test]
fn out_of_range_values_name_key_and_line() {
    let (e, line) = broken(
        "sign = 1\nlimits_deg = [-45.0",
        "sign = 2\nlimits_deg = [-45.0",
        "sign = 2",
    );
    assert_error(&e, line, "joint[1].sign", "+1 or -1");
    let (e, line) = broken("address = 5", "address = 16", "address = 16");
    assert_error(&e, line, "joint[4].address", "outside 1..=15");
    // A duplicate address: reported at the second use (the fifth joint, wrist-bend).
    let (e, line) = broken("address = 5", "address = 2", "name = \"wrist-bend\"");
    assert_error(&e, line + 1, "joint[4].address", "used by another joint");
    // v2 joints out of address order: the sync cycle's slots would drive the wrong motor.
    let (e, line) = broken("address = 5", "address = 6", "address = 6");
    assert_error(&e, line, "joint[4].address", "6 must be 5");
    let (e, line) = broken("rate_hz = 200.0", "rate_hz = 0.0", "rate_hz = 0.0");
    assert_error(&e, line, "controller.rate_hz", "outside");
    let (e, line) = broken("[-110.0, 170.0]", "[170.0, -110.0]", "[170.0, -110.0]");
    assert_error(&e, line, "joint[3].limits_deg", "lo < hi");
    let (e, line) = broken(
        "port = \"/dev/ttyUSB0\"",
        "port = \"tcp://nohost\"",
        "port =",
    );
    assert_error(&e, line, "bus.port", "tcp://HOST:PORT");
    let (e, line) = broken(
        "protocol = \"v2\"",
        "protocol = \"v2\"\nlatency_ms = -5",
        "latency_ms",
    );
    assert_error(&e, line, "bus.latency_ms", "outside");
    let (e, line) = broken("fx = 1300.23\n", "", "[camera]");
    assert_error(&e, line, "camera.fx", "missing fx");
}

#[test]
fn intrinsics_from_the_calibrate_json() {
    let dir = tempfile::tempdir().unwrap();
    let json = r#"{"method":"zhang","fx":1290.5,"fy":1291.0,"u0":320.0,"v0":240.5,"skew":0.25,
        "r":[[1,0,0],[0,1,0],[0,0,1]],"t":[0,0,1],"rms":0.2,"points":196}"#;
    std::fs::write(dir.path().join("camera.json"), json).unwrap();
    let text = std::fs::read_to_string(example("puma560.toml"))
        .unwrap()
        .replace(
            "fx = 1300.23\nfy = 1301.21\nu0 = 323.15\nv0 = 241.26\nskew = 0.0\n",
            "intrinsics_file = \"camera.json\"\n",
        );
    let path = dir.path().join("arm.toml");
    std::fs::write(&path, &text).unwrap();
    let cfg = ArmConfig::load(&path).unwrap();
    let k = cfg.camera.intrinsics().unwrap();
    assert_eq!(
        (k.intrinsics.fx, k.intrinsics.v0, k.skew),
        (1290.5, 240.5, 0.25)
    );
    assert_eq!((k.intrinsics.width, k.intrinsics.height), (640, 480));
    // no distortion in the file (a DLT calibration): a pinhole
    assert!(k.distortion.is_zero());
    // a checkerboard calibration's coefficients are carried
    let with = json.replace(
        "\"rms\":0.2",
        "\"distortion\":{\"k1\":-0.12,\"k2\":0.05,\"p1\":0.001,\"p2\":-0.0008,\"k3\":0.0},\"rms\":0.2",
    );
    assert_ne!(with, json);
    std::fs::write(dir.path().join("camera.json"), with).unwrap();
    let loaded = ArmConfig::load(&path).unwrap();
    let k = loaded.camera.intrinsics().unwrap();
    assert_eq!(k.distortion.to_array(), [-0.12, 0.05, 0.001, -0.0008, 0.0]);
    // Read once, at load: every use of the intrinsics (the check, the camera, the lens, the
    // rendered camera: all through `intrinsics()`) takes that reading, whatever becomes of
    // the file afterwards.
    std::fs::write(
        dir.path().join("camera.json"),
        json.replace("1290.5", "999.0"),
    )
    .unwrap();
    assert_eq!(loaded.camera.intrinsics().unwrap(), k);
    std::fs::remove_file(dir.path().join("camera.json")).unwrap();
    assert_eq!(loaded.camera.intrinsics().unwrap(), k);
    assert_eq!(
        loaded.clone().camera.intrinsics().unwrap().intrinsics.fx,
        1290.5
    );
    // A broken JSON file is reported at the key, naming the JSON file.
    std::fs::write(dir.path().join("camera.json"), "{\"fx\": 1}").unwrap();
    let e = ArmConfig::load(&path).unwrap_err().to_string();
    assert!(
        e.contains("`camera.intrinsics_file`")
            && e.contains("camera.json")
            && e.contains("missing field"),
        "{e}"
    );
}

#[test]
fn unreadable_file_is_named() {
    let e = ArmConfig::load(Path::new("/nonexistent/arm.toml")).unwrap_err();
    assert!(e.to_string().starts_with("/nonexistent/arm.toml: "), "{e}");
}

#[test]
fn relative_frames_are_taken_from_the_config_directory() {
    let cfg = ArmConfig::load(&example("bench-one-motor.toml")).unwrap();
    let frames = cfg.camera.frames.unwrap();
    assert!(Path::new(&frames).ends_with("configs/frames"), "{frames}");
}

#[test]
fn gain_overrides_change_only_what_they_name() {
    use crate::control::{proportional, robust};
    // the bench's own PID overrides out, these in
    let text = std::fs::read_to_string(example("bench-one-motor.toml"))
        .unwrap()
        .replace("gains = { pid_kp = [100.0], pid_kd = [2.0], pid_ki = [10.0], pid_friction_v = [2.2] }\n", "")
        .replace("rate_hz = 200.0\n", "rate_hz = 200.0\ngains = { visual = 2.5, kp = [7.0], rho = 0.5, max_joint_speed_deg_s = 90.0 }\n");
    let cfg = ArmConfig::from_toml(Path::new("arm.toml"), &text).unwrap();
    let g = cfg.controller.gains.robust();
    let r = robust::Gains::default();
    assert_eq!(g.kp[0], 7.0);
    assert_eq!(g.kp.rows(1, 5), r.kp.rows(1, 5));
    assert_eq!((g.rho, g.lambda_inv, g.kd), (0.5, r.lambda_inv, r.kd));
    assert!((g.max_joint_speed - PI / 2.0).abs() < 1e-15);
    assert_ne!(g.k, r.k);
    let p = cfg.controller.gains.proportional();
    assert_eq!(p.pid, proportional::Gains::default().pid);
    // Six Kp values for a one-joint bench is an error at the key.
    let bad = text.replace("kp = [7.0]", "kp = [7.0, 1.0]");
    let e = ArmConfig::from_toml(Path::new("arm.toml"), &bad)
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("`controller.gains.kp`") && e.contains("2 values for 1 joints"),
        "{e}"
    );
}

#[test]
fn bad_joint_pid_gains_are_errors_at_their_key() {
    let text = std::fs::read_to_string(example("bench-one-motor.toml")).unwrap();
    let shipped = "pid_ki = [10.0], pid_friction_v = [2.2]";
    assert!(text.contains(shipped));
    let (ki, friction) = ("pid_ki", "pid_friction_v");
    for (bad, key, what) in [
        (
            "pid_ki = [-1.0], pid_friction_v = [2.2]",
            ki,
            "-1 is not a finite gain >= 0",
        ),
        (
            "pid_ki = [10.0, 1.0], pid_friction_v = [2.2]",
            ki,
            "2 values for 1 joints",
        ),
        (
            "pid_ki = [10.0], pid_friction_v = [nan]",
            friction,
            "NaN is not a finite gain",
        ),
        // 24 V is the joint's whole bridge: the feed-forward alone would drive it.
        (
            "pid_ki = [10.0], pid_friction_v = [24.0]",
            friction,
            "not below its 24 V supply",
        ),
    ] {
        let e = ArmConfig::from_toml(Path::new("arm.toml"), &text.replace(shipped, bad))
            .unwrap_err()
            .to_string();
        let key = format!("`controller.gains.{key}`");
        assert!(e.contains(&key) && e.contains(what), "{bad}: {e}");
    }
}

#[test]
fn the_drives_take_each_joints_armature_and_the_gain_bound_can_be_lifted() {
    let robot = Robot::puma560();
    let text = std::fs::read_to_string(example("bench-one-motor.toml")).unwrap();
    // Shipped: the PUMA waist motor's Jm on the waist gear.
    let cfg = ArmConfig::from_toml(Path::new("arm.toml"), &text).unwrap();
    assert_eq!(cfg.drives(&robot).armature, Drives::puma(&robot).armature);
    let with = text.replace(
        "home_offset_deg = 0.0\n",
        "home_offset_deg = 0.0\narmature_kg_m2 = 3.3e-4\n",
    );
    let cfg = ArmConfig::from_toml(Path::new("arm.toml"), &with).unwrap();
    let g = 62.6111f64;
    assert!((cfg.drives(&robot).armature[0] - 3.3e-4 * g * g).abs() < 1e-9);
    let lifted = with.replace("rate_hz = 200.0\n", "rate_hz = 200.0\ngain_bound = false\n");
    let cfg = ArmConfig::from_toml(Path::new("arm.toml"), &lifted).unwrap();
    assert_eq!(cfg.drives(&robot).armature, Vector6::zeros());
    let bad = with.replace("armature_kg_m2 = 3.3e-4", "armature_kg_m2 = -1.0");
    let e = ArmConfig::from_toml(Path::new("arm.toml"), &bad)
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("armature_kg_m2") && e.contains("rotor inertia"),
        "{e}"
    );
}

#[test]
fn the_least_squares_damping_reaches_the_p_and_qn_laws_and_must_be_finite() {
    let text = std::fs::read_to_string(example("bench-one-motor.toml")).unwrap();
    let shipped = "pid_friction_v = [2.2]";
    assert!(text.contains(shipped));
    // Unset: the reference's pseudo-inverse.
    let cfg = ArmConfig::from_toml(Path::new("arm.toml"), &text).unwrap();
    assert_eq!(cfg.controller.gains.proportional().damping, 0.0);
    let damped = text.replace(shipped, "pid_friction_v = [2.2], pinv_damping = 30.0");
    let cfg = ArmConfig::from_toml(Path::new("arm.toml"), &damped).unwrap();
    assert_eq!(cfg.controller.gains.proportional().damping, 30.0);
    assert_eq!(cfg.controller.gains.quasi_newton().damping, 30.0);
    for bad in ["-1.0", "nan", "inf"] {
        let e = ArmConfig::from_toml(
            Path::new("arm.toml"),
            &text.replace(
                shipped,
                &format!("pid_friction_v = [2.2], pinv_damping = {bad}"),
            ),
        )
        .unwrap_err()
        .to_string();
        assert!(
            e.contains("`controller.gains.pinv_damping`") && e.contains("not a finite damping"),
            "{bad}: {e}"
        );
    }
}

/// `[safety]`: `max_bus_errors` is failed cycles in a row and must let one cycle through;
/// `max_frame_age_ms` defaults to three camera periods and must be a positive time;
/// `lost_feature_stop` is gone, and a file that still sets it is told why.
#[test]
fn safety_keys_are_checked_at_their_line() {
    let (e, line) = broken("max_bus_errors = 3", "max_bus_errors = 0", "max_bus_errors");
    assert_error(&e, line, "safety.max_bus_errors", "1 or more");
    let (e, line) = broken(
        "[safety]\n",
        "[safety]\nlost_feature_stop = false\n",
        "lost_feature_stop",
    );
    assert_error(&e, line, "safety.lost_feature_stop", "was removed");
    let (e, line) = broken(
        "[safety]\n",
        "[safety]\nmax_frame_age_ms = -5\n",
        "max_frame_age_ms",
    );
    assert_error(&e, line, "safety.max_frame_age_ms", "outside");
    let cfg = ArmConfig::load(&example("puma560.toml")).unwrap();
    assert_eq!(cfg.safety.max_bus_errors, 3);
    // 30 Hz camera: three periods.
    assert!((cfg.safety.frame_age_limit_s(cfg.camera.rate_hz) - 0.1).abs() < 1e-12);
    let text = std::fs::read_to_string(example("puma560.toml"))
        .unwrap()
        .replacen("[safety]\n", "[safety]\nmax_frame_age_ms = 250\n", 1);
    let cfg = ArmConfig::from_toml(Path::new("arm.toml"), &text).unwrap();
    assert_eq!(cfg.safety.frame_age_limit_s(30.0), 0.25);
}

/// `[simulated_arm]` (the rehearsal arm) checks its keys, and is only for the mock bus and
/// joints wired as the simulated PUMA's.
#[test]
fn a_simulated_arm_is_checked_at_its_keys() {
    let text = std::fs::read_to_string(example("sim-arm.toml")).unwrap();
    let cfg = ArmConfig::from_toml(Path::new("arm.toml"), &text).unwrap_or_else(|e| panic!("{e}"));
    assert!(cfg.simulated_arm.is_some_and(|p| p.payload_kg == 1.0));
    for (from, to, key, what) in [
        (
            "mass_error = 0.2 ",
            "mass_error = 2.0 ",
            "simulated_arm.mass_error",
            "fraction",
        ),
        (
            "payload_kg = 1.0 ",
            "payload_kg = -1.0 ",
            "simulated_arm.payload_kg",
            "kg",
        ),
        (
            "[bus]\nport = \"mock\"",
            "[bus]\nport = \"tcp://127.0.0.1:7000\"",
            "simulated_arm",
            "mock",
        ),
        ("sign = -1", "sign = 1", "joint[0].gear_ratio", "-62.6111"),
        (
            "volts_per_duty = 0.024\nhome_offset_deg = -3.2",
            "volts_per_duty = 0.04\nhome_offset_deg = -3.2",
            "joint[0].volts_per_duty",
            "24 V",
        ),
    ] {
        assert!(text.contains(from), "{from}");
        let e = ArmConfig::from_toml(Path::new("arm.toml"), &text.replacen(from, to, 1))
            .expect_err(to)
            .to_string();
        assert!(
            e.contains(&format!("`{key}`")) && e.contains(what),
            "{to}: {e}"
        );
    }
}
