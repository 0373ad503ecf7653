//! The scenario targets' scenes: their features sit at the world's target points.

use crate::common::dark_centroid;
use nalgebra::{Isometry3, Point3};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use vservo::render::{
    radiance, radiance_traced, render, render_exposure, render_exposure_within, Region,
    RenderOptions, Scene,
};
use vservo::robot::{fkine, Robot};
use vservo::scenario::world::World;
use vservo::scenario::{builtin, TargetKind};
use vservo::scenario::{scenario_scene, TargetError};
use vservo::vision::calib::Distortion;
use vservo::vision::GreyImage;
use vservo::vision::PixelRect;

fn setup(name: &str) -> (World, Scene, Isometry3<f64>) {
    let s = builtin(name).unwrap();
    let robot = Robot::puma560();
    let world = World::new(&s, &robot).unwrap();
    let scene = scenario_scene(s.target, &world, 11).unwrap();
    let start = world.camera.pose(&fkine(&robot, &world.q_start));
    (world, scene, start)
}

/// Every point is on a visible surface: the camera ray to it is not blocked, and the first
/// surface along the ray through its pixel is at the point.
fn assert_points_on_visible_surfaces(scene: &Scene, world: &World, pose: &Isometry3<f64>, t: f64) {
    let origin = Point3::from(pose.translation.vector);
    for (i, p) in world.points_at(t).iter().enumerate() {
        assert!(scene.visible(pose, p), "point {} hidden", i + 1);
        let d = p - origin;
        let hit = scene.first_hit(&origin, &d.normalize()).expect("a surface");
        assert!(
            (hit - d.norm()).abs() < 1e-6,
            "point {}: surface at {hit} m, point at {} m",
            i + 1,
            d.norm()
        );
    }
}

/// Grey-level spread of the 25x25 window at (u, v): the tracker needs contrast there.
fn window_sd(img: &GreyImage, u: f64, v: f64) -> f32 {
    let w = img.crop(u.round() as isize - 12, v.round() as isize - 12, 25, 25);
    let m = w.mean();
    (w.data().iter().map(|g| (g - m) * (g - m)).sum::<f32>() / 625.0).sqrt()
}

fn exact() -> RenderOptions {
    RenderOptions {
        quantise: false,
        ..RenderOptions::default()
    }
}

#[test]
fn planar_square_markers_are_centred_on_the_projected_points_at_taught_and_start_poses() {
    let (world, scene, start) = setup("planar-translation");
    let k = world.camera.intrinsics;
    for pose in [world.desired_camera, start] {
        assert_points_on_visible_surfaces(&scene, &world, &pose, 0.0);
        let img = render(
            &scene,
            &pose,
            &k,
            &exact(),
            &mut ChaCha8Rng::seed_from_u64(1),
        );
        let px = world.camera.project_world(&pose, &world.points_at(0.0));
        for (i, p) in px.iter().enumerate() {
            let p = p.unwrap();
            let (cu, cv) =
                dark_centroid(&img, p.x, p.y, 12.0, vservo::scenario::targets::BOARD_GREY);
            let err = (cu - p.x).hypot(cv - p.y);
            assert!(err < 0.3, "marker {}: centroid off by {err:.3} px", i + 1);
            // the 25x25 window holds the whole disc and light board around it
            let w = img.crop(p.x.round() as isize - 12, p.y.round() as isize - 12, 25, 25);
            let corners = [w.get(0, 0), w.get(24, 0), w.get(0, 24), w.get(24, 24)];
            assert!(corners
                .iter()
                .all(|&g| g == vservo::scenario::targets::BOARD_GREY));
        }
    }
    // the taught view has each disc at MARKER_RADIUS_PX
    let img = render(
        &scene,
        &world.desired_camera,
        &k,
        &exact(),
        &mut ChaCha8Rng::seed_from_u64(1),
    );
    let p = world.desired_px[0];
    let w = img.crop(p.x.round() as isize - 12, p.y.round() as isize - 12, 25, 25);
    let (b, m) = (
        vservo::scenario::targets::BOARD_GREY,
        vservo::scenario::targets::MARKER_GREY,
    );
    let area: f32 = w.data().iter().map(|g| (b - g) / (b - m)).sum();
    let r = vservo::scenario::targets::MARKER_RADIUS_PX as f32;
    assert!((area - std::f32::consts::PI * r * r).abs() < 2.0, "{area}");
}

#[test]
fn a_moving_target_carries_its_markers_along_its_path() {
    let (world, mut scene, _) = setup("moving-rectangle");
    let k = world.camera.intrinsics;
    for t in [0.0, 7.0, 20.0] {
        scene.follow(&world, t);
        // the camera that would see the target as taught at time t
        let pose = world.desired_camera_at(t);
        let img = render(
            &scene,
            &pose,
            &k,
            &exact(),
            &mut ChaCha8Rng::seed_from_u64(1),
        );
        let px = world.camera.project_world(&pose, &world.points_at(t));
        for (i, p) in px.iter().enumerate() {
            let p = p.unwrap();
            assert!((p - world.desired_px[i]).norm() < 1e-6);
            let (cu, cv) =
                dark_centroid(&img, p.x, p.y, 12.0, vservo::scenario::targets::BOARD_GREY);
            assert!(
                (cu - p.x).hypot(cv - p.y) < 0.3,
                "t = {t}, marker {}",
                i + 1
            );
        }
    }
    // while the camera stays put, the markers move in the image
    let fixed = world.desired_camera;
    scene.follow(&world, 0.0);
    let a = render(
        &scene,
        &fixed,
        &k,
        &exact(),
        &mut ChaCha8Rng::seed_from_u64(1),
    );
    scene.follow(&world, 7.0);
    let b = render(
        &scene,
        &fixed,
        &k,
        &exact(),
        &mut ChaCha8Rng::seed_from_u64(1),
    );
    assert_ne!(a, b);
}

#[test]
fn planar_texture_has_texture_at_every_feature() {
    let (world, scene, start) = setup("planar-rotation");
    let k = world.camera.intrinsics;
    for pose in [world.desired_camera, start] {
        assert_points_on_visible_surfaces(&scene, &world, &pose, 0.0);
        let img = render(
            &scene,
            &pose,
            &k,
            &RenderOptions::default(),
            &mut ChaCha8Rng::seed_from_u64(1),
        );
        let px = world.camera.project_world(&pose, &world.points_at(0.0));
        for (i, p) in px.iter().enumerate() {
            let p = p.unwrap();
            let sd = window_sd(&img, p.x, p.y);
            assert!(sd > 10.0, "feature {}: window spread {sd}", i + 1);
        }
        // the textured plate (grey 20..235) fills the view: no background
        let opts = RenderOptions {
            background: 0.5,
            ..exact()
        };
        let img = render(&scene, &pose, &k, &opts, &mut ChaCha8Rng::seed_from_u64(1));
        assert!(img.data().iter().all(|&g| g >= 19.9), "background in view");
    }
}

#[test]
fn scene_3d_features_sit_on_box_tops_a_ball_and_the_plate() {
    let (world, scene, start) = setup("scene-3d");
    let k = world.camera.intrinsics;
    // plate, three boxes and a ball besides the table
    assert_eq!(scene.objects.len(), 1 + 1 + 4);
    for pose in [world.desired_camera, start] {
        assert_points_on_visible_surfaces(&scene, &world, &pose, 0.0);
        let img = render(
            &scene,
            &pose,
            &k,
            &RenderOptions::default(),
            &mut ChaCha8Rng::seed_from_u64(1),
        );
        let px = world.camera.project_world(&pose, &world.points_at(0.0));
        for (i, p) in px.iter().enumerate() {
            let p = p.unwrap();
            let sd = window_sd(&img, p.x, p.y);
            assert!(sd > 8.0, "feature {}: window spread {sd}", i + 1);
        }
    }
    // raised features really stand on something: the plate point right under each raised
    // point is hidden from the taught camera (by the box or the ball)
    let mut raised = 0;
    for p in world.local_points.iter().filter(|p| p.z < -0.01) {
        let foot = world.target_frame * Point3::new(p.x, p.y, 0.0);
        assert!(!scene.visible(&world.desired_camera, &foot), "under {p}");
        raised += 1;
    }
    assert_eq!(raised, 4);
}

#[test]
fn a_world_that_does_not_fit_the_target_kind_is_a_clear_error() {
    let (world, _, _) = setup("scene-3d");
    let e = scenario_scene(TargetKind::PlanarSquare, &world, 1).unwrap_err();
    assert!(matches!(e, TargetError::OffPlane { point: 1, .. }), "{e}");
    assert!(e.to_string().contains("planar-square"), "{e}");
    let mut empty = world.clone();
    empty.local_points.clear();
    let e = scenario_scene(TargetKind::Scene3d, &empty, 1).unwrap_err();
    assert!(e.to_string().contains("no points"), "{e}");
}

/// The renderer's scanline pass draws each scenario's frames as the per-pixel tracer does, at
/// the start, taught and a half-way pose: radiance within 1e-3 grey levels at all but one pixel
/// in 10,000 (a pixel centre on an edge to within rounding may see the other side).
#[test]
fn the_scanline_pass_draws_the_tracers_frames() {
    let robot = Robot::puma560();
    let opts = RenderOptions {
        quantise: false,
        ..RenderOptions::default()
    };
    for (name, kind) in [
        ("planar-translation", None),
        ("planar-rotation", Some(TargetKind::PlanarTexture)),
        ("scene-3d", None),
        ("moving-ellipse", None),
    ] {
        let mut s = builtin(name).unwrap();
        s.target = kind.unwrap_or(s.target);
        let world = World::new(&s, &robot).unwrap();
        let scene = scenario_scene(s.target, &world, 11).unwrap();
        let start = world.camera.pose(&fkine(&robot, &world.q_start));
        let taught = world.camera.pose(&fkine(&robot, &world.q_desired));
        let half = world
            .camera
            .pose(&fkine(&robot, &((world.q_start + world.q_desired) / 2.0)));
        let (mut off, mut n, mut worst) = (0usize, 0usize, 0f32);
        for pose in [start, taught, half] {
            let fast = radiance(&scene, &pose, &world.camera.intrinsics, &opts);
            let traced = radiance_traced(&scene, &pose, &world.camera.intrinsics, &opts);
            for (a, b) in fast.data().iter().zip(traced.data()) {
                n += 1;
                off += usize::from((a - b).abs() > 1e-3);
                worst = worst.max((a - b).abs());
            }
        }
        eprintln!(
            "{name} ({:?}): {off} of {n} pixels differ, by at most {worst}",
            s.target
        );
        assert!(
            off * 10_000 <= n,
            "{name} ({:?}): {off} of {n} pixels differ",
            s.target
        );
    }
}

/// A part of a frame rendered alone ([`render_exposure_within`]) has the whole frame's bits:
/// through a pinhole and a lens, sharp and with motion blur, with the realistic camera's
/// defocus, noise and quantisation, and rectangles around the features, across object edges
/// and at the frame's border.
#[test]
fn a_region_renders_with_the_whole_frames_bits() {
    let robot = Robot::puma560();
    for name in ["planar-translation", "scene-3d", "moving-ellipse"] {
        let (world, scene, start) = setup(name);
        let k = world.camera.intrinsics;
        let (w, h) = (k.width as usize, k.height as usize);
        let half = world
            .camera
            .pose(&fkine(&robot, &((world.q_start + world.q_desired) / 2.0)));
        let mut rects: Vec<PixelRect> = world
            .camera
            .project_world(&start, &world.points_at(0.0))
            .iter()
            .flatten()
            .filter_map(|p| {
                let (u, v) = (p.x.round() as isize, p.y.round() as isize);
                PixelRect::clamped((u - 45, v - 45), (u + 45, v + 45), w, h)
            })
            .collect();
        rects.push(PixelRect::clamped((-10, 400), (100, 600), w, h).unwrap());
        let region = Region::new(rects, w, h);
        let barrel = Distortion {
            k1: -0.2,
            k2: 0.05,
            ..Distortion::default()
        };
        for lens in [Distortion::default(), barrel] {
            let opts = RenderOptions {
                blur_sigma_px: 0.5,
                noise_sigma: 0.6,
                full_well_e: 15_000.0,
                lens,
                ..RenderOptions::default()
            };
            for poses in [vec![start], vec![start, half]] {
                let whole = render_exposure(&scene, &poses, &k, &opts, 21);
                let part = render_exposure_within(&scene, &poses, &k, &opts, 21, Some(&region));
                let mut checked = 0;
                for v in 0..h {
                    for u in 0..w {
                        if region.contains(u, v) {
                            checked += 1;
                            assert_eq!(
                                part.get(u, v).to_bits(),
                                whole.get(u, v).to_bits(),
                                "{name}, {} views, lens {lens:?}: pixel ({u}, {v})",
                                poses.len()
                            );
                        }
                    }
                }
                assert!(checked > 4 * 80 * 80, "{name}: {checked} pixels");
            }
        }
    }
}
