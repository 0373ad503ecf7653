//! The built-in scenarios (`vservo sim --list`): the §7 rows of docs/reference.md, their
//! swept variants (initial depth and rotation, the depth in J, the target positions) and the
//! loaded arm of the default run.

use super::*;

fn sc(
    name: &str,
    description: &str,
    target: TargetKind,
    depth: f64,
    dp: [f64; 3],
    dphi: [f64; 3],
) -> Scenario {
    let mut s = Scenario::new(name, target, depth);
    s.description = description.to_string();
    s.camera_offset = CameraOffset {
        translation_cm: dp,
        rotation_deg: dphi,
    };
    s
}
/// The six target positions of Table 5.3 (cm on the table, yaw deg): *reading*, the reference
/// does not print them; these spread the target over the arm's workspace.
pub const TARGET_POSITIONS: [([f64; 2], f64); 6] = [
    ([0.0, 0.0], 0.0),
    ([12.0, 0.0], 10.0),
    ([-12.0, 5.0], -10.0),
    ([0.0, 12.0], 20.0),
    ([8.0, -10.0], -20.0),
    ([-10.0, -8.0], 30.0),
];
/// Names of the built-in scenarios, in the order of docs/reference.md §7.
pub fn builtin_names() -> Vec<String> {
    let mut v: Vec<String> = [
        "table-4-1",
        "planar-translation",
        "planar-rotation",
        "scene-3d",
    ]
    .iter()
    .map(|s| s.to_string())
    .collect();
    for z in [80, 120, 50, 150] {
        v.push(format!("jacobian-depth-{z}"));
    }
    for k in 1..=7 {
        v.push(format!("initial-depth-{}", fmt_step(7.5 * k as f64)));
    }
    for k in 1..=7 {
        v.push(format!("initial-rotation-{}", fmt_step(7.5 * k as f64)));
    }
    v.push("initial-rotation-65".into());
    for k in 1..=6 {
        v.push(format!("target-position-{k}"));
    }
    v.push("moving-rectangle".into());
    v.push("moving-ellipse".into());
    v.push(LOADED_ARM.into());
    v
}
/// The built-in on an arm that is not the model: `vservo sim`'s default.
pub const LOADED_ARM: &str = "planar-rotation-loaded";
/// The plant of [`LOADED_ARM`]: 1 kg at the flange (40 % of the rated payload) 5 cm out along
/// the tool axis, every link's mass off by up to 20 % and every joint's friction by up to 30 %,
/// the sizes by which a hand-measured model of a retrofitted arm is plausibly wrong.
pub fn loaded_arm_plant() -> PlantError {
    PlantError {
        payload_kg: 1.0,
        payload_offset_cm: [0.0, 0.0, 5.0],
        mass_error: 0.2,
        friction_error: 0.3,
        ..PlantError::default()
    }
}
fn fmt_step(x: f64) -> String {
    if x.fract() == 0.0 {
        format!("{}", x as i64)
    } else {
        format!("{x}")
    }
}
/// Initial-depth scenario: the camera starts `dz_cm` farther from the target than taught, along
/// its optical axis, on the planar rows' 100 cm taught pose. *Reading* (docs/readings.md): the
/// reference's "initial depth error 7.5..52.5 cm" is a positive error Z(0) − Z*, and 52.5 cm
/// closer to a target 100 cm away would start with the square outside the image.
pub fn initial_depth(dz_cm: f64) -> Scenario {
    sc(
        &format!("initial-depth-{}", fmt_step(dz_cm)),
        "§7 initial depth error: the camera starts farther along its optical axis (Z* = 100 cm)",
        TargetKind::PlanarSquare,
        100.0,
        [0.0, 0.0, -dz_cm],
        [0.0; 3],
    )
}
/// Initial-rotation scenario: the camera starts turned `deg` about the vertical (its optical
/// axis), Z = 85 cm.
pub fn initial_rotation(deg: f64) -> Scenario {
    sc(
        &format!("initial-rotation-{}", fmt_step(deg)),
        "§7 initial rotation about the vertical (the optical axis), Z = 85 cm",
        TargetKind::PlanarSquare,
        85.0,
        [0.0; 3],
        [0.0, 0.0, deg],
    )
}
/// Depth-in-J scenario: J uses `z_cm` while the target is at 100 cm; start as planar-translation.
pub fn jacobian_depth(z_cm: f64) -> Scenario {
    let mut s = sc(
        &format!("jacobian-depth-{}", fmt_step(z_cm)),
        "§7 depth used in J differs from the true 100 cm",
        TargetKind::PlanarSquare,
        100.0,
        [10.0, 5.0, -18.0],
        [0.0; 3],
    );
    s.jacobian_depth_cm = Some(z_cm);
    s
}
/// Table 5.3 target position k (1..=6): camera displaced by (-5, 10, 35) cm.
pub fn target_position(k: usize) -> Scenario {
    let (place, yaw) = TARGET_POSITIONS[(k - 1).min(5)];
    let mut s = sc(
        &format!("target-position-{k}"),
        "§7 Table 5.3: one of six target positions, camera displaced by (-5, 10, 35) cm",
        TargetKind::PlanarSquare,
        100.0,
        [-5.0, 10.0, -35.0],
        [0.0; 3],
    );
    s.target_place_cm = place;
    s.target_yaw_deg = yaw;
    s
}
/// A built-in scenario by name.
pub fn builtin(name: &str) -> Option<Scenario> {
    let s = match name {
        "table-4-1" => {
            let mut s = sc(name, "§7 Table 4.1: the reference's simulation, 25 % error in every entry of J, unbounded image", TargetKind::PlanarSquare, 100.0, [6.0, -41.0, -9.0], [0.0; 3]);
            s.camera = CameraKind::Table41;
            s.jacobian_error = 0.25;
            s.view_limits = false;
            s.duration_s = 40.0;
            s
        }
        "planar-translation" => sc(
            name,
            "§7 planar target, translation dP = (10, 5, 18) cm (camera starts farther)",
            TargetKind::PlanarSquare,
            100.0,
            [10.0, 5.0, -18.0],
            [0.0; 3],
        ),
        "planar-rotation" => sc(
            name,
            "§7 planar target, dP = (-7, 7, -25) cm and dphi = (-10, -5, -10) deg",
            TargetKind::PlanarTexture,
            100.0,
            [-7.0, 7.0, -25.0],
            [-10.0, -5.0, -10.0],
        ),
        "scene-3d" => {
            let mut s = sc(
                name,
                "§7 3D scene, five features, dP = (10, -5, -20) cm, dphi = (-10, 0, -5) deg",
                TargetKind::Scene3d,
                100.0,
                [10.0, -5.0, -20.0],
                [-10.0, 0.0, -5.0],
            );
            // One depth for every point, the taught 100 cm, as the live arm has it (the
            // reference used their average). With this scene's 20 cm of relief at 1 m, IBVS on
            // one depth has a spurious equilibrium 70 cm from the goal (docs/reproduction.md).
            s.depth_source = DepthChoice::Desired;
            s
        }
        LOADED_ARM => {
            let mut s = builtin("planar-rotation")?;
            s.name = name.to_string();
            s.description = "§7 translation + rotation on an arm that is not the model: 1 kg at \
                             the flange, masses +-20 %, friction +-30 %"
                .to_string();
            s.plant = loaded_arm_plant();
            s
        }
        "moving-rectangle" | "moving-ellipse" => {
            let rect = name == "moving-rectangle";
            let mut s = sc(
                name,
                "§7 moving target, 30 x 20 cm path, Z = 80 cm",
                TargetKind::PlanarSquare,
                80.0,
                [0.0; 3],
                [0.0; 3],
            );
            s.target_motion = TargetMotion {
                kind: if rect {
                    MotionKind::Rectangle
                } else {
                    MotionKind::Ellipse
                },
                size_cm: [30.0, 20.0],
                period_s: if rect { 45.0 } else { 23.0 },
            };
            s.duration_s = if rect { 45.0 } else { 23.0 };
            s
        }
        _ => {
            let num = |p: &str| name.strip_prefix(p).and_then(|x| x.parse::<f64>().ok());
            if let Some(z) = num("jacobian-depth-") {
                jacobian_depth(z)
            } else if let Some(d) = num("initial-depth-") {
                initial_depth(d)
            } else if let Some(d) = num("initial-rotation-") {
                initial_rotation(d)
            } else if let Some(k) =
                num("target-position-").filter(|k| (1.0..=6.0).contains(k) && k.fract() == 0.0)
            {
                target_position(k as usize)
            } else {
                return None;
            }
        }
    };
    s.validate().ok()?;
    Some(s)
}
