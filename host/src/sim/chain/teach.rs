//! Teaching by showing in the chain, as on the live arm: the goal's features found by the
//! tracker in the rendered desired image, through the camera's lens.

use super::*;

/// The scenario camera's lens: where its frames put each ray (the renderer's distortion).
pub(super) fn camera_lens(s: &Scenario, world: &World) -> Lens {
    let k = world.camera.intrinsics;
    Lens::new(
        intrinsics(k.fx, k.fy, 0.0, k.u0, k.v0),
        s.camera_model.distortion,
    )
}
/// The lens the controller's features go through: the camera's, as a calibration would give
/// it, or none with [`ChainOptions::raw_features`].
pub(super) fn controller_lens(camera: &Lens, opts: &ChainOptions) -> Lens {
    if opts.raw_features {
        Lens::new(camera.k, Distortion::default())
    } else {
        *camera
    }
}
/// Teaching by showing. The user points the features out in the first frame, at the starting
/// pose (the target points' projections, as a user would click them), and the tracker takes its
/// templates there; the desired features are where that tracker finds them in the desired image,
/// rendered with the arm at the desired pose. So at the goal the controller asks for what the
/// tracker will measure there, not for exact projections it cannot see. A feature the tracker
/// cannot find there is an error ([`ChainError::Teach`]): no exact projection stands in for it.
/// Occlusions of the run do not apply to the teach, except [`Fault::TeachOcclusion`].
pub(super) fn teach(
    world: &World,
    scene: &mut Scene,
    opts: &ChainOptions,
    robot: &crate::robot::Robot,
    camera: &mut CameraRun,
    (image_lens, lens): (&Lens, &Lens),
) -> Result<(AisTracker, Vec<nalgebra::Vector2<f64>>), ChainError> {
    scene.follow(world, 0.0);
    let k = world.camera.intrinsics;
    // The arm stands still for both pictures: one view each, no motion blur.
    let mut still = |pose: &nalgebra::Isometry3<f64>| {
        let f = camera.frame(0.0, &opts.render);
        render::render_exposure(scene, std::slice::from_ref(pose), &k, &f.opts, f.noise_seed)
    };
    let start = world.camera.pose(&fkine(robot, &world.q_start));
    let first = still(&start);
    let seeds: Vec<(f32, f32)> = world
        .camera
        .project_world(&start, &world.points_at(0.0))
        .iter()
        .map(|p| {
            p.map_or((f32::NAN, f32::NAN), |p| {
                let r = image_lens.raw(p);
                (r.x as f32, r.y as f32)
            })
        })
        .collect();
    let tracker =
        AisTracker::new(&first, &seeds, opts.tracker.clone()).map_err(ChainError::AisTracker)?;
    let goal = world.camera.pose(&fkine(robot, &world.q_desired));
    let mut desired_img = still(&goal);
    let hidden: Vec<_> = world
        .desired_px
        .iter()
        .enumerate()
        .filter(|(i, _)| {
            opts.faults.iter().any(|f| {
                matches!(f, Fault::TeachOcclusion { feature } if feature.is_none_or(|k| k == *i))
            })
        })
        .map(|(_, p)| image_lens.raw(*p))
        .collect();
    occlude(&mut desired_img, &hidden, 30);
    let hints: Vec<Option<(f32, f32)>> = world
        .desired_px
        .iter()
        .map(|p| {
            let r = image_lens.raw(*p);
            Some((r.x as f32, r.y as f32))
        })
        .collect();
    let taught = tracker
        .clone()
        .update_with_hints(&desired_img, &hints)
        .map_err(ChainError::AisTracker)?;
    let desired = taught
        .iter()
        .zip(&world.desired_px)
        .enumerate()
        .map(|(i, (s, exact))| {
            let raw = nalgebra::Vector2::new(s.u as f64, s.v as f64);
            // The controller's desired features are ideal (undistorted) pixels.
            match lens.ideal(raw) {
                Some(ideal) if !s.lost && k.in_view(&raw, 12.0) => Ok(ideal),
                _ => Err(ChainError::Teach {
                    feature: i + 1,
                    u: exact.x,
                    v: exact.y,
                }),
            }
        })
        .collect::<Result<Vec<_>, _>>()?;
    Ok((tracker, desired))
}
