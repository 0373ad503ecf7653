//! What the tracker declares it will read ([`AisTracker::reads`]) is all it reads: fed frames
//! whose every other pixel is garbage, it gives the bits it gives on the whole frames. The run
//! covers each representation, drift correction, rotation, a feature near the frame's edge,
//! an occlusion (the lost feature's wider search and its re-acquisition) and hints.

use vservo_vision::synth::{render_target, value_noise};
use vservo_vision::{AisTracker, AisTrackerConfig, GreyImage, PixelRect, Representation};

/// `frame` with every pixel outside `keep` replaced by noise unrelated to it.
fn garbage_outside(frame: &GreyImage, keep: &[Option<PixelRect>], seed: u64) -> GreyImage {
    let junk = value_noise(frame.width(), frame.height(), seed);
    GreyImage::from_fn(frame.width(), frame.height(), |u, v| {
        if keep.iter().flatten().any(|r| r.contains(u, v)) {
            frame.get(u, v)
        } else {
            junk.get(u, v)
        }
    })
}

fn run(config: AisTrackerConfig, hinted: bool) {
    let (bg, tex) = (value_noise(320, 240, 77), value_noise(101, 101, 78));
    // one feature crossing the frame and turning, one near the left edge
    let pose = |k: usize| {
        let a = (
            100.0 + 3.0 * k as f32,
            120.0 - 1.5 * k as f32,
            0.02 * k as f32,
        );
        (a, (24.0 + 0.2 * k as f32, 200.0))
    };
    let frame = |k: usize| {
        let ((u, v, th), (eu, ev)) = pose(k);
        let mut f = render_target(&bg, &tex, u, v, th, 1.0, k as u64);
        if (12..16).contains(&k) {
            // a card over the first feature: lost, then found again with the wider search
            for y in (v as usize - 22)..(v as usize + 22) {
                for x in (u as usize - 22)..(u as usize + 22) {
                    f.set(x, y, 128.0);
                }
            }
        }
        // a small bright blob by the edge feature, so that it has something to follow
        for y in (ev as usize - 4)..(ev as usize + 4) {
            for x in (eu as usize).saturating_sub(4)..(eu as usize + 4) {
                f.set(x, y, 250.0);
            }
        }
        f
    };
    let ((u, v, _), edge) = pose(0);
    let seeds = [(u, v), edge];
    let mut whole = AisTracker::new(&frame(0), &seeds, config.clone()).unwrap();
    let mut part = whole.clone();
    let mut saw_lost = false;
    for k in 1..30 {
        let ((u, v, _), (eu, ev)) = pose(k);
        let hints = if hinted && k % 3 != 0 {
            vec![Some((u + 1.5, v - 0.5)), Some((eu, ev))]
        } else {
            vec![None, None]
        };
        let reads = part.reads(&hints);
        assert_eq!(reads, whole.reads(&hints));
        let f = frame(k);
        let a = whole.update_with_hints(&f, &hints).unwrap();
        let b = part
            .update_with_hints(&garbage_outside(&f, &reads, 1000 + k as u64), &hints)
            .unwrap();
        let bits = |s: &[vservo_vision::FeatureState]| {
            s.iter()
                .map(|s| (s.u.to_bits(), s.v.to_bits(), s.score.to_bits(), s.lost))
                .collect::<Vec<_>>()
        };
        assert_eq!(bits(&a), bits(&b), "{:?}, frame {k}", config.representation);
        saw_lost |= a[0].lost;
        // the declared rectangles are the tracker's neighbourhoods (a lost feature's search
        // radius is 2 x 20 px), not the frame
        for r in reads.iter().flatten() {
            assert!(r.u1 - r.u0 <= 150 && r.v1 - r.v0 <= 150, "{r:?}");
        }
    }
    if config.representation == Representation::Template {
        assert!(saw_lost, "the occlusion should lose the first feature");
    }
}

#[test]
fn the_template_tracker_reads_only_its_declared_rectangles() {
    run(AisTrackerConfig::default(), false);
    run(AisTrackerConfig::default(), true);
    let plain = AisTrackerConfig {
        drift_correction: false,
        ..AisTrackerConfig::default()
    };
    run(plain, true);
}

#[test]
fn the_histogram_and_contour_trackers_read_only_their_declared_rectangles() {
    run(AisTrackerConfig::new(Representation::Histogram), true);
    run(AisTrackerConfig::new(Representation::Contour), true);
}
