use super::*;
use crate::sim::runner::TraceSample;
use crate::sim::Summary;

/// Four features converging on a square from a rotated, larger square; the run ends in a
/// controlled stop after 1.5 s. The camera moves along a helix.
fn synthetic(stop: bool) -> SimResult {
    let desired: Vec<Vector2<f64>> = [(-1.0, -1.0), (1.0, -1.0), (1.0, 1.0), (-1.0, 1.0)]
        .iter()
        .map(|&(x, y)| Vector2::new(320.0 + 60.0 * x, 240.0 + 60.0 * y))
        .collect();
    let q_desired = [0.1, -0.4, 0.3, 0.0, 0.5, -0.2];
    let n = 100;
    let trace = (0..n)
        .map(|i| {
            let t = i as f64 * 0.02;
            let a = (-2.0 * t).exp();
            let features: Vec<[f64; 2]> = desired
                .iter()
                .map(|d| {
                    let (x, y) = (d.x - 320.0, d.y - 240.0);
                    let (c, s) = ((0.8 * a).cos(), (0.8 * a).sin());
                    let k = 1.0 + a;
                    [320.0 + k * (c * x - s * y), 240.0 + k * (s * x + c * y)]
                })
                .collect();
            let error_px = features
                .iter()
                .zip(&desired)
                .map(|(f, d)| ((f[0] - d.x).powi(2) + (f[1] - d.y).powi(2)).sqrt())
                .sum::<f64>()
                / 4.0;
            let mut q = q_desired;
            for (j, qj) in q.iter_mut().enumerate() {
                *qj += a * 0.1 * (j as f64 + 1.0);
            }
            TraceSample {
                t,
                error_px,
                features,
                q,
                camera_xyz: [
                    0.5 + 0.1 * a * (5.0 * t).cos(),
                    0.1 * a * (5.0 * t).sin(),
                    0.6 + 0.2 * a,
                ],
                stopped: stop && t >= 1.5,
                adaptation: None,
            }
        })
        .collect();
    SimResult {
        summary: Summary {
            scenario: "synthetic-helix".into(),
            controller: "robust".into(),
            converged: !stop,
            settling_time_s: Some(1.2),
            final_feature_error_px: 0.1,
            mean_feature_error_px: 5.0,
            rms_feature_error_px: 7.0,
            initial_feature_error_px: 100.0,
            features_lost: stop,
            lost_at_s: stop.then_some(1.5),
            final_pose_error_cm: 0.1,
            final_rotation_error_deg: 0.1,
            wrong_pose: false,
            max_torque_nm: 10.0,
            sim_time_s: 2.0,
            wall_time_s: 0.1,
            ..Default::default()
        },
        trace,
        desired_px: desired,
        q_desired,
        desired_camera_xyz: [0.5, 0.0, 0.6],
    }
}

fn non_white(img: &image::RgbImage) -> usize {
    img.pixels().filter(|p| p.0 != [255, 255, 255]).count()
}

#[test]
fn run_plots_are_written_as_png_and_svg_with_titles() {
    let dir = tempfile::tempdir().unwrap();
    let r = synthetic(true);
    let paths = write_run_plots(&r, dir.path()).unwrap();
    let expected = [
        ("image_paths", (700, 560)),
        ("feature_error", (800, 450)),
        ("joint_errors", (800, 450)),
        ("camera_path", (700, 600)),
    ];
    assert_eq!(paths.len(), 2 * expected.len());
    for (stem, (w, h)) in expected {
        let png = dir.path().join(format!("{stem}.png"));
        let svg = dir.path().join(format!("{stem}.svg"));
        assert!(
            paths.contains(&png) && paths.contains(&svg),
            "{stem} not returned"
        );
        let img = image::open(&png).unwrap().into_rgb8();
        assert_eq!(img.dimensions(), (w, h), "{stem}.png size");
        // Axes, text and curves: well over a few per cent of the pixels are drawn.
        let drawn = non_white(&img);
        assert!(
            drawn > (w * h / 50) as usize,
            "{stem}.png nearly blank: {drawn} px"
        );
        let text = std::fs::read_to_string(&svg).unwrap();
        assert!(text.starts_with("<svg"), "{stem}.svg is not SVG");
        assert!(
            text.contains("synthetic-helix / robust"),
            "{stem}.svg lacks the title"
        );
    }
    let err = std::fs::read_to_string(dir.path().join("feature_error.svg")).unwrap();
    assert!(err.contains("controlled stop at 1.50 s"), "stop not marked");
    assert!(err.contains("settled at 1.20 s"));
    let joints = std::fs::read_to_string(dir.path().join("joint_errors.svg")).unwrap();
    for j in 1..=6 {
        assert!(
            joints.contains(&format!(">q{j}<")) || joints.contains(&format!("q{j}\n")),
            "q{j} legend"
        );
    }
}

#[test]
fn text_is_rasterised_into_the_png() {
    // With the font missing, plotters' bitmap backend would draw no glyphs: compare the
    // caption strip of the error plot with and without a title.
    let dir = tempfile::tempdir().unwrap();
    let mut r = synthetic(false);
    write_run_plots(&r, dir.path()).unwrap();
    let with = image::open(dir.path().join("feature_error.png"))
        .unwrap()
        .into_rgb8();
    r.summary.scenario = String::new();
    r.summary.controller = String::new();
    write_run_plots(&r, dir.path()).unwrap();
    let without = image::open(dir.path().join("feature_error.png"))
        .unwrap()
        .into_rgb8();
    let strip = |img: &image::RgbImage| {
        (0..800)
            .flat_map(|x| (0..35).map(move |y| (x, y)))
            .filter(|&(x, y)| img.get_pixel(x, y).0 != [255, 255, 255])
            .count()
    };
    assert!(
        strip(&with) > strip(&without) + 200,
        "{} vs {}",
        strip(&with),
        strip(&without)
    );
}

#[test]
fn image_paths_end_at_the_desired_features_with_v_down() {
    let dir = tempfile::tempdir().unwrap();
    let r = synthetic(false);
    write_run_plots(&r, dir.path()).unwrap();
    let img = image::open(dir.path().join("image_paths.png"))
        .unwrap()
        .into_rgb8();
    // Plot area: margin 15 + label area 50 on the left, caption on top; find where the
    // desired feature (260, 180) (top-left in the image) lands: it must be in the upper
    // left quadrant of the picture, so v is drawn downwards.
    let col = Palette99::pick(0).to_rgba();
    let rgb = [col.0, col.1, col.2];
    let hits: Vec<(u32, u32)> = img
        .enumerate_pixels()
        .filter(|(_, _, p)| p.0 == rgb)
        .map(|(x, y, _)| (x, y))
        .collect();
    assert!(!hits.is_empty(), "feature 0 not drawn");
    let (mx, my) = hits
        .iter()
        .fold((0u64, 0u64), |(a, b), &(x, y)| (a + x as u64, b + y as u64));
    let (mx, my) = (mx / hits.len() as u64, my / hits.len() as u64);
    assert!(mx < 350 && my < 280, "feature 0 centre at ({mx}, {my})");
}

#[test]
fn no_trace_is_a_clear_error() {
    let dir = tempfile::tempdir().unwrap();
    let mut r = synthetic(false);
    r.trace.clear();
    let e = write_run_plots(&r, dir.path()).unwrap_err().to_string();
    assert!(
        e.contains("no trace") && e.contains("synthetic-helix"),
        "{e}"
    );
    let e = write_run_plots(&synthetic(false), &dir.path().join("missing")).unwrap_err();
    assert!(format!("{e:#}").contains("missing"), "{e:#}");
}

#[test]
fn overlay_marks_features_and_desired_in_their_colours() {
    let frame = GreyImage::new(64, 48, 128.0);
    let tracked = [(20.0, 20.0, true), (45.0, 30.0, false), (-100.0, 5.0, true)];
    let desired = [Vector2::new(30.0, 24.0)];
    let img = overlay(&frame, &tracked, &desired);
    assert_eq!(img.dimensions(), (64, 48));
    assert_eq!(*img.get_pixel(20, 20), TRACKED);
    assert_eq!(
        *img.get_pixel(20 + MARK_HALF as u32, 20 + 3),
        TRACKED,
        "box edge"
    );
    assert_eq!(*img.get_pixel(45, 30), LOST);
    assert_eq!(*img.get_pixel(30 + DESIRED_RADIUS as u32, 24), DESIRED);
    assert_eq!(*img.get_pixel(30, 24 - DESIRED_RADIUS as u32), DESIRED);
    // The frame shows through elsewhere.
    assert_eq!(img.get_pixel(30, 24).0, [128, 128, 128]);
    assert_eq!(img.get_pixel(2, 45).0, [128, 128, 128]);
}

#[test]
fn animation_keeps_every_kth_frame_and_writes_a_gif() {
    use image::AnimationDecoder;
    let dir = tempfile::tempdir().unwrap();
    let mut a = Animation::new(3).with_delay_ms(50);
    for i in 0..10u8 {
        a.push(&image::RgbImage::from_pixel(
            640,
            480,
            image::Rgb([i * 20, 0, 0]),
        ));
    }
    // Frames 0, 3, 6, 9.
    assert_eq!(a.len(), 4);
    let path = dir.path().join("run.gif");
    a.write(&path).unwrap();
    let dec = image::codecs::gif::GifDecoder::new(std::io::BufReader::new(
        std::fs::File::open(&path).unwrap(),
    ))
    .unwrap();
    let frames = dec.into_frames().collect_frames().unwrap();
    assert_eq!(frames.len(), 4);
    assert_eq!(frames[0].buffer().dimensions(), ANIMATION_SIZE);
    assert_eq!(frames[0].delay().numer_denom_ms(), (50, 1));
    // The last kept frame is the one pushed 10th (red 180), scaled but not recoloured much.
    let p = frames[3].buffer().get_pixel(100, 100).0;
    assert!((i32::from(p[0]) - 180).abs() < 12 && p[1] < 12, "{p:?}");
    assert!(Animation::new(1).write(&path).is_err());
}
