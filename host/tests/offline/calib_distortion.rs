//! Zhang's calibration with lens distortion on a lab's calibration set (see `calib_boards`)
//! rendered through a known lens (k1 = -0.12, k2 = 0.05, small tangential): focal length within
//! 0.5 %, principal point within 2 px, and the distortion's shift over the whole 640x480 frame
//! within 0.5 px of the truth. The pinhole fit of the same corners is reported beside it.

use crate::calib_boards::*;
use nalgebra::Vector2;
use vservo::render::lens::k_matrix;
use vservo::vision::calib::distortion::max_shift_difference;
use vservo::vision::calib::{checkerboard, zhang, Distortion, PlanarCalibration};

fn views() -> Vec<zhang::View> {
    poses()
        .iter()
        .enumerate()
        .map(|(i, p)| {
            let img = render_view(p, &lab_lens(), 0.8, 2.0, 200 + i as u64);
            let image =
                checkerboard::detect(&img, COLS, ROWS).unwrap_or_else(|e| panic!("view {i}: {e}"));
            let plane = (0..COLS * ROWS)
                .map(|j| Vector2::new((j % COLS) as f64 * SQUARE, (j / COLS) as f64 * SQUARE))
                .collect();
            zhang::View { plane, image }
        })
        .collect()
}

/// (fx error %, fy error %, principal point error px, worst distortion shift error px).
fn errors(cal: &PlanarCalibration) -> (f64, f64, f64, f64) {
    let k = camera();
    let c = cal.cameras[0];
    let shift = max_shift_difference(
        (&c.k, &cal.distortion),
        (&k_matrix(&k), &lab_lens()),
        k.width,
        k.height,
    );
    (
        100.0 * (c.fx() / k.fx - 1.0),
        100.0 * (c.fy() / k.fy - 1.0),
        (c.u0() - k.u0).hypot(c.v0() - k.v0),
        shift,
    )
}

#[test]
fn distortion_is_recovered_from_the_lab_set() {
    let views = views();
    let with = zhang::calibrate(&views).unwrap();
    let pinhole = zhang::calibrate_with(&views, false).unwrap();
    let (efx, efy, epp, eshift) = errors(&with);
    let (pfx, pfy, ppp, pshift) = errors(&pinhole);
    let d = with.distortion;
    eprintln!(
        "with distortion: fx {efx:+.3} % fy {efy:+.3} % pp {epp:.2} px shift {eshift:.3} px \
         rms {:.3} px; k1 {:.4} k2 {:.4} p1 {:.5} p2 {:.5} k3 {:.4}",
        with.rms, d.k1, d.k2, d.p1, d.p2, d.k3
    );
    eprintln!(
        "pinhole:         fx {pfx:+.3} % fy {pfy:+.3} % pp {ppp:.2} px shift {pshift:.3} px \
         rms {:.3} px",
        pinhole.rms
    );
    // how large the lens's own shift is over the frame
    let k = camera();
    let lens_shift = max_shift_difference(
        (&k_matrix(&k), &lab_lens()),
        (&k_matrix(&k), &Distortion::default()),
        k.width,
        k.height,
    );
    eprintln!("the lens shifts the frame's pixels by up to {lens_shift:.2} px");
    assert!(
        efx.abs() < 0.5 && efy.abs() < 0.5,
        "focal error {efx} {efy} %"
    );
    assert!(epp < 2.0, "principal point error {epp} px");
    assert!(eshift < 0.5, "distortion shift error {eshift} px");
    assert!(with.rms < 0.2, "rms {}", with.rms);
    // the pinhole fit cannot explain the lens: the same bounds fail
    assert!(
        pshift > 2.0 && pinhole.rms > 3.0 * with.rms,
        "the pinhole fit should be visibly worse: shift {pshift} rms {}",
        pinhole.rms
    );
}
