//! Renderer geometry: perspective correctness, texture scale, occlusion, degenerate views,
//! Lambert shading.

use crate::common::dark_centroid;
use nalgebra::{Isometry3, Point3, Translation3, UnitQuaternion, Vector3};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use vservo::render::{
    render, Attachment, Light, Marker, MarkerShape, Material, Object, Pattern, RenderOptions,
    Scene, Shape,
};
use vservo::robot::camera::Intrinsics;
use vservo::vision::GreyImage;

fn rng() -> ChaCha8Rng {
    ChaCha8Rng::seed_from_u64(1)
}

/// Unquantised, noiseless options: the radiance as rendered.
fn exact() -> RenderOptions {
    RenderOptions {
        quantise: false,
        ..RenderOptions::default()
    }
}

fn world_object(shape: Shape, material: Material, pose: Isometry3<f64>) -> Object {
    Object {
        shape,
        material,
        pose,
        attachment: Attachment::World,
    }
}

/// A camera at `eye` looking at `target`, image y pointing as close to world -z as possible
/// (camera frame: z optical axis, x right, y down).
fn look_at(eye: Point3<f64>, target: Point3<f64>) -> Isometry3<f64> {
    let z = (target - eye).normalize();
    let up = if z.cross(&Vector3::z()).norm() < 1e-6 {
        Vector3::y()
    } else {
        Vector3::z()
    };
    let x = z.cross(&(-up)).normalize();
    let y = z.cross(&x);
    let m = nalgebra::Matrix3::from_columns(&[x, y, z]);
    let rot = UnitQuaternion::from_rotation_matrix(&nalgebra::Rotation3::from_matrix_unchecked(m));
    Isometry3::from_parts(Translation3::from(eye.coords), rot)
}

#[test]
fn marker_centroids_land_on_the_pinhole_projection_of_their_centres() {
    let k = Intrinsics::reference_camera(); // fx != fy, non-integer principal point
                                            // a board in the world z = 0 plane with discs and a square, 6 mm radius
    let centres = [[0.0, 0.0], [0.07, 0.03], [-0.05, -0.06], [0.04, -0.08]];
    let markers: Vec<Marker> = centres
        .iter()
        .enumerate()
        .map(|(i, &c)| Marker {
            centre: c,
            size: 0.006,
            grey: 20.0,
            shape: if i == 3 {
                MarkerShape::Square
            } else {
                MarkerShape::Disc
            },
        })
        .collect();
    let mut scene = Scene::new();
    scene.push(world_object(
        Shape::MarkerBoard {
            half_size: [0.3, 0.3],
            markers: markers.clone(),
        },
        Material::flat(200.0),
        Isometry3::identity(),
    ));
    let poses = [
        // fronto-parallel, 0.8 m above
        look_at(Point3::new(0.0, 0.0, 0.8), Point3::origin()),
        // oblique views: 20 and 35 degrees, from different sides
        look_at(Point3::new(0.25, 0.1, 0.7), Point3::new(0.01, 0.0, 0.0)),
        look_at(Point3::new(-0.4, -0.3, 0.6), Point3::new(0.0, -0.02, 0.0)),
        // rolled about the optical axis and off-centre
        look_at(Point3::new(0.1, -0.15, 1.1), Point3::new(0.02, -0.03, 0.0))
            * UnitQuaternion::from_euler_angles(0.0, 0.0, 0.7),
    ];
    for (pi, pose) in poses.iter().enumerate() {
        let img = render(&scene, pose, &k, &exact(), &mut rng());
        let inv = pose.inverse();
        for (mi, m) in markers.iter().enumerate() {
            let p = inv * Point3::new(m.centre[0], m.centre[1], 0.0);
            let px = k.project(&p).unwrap();
            assert!(k.in_view(&px, 30.0), "pose {pi} marker {mi} out of view");
            let r_px = k.fx * m.size / p.z;
            let (cu, cv) = dark_centroid(&img, px.x, px.y, 3.0 * r_px, 200.0);
            let err = (cu - px.x).hypot(cv - px.y);
            assert!(
                err < 0.3,
                "pose {pi} marker {mi}: centroid ({cu:.3}, {cv:.3}) vs projection ({:.3}, {:.3})",
                px.x,
                px.y
            );
        }
    }
}

#[test]
fn marker_area_matches_its_projected_size() {
    // the analytic coverage integrates to the disc's area in pixels: pi (f r / Z)^2
    let k = Intrinsics::table_4_1();
    let mut scene = Scene::new();
    scene.push(world_object(
        Shape::MarkerBoard {
            half_size: [0.5, 0.5],
            markers: vec![Marker {
                centre: [0.0, 0.0],
                size: 0.01,
                grey: 0.0,
                shape: MarkerShape::Disc,
            }],
        },
        Material::flat(200.0),
        Isometry3::identity(),
    ));
    let pose = look_at(Point3::new(0.0, 0.0, 1.0), Point3::origin());
    let img = render(&scene, &pose, &k, &exact(), &mut rng());
    let area: f64 = img
        .data()
        .iter()
        .map(|&g| f64::from(200.0 - g) / 200.0)
        .sum();
    let want = std::f64::consts::PI * (k.fx * 0.01) * (k.fy * 0.01);
    assert!((area - want).abs() / want < 0.005, "{area} vs {want}");
}

#[test]
fn a_fronto_parallel_stripe_spans_fx_w_over_z_pixels() {
    let k = Intrinsics::reference_camera();
    // 1200 texels over 1.2 m (1 mm per texel, wider than the view) with a black stripe of
    // texels 580..620: under bilinear sampling its 50 % edges are at texels 579.5 and 619.5, a
    // 40 mm stripe centred on texel 599.5, the quad's centre.
    let tex = GreyImage::from_fn(
        1200,
        8,
        |u, _| if (580..620).contains(&u) { 0.0 } else { 200.0 },
    );
    let mut scene = Scene::new();
    scene.push(world_object(
        Shape::Quad {
            half_size: [0.6, 0.6],
        },
        Material {
            pattern: Pattern::covering(tex, 0.6),
            lambert: false,
        },
        Isometry3::identity(),
    ));
    for z in [0.6, 0.9, 1.4] {
        // camera axis through the quad centre, image rows along the stripe's width
        let pose = look_at(Point3::new(0.0, 0.0, z), Point3::origin());
        let img = render(&scene, &pose, &k, &exact(), &mut rng());
        let row = k.v0.round() as usize;
        let dark: Vec<f64> = img
            .row(row)
            .iter()
            .map(|&g| f64::from(200.0 - g) / 200.0)
            .collect();
        let width: f64 = dark.iter().sum();
        let centre: f64 = dark
            .iter()
            .enumerate()
            .map(|(u, d)| u as f64 * d)
            .sum::<f64>()
            / width;
        let want = k.fx * 0.04 / z;
        assert!(
            (width - want).abs() < 0.5,
            "Z = {z}: {width:.2} px vs {want:.2}"
        );
        assert!(
            (centre - k.u0).abs() < 0.3,
            "Z = {z}: centre {centre:.2} vs {}",
            k.u0
        );
    }
}

fn plane_and_box(box_first: bool, box_z: f64) -> Scene {
    let plane = world_object(
        Shape::Quad {
            half_size: [1.0, 1.0],
        },
        Material::flat(200.0),
        Isometry3::identity(),
    );
    let cube = world_object(
        Shape::Cuboid {
            half_extents: Vector3::new(0.05, 0.05, 0.05),
        },
        Material::flat(50.0),
        Isometry3::translation(0.0, 0.0, box_z),
    );
    let mut s = Scene::new();
    if box_first {
        s.push(cube).push(plane);
    } else {
        s.push(plane).push(cube);
    }
    s
}

#[test]
fn the_nearest_surface_hides_the_others_whatever_the_object_order() {
    let k = Intrinsics::table_4_1();
    let pose = look_at(Point3::new(0.0, 0.0, 1.0), Point3::origin());
    for box_first in [false, true] {
        // box standing on the plane, in front of it as seen from above
        let img = render(
            &plane_and_box(box_first, 0.05),
            &pose,
            &k,
            &exact(),
            &mut rng(),
        );
        assert_eq!(img.get(320, 240), 50.0, "box first: {box_first}");
        assert_eq!(img.get(20, 20), 200.0, "box first: {box_first}");
        // box below the plane: hidden
        let img = render(
            &plane_and_box(box_first, -0.2),
            &pose,
            &k,
            &exact(),
            &mut rng(),
        );
        assert_eq!(img.get(320, 240), 200.0, "box first: {box_first}");
    }
    // the box's outline: its top face (10 cm at 0.9 m) spans fx * 0.1 / 0.9 px
    let img = render(&plane_and_box(false, 0.05), &pose, &k, &exact(), &mut rng());
    let dark: f64 = img
        .row(240)
        .iter()
        .map(|&g| f64::from(200.0 - g) / 150.0)
        .sum();
    assert!((dark - k.fx * 0.1 / 0.9).abs() < 0.6, "{dark}");
}

#[test]
fn geometry_out_of_view_or_behind_the_camera_leaves_the_background() {
    let k = Intrinsics::table_4_1();
    let opts = RenderOptions {
        background: 77.0,
        ..exact()
    };
    let pose = look_at(Point3::new(0.0, 0.0, 1.0), Point3::origin());
    let mut scene = Scene::new();
    // behind the camera
    scene.push(world_object(
        Shape::Quad {
            half_size: [5.0, 5.0],
        },
        Material::flat(200.0),
        Isometry3::translation(0.0, 0.0, 2.0),
    ));
    scene.push(world_object(
        Shape::Sphere { radius: 0.3 },
        Material::flat(200.0),
        Isometry3::translation(0.0, 0.0, 1.5),
    ));
    // far to the side, outside the field of view
    scene.push(world_object(
        Shape::Cuboid {
            half_extents: Vector3::new(0.1, 0.1, 0.1),
        },
        Material::flat(200.0),
        Isometry3::translation(3.0, 0.0, 0.0),
    ));
    // edge-on: a plane containing the optical centre
    scene.push(world_object(
        Shape::MarkerBoard {
            half_size: [1.0, 1.0],
            markers: vec![],
        },
        Material::flat(200.0),
        Isometry3::from_parts(
            Translation3::new(0.0, 0.0, 1.0),
            UnitQuaternion::from_euler_angles(std::f64::consts::FRAC_PI_2, 0.0, 0.0),
        ),
    ));
    let img = render(&scene, &pose, &k, &opts, &mut rng());
    assert!(img.data().iter().all(|g| g.is_finite()));
    let not_bg = img.data().iter().filter(|&&g| g != 77.0).count();
    // only the edge-on plane's line (at most a couple of rows) may differ
    assert!(not_bg <= 2 * 640, "{not_bg} pixels are not background");

    // a camera with no usable focal length, or an empty image, sees only background
    let bad = Intrinsics { fx: 0.0, ..k };
    assert!(render(&scene, &pose, &bad, &opts, &mut rng())
        .data()
        .iter()
        .all(|&g| g == 77.0));
    let nan = Intrinsics { fy: f64::NAN, ..k };
    assert!(render(&scene, &pose, &nan, &opts, &mut rng())
        .data()
        .iter()
        .all(|&g| g == 77.0));
    let empty = Intrinsics { width: 0, ..k };
    assert_eq!(
        render(&scene, &pose, &empty, &opts, &mut rng())
            .data()
            .len(),
        0
    );

    // a camera inside a ball sees its inside, not the background, and does not panic
    let mut ball = Scene::new();
    ball.push(world_object(
        Shape::Sphere { radius: 0.5 },
        Material::flat(150.0),
        Isometry3::translation(0.0, 0.0, 1.0),
    ));
    let img = render(&ball, &pose, &k, &opts, &mut rng());
    assert!(img.data().iter().all(|&g| g == 150.0));
}

#[test]
fn a_ball_is_brighter_on_the_side_facing_the_light_by_lamberts_law() {
    let k = Intrinsics::table_4_1();
    let light_dir = Vector3::new(1.0, 0.0, 1.0).normalize(); // from +x and above
    let mut scene = Scene::new();
    scene.light = Light {
        direction: light_dir,
        ambient: 0.2,
    };
    let r = 0.1;
    scene.push(world_object(
        Shape::Sphere { radius: r },
        Material {
            pattern: Pattern::Uniform(200.0),
            lambert: true,
        },
        Isometry3::identity(),
    ));
    let pose = look_at(Point3::new(0.0, 0.0, 1.0), Point3::origin());
    let img = render(&scene, &pose, &k, &exact(), &mut rng());
    // world +x is image +u for this camera (look_at keeps x right)
    let x_axis = pose.inverse_transform_vector(&Vector3::x());
    let du = x_axis.x.signum() * 60.0;
    let (u0, v0) = (k.u0, k.v0);
    let lit = img.get((u0 + du) as usize, v0 as usize);
    let dark = img.get((u0 - du) as usize, v0 as usize);
    assert!(lit > dark + 50.0, "lit {lit} vs dark {dark}");
    // exact values: the centre pixel sees the normal +z; n . l = cos 45 deg
    let want = 200.0 * (0.2 + 0.8 * std::f32::consts::FRAC_1_SQRT_2);
    assert!(
        (img.get(320, 240) - want).abs() < 0.5,
        "{} vs {want}",
        img.get(320, 240)
    );
    // and a pixel whose normal is perpendicular to the light shows only the ambient part
    // (the ball's -x, +z side at 45 deg: n = (-1, 0, 1)/sqrt 2)
    let p = Point3::new(
        -r * std::f64::consts::FRAC_1_SQRT_2,
        0.0,
        r * std::f64::consts::FRAC_1_SQRT_2,
    );
    let px = k.project(&(pose.inverse() * p)).unwrap();
    let g = img.sample(px.x as f32, px.y as f32);
    assert!((g - 40.0).abs() < 2.0, "{g}");
}

/// A silhouette edge is supersampled in whichever pixel it crosses: the pixel on its near
/// side as well as the one on its far side, across columns and across rows. A grey-200 plane
/// at 1 m covers the view from a straight edge at image column `edge` (or row) on; with
/// 4 x 4 sub-samples at offsets -0.375, -0.125, 0.125 and 0.375 px, the pixel holding the
/// edge sees the plane in as many sub-columns as lie past it.
#[test]
fn an_edge_is_supersampled_on_both_sides_of_the_pixel_centres() {
    let k = Intrinsics::table_4_1();
    let (bg, grey) = (60.0f32, 200.0f32);
    for vertical in [true, false] {
        // (edge, pixel before it, pixel after it): the edge in the first pixel's far half,
        // then in the second pixel's near half
        for (edge, a, b) in [(100.3, 100, 101), (100.7, 100, 101)] {
            let (x, y) = if vertical {
                ((edge - k.u0) / k.fx, 0.0)
            } else {
                (0.0, (edge - k.v0) / k.fy)
            };
            // the plane z = 1 m of the camera frame, from the edge on (2 m each way)
            let centre = if vertical {
                Translation3::new(x + 2.0, 0.0, 1.0)
            } else {
                Translation3::new(0.0, y + 2.0, 1.0)
            };
            let mut scene = Scene::new();
            scene.push(world_object(
                Shape::Quad {
                    half_size: [2.0, 2.0],
                },
                Material::flat(grey),
                Isometry3::from_parts(centre, UnitQuaternion::identity()),
            ));
            let opts = RenderOptions {
                background: bg,
                ..exact()
            };
            let img = render(&scene, &Isometry3::identity(), &k, &opts, &mut rng());
            let at = |i: usize| {
                if vertical {
                    img.get(i, 50)
                } else {
                    img.get(50, i)
                }
            };
            // sub-sample positions i + offset that lie past the edge see the plane
            let expect = |i: usize| {
                let seen = [-0.375, -0.125, 0.125, 0.375]
                    .iter()
                    .filter(|o| i as f64 + *o > edge)
                    .count() as f32;
                (seen * grey + (4.0 - seen) * bg) / 4.0
            };
            for i in [a, b] {
                assert!(
                    (at(i) - expect(i)).abs() < 1e-3,
                    "vertical {vertical}, edge at {edge}: pixel {i} is {}, expected {}",
                    at(i),
                    expect(i)
                );
            }
            assert!(expect(a) > bg && expect(a) < grey || expect(b) > bg && expect(b) < grey);
        }
    }
}

#[test]
fn silhouettes_are_anti_aliased_and_the_line_of_sight_test_sees_occluders() {
    let k = Intrinsics::table_4_1();
    let pose = look_at(Point3::new(0.0, 0.0, 1.0), Point3::origin());
    let scene = plane_and_box(false, 0.05);
    let img = render(&scene, &pose, &k, &exact(), &mut rng());
    let mixed = img
        .row(240)
        .iter()
        .filter(|&&g| g > 51.0 && g < 199.0)
        .count();
    assert!(
        (1..=4).contains(&mixed),
        "{mixed} mixed pixels across two edges"
    );
    let sharp = RenderOptions {
        edge_samples: 1,
        ..exact()
    };
    let img = render(&scene, &pose, &k, &sharp, &mut rng());
    assert_eq!(
        img.row(240)
            .iter()
            .filter(|&&g| g > 51.0 && g < 199.0)
            .count(),
        0
    );

    // a point on the plane under the box is hidden; one beside it is seen
    assert!(!scene.visible(&pose, &Point3::new(0.0, 0.0, 0.0)));
    assert!(scene.visible(&pose, &Point3::new(0.3, 0.2, 0.0)));
    // the box's own top-face centre is seen
    assert!(scene.visible(&pose, &Point3::new(0.0, 0.0, 0.1)));
}
