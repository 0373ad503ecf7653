//! Table 3.1 of the reference (docs/reference.md §4), reproduced on rendered frames: a textured
//! target moved along v = 0.0056 u^2 - 3.55 u + 690 from (90, 415), rotated a further 25 deg
//! every 80 px of u (continuously, at that rate); 3 memory cells, 250 clones, a = 0.15; 5 runs. The reference's
//! mean position errors: template 2.5 +- 1.1 px, histogram 6.6 +- 1.7 px. Ours must be at most
//! 1.0 px (template) and 3 px (histogram).

use vservo_vision::synth::Table31;
use vservo_vision::{AisTracker, AisTrackerConfig, Representation};

/// Mean and max position error of one run over the whole path, and the lost-frame count.
fn run(repr: Representation, seed: u64) -> (f32, f32, usize) {
    let seq = Table31::new(seed, 3.0, 2.0);
    let path = &seq.path;
    let mut config = AisTrackerConfig::new(repr);
    config.seed = seed;
    let mut tracker = AisTracker::new(&seq.frame(0), &[(path[0].u, path[0].v)], config).unwrap();
    let (mut sum, mut max, mut lost) = (0.0f32, 0.0f32, 0);
    for (i, p) in path.iter().enumerate().skip(1) {
        let s = tracker.update(&seq.frame(i)).unwrap()[0];
        let e = (s.u - p.u).hypot(s.v - p.v);
        sum += e;
        max = max.max(e);
        lost += usize::from(s.lost);
    }
    (sum / (path.len() - 1) as f32, max, lost)
}

fn check(repr: Representation, limit: f32) {
    let runs: Vec<_> = (1..=5).map(|seed| run(repr, seed)).collect();
    let means: Vec<f32> = runs.iter().map(|r| r.0).collect();
    let mean = means.iter().sum::<f32>() / means.len() as f32;
    eprintln!("{repr:?}: per-run (mean, max, lost) = {runs:?}; mean error {mean:.2} px");
    assert!(
        mean <= limit,
        "{repr:?}: mean error {mean:.2} px > {limit} px ({runs:?})"
    );
    for r in &runs {
        assert_eq!(r.2, 0, "{repr:?}: the target was flagged lost ({runs:?})");
    }
}

#[test]
fn table31_template_mean_error_at_most_1px() {
    check(Representation::Template, 1.0);
}

#[test]
fn table31_histogram_mean_error_at_most_3px() {
    check(Representation::Histogram, 3.0);
}
