//! Renderer exposure model: noise, quantisation, blur, lighting, reproducibility, PNG output.

use std::sync::Arc;

use nalgebra::{Isometry3, Translation3, UnitQuaternion};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use vservo::render::{
    render, Attachment, Lighting, LightingChange, Material, Object, Pattern, RenderOptions, Scene,
    Shape,
};
use vservo::robot::camera::Intrinsics;
use vservo::vision::synth::value_noise;
use vservo::vision::GreyImage;

/// A camera 1 m above the world origin looking straight down.
fn camera() -> Isometry3<f64> {
    Isometry3::from_parts(
        Translation3::new(0.0, 0.0, 1.0),
        UnitQuaternion::from_euler_angles(std::f64::consts::PI, 0.0, 0.0),
    )
}

/// A plane filling the view with `pattern`.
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

fn textured() -> Scene {
    plane(Pattern::Texture {
        image: Arc::new(value_noise(700, 700, 5)),
        texels_per_metre: 1200.0,
    })
}

fn stats(img: &GreyImage) -> (f64, f64) {
    let n = img.data().len() as f64;
    let mean = img.data().iter().map(|&g| f64::from(g)).sum::<f64>() / n;
    let var = img
        .data()
        .iter()
        .map(|&g| (f64::from(g) - mean).powi(2))
        .sum::<f64>()
        / n;
    (mean, var.sqrt())
}

#[test]
fn sensor_noise_has_the_configured_sigma_and_frames_are_8_bit() {
    let k = Intrinsics::reference_camera();
    let scene = plane(Pattern::Uniform(128.3));
    for sigma in [2.0f32, 6.0] {
        let opts = RenderOptions {
            noise_sigma: sigma,
            ..RenderOptions::default()
        };
        let img = render(
            &scene,
            &camera(),
            &k,
            &opts,
            &mut ChaCha8Rng::seed_from_u64(3),
        );
        assert!(img
            .data()
            .iter()
            .all(|g| g.fract() == 0.0 && (0.0..=255.0).contains(g)));
        let (mean, sd) = stats(&img);
        // rounding adds a uniform error of variance 1/12
        let want = (f64::from(sigma * sigma) + 1.0 / 12.0).sqrt();
        assert!(
            (sd - want).abs() / want < 0.02,
            "sigma {sigma}: {sd} vs {want}"
        );
        assert!((mean - 128.3).abs() < 0.05, "sigma {sigma}: mean {mean}");
    }
    // noiseless and quantised: every pixel is the rounded radiance
    let img = render(
        &scene,
        &camera(),
        &k,
        &RenderOptions::default(),
        &mut ChaCha8Rng::seed_from_u64(3),
    );
    assert!(img.data().iter().all(|&g| g == 128.0));
    // quantisation clamps at 255 and 0
    let opts = RenderOptions {
        lighting: Lighting {
            gain: 3.0,
            offset: 0.0,
        },
        ..RenderOptions::default()
    };
    let img = render(
        &scene,
        &camera(),
        &k,
        &opts,
        &mut ChaCha8Rng::seed_from_u64(3),
    );
    assert!(img.data().iter().all(|&g| g == 255.0));
}

#[test]
fn frames_are_reproducible_from_the_seed_and_differ_between_seeds() {
    let k = Intrinsics::table_4_1();
    let opts = RenderOptions {
        noise_sigma: 3.0,
        blur_sigma_px: 0.8,
        ..RenderOptions::default()
    };
    let scene = textured();
    let a = render(
        &scene,
        &camera(),
        &k,
        &opts,
        &mut ChaCha8Rng::seed_from_u64(9),
    );
    let b = render(
        &scene,
        &camera(),
        &k,
        &opts,
        &mut ChaCha8Rng::seed_from_u64(9),
    );
    let c = render(
        &scene,
        &camera(),
        &k,
        &opts,
        &mut ChaCha8Rng::seed_from_u64(10),
    );
    assert_eq!(a, b);
    assert_ne!(a, c);
    // and not on the thread count
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(1)
        .build()
        .unwrap();
    let d = pool.install(|| {
        render(
            &scene,
            &camera(),
            &k,
            &opts,
            &mut ChaCha8Rng::seed_from_u64(9),
        )
    });
    assert_eq!(a, d);
}

#[test]
fn lens_blur_conserves_the_mean_and_smooths_the_texture() {
    let k = Intrinsics::table_4_1();
    let scene = textured();
    let sharp_opts = RenderOptions {
        quantise: false,
        ..RenderOptions::default()
    };
    let sharp = render(
        &scene,
        &camera(),
        &k,
        &sharp_opts,
        &mut ChaCha8Rng::seed_from_u64(1),
    );
    // neighbouring pixels are more alike after blurring, the more so the wider the blur
    let rough = |img: &GreyImage| -> f64 {
        let mut s = 0.0;
        for v in 0..img.height() {
            for u in 1..img.width() {
                s += f64::from((img.get(u, v) - img.get(u - 1, v)).abs());
            }
        }
        s
    };
    let mut last = rough(&sharp);
    for sigma in [1.0f32, 3.0] {
        let opts = RenderOptions {
            blur_sigma_px: sigma,
            ..sharp_opts
        };
        let blurred = render(
            &scene,
            &camera(),
            &k,
            &opts,
            &mut ChaCha8Rng::seed_from_u64(1),
        );
        let (m0, s0) = stats(&sharp);
        let (m1, s1) = stats(&blurred);
        assert!((m1 - m0).abs() < 0.1, "sigma {sigma}: mean {m1} vs {m0}");
        assert!(s1 < s0, "sigma {sigma}: contrast {s1} not below {s0}");
        let r = rough(&blurred);
        eprintln!(
            "sigma {sigma}: roughness {:.3} of the sharp frame's",
            r / rough(&sharp)
        );
        assert!(r < 0.9 * last, "sigma {sigma}: roughness {r} vs {last}");
        last = r;
    }
}

#[test]
fn lighting_gain_and_offset_apply_to_the_whole_frame_and_change_over_time() {
    let k = Intrinsics::table_4_1();
    let scene = textured();
    let base = RenderOptions {
        quantise: false,
        ..RenderOptions::default()
    };
    let a = render(
        &scene,
        &camera(),
        &k,
        &base,
        &mut ChaCha8Rng::seed_from_u64(1),
    );
    let dim = RenderOptions {
        lighting: Lighting {
            gain: 0.6,
            offset: 15.0,
        },
        ..base
    };
    let b = render(
        &scene,
        &camera(),
        &k,
        &dim,
        &mut ChaCha8Rng::seed_from_u64(1),
    );
    for (x, y) in a.data().iter().zip(b.data()) {
        assert!((0.6 * x + 15.0 - y).abs() < 1e-3);
    }
    let sine = LightingChange::Sine {
        gain_amplitude: 0.2,
        offset_amplitude: 10.0,
        period_s: 8.0,
    };
    assert_eq!(sine.at(0.0), Lighting::default());
    let quarter = sine.at(2.0);
    assert!((quarter.gain - 1.2).abs() < 1e-6 && (quarter.offset - 10.0).abs() < 1e-5);
    let step = LightingChange::Step {
        at_s: 5.0,
        after: Lighting {
            gain: 0.5,
            offset: 0.0,
        },
    };
    assert_eq!(step.at(4.99).gain, 1.0);
    assert_eq!(step.at(5.0).gain, 0.5);
}

#[test]
fn bad_options_are_errors_that_name_the_option() {
    let ok = RenderOptions::default();
    assert!(ok.validate().is_ok());
    let cases = [
        (
            RenderOptions {
                noise_sigma: -1.0,
                ..ok
            },
            "noise_sigma",
        ),
        (
            RenderOptions {
                blur_sigma_px: f32::NAN,
                ..ok
            },
            "blur_sigma_px",
        ),
        (
            RenderOptions {
                edge_samples: 0,
                ..ok
            },
            "edge_samples",
        ),
        (
            RenderOptions {
                background: 300.0,
                ..ok
            },
            "background",
        ),
        (
            RenderOptions {
                lighting: Lighting {
                    gain: -0.5,
                    offset: 0.0,
                },
                ..ok
            },
            "lighting.gain",
        ),
    ];
    for (opts, key) in cases {
        let e = opts.validate().unwrap_err();
        assert_eq!(e.key, key);
        assert!(e.to_string().contains(key), "{e}");
    }
    // from a config file: unknown keys are errors naming the key
    let e = toml::from_str::<RenderOptions>("noise_sigma = 2.0\nblurr = 1.0\n").unwrap_err();
    assert!(e.to_string().contains("blurr"), "{e}");
    let o: RenderOptions = toml::from_str("noise_sigma = 2.0\n").unwrap();
    assert_eq!(o.noise_sigma, 2.0);
    assert_eq!(o.edge_samples, ok.edge_samples);
}

#[test]
fn a_rendered_frame_survives_a_png_round_trip() {
    let k = Intrinsics::reference_camera();
    let opts = RenderOptions {
        noise_sigma: 2.0,
        ..RenderOptions::default()
    };
    let img = render(
        &textured(),
        &camera(),
        &k,
        &opts,
        &mut ChaCha8Rng::seed_from_u64(4),
    );
    assert_eq!((img.width(), img.height()), (640, 480));
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("frame.png");
    img.save(&path).unwrap();
    let back = GreyImage::load(&path).unwrap();
    assert_eq!(back, img);
}
