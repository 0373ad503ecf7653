//! Speed of the renderer: one 640x480 frame of each scenario target seen from its start pose,
//! the exposure options (lens blur, sensor noise) on top of the planar-square frame, and the
//! radiance pass alone beside the per-pixel tracer it replaces through a pinhole
//! (`radiance-traced/...`, the baseline of the same run).

use criterion::{criterion_group, criterion_main, Criterion};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use std::hint::black_box;
use vservo::render::{radiance, radiance_traced, render, RenderOptions};
use vservo::robot::{fkine, Robot};
use vservo::scenario::scenario_scene;
use vservo::scenario::world::World;
use vservo::scenario::Scenario;

fn frames(c: &mut Criterion) {
    let robot = Robot::puma560();
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    for name in ["planar-translation", "planar-rotation", "scene-3d"] {
        let s = Scenario::load(name).expect("built-in");
        let world = World::new(&s, &robot).expect("scenario sets up");
        let scene = scenario_scene(s.target, &world, 1).expect("scene");
        let pose = world.camera.pose(&fkine(&robot, &world.q_start));
        let k = world.camera.intrinsics;
        let plain = RenderOptions::default();
        c.bench_function(&format!("render/{name}"), |b| {
            b.iter(|| black_box(render(black_box(&scene), &pose, &k, &plain, &mut rng)))
        });
        c.bench_function(&format!("radiance/{name}"), |b| {
            b.iter(|| black_box(radiance(black_box(&scene), &pose, &k, &plain)))
        });
        c.bench_function(&format!("radiance-traced/{name}"), |b| {
            b.iter(|| black_box(radiance_traced(black_box(&scene), &pose, &k, &plain)))
        });
        if name == "planar-translation" {
            let noisy = RenderOptions {
                noise_sigma: 2.0,
                ..plain
            };
            c.bench_function(&format!("render/{name}+noise"), |b| {
                b.iter(|| black_box(render(&scene, &pose, &k, &noisy, &mut rng)))
            });
            let blurred = RenderOptions {
                blur_sigma_px: 1.0,
                noise_sigma: 2.0,
                ..plain
            };
            c.bench_function(&format!("render/{name}+blur1+noise"), |b| {
                b.iter(|| black_box(render(&scene, &pose, &k, &blurred, &mut rng)))
            });
        }
    }
}

// No criterion plots: the workspace's plotters has `ab_glyph` text (for `vservo sim`'s figures),
// which needs a registered font that criterion does not register; the numbers are what count.
criterion_group! {
    name = benches;
    config = Criterion::default().without_plots();
    targets = frames
}
criterion_main!(benches);
