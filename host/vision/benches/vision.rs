//! Speed of the vision module: one feature with 3 cells x 250 clones and a
//! 25x25 template (target <= 50 us per frame; the reference: 1.5 ms on a 2 GHz Athlon), five
//! features on 640x480 frames, the histogram representation (reference: 7.6 ms), and an
//! exhaustive zero-mean NCC over an 80x80 ROI (OpenCV's matchTemplate TM_CCOEFF_NORMED: about
//! 0.09 ms on this machine).
//!
//! `cargo bench -p vservo-vision --bench vision -- --warm-up-time 1 --measurement-time 3`

use std::hint::black_box;

use criterion::{criterion_group, criterion_main, Criterion};
use vservo_vision::similarity::{ncc_search, NccTemplate};
use vservo_vision::synth::Table31;
use vservo_vision::{AisTracker, AisTrackerConfig, GreyImage, Representation};

/// Frames 0..N of the Table 3.1 sequence, then back (ping-pong), so that a tracker can run
/// for ever on a short, realistic sequence.
fn frames() -> (Vec<GreyImage>, Vec<(f32, f32)>) {
    let seq = Table31::new(1, 3.0, 2.0);
    let n = 16;
    let fwd: Vec<GreyImage> = (0..n).map(|i| seq.frame(i)).collect();
    let mut all = fwd.clone();
    all.extend(fwd.into_iter().rev().skip(1).take(n - 2));
    let mut truth: Vec<(f32, f32)> = (0..n).map(|i| (seq.path[i].u, seq.path[i].v)).collect();
    let back: Vec<(f32, f32)> = truth.iter().rev().skip(1).take(n - 2).copied().collect();
    truth.extend(back);
    (all, truth)
}

fn bench_tracker(c: &mut Criterion, name: &str, config: AisTrackerConfig, offsets: &[(f32, f32)]) {
    let (frames, truth) = frames();
    let seeds: Vec<(f32, f32)> = offsets
        .iter()
        .map(|&(du, dv)| (truth[0].0 + du, truth[0].1 + dv))
        .collect();
    let mut tracker = AisTracker::new(&frames[0], &seeds, config).unwrap();
    let mut k = 0;
    c.bench_function(name, |b| {
        b.iter(|| {
            k = (k + 1) % frames.len();
            black_box(tracker.update(&frames[k]).unwrap())
        })
    });
}

fn vision(c: &mut Criterion) {
    let template = AisTrackerConfig::new(Representation::Template);
    bench_tracker(
        c,
        "track 1 feature, template 25x25, 3 cells x 250 clones",
        template.clone(),
        &[(0.0, 0.0)],
    );
    let mut plain = template.clone();
    plain.drift_correction = false;
    bench_tracker(
        c,
        "track 1 feature, template, AIS only (no drift correction)",
        plain,
        &[(0.0, 0.0)],
    );
    let five = [
        (0.0, 0.0),
        (-30.0, -30.0),
        (30.0, -30.0),
        (-30.0, 30.0),
        (30.0, 30.0),
    ];
    bench_tracker(
        c,
        "track 5 features, template, 640x480 frames",
        template,
        &five,
    );
    bench_tracker(
        c,
        "track 1 feature, histogram 15 bins, 3 cells x 250 clones",
        AisTrackerConfig::new(Representation::Histogram),
        &[(0.0, 0.0)],
    );
    let mut contour = AisTrackerConfig::new(Representation::Contour);
    contour.contour_radius = 20.0;
    bench_tracker(
        c,
        "track 1 feature, contour 12 points, 3 cells x 250 clones",
        contour,
        &[(0.0, 0.0)],
    );

    let (frames, truth) = frames();
    let (u, v) = (truth[0].0 as usize, truth[0].1 as usize);
    let t = NccTemplate::new(
        frames[0]
            .crop(u as isize - 12, v as isize - 12, 25, 25)
            .data(),
        25,
    );
    c.bench_function(
        "exhaustive zero-mean NCC, 25x25 template over an 80x80 ROI",
        |b| b.iter(|| black_box(ncc_search(&frames[1], &t, u - 40, v - 40, 80))),
    );
}

// No criterion plots. Built alone, this crate's criterion has none; in a workspace-wide build it
// shares the host's plotters, whose `ab_glyph` text (for `vservo sim`'s figures) needs a
// registered font that criterion does not register. The numbers are what count.
criterion_group! {
    name = benches;
    config = Criterion::default().without_plots();
    targets = vision
}
criterion_main!(benches);
