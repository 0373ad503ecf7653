//! The simulated camera's imperfections (`render::camera_model`): shot noise, motion blur,
//! drift and light, seeded streams, and the scenario keys that set them.

use nalgebra::{Isometry3, Translation3, UnitQuaternion};
use vservo::render::{
    render_exposure, Attachment, CameraModel, Material, Object, Pattern, RenderOptions, Scene,
    Shape,
};
use vservo::robot::camera::Intrinsics;
use vservo::scenario::Scenario;
use vservo::vision::GreyImage;

/// A camera 1 m above the world point (x, 0, 0) looking straight down.
fn camera_at(x: f64) -> Isometry3<f64> {
    Isometry3::from_parts(
        Translation3::new(x, 0.0, 1.0),
        UnitQuaternion::from_euler_angles(std::f64::consts::PI, 0.0, 0.0),
    )
}

fn plane(pattern: Pattern) -> Scene {
    let mut s = Scene::new();
    s.push(Object {
        shape: Shape::Quad {
            half_size: [2.0, 2.0],
        },
        material: Material {
            pattern,
            lambert: false,
        },
        pose: Isometry3::identity(),
        attachment: Attachment::World,
    });
    s
}

fn std_dev(img: &GreyImage) -> f64 {
    let n = img.data().len() as f64;
    let mean = img.data().iter().map(|&g| f64::from(g)).sum::<f64>() / n;
    (img.data()
        .iter()
        .map(|&g| (f64::from(g) - mean).powi(2))
        .sum::<f64>()
        / n)
        .sqrt()
}

/// The realistic camera's noise at a grey level: photon shot noise grows as the square root of
/// the signal (sqrt(g * 255 / full well)), on top of the read noise; at mid-grey it is the
/// 1-2 grey levels of an ICX-class CCD behind an 8-bit grabber.
#[test]
fn shot_noise_grows_as_the_square_root_of_the_signal() {
    let k = Intrinsics::reference_camera();
    let fw = CameraModel::REALISTIC.full_well_e as f64;
    let read = CameraModel::REALISTIC.read_noise_grey as f64;
    for g in [32.0f64, 128.0, 200.0] {
        let opts = RenderOptions {
            noise_sigma: read as f32,
            full_well_e: fw as f32,
            quantise: false,
            ..RenderOptions::default()
        };
        let img = render_exposure(
            &plane(Pattern::Uniform(g as f32)),
            &[camera_at(0.0)],
            &k,
            &opts,
            7,
        );
        let want = (g * 255.0 / fw + read * read).sqrt();
        let got = std_dev(&img);
        assert!(
            (got - want).abs() < 0.05 * want,
            "grey {g}: noise {got:.3}, expected {want:.3} (shot + read)"
        );
        if g == 128.0 {
            assert!((1.0..=2.0).contains(&got), "mid-grey noise {got:.2}");
        }
    }
}

/// Half black, half white along x (1 mm texels: about 1.3 px at 1 m).
fn edge() -> Scene {
    plane(Pattern::covering(
        GreyImage::from_fn(4000, 1, |u, _| if u < 2000 { 20.0 } else { 220.0 }),
        2.0,
    ))
}

/// Pixels of the middle row strictly between 10 % and 90 % of the edge's step.
fn edge_width(img: &GreyImage) -> usize {
    img.row(img.height() / 2)
        .iter()
        .filter(|&&g| g > 40.0 && g < 200.0)
        .count()
}

/// An exposure integrates the camera's motion: 1.5 cm of travel at 1 m (about 20 px with the
/// reference's 1300 px focal length) smears a sharp edge over about 20 px.
#[test]
fn an_exposure_during_motion_smears_edges_along_the_motion() {
    let k = Intrinsics::reference_camera();
    let opts = RenderOptions {
        quantise: false,
        ..RenderOptions::default()
    };
    let scene = edge();
    let still = render_exposure(&scene, &[camera_at(0.0)], &k, &opts, 1);
    let moving: Vec<_> = (0..8)
        .map(|i| camera_at(0.015 * (i as f64 + 0.5) / 8.0))
        .collect();
    let blurred = render_exposure(&scene, &moving, &k, &opts, 1);
    let (a, b) = (edge_width(&still), edge_width(&blurred));
    assert!(a <= 3, "still edge {a} px wide");
    assert!(
        (14..=22).contains(&b),
        "blurred edge {b} px wide, expected ~19"
    );
}

/// Only one effect switched on.
fn only(f: impl FnOnce(&mut CameraModel)) -> CameraModel {
    let mut m = CameraModel {
        ideal: false,
        ..CameraModel::IDEAL
    };
    f(&mut m);
    m
}

/// The gain and black level walk: their frame-to-frame steps have the standard deviations the
/// model asks (per square root of a second), within 8 % over 3000 frames at 30 fps.
#[test]
fn gain_and_black_level_drift_as_random_walks_of_the_asked_size() {
    let base = RenderOptions::default();
    let dt = 1.0 / 30.0;
    let steps = |m: CameraModel, pick: fn(&RenderOptions) -> f64| {
        let mut run = m.start(3);
        let v: Vec<f64> = (0..3000)
            .map(|i| pick(&run.frame(i as f64 * dt, &base).opts))
            .collect();
        let d: Vec<f64> = v.windows(2).map(|w| w[1] - w[0]).collect();
        (d.iter().map(|x| x * x).sum::<f64>() / d.len() as f64).sqrt()
    };
    let g = steps(only(|m| m.gain_drift_per_sqrt_s = 0.01), |o| {
        f64::from(o.lighting.gain).ln()
    });
    let want = 0.01 * dt.sqrt();
    assert!((g - want).abs() < 0.08 * want, "gain step {g}, want {want}");
    let b = steps(only(|m| m.black_level_drift_per_sqrt_s = 0.5), |o| {
        f64::from(o.lighting.offset)
    });
    let want = 0.5 * dt.sqrt();
    assert!(
        (b - want).abs() < 0.08 * want,
        "black step {b}, want {want}"
    );
    // with neither, both stay put
    let none = steps(only(|_| {}), |o| f64::from(o.lighting.gain));
    assert_eq!(none, 0.0);
}

/// The scene's light swings by the asked amplitude over its period.
#[test]
fn the_light_swings_by_its_amplitude_over_its_period() {
    let m = only(|m| {
        m.lighting_amplitude = 0.05;
        m.lighting_period_s = 10.0;
    });
    let mut run = m.start(5);
    let g: Vec<f32> = (0..300)
        .map(|i| {
            run.frame(i as f64 / 30.0, &RenderOptions::default())
                .opts
                .lighting
                .gain
        })
        .collect();
    let (lo, hi) = g
        .iter()
        .fold((f32::MAX, f32::MIN), |(a, b), &x| (a.min(x), b.max(x)));
    assert!(
        (hi - 1.05).abs() < 1e-3 && (lo - 0.95).abs() < 1e-3,
        "{lo}..{hi}"
    );
}

/// Each effect has its own stream: more read noise does not change the drift's draws.
#[test]
fn effects_draw_from_their_own_streams() {
    let base = RenderOptions::default();
    let a = CameraModel::REALISTIC;
    let b = CameraModel {
        read_noise_grey: 3.0,
        ..a
    };
    let (mut ra, mut rb) = (a.start(9), b.start(9));
    for i in 0..100 {
        let t = i as f64 / 30.0;
        let (fa, fb) = (ra.frame(t, &base), rb.frame(t, &base));
        assert_eq!(fa.opts.lighting, fb.opts.lighting);
        assert_eq!(fa.noise_seed, fb.noise_seed);
        assert_eq!(fb.opts.noise_sigma, 3.0);
    }
    let mut rc = a.start(10);
    assert_ne!(
        rc.frame(100.0, &base).opts.lighting,
        a.start(9).frame(100.0, &base).opts.lighting,
        "another seed, another walk"
    );
}

/// `ideal = true` gives the base options untouched (and no exposure time).
#[test]
fn the_ideal_camera_leaves_the_frames_clean() {
    let base = RenderOptions::default();
    let mut run = CameraModel {
        ideal: true,
        ..CameraModel::REALISTIC
    }
    .start(1);
    for i in 0..10 {
        let f = run.frame(i as f64, &base);
        assert_eq!(f.opts, base);
        assert_eq!(f.exposure_s, 0.0);
    }
    let s = Scenario::from_toml(
        "target = \"planar-square\"\ndesired_depth_cm = 100\n[camera_model]\nideal = true\n",
        "ideal.toml",
    )
    .unwrap();
    assert!(s.camera_model.ideal);
    let d = Scenario::from_toml(
        "target = \"planar-square\"\ndesired_depth_cm = 100\n",
        "d.toml",
    )
    .unwrap();
    assert_eq!(d.camera_model, CameraModel::REALISTIC);
    // the camera's seed: its own key, or unset, the scenario's seed + 11
    assert_eq!(d.camera_seed(), d.seed + 11);
    let c = Scenario::from_toml(
        "target = \"planar-square\"\ndesired_depth_cm = 100\nseed = 4\n[camera_model]\nseed = 40\n",
        "c.toml",
    )
    .unwrap();
    assert_eq!((c.seed, c.camera_seed()), (4, 40));
    // the documented example spells out the realistic default
    let path = concat!(env!("CARGO_MANIFEST_DIR"), "/scenarios/example.toml");
    let e = Scenario::from_file(std::path::Path::new(path)).unwrap();
    assert_eq!(e.camera_model, CameraModel::REALISTIC);
}

/// A scenario whose `[camera_model]` table holds `line` is refused, the error naming `key`.
fn refused(line: &str, key: &str) {
    let text =
        format!("target = \"planar-square\"\ndesired_depth_cm = 100\n[camera_model]\n{line}\n");
    let e = Scenario::from_toml(&text, "bad.toml")
        .expect_err(line)
        .to_string();
    assert!(e.contains(key), "`{line}`: error {e:?} does not name {key}");
}

macro_rules! refuses {
    ($name:ident, $key:literal, $($bad:literal),+) => {
        #[test]
        fn $name() {
            $(refused(concat!($key, " = ", $bad), concat!("camera_model.", $key));)+
            // the key's realistic value is accepted
            #[derive(serde::Serialize)]
            struct Table {
                camera_model: CameraModel,
            }
            let table = Table {
                camera_model: CameraModel::REALISTIC,
            };
            let ok = format!(
                "target = \"planar-square\"\ndesired_depth_cm = 100\n{}\n",
                toml::to_string(&table).unwrap()
            );
            Scenario::from_toml(&ok, "ok.toml").unwrap();
        }
    };
}

refuses!(
    bad_read_noise_is_refused,
    "read_noise_grey",
    "-0.5",
    "25.0",
    "nan"
);
refuses!(
    bad_full_well_is_refused,
    "full_well_e",
    "-1.0",
    "100.0",
    "2e6",
    "inf"
);
refuses!(bad_exposure_is_refused, "exposure_s", "-0.01", "0.5", "nan");
refuses!(bad_defocus_is_refused, "defocus_sigma_px", "-1.0", "6.0");
refuses!(
    bad_gain_drift_is_refused,
    "gain_drift_per_sqrt_s",
    "-0.001",
    "0.2"
);
refuses!(
    bad_black_level_drift_is_refused,
    "black_level_drift_per_sqrt_s",
    "-0.1",
    "10.0"
);
refuses!(
    bad_lighting_amplitude_is_refused,
    "lighting_amplitude",
    "-0.1",
    "0.9"
);
refuses!(
    bad_lighting_period_is_refused,
    "lighting_period_s",
    "0.0",
    "0.5",
    "1e9"
);

/// The two switches take booleans, and unknown keys are refused by name.
#[test]
fn switches_take_booleans_and_unknown_keys_are_refused() {
    refused("ideal = 3", "ideal");
    refused("quantise = \"yes\"", "quantise");
    refused("shutter_s = 0.01", "shutter_s");
}

/// Lens distortion coefficients out of range (or not numbers) are refused, naming the key;
/// a lens's realistic ones are accepted.
#[test]
fn bad_distortion_is_refused() {
    refused(
        "distortion = { k1 = -3.0, k2 = 0.0, p1 = 0.0, p2 = 0.0, k3 = 0.0 }",
        "camera_model.distortion.k1",
    );
    refused(
        "distortion = { k1 = 0.0, k2 = 0.0, p1 = 0.5, p2 = 0.0, k3 = 0.0 }",
        "camera_model.distortion.p1",
    );
    refused(
        "distortion = { k1 = 0.0, k2 = nan, p1 = 0.0, p2 = 0.0, k3 = 0.0 }",
        "camera_model.distortion.k2",
    );
    let ok = "target = \"planar-square\"\ndesired_depth_cm = 100\n[camera_model]\n\
              distortion = { k1 = -0.12, k2 = 0.05, p1 = 0.001, p2 = -0.0008, k3 = 0.0 }\n";
    let s = Scenario::from_toml(ok, "ok.toml").unwrap();
    assert_eq!(s.camera_model.distortion.k1, -0.12);
}
