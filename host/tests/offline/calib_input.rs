//! `vservo calibrate`'s input: units, modes, CSV lines, bad views and board orientation.

use clap::Parser;
use nalgebra::{Matrix3, Vector3};
use vservo::cli::calibrate::{calibrate, read_correspondences, Args};
use vservo::vision::calib::{intrinsics, rotation_from_vector};
use vservo::vision::synth::render_checkerboard;

/// `vservo calibrate`'s arguments as the command line gives them.
#[derive(Parser)]
struct Cli {
    #[command(flatten)]
    args: Args,
}

fn parse(line: &[&str]) -> Result<Args, String> {
    let mut argv = vec!["calibrate"];
    argv.extend_from_slice(line);
    Cli::try_parse_from(argv)
        .map(|c| c.args)
        .map_err(|e| e.to_string())
}

#[test]
fn a_square_size_without_a_unit_is_refused() {
    let err = parse(&["--checkerboard", "x", "--square-size", "27.5"])
        .expect_err("a bare number must be refused");
    assert!(err.contains("no unit") && err.contains("27.5mm"), "{err}");
    for (s, m) in [("27.5mm", 0.0275), ("2.75cm", 0.0275), ("0.0275m", 0.0275)] {
        let a = parse(&["--checkerboard", "x", "--square-size", s]).unwrap();
        assert!((a.square_size - m).abs() < 1e-12, "{s}");
    }
}

#[test]
fn no_input_names_both_modes() {
    let args = parse(&[]).expect("no input parses; calibrate says what is missing");
    let err = format!("{:#}", calibrate(&args).unwrap_err());
    assert!(
        err.contains("--correspondences") && err.contains("--checkerboard"),
        "{err}"
    );
}

fn csv_points() -> String {
    let mut csv = String::new();
    for i in 0..12 {
        let (x, y, z) = (
            (i % 3) as f64 * 0.1,
            (i / 3 % 2) as f64 * 0.1,
            i as f64 * 0.02,
        );
        csv.push_str(&format!(
            "{x},{y},{z},{},{}\n",
            300.0 + x * 500.0,
            200.0 + y * 500.0
        ));
    }
    csv
}

#[test]
fn a_csv_line_that_does_not_parse_is_an_error_unless_it_is_a_header() {
    let dir = tempfile::tempdir().unwrap();
    let f = dir.path().join("points.csv");
    // a header naming the columns, after a comment and a blank line
    std::fs::write(&f, format!("# lab cage\n\nX, Y, Z, u, v\n{}", csv_points())).unwrap();
    assert_eq!(read_correspondences(&f).unwrap().0.len(), 12);
    // a first data line with a typo is not a header
    for first in [
        "0.1,0.2,0.3,oops,5",
        "X,Y,Z,u",
        "0.1;0.2;0.3;4;5",
        "X,Y,,u,v",
    ] {
        std::fs::write(&f, format!("{first}\n{}", csv_points())).unwrap();
        let err = format!("{:#}", read_correspondences(&f).unwrap_err());
        assert!(
            err.contains("points.csv") && err.contains("line 1:") && err.contains(first),
            "{first}: {err}"
        );
    }
    // any later line that does not parse, with its number
    std::fs::write(&f, format!("X,Y,Z,u,v\n{}1,2,3,4\n", csv_points())).unwrap();
    let err = format!("{:#}", read_correspondences(&f).unwrap_err());
    assert!(err.contains("line 14:"), "{err}");
}

/// Camera of the rendered boards: 640x480, f = 800 px.
fn k() -> Matrix3<f64> {
    intrinsics(800.0, 800.0, 0.0, 320.0, 240.0)
}

/// A 9x7 board of 27.5 mm squares, 0.7 m away, tilted by (a, b, c) (rotation vector), with
/// the board's X axis across the image.
fn board(a: f64, b: f64, c: f64) -> vservo::vision::GreyImage {
    let s = 0.0275;
    let r = rotation_from_vector(&Vector3::new(a, b, c));
    let t = Vector3::new(0.0, 0.0, 0.7) - r * Vector3::new(4.0 * s, 3.0 * s, 0.0);
    render_checkerboard(&k(), &r, &t, 9, 7, s, 640, 480, 3)
}

const TILTS: [(f64, f64, f64); 4] = [
    (0.3, -0.2, 0.05),
    (-0.25, 0.3, -0.1),
    (0.1, 0.4, 0.15),
    (-0.35, -0.25, 0.1),
];

fn checkerboard_args(dir: &std::path::Path, squares: &str) -> Args {
    let spec = format!("{}/*.png", dir.display());
    parse(&[
        "--checkerboard",
        &spec,
        "--squares",
        squares,
        "--square-size",
        "27.5mm",
    ])
    .unwrap()
}

#[test]
fn bad_views_are_skipped_with_their_reasons_and_every_view_has_its_error() {
    let dir = tempfile::tempdir().unwrap();
    for (i, &(a, b, c)) in TILTS.iter().enumerate() {
        board(a, b, c)
            .save(&dir.path().join(format!("v{i}.png")))
            .unwrap();
    }
    vservo::vision::GreyImage::new(640, 480, 128.0)
        .save(&dir.path().join("blank.png"))
        .unwrap();
    std::fs::write(dir.path().join("corrupt.png"), b"not a png").unwrap();
    let r = calibrate(&checkerboard_args(dir.path(), "9x7")).unwrap();
    assert_eq!(r.views.len(), 4, "{:?}", r.views);
    assert_eq!(r.skipped.len(), 2, "{:?}", r.skipped);
    let reason = |name: &str| {
        r.skipped
            .iter()
            .find(|v| v.file.ends_with(name))
            .map(|v| v.reason.clone())
            .unwrap_or_else(|| panic!("{name} not reported: {:?}", r.skipped))
    };
    assert!(reason("blank.png").contains("found 0 checkerboard corners"));
    assert!(reason("corrupt.png").contains("cannot read the image"));
    for v in &r.views {
        assert!(v.rms > 0.0 && v.rms < 0.2, "{}: {}", v.file, v.rms);
    }
    assert!((r.fx / 800.0 - 1.0).abs() < 0.01, "fx {}", r.fx);
    assert!(r.warnings.is_empty(), "{:?}", r.warnings);
    // a pinhole's boards: the distortion is estimated and small, and in the JSON
    let d = r
        .distortion
        .expect("the checkerboard mode estimates distortion");
    assert!(d.k1.abs() < 0.05 && d.p1.abs() < 0.005, "{d:?}");
    let json = serde_json::to_value(&r).unwrap();
    assert!(json["distortion"]["k3"].is_number(), "{json}");
}

#[test]
fn fewer_than_three_usable_views_is_an_error_listing_every_view() {
    let dir = tempfile::tempdir().unwrap();
    for (i, &(a, b, c)) in TILTS[..2].iter().enumerate() {
        board(a, b, c)
            .save(&dir.path().join(format!("v{i}.png")))
            .unwrap();
    }
    vservo::vision::GreyImage::new(640, 480, 128.0)
        .save(&dir.path().join("blank.png"))
        .unwrap();
    std::fs::write(dir.path().join("corrupt.png"), b"not a png").unwrap();
    let err = format!(
        "{:#}",
        calibrate(&checkerboard_args(dir.path(), "9x7")).unwrap_err()
    );
    assert!(
        err.contains("2 usable") && err.contains("at least 3"),
        "{err}"
    );
    let lines: Vec<&str> = err.lines().skip(1).collect();
    assert_eq!(lines.len(), 4, "{err}");
    for (line, (name, why)) in lines.iter().zip([
        ("blank.png", "found 0 checkerboard corners"),
        ("corrupt.png", "cannot read the image"),
        ("v0.png", "usable"),
        ("v1.png", "usable"),
    ]) {
        assert!(line.contains(name) && line.contains(why), "{line}");
    }
}

#[test]
fn a_board_given_as_rows_by_columns_is_warned_about() {
    let dir = tempfile::tempdir().unwrap();
    for (i, &(a, b, c)) in TILTS[..3].iter().enumerate() {
        board(a, b, c)
            .save(&dir.path().join(format!("v{i}.png")))
            .unwrap();
    }
    let right = calibrate(&checkerboard_args(dir.path(), "9x7")).unwrap();
    assert!(right.warnings.is_empty(), "{:?}", right.warnings);
    let swapped = calibrate(&checkerboard_args(dir.path(), "7x9")).unwrap();
    assert_eq!(swapped.warnings.len(), 1, "{:?}", swapped.warnings);
    assert!(
        swapped.warnings[0].contains("is the board 9x7?"),
        "{}",
        swapped.warnings[0]
    );
    // the same camera either way
    assert!((swapped.fx / right.fx - 1.0).abs() < 1e-3);
}
