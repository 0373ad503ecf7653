//! Checkerboard corners on a lab's calibration set (see `calib_boards`): all 14 views, the
//! steep near ones included, through a barrel lens, blurred and noisy, are found and ordered,
//! every corner close to its true pixel.

use crate::calib_boards::*;
use vservo::vision::calib::checkerboard;

/// Detects every view rendered with `blur` and `noise`; returns the worst corner error (px).
fn worst_error(blur: f32, noise: f32) -> f64 {
    let mut worst: f64 = 0.0;
    for (i, p) in poses().iter().enumerate() {
        let img = render_view(p, &lab_lens(), blur, noise, 100 + i as u64);
        let found = checkerboard::detect(&img, COLS, ROWS).unwrap_or_else(|e| {
            panic!(
                "view {i} (tilt {} deg, {} m), blur {blur} px, noise {noise}: {e}",
                p.tilt, p.z
            )
        });
        // in grid order: corner j is the true corner j, not merely near some corner, up to the
        // grid's symmetries (the detector counts from the grid corner nearest the image's
        // top-left, which need not be the board's origin)
        let truth = true_corners(p, &lab_lens());
        let err = [(false, false), (true, false), (false, true), (true, true)]
            .iter()
            .map(|&(flip_x, flip_y)| {
                (0..COLS * ROWS)
                    .map(|j| {
                        let (mut i, mut r) = (j % COLS, j / COLS);
                        if flip_x {
                            i = COLS - 1 - i;
                        }
                        if flip_y {
                            r = ROWS - 1 - r;
                        }
                        (found[j] - truth[r * COLS + i]).norm()
                    })
                    .fold(0.0, f64::max)
            })
            .fold(f64::INFINITY, f64::min);
        eprintln!("blur {blur} noise {noise} view {i}: worst corner {err:.3} px");
        worst = worst.max(err);
    }
    worst
}

#[test]
fn every_view_of_the_lab_set_is_found_with_blur_and_noise() {
    // the steep near views are in the set
    let steep = poses()
        .iter()
        .filter(|p| p.tilt >= 37.0 && p.tilt <= 39.0 && p.z <= 0.7)
        .count();
    assert_eq!(steep, 2);
    // a lab's camera: slight blur, a little noise
    let w = worst_error(0.8, 2.0);
    assert!(w < 0.15, "worst corner {w} px");
    // a soft, noisy one: the far, steep view's small squares are the worst (0.32 px)
    let w = worst_error(1.5, 4.0);
    assert!(w < 0.4, "worst corner {w} px");
}
