//! Helpers the offline tests share.

use vservo::vision::GreyImage;

/// Darkness-weighted centroid of the pixels within `radius` of (cu, cv): weight = how much
/// darker than `light` the pixel is (the marker's coverage of it).
pub fn dark_centroid(img: &GreyImage, cu: f64, cv: f64, radius: f64, light: f32) -> (f64, f64) {
    let (mut s, mut su, mut sv) = (0.0, 0.0, 0.0);
    for v in (cv - radius).floor() as usize..=(cv + radius).ceil() as usize {
        for u in (cu - radius).floor() as usize..=(cu + radius).ceil() as usize {
            let w = f64::from((light - img.get(u, v)).max(0.0));
            s += w;
            su += w * u as f64;
            sv += w * v as f64;
        }
    }
    assert!(s > 0.0, "no marker near ({cu:.1}, {cv:.1})");
    (su / s, sv / s)
}
