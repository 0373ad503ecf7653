//! AIS tracker behaviour beyond Table 3.1: occlusion (lost flag and recovery), hints from the
//! control loop, reproducibility, the contour representation, features leaving the frame.

use vservo_vision::synth::{render_target, value_noise};
use vservo_vision::{AisTracker, AisTrackerConfig, GreyImage, Representation};

fn scene() -> (GreyImage, GreyImage) {
    (value_noise(320, 240, 77), value_noise(101, 101, 78))
}

#[test]
fn occlusion_is_flagged_and_the_feature_recovers() {
    let (bg, tex) = scene();
    let pos = |k: usize| (100.0 + 2.0 * k as f32, 120.0);
    let mut tracker = AisTracker::new(
        &render_target(&bg, &tex, 100.0, 120.0, 0.0, 1.0, 0),
        &[pos(0)],
        AisTrackerConfig::default(),
    )
    .unwrap();
    for k in 1..30 {
        let (u, v) = pos(k);
        let mut f = render_target(&bg, &tex, u, v, 0.0, 1.0, k as u64);
        let occluded = (12..18).contains(&k);
        if occluded {
            // a flat grey card over the feature
            for y in (v as usize - 20)..(v as usize + 20) {
                for x in (u as usize - 20)..(u as usize + 20) {
                    f.set(x, y, 128.0);
                }
            }
        }
        let s = tracker.update(&f).unwrap()[0];
        if occluded {
            assert!(s.lost, "frame {k}: occlusion not flagged ({s:?})");
        } else if k >= 20 {
            assert!(
                !s.lost && (s.u - u).hypot(s.v - v) < 1.0,
                "frame {k}: not recovered ({s:?})"
            );
        }
    }
}

#[test]
fn a_hint_carries_the_feature_across_a_jump_beyond_the_search_region() {
    let (bg, tex) = scene();
    let f0 = render_target(&bg, &tex, 150.0, 120.0, 0.0, 1.0, 0);
    // the camera moved: the feature jumps 45 px, more than the 20 px search radius
    let f1 = render_target(&bg, &tex, 195.0, 110.0, 0.0, 1.0, 1);
    let mut plain = AisTracker::new(&f0, &[(150.0, 120.0)], AisTrackerConfig::default()).unwrap();
    let s = plain.update(&f1).unwrap()[0];
    assert!(
        (s.u - 195.0).hypot(s.v - 110.0) > 5.0,
        "found without a hint? {s:?}"
    );
    let mut hinted = AisTracker::new(&f0, &[(150.0, 120.0)], AisTrackerConfig::default()).unwrap();
    let s = hinted
        .update_with_hints(&f1, &[Some((192.0, 113.0))])
        .unwrap()[0];
    assert!(!s.lost && (s.u - 195.0).hypot(s.v - 110.0) < 0.5, "{s:?}");
}

#[test]
fn same_seed_same_result_and_features_are_independent_of_each_other() {
    let (bg, tex) = scene();
    let frames: Vec<GreyImage> = (0..6)
        .map(|k| {
            render_target(
                &bg,
                &tex,
                150.0 + 3.0 * k as f32,
                120.0,
                0.02 * k as f32,
                1.0,
                k,
            )
        })
        .collect();
    let seeds = [
        (150.0, 120.0),
        (130.0, 100.0),
        (170.0, 140.0),
        (130.0, 140.0),
        (170.0, 100.0),
    ];
    let run = |config: AisTrackerConfig, seeds: &[(f32, f32)]| {
        let mut t = AisTracker::new(&frames[0], seeds, config).unwrap();
        frames[1..]
            .iter()
            .map(|f| t.update(f).unwrap())
            .collect::<Vec<_>>()
    };
    let mut c = AisTrackerConfig::new(Representation::Histogram);
    c.seed = 42;
    let a = run(c.clone(), &seeds);
    assert_eq!(a, run(c.clone(), &seeds), "not reproducible");
    // feature 0 alone gets the same random stream as feature 0 of five (run in parallel)
    let alone = run(c.clone(), &seeds[..1]);
    for (k, states) in alone.iter().enumerate() {
        assert_eq!(states[0], a[k][0]);
    }
    c.seed = 43;
    assert_ne!(a, run(c, &seeds), "the seed has no effect");
}

#[test]
fn contour_tracks_a_dark_ball_through_clutter() {
    let clutter = value_noise(320, 240, 5);
    let ball = |cu: f32, cv: f32| {
        GreyImage::from_fn(320, 240, |u, v| {
            let d = (u as f32 - cu).hypot(v as f32 - cv);
            let inside = (20.5 - d).clamp(0.0, 1.0);
            // a dark ball on lighter, textured clutter
            inside * 25.0 + (1.0 - inside) * (100.0 + 0.6 * clutter.get(u, v))
        })
    };
    let mut tracker = AisTracker::new(
        &ball(80.0, 120.0),
        &[(80.0, 120.0)],
        AisTrackerConfig::new(Representation::Contour),
    )
    .unwrap();
    let mut worst = 0.0f32;
    for k in 1..25 {
        let (u, v) = (80.0 + 5.0 * k as f32, 120.0 + 20.0 * (k as f32 * 0.2).sin());
        let s = tracker.update(&ball(u, v)).unwrap()[0];
        assert!(!s.lost, "frame {k}: {s:?}");
        worst = worst.max((s.u - u).hypot(s.v - v));
    }
    assert!(worst < 1.5, "worst error {worst} px");
}

#[test]
fn a_feature_leaving_the_frame_is_reported_not_a_panic() {
    let (bg, tex) = scene();
    let mut tracker = AisTracker::new(
        &render_target(&bg, &tex, 250.0, 120.0, 0.0, 1.0, 0),
        &[(250.0, 120.0)],
        AisTrackerConfig::default(),
    )
    .unwrap();
    let mut lost = false;
    for k in 1..40 {
        let f = render_target(&bg, &tex, 250.0 + 6.0 * k as f32, 120.0, 0.0, 1.0, k);
        let s = tracker.update(&f).unwrap()[0];
        assert!(
            s.u >= 0.0 && s.u < 320.0 && s.v >= 0.0 && s.v < 240.0,
            "{s:?}"
        );
        lost |= s.lost;
    }
    assert!(
        lost,
        "a feature that left the frame was never reported lost"
    );
    // mixed frame sizes are an error, not a panic
    let err = tracker
        .update(&GreyImage::new(100, 100, 0.0))
        .unwrap_err()
        .to_string();
    assert!(err.contains("100x100") && err.contains("320x240"), "{err}");
}
