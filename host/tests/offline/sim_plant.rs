//! The plant is not the model: the `[plant]` table's keys are checked, a scenario without one
//! runs exactly as before, a perturbed arm is what the simulation drives while every controller
//! starts from the nominal PUMA 560, and the robust law's adaptation [4.32] is seen at work.

use vservo::control::{robust, Kind};
use vservo::robot::perturbed::PlantError;
use vservo::robot::Theta;
use vservo::scenario::world::World;
use vservo::scenario::Scenario;
use vservo::sim::adaptation::{gravity_error, prediction_error};
use vservo::sim::runner::{
    build_controller, controller_model, model_robot, robust_gains, run_controller, sim_arm,
};
use vservo::sim::{run, RunOptions};

fn err(text: &str) -> String {
    Scenario::from_toml(text, "bad.toml")
        .unwrap_err()
        .to_string()
}

const BASE: &str = "target = \"planar-square\"\ndesired_depth_cm = 100\n";

#[test]
fn every_plant_key_refuses_bad_values_naming_the_key() {
    for (line, key) in [
        ("payload_kg = -0.5", "plant.payload_kg"),
        ("payload_kg = 10.5", "plant.payload_kg"),
        ("payload_kg = nan", "plant.payload_kg"),
        ("payload_offset_cm = [0, 0, 60]", "plant.payload_offset_cm"),
        ("payload_offset_cm = [0, inf, 0]", "plant.payload_offset_cm"),
        ("mass_error = -0.1", "plant.mass_error"),
        ("mass_error = 0.95", "plant.mass_error"),
        ("friction_error = 1.0", "plant.friction_error"),
        ("motor_error = -1", "plant.motor_error"),
        ("motor_error = nan", "plant.motor_error"),
    ] {
        let e = err(&format!("{BASE}[plant]\n{line}\n"));
        assert!(e.contains(key), "{line}: {e}");
    }
    // A misspelt key, a wrong type and a missing array entry are parse errors naming the key.
    assert!(err(&format!("{BASE}[plant]\npayload = 1\n")).contains("payload"));
    assert!(err(&format!("{BASE}[plant]\nseed = \"one\"\n")).contains("seed"));
    assert!(
        err(&format!("{BASE}[plant]\npayload_offset_cm = [1, 2]\n")).contains("payload_offset_cm")
    );
    // The edges are accepted.
    let ok = format!(
        "{BASE}[plant]\npayload_kg = 10\npayload_offset_cm = [-50, 0, 50]\nmass_error = 0.9\n\
         friction_error = 0\nmotor_error = 0.9\nseed = 3\n"
    );
    let s = Scenario::from_toml(&ok, "ok.toml").unwrap();
    assert_eq!(s.plant.payload_kg, 10.0);
    assert_eq!(s.plant.seed, 3);
}

#[test]
fn bad_plant_flags_are_errors_that_name_the_flag_and_the_key() {
    let dir = std::env::temp_dir().join(format!("vservo-plant-flags-{}", std::process::id()));
    let out = dir.to_str().unwrap();
    for (flag, value, key) in [
        ("--payload", "-1", "plant.payload_kg"),
        ("--payload", "11", "plant.payload_kg"),
        ("--mass-error", "0.95", "plant.mass_error"),
        ("--friction-error", "nan", "plant.friction_error"),
        ("--motor-error", "-0.2", "plant.motor_error"),
    ] {
        let o = std::process::Command::new(env!("CARGO_BIN_EXE_vservo"))
            .args([
                "sim",
                "--bus",
                "direct",
                "--features",
                "exact",
                "--out",
                out,
            ])
            .arg(format!("{flag}={value}"))
            .output()
            .unwrap();
        assert!(!o.status.success(), "{flag} {value} succeeded");
        let e = String::from_utf8_lossy(&o.stderr);
        assert!(e.contains(flag) && e.contains(key), "{flag} {value}: {e}");
    }
    let _ = std::fs::remove_dir_all(&dir);
}

fn quick() -> RunOptions {
    RunOptions {
        trace_every_frames: 1,
        ..Default::default()
    }
}

/// Without a `[plant]` table (or with one that changes nothing) the robust law's planar
/// translation + rotation run gives the numbers it gave before the table existed.
#[test]
fn no_plant_table_leaves_the_nominal_results_unchanged() {
    let s = Scenario::load("planar-rotation").unwrap();
    assert!(s.plant.is_nominal());
    let a = run(&s, Kind::Robust, &quick()).unwrap().summary;
    // The numbers of this run on the nominal plant, through the servo loop (before the loop's
    // tick of latency: 3.4 s, 0.112 px, 62.87 N m).
    assert_eq!(a.settling_time_s, Some(3.634), "{a:?}");
    assert!(
        (a.final_feature_error_px - 0.141_944_016_373).abs() < 1e-9,
        "{a:?}"
    );
    assert!((a.max_torque_nm - 57.610_138_381_036).abs() < 1e-9, "{a:?}");
    let mut zero = s.clone();
    zero.plant = PlantError {
        seed: 77,
        ..PlantError::default()
    };
    let b = run(&zero, Kind::Robust, &quick()).unwrap().summary;
    assert_eq!(
        (b.settling_time_s, b.final_feature_error_px, b.max_torque_nm),
        (a.settling_time_s, a.final_feature_error_px, a.max_torque_nm)
    );
}

fn loaded(payload: f64, mass: f64) -> Scenario {
    let mut s = Scenario::load("planar-translation").unwrap();
    s.plant = PlantError {
        payload_kg: payload,
        mass_error: mass,
        ..PlantError::default()
    };
    s.validate().unwrap();
    s
}

/// The simulated arm carries the payload; the controllers do not know it: the robust law's
/// estimate of link 6's mass starts at the nominal 0.09 kg, not at the plant's 2.59 kg.
#[test]
fn the_plant_carries_the_payload_and_the_controllers_start_from_the_nominal_model() {
    let s = loaded(2.5, 0.0);
    let plant = sim_arm(&s);
    assert!((plant.robot.links[5].m - 2.59).abs() < 1e-12);
    assert_eq!(plant.model, model_robot(&s));
    assert!((plant.model.links[5].m - 0.09).abs() < 1e-12);
    let world = World::new(&s, &plant.model).unwrap();
    let r = run_controller(
        &s,
        &world,
        &plant,
        build_controller(Kind::Robust, &s, &world).as_mut(),
        &quick(),
    );
    let first = r.trace.iter().find_map(|t| t.adaptation).unwrap();
    assert!((first.link6_mass_kg - 0.09).abs() < 0.01, "{first:?}");
    assert!(r.summary.converged, "{:?}", r.summary);
    // The arm feels the payload: at rest the model's torque misses it by far more than on the
    // nominal arm, where it misses only friction and the sampled loop's residue.
    let nominal = run(
        &Scenario::load("planar-translation").unwrap(),
        Kind::Robust,
        &quick(),
    )
    .unwrap();
    let gap_nominal = prediction_error(&nominal.trace, 1.0).unwrap().last_nm;
    let gap = prediction_error(&r.trace, 1.0).unwrap().last_nm;
    assert!(
        gap > 2.0 * gap_nominal + 1.0,
        "payload {gap} N m vs nominal {gap_nominal} N m"
    );
}

fn robust_run(s: &Scenario, lambda_inv: Option<f64>) -> vservo::sim::SimResult {
    robust_run_estimate(s, lambda_inv).0
}

/// A robust run on the scenario's plant, with the estimate theta_hat at its start and its end.
fn robust_run_estimate(
    s: &Scenario,
    lambda_inv: Option<f64>,
) -> (vservo::sim::SimResult, Theta, Theta) {
    let plant = sim_arm(s);
    let world = World::new(s, &plant.model).unwrap();
    let g = robust_gains(s);
    let gains = robust::Gains {
        lambda_inv: lambda_inv.unwrap_or(g.lambda_inv),
        ..g
    };
    let mut c = robust::Robust::new(controller_model(s, &world, &plant.model), gains);
    let start = *c.theta();
    let r = run_controller(s, &world, &plant, &mut c, &quick());
    (r, start, *c.theta())
}

/// The estimate's gravity error at the run's first and last pose, with theta_hat(0) and with
/// theta_hat(T): `[[start pose: theta0, thetaT], [end pose: theta0, thetaT]]` (N m).
fn gravity_errors(s: &Scenario, lambda_inv: Option<f64>) -> [[f64; 2]; 2] {
    let (r, start, end) = robust_run_estimate(s, lambda_inv);
    assert!(r.summary.converged, "{:?}", r.summary);
    let plant = sim_arm(s);
    let pose = |t: &vservo::sim::runner::TraceSample| nalgebra::Vector6::from(t.q);
    [r.trace.first().unwrap(), r.trace.last().unwrap()]
        .map(|t| [start, end].map(|th| gravity_error(&plant.model, &th, &plant.robot, &pose(t))))
}

/// The estimate moves towards the plant: 2.5 kg at the flange and masses off by up to 30 %.
/// Evaluated at the same pose, the gravity torque theta_hat predicts at the end of the run is
/// closer to the plant's than the nominal model's was at its start, at the goal pose and at the
/// starting pose alike. By how much is the reading's prediction (docs/readings.md): about the
/// share Y Lambda^-1 Y^T / Kp, 7-9 % with the reference's Lambda^-1 = 0.13, and about half with
/// Lambda^-1 scaled so that the share is 1 on joint 2. Asserted as measured, with a tolerance
/// either way.
#[test]
fn the_estimate_predicts_the_plants_gravity_better_at_the_end_of_the_run() {
    let s = loaded(2.5, 0.3);
    let share = adaptation_share(&s)[1];
    let scaled = robust_gains(&s).lambda_inv / share;
    // Measured: the gravity error fell by [11.2 %, 9.2 %] (start pose, goal pose) with the
    // reference's Lambda^-1, and by [55.7 %, 49.1 %] with the scaled one.
    for (lambda_inv, measured) in [(None, [0.112, 0.092]), (Some(scaled), [0.557, 0.491])] {
        let e = gravity_errors(&s, lambda_inv);
        let fell = e.map(|[e0, et]| 1.0 - et / e0);
        println!(
            "Lambda^-1 {lambda_inv:?}: gravity error [start, goal pose] x [theta0, thetaT] \
             {e:.3?} N m, fell by {fell:.3?}"
        );
        for (f, m) in fell.iter().zip(measured) {
            assert!(
                (f - m).abs() < 0.03 + 0.1 * m,
                "fell {fell:?}, measured {measured:?}"
            );
        }
    }
}

/// 2.5 kg at the flange and masses off by up to 30 %, the reference's Lambda^-1 = 0.13: along
/// the run the adaptation moves theta_hat towards the plant (link 6's mass estimate grows from
/// the nominal 0.09 kg) and the torque the model predicts is closer to the torque applied over the
/// last second than with the adaptation off (Lambda^-1 = 0) on the same arm, by about the share
/// `the_default_adaptation_is_a_small_stiffness_beside_kp` computes (7-9 %). It is not closer than
/// over the first second: the arm starts at rest with q~ = 0, so the gravity error builds up in
/// the first second, and the estimate learns too little of it to undo that (docs/readings.md).
#[test]
fn the_adaptation_moves_theta_hat_towards_the_plant_and_narrows_the_torque_gap_a_little() {
    let s = loaded(2.5, 0.3);
    let on = robust_run(&s, None);
    let off = robust_run(&s, Some(0.0));
    let (pe_on, pe_off) = (
        prediction_error(&on.trace, 1.0).unwrap(),
        prediction_error(&off.trace, 1.0).unwrap(),
    );
    println!("adaptation on:  {pe_on:?}\nadaptation off: {pe_off:?}");
    assert!(on.summary.converged && off.summary.converged);
    assert!(pe_off.theta_change == 0.0 && pe_on.theta_change > 0.0);
    assert!(pe_on.link6_mass_kg > 0.09, "{pe_on:?}");
    let fell = 1.0 - pe_on.last_nm / pe_off.last_nm;
    assert!(fell > 0.03 && fell < 0.2, "on {pe_on:?}\noff {pe_off:?}");
}

/// The reading's prediction at a gain chosen from it, not tuned: with Lambda^-1 scaled so that
/// Y Lambda^-1 Y^T equals Kp on joint 2 (the joint that carries the payload's weight), the
/// adaptation should take up about half of the gravity error that the position loop held
/// without it (measured: 52 %). The same-pose measure of the estimate is
/// `the_estimate_predicts_the_plants_gravity_better_at_the_end_of_the_run`.
#[test]
fn with_lambda_from_the_reading_the_adaptation_learns_half_the_gravity_error() {
    let s = loaded(2.5, 0.3);
    let share = adaptation_share(&s)[1];
    let lambda_inv = robust_gains(&s).lambda_inv / share;
    let on = robust_run(&s, Some(lambda_inv));
    let off = robust_run(&s, Some(0.0));
    let (pe_on, pe_off) = (
        prediction_error(&on.trace, 1.0).unwrap(),
        prediction_error(&off.trace, 1.0).unwrap(),
    );
    println!(
        "Lambda^-1 = {lambda_inv:.3}:\n on:  {pe_on:?}\n off: {pe_off:?}\n {:?}",
        on.summary
    );
    assert!(on.summary.converged, "{:?}", on.summary);
    let ratio = pe_on.last_nm / pe_off.last_nm;
    assert!(ratio > 0.3 && ratio < 0.7, "ratio {ratio}");
    // The gap averaged over the last second does not fall below the first second's: measured
    // 7.4 N m against 6.8 N m. The two windows are at different poses (start and goal), where
    // the same wrong masses give different gravity errors. Asserted as measured, 5 % either way.
    let grew = pe_on.last_nm / pe_on.first_nm;
    assert!(
        (grew - 1.087).abs() < 0.05,
        "last / first {grew}: {pe_on:?}"
    );
}

/// Y Lambda^-1 Y^T / Kp on each joint at the scenario's taught pose (gravity regressor).
fn adaptation_share(s: &Scenario) -> Vec<f64> {
    let robot = model_robot(s);
    let world = World::new(s, &robot).unwrap();
    let z = nalgebra::Vector6::zeros();
    let y = vservo::robot::regressor(&robot, &world.q_desired, &z, &z, &z);
    let g = robust_gains(s);
    let ka = y * y.transpose() * g.lambda_inv;
    let kp = g.kp.component_mul(&robot.gears().abs());
    (0..6).map(|i| ka[(i, i)] / kp[i]).collect()
}

/// The reading of Lambda (docs/readings.md): along a slow motion [4.32] integrates to
/// theta_hat - theta_hat(0) = -Lambda^-1 Y^T (q~ - q~(0)), so the adaptation acts as an extra
/// stiffness Y Lambda^-1 Y^T beside Kp. With the default Lambda^-1 = 0.13 in SI units that
/// stiffness is a small share of Kp on the joints that carry the arm's weight: the estimate
/// learns only that share of a payload's gravity error.
#[test]
fn the_default_adaptation_is_a_small_stiffness_beside_kp() {
    let share = adaptation_share(&Scenario::load("planar-translation").unwrap());
    println!("Y Lambda^-1 Y^T / Kp per joint: {share:.4?}");
    assert!(
        share[1] > 0.001 && share[1] < 0.25 && share[2] < 0.25,
        "{share:?}"
    );
}

/// `vservo sim` runs by default on an arm that is not the model, says so in one line, echoes
/// the plant in its JSON summary, and logs the robust law's model torque in trace.csv, through
/// the whole chain (here with exact features) as through the direct drives.
#[test]
fn vservo_sim_reports_the_plant_and_logs_the_adaptation() {
    let dir = std::env::temp_dir().join(format!("vservo-plant-cli-{}", std::process::id()));
    let vservo = |args: &[&str]| {
        let o = std::process::Command::new(env!("CARGO_BIN_EXE_vservo"))
            .args(args)
            .arg("--out")
            .arg(&dir)
            .output()
            .unwrap();
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        String::from_utf8_lossy(&o.stdout).into_owned()
    };
    let sim = |extra: &[&str]| {
        let mut a = vec!["sim", "--quiet", "--duration", "1", "--features", "exact"];
        a.extend_from_slice(extra);
        vservo(&a)
    };
    let columns = || {
        let csv = std::fs::read_to_string(dir.join("trace.csv")).unwrap();
        let mut lines = csv.lines();
        let header: Vec<&str> = lines.next().unwrap().split(',').collect();
        let i = header
            .iter()
            .position(|h| *h == "link6_mass_hat_kg")
            .unwrap();
        let last: Vec<&str> = lines.last().unwrap().split(',').collect();
        assert_eq!(last.len(), header.len());
        last[i].parse::<f64>().unwrap()
    };
    for bus in ["v2", "direct"] {
        let text = sim(&["--bus", bus]);
        assert!(
            text.contains("the arm is not the model: payload 1.00 kg"),
            "{text}"
        );
        assert!((columns() - 0.09).abs() < 0.05);
        let json: serde_json::Value =
            serde_json::from_str(&sim(&["--bus", bus, "--json"])).unwrap();
        assert_eq!(json["plant"]["payload_kg"], 1.0, "{json}");
        assert_eq!(json["plant"]["mass_factors"].as_array().unwrap().len(), 6);
        assert_eq!(json["scenario"], "planar-rotation-loaded");
        // exact features: no camera, no camera seed
        assert!(json["camera_seed"].is_null(), "{json}");
    }
    // tracked features name the camera's seed: the scenario's + 11, or the flag's
    let text = vservo(&["sim", "--quiet", "--duration", "0.2"]);
    assert!(text.contains("Tracked features (camera seed 12)"), "{text}");
    let json: serde_json::Value = serde_json::from_str(&vservo(&[
        "sim",
        "--quiet",
        "--duration",
        "0.2",
        "--camera-seed",
        "40",
        "--json",
    ]))
    .unwrap();
    assert_eq!(json["camera_seed"], 40, "{json}");
    assert!(dir.join("model_torque.svg").exists());
    let _ = std::fs::remove_dir_all(&dir);
}
