use super::*;

/// A marker: a ring with a dot, the same at every place it is drawn.
fn marker(du: f64, dv: f64) -> f32 {
    let r = du.hypot(dv);
    if r < 3.0 || (7.0..10.0).contains(&r) {
        0.9
    } else {
        0.2
    }
}

/// A 640x480 image with identical markers at `at`, on a faint texture (so that every window
/// has some variance and NCC means something).
fn scene(at: &[(f64, f64)]) -> GreyImage {
    GreyImage::from_fn(640, 480, |u, v| {
        let (x, y) = (u as f64, v as f64);
        let base = 0.2 + 0.01 * ((0.7 * x).sin() * (0.9 * y).cos()) as f32;
        at.iter()
            .map(|&(mu, mv)| (mu - x, mv - y))
            .find(|(du, dv)| du.abs() <= 12.0 && dv.abs() <= 12.0)
            .map_or(base, |(du, dv)| marker(du, dv))
    })
}

fn square(u0: f64, v0: f64, side: f64) -> Vec<(f64, f64)> {
    vec![
        (u0, v0),
        (u0 + side, v0),
        (u0 + side, v0 + side),
        (u0, v0 + side),
    ]
}

fn px(p: &[(f64, f64)]) -> Vec<Vector2<f64>> {
    p.iter().map(|&(u, v)| Vector2::new(u, v)).collect()
}

fn assert_at(got: &[(f32, f32)], want: &[(f64, f64)]) {
    for (i, (g, w)) in got.iter().zip(want).enumerate() {
        let d = (g.0 as f64 - w.0).hypot(g.1 as f64 - w.1);
        assert!(d < 1.5, "feature {i} at {g:?}, want {w:?} ({got:?})");
    }
}

/// Identical markers after an image shift of (-30, +20) px: the feature on the right has
/// its left neighbour's marker inside its search radius and first in raster order (the
/// per-feature search took it, and two features shared one marker); assigned jointly,
/// every feature gets its own.
#[test]
fn identical_markers_are_assigned_after_a_shift() {
    let taught = square(260.0, 200.0, 80.0);
    let goal = scene(&taught);
    let shifted: Vec<(f64, f64)> = taught.iter().map(|&(u, v)| (u - 30.0, v + 20.0)).collect();
    let frame = scene(&shifted);
    let got = acquire(&goal, &px(&taught), &frame, 25, &AcquireConfig::default()).unwrap();
    assert_at(&got, &shifted);
    // What feature 1 alone finds: the strongest peak in its radius (a tie, raster order
    // first) is feature 0's marker.
    let (c, _) = candidates(&goal, px(&taught)[1], &frame, 25, &AcquireConfig::default());
    assert!(
        (c[0].u - shifted[0].0).abs() < 1.5,
        "the per-feature search took its own marker here, the case tests nothing: {c:?}"
    );
}

/// A rotation of the view by 12 deg about the square's centre and a scale of 1.1: still
/// one similarity.
#[test]
fn a_rotated_and_scaled_view_is_assigned() {
    let taught = square(260.0, 200.0, 80.0);
    let goal = scene(&taught);
    let (c, s) = (12f64.to_radians(), 1.1);
    let moved: Vec<(f64, f64)> = taught
        .iter()
        .map(|&(u, v)| {
            let (x, y) = (u - 300.0, v - 240.0);
            (
                300.0 + s * (c.cos() * x - c.sin() * y) + 15.0,
                240.0 + s * (c.sin() * x + c.cos() * y),
            )
        })
        .collect();
    let frame = scene(&moved);
    let got = acquire(&goal, &px(&taught), &frame, 25, &AcquireConfig::default()).unwrap();
    assert_at(&got, &moved);
}

/// A square turned by 90 deg maps onto itself four ways: beyond the rotation bound, so the
/// only assignment is the unturned one; with the bound lifted, the turns tie and the
/// acquisition is refused as ambiguous, naming the features.
#[test]
fn a_symmetric_target_is_ambiguous_without_the_motion_bound() {
    let taught = square(260.0, 200.0, 80.0);
    let goal = scene(&taught);
    let frame = scene(&taught);
    let got = acquire(&goal, &px(&taught), &frame, 25, &AcquireConfig::default()).unwrap();
    assert_at(&got, &taught);
    let loose = AcquireConfig {
        max_rotation_deg: 180.0,
        ..AcquireConfig::default()
    };
    let e = acquire(&goal, &px(&taught), &frame, 25, &loose).unwrap_err();
    assert!(matches!(e, AcquireError::Ambiguous { .. }), "{e}");
    assert!(e.to_string().contains("features [0, 1, 2, 3]"), "{e}");
}

/// A marker gone from the frame: an error naming that feature.
#[test]
fn a_missing_feature_is_named() {
    let taught = square(260.0, 200.0, 80.0);
    let goal = scene(&taught);
    let mut seen = taught.clone();
    seen.remove(2);
    let frame = scene(&seen);
    let e = acquire(&goal, &px(&taught), &frame, 25, &AcquireConfig::default()).unwrap_err();
    // Feature 2's radius holds the other markers (its candidates), but none where the
    // other three put it.
    assert!(matches!(e, AcquireError::Absent { feature: 2, .. }), "{e}");
    assert!(
        e.to_string()
            .contains("feature 2 is not in the first frame where"),
        "{e}"
    );
    assert!(e.to_string().contains("near 340,280"), "{e}");
    // Far from the others, a lone marker missing is reported as missing by number.
    let taught = vec![
        (100.0, 100.0),
        (500.0, 100.0),
        (500.0, 380.0),
        (100.0, 380.0),
    ];
    let goal = scene(&taught);
    let frame = scene(&[taught[0], taught[1], taught[3]]);
    let e = acquire(&goal, &px(&taught), &frame, 25, &AcquireConfig::default()).unwrap_err();
    assert!(matches!(e, AcquireError::Missing { feature: 2, .. }), "{e}");
    assert!(
        e.to_string().contains("feature 2 (taught at 500,380)"),
        "{e}"
    );
}

/// One marker 40 px off the square: it is not where the others put it. Two markers off
/// two ways: no single motion explains the view.
#[test]
fn a_view_no_motion_explains_is_refused() {
    let taught = square(260.0, 200.0, 80.0);
    let goal = scene(&taught);
    let mut moved = taught.clone();
    moved[2].0 += 40.0;
    let e = acquire(
        &goal,
        &px(&taught),
        &scene(&moved),
        25,
        &AcquireConfig::default(),
    )
    .unwrap_err();
    assert!(matches!(e, AcquireError::Absent { feature: 2, .. }), "{e}");
    moved[0].1 -= 40.0;
    let e = acquire(
        &goal,
        &px(&taught),
        &scene(&moved),
        25,
        &AcquireConfig::default(),
    )
    .unwrap_err();
    assert!(matches!(e, AcquireError::Inconsistent { .. }), "{e}");
    assert!(e.to_string().contains("features [0, 1, 2, 3]"), "{e}");
}
