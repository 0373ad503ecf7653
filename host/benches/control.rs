//! Speed of the control stack: one control step per controller (at a camera frame, the
//! expensive case: Jacobians, pseudo-inverses, the regressor) and simulated seconds per wall
//! second of the closed loop (1 kHz arm, 1 kHz control, 30 Hz camera).

use criterion::{criterion_group, criterion_main, Criterion};
use nalgebra::{Vector2, Vector6};
use std::hint::black_box;
use vservo::control::{ControlInput, Feature, Kind};
use vservo::scenario::world::World;
use vservo::scenario::Scenario;
use vservo::sim::{run, RunOptions};

fn control_step(c: &mut Criterion) {
    let s = Scenario::load("planar-translation").expect("built-in");
    let robot = vservo::robot::Robot::puma560();
    let world = World::new(&s, &robot).expect("scenario sets up");
    let q = world.q_start;
    let desired: Vec<Vector2<f64>> = world.desired_px.clone();
    let feats: Vec<Feature> = desired
        .iter()
        .map(|d| Feature {
            px: d + Vector2::new(40.0, -25.0),
            lost: false,
        })
        .collect();
    for kind in Kind::ALL {
        let mut ctrl = vservo::sim::runner::build_controller(kind, &s, &world);
        ctrl.reset(&q);
        let mut k = 0u64;
        c.bench_function(&format!("control_step/{kind}"), |b| {
            b.iter(|| {
                k += 1;
                let inp = ControlInput {
                    features: &feats,
                    new_frame: true,
                    desired: &desired,
                    q,
                    qd: Vector6::repeat(0.01 * (k % 7) as f64),
                    dt: 1e-3,
                };
                black_box(ctrl.step(black_box(&inp)))
            })
        });
    }
}

fn closed_loop(c: &mut Criterion) {
    let s = Scenario::load("planar-translation").expect("built-in");
    let mut g = c.benchmark_group("closed_loop");
    g.sample_size(10);
    for kind in Kind::ALL {
        // One simulated second per iteration: the reported time is wall seconds per simulated second.
        let opts = RunOptions {
            duration_s: Some(1.0),
            stop_when_settled_s: None,
            trace_every_frames: 0,
            ..Default::default()
        };
        g.bench_function(format!("one_simulated_second/{kind}"), |b| {
            b.iter(|| black_box(run(&s, kind, &opts).expect("runs")))
        });
    }
    g.finish();
}

// No criterion plots: the workspace's plotters has `ab_glyph` text (for `vservo sim`'s figures),
// which needs a registered font that criterion does not register; the numbers are what count.
criterion_group! {
    name = benches;
    config = Criterion::default().without_plots();
    targets = control_step, closed_loop
}
criterion_main!(benches);
