//! Scenario files: the documented example parses, every built-in sets up, and bad input is an
//! error that names the key.

use vservo::scenario::world::World;
use vservo::scenario::{builtin, builtin_names, Scenario, ScenarioError};

#[test]
fn the_documented_example_parses() {
    let path = concat!(env!("CARGO_MANIFEST_DIR"), "/scenarios/example.toml");
    let s = Scenario::from_file(std::path::Path::new(path)).unwrap();
    assert_eq!(s.name, "example-planar-rotation");
    assert_eq!(s.camera_offset.rotation_deg, [-10.0, -5.0, -10.0]);
}

#[test]
fn every_builtin_scenario_sets_up_in_the_workspace_and_in_view() {
    let robot = vservo::robot::Robot::puma560();
    let names = builtin_names();
    assert!(names.len() >= 20);
    for n in names {
        let s = builtin(&n).unwrap_or_else(|| panic!("{n} does not resolve"));
        World::new(&s, &robot).unwrap_or_else(|e| panic!("{n}: {e}"));
    }
}

/// The taught camera goes where a scenario puts it (the target below it, at the desired depth),
/// and a taught pose out of the arm's reach is an error that says so, not a panic.
#[test]
fn the_taught_camera_goes_where_the_scenario_puts_it() {
    let robot = vservo::robot::Robot::puma560();
    let text =
        "target = \"planar-square\"\ndesired_depth_cm = 100\ntaught_camera_cm = [45, -10, 50]\n";
    let s = Scenario::from_toml(text, "t.toml").unwrap();
    let w = World::new(&s, &robot).unwrap();
    let c = w.desired_camera.translation.vector;
    assert!(
        (c - nalgebra::Vector3::new(0.45, -0.10, 0.50)).norm() < 1e-9,
        "{c}"
    );
    let centre = w.target_frame.translation.vector;
    assert!((centre.z - (0.50 - 1.0)).abs() < 1e-9, "{centre}");
    let far =
        Scenario::from_toml(&text.replace("[45, -10, 50]", "[95, 90, 90]"), "t.toml").unwrap();
    let e = World::new(&far, &robot).unwrap_err().to_string();
    assert!(e.contains("out of the arm's reach"), "{e}");
}

#[test]
fn every_target_and_error_mode_is_spelled_as_documented() {
    use vservo::control::model::ErrorMode;
    use vservo::scenario::TargetKind;
    for (name, kind) in [
        ("planar-square", TargetKind::PlanarSquare),
        ("planar-texture", TargetKind::PlanarTexture),
        ("scene-3d", TargetKind::Scene3d),
    ] {
        let s = Scenario::from_toml(
            &format!("target = \"{name}\"\ndesired_depth_cm = 100\n"),
            "t.toml",
        )
        .unwrap();
        assert_eq!(s.target, kind);
        assert_eq!(s.jacobian_error_mode, ErrorMode::Fixed);
    }
    let s = Scenario::from_toml(
        "target = \"planar-square\"\ndesired_depth_cm = 100\njacobian_error_mode = \"per-frame\"\n",
        "t.toml",
    )
    .unwrap();
    assert_eq!(s.jacobian_error_mode, ErrorMode::PerFrame);
}

fn err(text: &str) -> String {
    Scenario::from_toml(text, "bad.toml")
        .unwrap_err()
        .to_string()
}

#[test]
fn unknown_keys_and_bad_values_name_the_key() {
    let base = "target = \"planar-square\"\ndesired_depth_cm = 100\n";
    assert!(err(&format!("{base}jacobian_eror = 0.2\n")).contains("jacobian_eror"));
    assert!(
        err(&format!("{base}[camera_offset]\ntranslation = [1, 2, 3]\n")).contains("translation")
    );
    assert!(err("target = \"cube\"\ndesired_depth_cm = 100\n").contains("cube"));
    let e = err(&format!("{base}jacobian_error = 1.5\n"));
    assert!(e.contains("jacobian_error") && e.contains("bad"), "{e}");
    assert!(err("target = \"planar-square\"\ndesired_depth_cm = -4\n").contains("desired_depth_cm"));
    assert!(err(&format!(
        "{base}[target_motion]\nkind = \"ellipse\"\nperiod_s = 0\n"
    ))
    .contains("target_motion.period_s"));
    let e = err(&format!("{base}max_joint_speed_rad_s = 0\n"));
    assert!(e.contains("max_joint_speed_rad_s"), "{e}");
    let e = err(&format!("{base}pinv_damping = -1\n"));
    assert!(e.contains("pinv_damping") && e.contains(">= 0"), "{e}");
    let e = err(&format!("{base}taught_camera_cm = [50, -15, 300]\n"));
    assert!(
        e.contains("taught_camera_cm") && e.contains("100 cm"),
        "{e}"
    );
    assert!(err(&format!("{base}taught_camera_cm = [50, -15]\n")).contains("taught_camera_cm"));
    assert!(err("desired_depth_cm = 100\n").contains("target"));
    assert!(matches!(
        Scenario::load("no-such-scenario"),
        Err(ScenarioError::Unknown(_))
    ));
}

#[test]
fn bad_sim_and_sweep_flags_are_errors_that_name_the_flag() {
    use std::process::Command;
    let run = |args: &[&str]| {
        let out = Command::new(env!("CARGO_BIN_EXE_vservo"))
            .args(args)
            .output()
            .unwrap();
        assert!(!out.status.success(), "{args:?} succeeded");
        String::from_utf8_lossy(&out.stderr).into_owned()
    };
    let dir = std::env::temp_dir().join(format!("vservo-bad-flags-{}", std::process::id()));
    let out = dir.to_str().unwrap();
    let e = run(&[
        "sim",
        "--max-joint-speed",
        "0",
        "--bus",
        "direct",
        "--out",
        out,
    ]);
    assert!(
        e.contains("--max-joint-speed") && e.contains("(0, 10]"),
        "{e}"
    );
    let e = run(&["sim", "--pinv-damping=-5", "--bus", "direct", "--out", out]);
    assert!(e.contains("--pinv-damping") && e.contains(">= 0"), "{e}");
    let e = run(&["sim", "--duration=-1", "--out", out]);
    assert!(e.contains("--duration"), "{e}");
    let e = run(&["sim", "--camera-seed=-1", "--out", out]);
    assert!(e.contains("--camera-seed"), "{e}");
    let plot = dir.join("s.svg");
    let e = run(&[
        "sweep",
        "initial-depth",
        "--max-joint-speed",
        "nan",
        "--plot",
        plot.to_str().unwrap(),
    ]);
    assert!(e.contains("--max-joint-speed"), "{e}");
    let sweep = |extra: &[&str]| {
        let mut a = vec!["sweep", "robot-rows", "--plot", plot.to_str().unwrap()];
        a.extend_from_slice(extra);
        run(&a)
    };
    let e = sweep(&["--draws", "5"]);
    assert!(e.contains("--draws needs --model-error"), "{e}");
    let e = sweep(&["--hand-eye-error", "90"]);
    assert!(
        e.contains("--hand-eye-error") && e.contains("hand_eye_error_deg"),
        "{e}"
    );
    let e = sweep(&["--model-error", "0.25", "--draws", "0"]);
    assert!(e.contains("--draws") && e.contains("1..=1000"), "{e}");
    let e = sweep(&["--model-error", "1.5"]);
    assert!(
        e.contains("--model-error") && e.contains("jacobian_error"),
        "{e}"
    );
    assert!(!plot.exists(), "a refused sweep wrote its plot");
    let rows_out = dir.join("chain-rows");
    let chain_rows = |extra: &[&str]| {
        let mut a = vec!["sweep", "chain-rows", "--out", rows_out.to_str().unwrap()];
        a.extend_from_slice(extra);
        run(&a)
    };
    let e = chain_rows(&["--camera-seeds", "0"]);
    assert!(e.contains("--camera-seeds must be in 1..=1000"), "{e}");
    let e = chain_rows(&["--model-error", "0.25"]);
    assert!(e.contains("use --camera-seeds, not --model-error"), "{e}");
    let e = chain_rows(&["--duration", "0"]);
    assert!(e.contains("--duration must be a positive"), "{e}");
    assert!(
        !rows_out.exists(),
        "a refused chain-rows sweep wrote its directory"
    );
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_model_error_draw_is_a_fixed_error_of_that_size_from_that_seed() {
    use vservo::control::model::ErrorMode;
    let s = Scenario::load("planar-rotation").unwrap();
    let m = s.clone().with_model_error(0.25, 5.0, 7).unwrap();
    assert_eq!(m.jacobian_error, 0.25);
    assert_eq!(m.hand_eye_error_deg, 5.0);
    assert_eq!(m.jacobian_error_mode, ErrorMode::Fixed);
    assert_eq!(m.seed, 7);
    // Nothing else of the row changes.
    assert_eq!(
        m.camera_offset.translation_cm,
        s.camera_offset.translation_cm
    );
    assert_eq!(m.duration_s, s.duration_s);
    let e = s
        .clone()
        .with_model_error(1.0, 0.0, 1)
        .unwrap_err()
        .to_string();
    assert!(e.contains("jacobian_error"), "{e}");
    let e = s.with_model_error(0.0, -1.0, 1).unwrap_err().to_string();
    assert!(e.contains("hand_eye_error_deg"), "{e}");
}

#[test]
fn the_scenarios_least_squares_damping_reaches_every_controller() {
    use vservo::control::Kind;
    use vservo::sim::runner::{run, RunOptions};
    let opts = RunOptions {
        duration_s: Some(1.5),
        ..RunOptions::default()
    };
    for kind in [Kind::Proportional, Kind::QuasiNewton, Kind::Robust] {
        let mut s = Scenario::load("planar-translation").unwrap();
        let free = run(&s, kind, &opts).unwrap();
        // Damped far past every singular value, the laws ask for (almost) no motion: the
        // error hardly comes down (the P law's PID even lets gravity sag the arm a little; the
        // robust law's rho ||s~|| term still pulls a little).
        s.pinv_damping = Some(1e6);
        let stiff = run(&s, kind, &opts).unwrap();
        let moved = |r: &vservo::sim::runner::SimResult| {
            r.summary.initial_feature_error_px - r.summary.final_feature_error_px
        };
        assert!(moved(&free) > 10.0, "{kind:?}: {}", moved(&free));
        assert!(
            moved(&stiff) < moved(&free) / 10.0,
            "{kind:?}: {} px closer, free {} px",
            moved(&stiff),
            moved(&free)
        );
    }
}

#[test]
fn the_hand_eye_error_reaches_the_controllers_camera_and_leaves_the_jacobian_error_alone() {
    use vservo::sim::runner::{controller_model, model_robot};
    let model = |deg: f64| {
        let s = Scenario::load("planar-rotation")
            .unwrap()
            .with_model_error(0.25, deg, 3)
            .unwrap();
        let robot = model_robot(&s);
        let world = World::new(&s, &robot).unwrap();
        (controller_model(&s, &world, &robot), world.camera)
    };
    let (exact, truth) = model(0.0);
    assert_eq!(exact.camera.tool_to_camera, truth.tool_to_camera);
    let (off, _) = model(10.0);
    let angle = (truth.tool_to_camera.rotation.inverse() * off.camera.tool_to_camera.rotation)
        .angle()
        .to_degrees();
    // Up to 10 deg about each of three axes: somewhere in (0, 10 sqrt 3].
    assert!(angle > 0.5 && angle <= 10.0 * 3f64.sqrt() + 1e-9, "{angle}");
    assert_eq!(
        off.camera.tool_to_camera.translation,
        truth.tool_to_camera.translation
    );
    // The same draw's Jacobian error is the same with or without the mounting error.
    assert_eq!(off.jacobian_error, exact.jacobian_error);
    assert!(exact.jacobian_error.amax() > 0.0);
}
