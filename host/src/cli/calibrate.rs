//! `vservo calibrate`: camera calibration (docs/reference.md §3), either DLT + Levenberg-Marquardt
//! from 3D-2D correspondences or Zhang's method from checkerboard images.
//!
//! ```text
//! vservo calibrate --correspondences points.csv [--json]        # columns X,Y,Z,u,v
//! vservo calibrate --checkerboard 'shots/*.png' --squares 7x7 --square-size 2.75cm [--json]
//! ```
//! `--squares CxR` counts the board's *inner corners* (the reference's 7x7 = 49 corners): C
//! along the board's X axis, which should run across the image (left to right), R along its Y
//! axis (down the image). The board frame's origin is the inner corner nearest the image's
//! top-left, so the printed poses depend on this order; a board whose X axis runs down the
//! image in most views is warned about (it was probably given as RxC).
//!
//! A view whose image cannot be read or whose corners are not all found is skipped and named
//! with its reason; every used view is reported with its own reprojection error. Fewer than 3
//! usable views is an error that lists every view.

use std::path::{Path, PathBuf};

use anyhow::{anyhow, bail, Context};
use nalgebra::{Vector2, Vector3};

use crate::vision::calib::coverage::Coverage;
use crate::vision::calib::{checkerboard, dlt, reprojection_rms, zhang, Camera, Distortion};
use crate::vision::frames::list_frames;
use crate::vision::GreyImage;

/// Arguments of `vservo calibrate`.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// CSV of 3D-2D correspondences, columns X,Y,Z,u,v (DLT; a first line naming the columns
    /// is allowed).
    #[arg(long, conflicts_with = "checkerboard")]
    pub correspondences: Option<PathBuf>,
    /// Checkerboard images: a directory or a glob (Zhang; at least 3 usable views).
    #[arg(long)]
    pub checkerboard: Option<String>,
    /// Inner corners of the board, CxR: C along the board's X axis, which should run across
    /// the image (left to right), R along Y, down the image (the reference: 7x7 = 49 corners).
    #[arg(long, default_value = "7x7", value_parser = parse_grid)]
    pub squares: (usize, usize),
    /// Side of a square with its unit: 27.5mm, 2.75cm or 0.0275m (a bare number is refused,
    /// so that millimetres are never read as metres); t is printed in metres.
    #[arg(long, default_value = "2.75cm", value_parser = parse_length)]
    pub square_size: f64,
    /// Print JSON instead of text.
    #[arg(long)]
    pub json: bool,
    /// Capture aid: grab checkerboard views from the camera of `--config` (V4L2, replay or
    /// rendered), one per Enter on standard input, showing each view's corners and how well
    /// the views cover the image; `q` ends the capture and calibrates from the views kept.
    #[arg(long, requires_all = ["config", "out"], conflicts_with_all = ["correspondences", "checkerboard"])]
    pub camera: bool,
    /// The arm configuration whose camera `--camera` grabs from.
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Where `--camera` saves the views it keeps (view-01.png, ...).
    #[arg(long)]
    pub out: Option<PathBuf>,
}

fn parse_grid(s: &str) -> Result<(usize, usize), String> {
    let (c, r) = s
        .split_once(['x', 'X'])
        .ok_or_else(|| format!("expected CxR such as 7x7, got '{s}'"))?;
    let c: usize = c
        .trim()
        .parse()
        .map_err(|_| format!("bad column count in '{s}'"))?;
    let r: usize = r
        .trim()
        .parse()
        .map_err(|_| format!("bad row count in '{s}'"))?;
    if c < 2 || r < 2 {
        return Err(format!("need at least 2x2 inner corners, got '{s}'"));
    }
    Ok((c, r))
}

/// A length in metres from "2.75cm", "27.5mm" or "0.0275m". A bare number is an error: a
/// board's square is printed in millimetres, and "27.5" read as metres would put every view
/// hundreds of metres away without any other sign of the mistake.
fn parse_length(s: &str) -> Result<f64, String> {
    let s = s.trim();
    let (num, scale) = if let Some(n) = s.strip_suffix("mm") {
        (n, 1e-3)
    } else if let Some(n) = s.strip_suffix("cm") {
        (n, 1e-2)
    } else if let Some(n) = s.strip_suffix('m') {
        (n, 1.0)
    } else if s.parse::<f64>().is_ok() {
        return Err(format!(
            "'{s}' has no unit: give the square's side as e.g. {s}mm, {s}cm or {s}m"
        ));
    } else {
        (s, 1.0)
    };
    let v: f64 = num
        .trim()
        .parse()
        .map_err(|_| format!("bad length '{s}' (use e.g. 2.75cm)"))?;
    if !(v > 0.0 && v.is_finite()) {
        return Err(format!("length must be positive, got '{s}'"));
    }
    Ok(v * scale)
}

/// Calibration result as printed.
#[derive(Debug, Clone, serde::Serialize)]
pub struct Report {
    /// Method used.
    pub method: &'static str,
    /// Focal length along u, pixels.
    pub fx: f64,
    /// Focal length along v, pixels.
    pub fy: f64,
    /// Principal point u0.
    pub u0: f64,
    /// Principal point v0.
    pub v0: f64,
    /// Skew kxy.
    pub skew: f64,
    /// Rotation world -> camera (first view for a checkerboard), row-major.
    pub r: [[f64; 3]; 3],
    /// Translation (world units for correspondences, metres for a checkerboard).
    pub t: [f64; 3],
    /// RMS reprojection error, pixels.
    pub rms: f64,
    /// Lens distortion, OpenCV's k1, k2, p1, p2, k3 (checkerboard); null for the DLT, which
    /// does not model it.
    pub distortion: Option<Distortion>,
    /// What the distortion model is, or that there is none.
    pub distortion_model: &'static str,
    /// Number of points used.
    pub points: usize,
    /// Per-view poses and errors (checkerboard): file, R, t, RMS.
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub views: Vec<ViewPose>,
    /// Views left out (checkerboard), each with its reason.
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub skipped: Vec<SkippedView>,
    /// Doubts about the input that did not stop the calibration.
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub warnings: Vec<String>,
}

/// Pose of one checkerboard view.
#[derive(Debug, Clone, serde::Serialize)]
pub struct ViewPose {
    /// Image file.
    pub file: String,
    /// Rotation, row-major.
    pub r: [[f64; 3]; 3],
    /// Translation, metres.
    pub t: [f64; 3],
    /// RMS reprojection error of this view's corners, pixels.
    pub rms: f64,
}

/// A checkerboard view that was not used.
#[derive(Debug, Clone, serde::Serialize)]
pub struct SkippedView {
    /// Image file.
    pub file: String,
    /// Why it was left out.
    pub reason: String,
}

fn rows(m: &nalgebra::Matrix3<f64>) -> [[f64; 3]; 3] {
    std::array::from_fn(|i| std::array::from_fn(|j| m[(i, j)]))
}

fn report(
    method: &'static str,
    c: &Camera,
    rms: f64,
    points: usize,
    views: Vec<ViewPose>,
) -> Report {
    Report {
        method,
        fx: c.fx(),
        fy: c.fy(),
        u0: c.u0(),
        v0: c.v0(),
        skew: c.skew(),
        r: rows(&c.r),
        t: [c.t.x, c.t.y, c.t.z],
        rms,
        distortion: None,
        distortion_model: DLT_MODEL,
        points,
        views,
        skipped: Vec::new(),
        warnings: Vec::new(),
    }
}

/// The DLT's distortion model: none.
const DLT_MODEL: &str =
    "none: the DLT does not model lens distortion (use --checkerboard to estimate it)";
/// Zhang's distortion model.
const ZHANG_MODEL: &str = "Brown-Conrady k1 k2 p1 p2 k3 (OpenCV)";

/// World points and their pixels, in matching order.
pub type Correspondences = (Vec<Vector3<f64>>, Vec<Vector2<f64>>);

/// Reads X,Y,Z,u,v rows; blank lines and `#` comments are skipped. The first other line may
/// be a header only if it names five columns, none of them a number: a data line with a typo
/// must not vanish silently as a "header". Errors name the file and line.
pub fn read_correspondences(path: &Path) -> anyhow::Result<Correspondences> {
    let text =
        std::fs::read_to_string(path).with_context(|| format!("cannot read {}", path.display()))?;
    let (mut world, mut image) = (Vec::new(), Vec::new());
    let mut first = true;
    for (n, line) in text.lines().enumerate() {
        let line = line.trim();
        if line.is_empty() || line.starts_with('#') {
            continue;
        }
        let f: Vec<&str> = line.split(',').map(str::trim).collect();
        let nums: Result<Vec<f64>, _> = f.iter().map(|x| x.parse::<f64>()).collect();
        let was_first = std::mem::replace(&mut first, false);
        match nums {
            Ok(v) if v.len() == 5 && v.iter().all(|x| x.is_finite()) => {
                world.push(Vector3::new(v[0], v[1], v[2]));
                image.push(Vector2::new(v[3], v[4]));
            }
            _ if was_first && is_header(&f) => {}
            _ => bail!(
                "{}: line {}: expected 5 numbers X,Y,Z,u,v, got '{line}'{}",
                path.display(),
                n + 1,
                if was_first {
                    " (a header line must name the 5 columns, e.g. X,Y,Z,u,v)"
                } else {
                    ""
                }
            ),
        }
    }
    Ok((world, image))
}

/// A header of column names: five non-empty fields, none of which reads as a number.
fn is_header(fields: &[&str]) -> bool {
    fields.len() == 5
        && fields
            .iter()
            .all(|f| !f.is_empty() && f.parse::<f64>().is_err())
}

/// Calibrates as `args` asks and returns the report (no printing).
pub fn calibrate(args: &Args) -> anyhow::Result<Report> {
    if let Some(path) = &args.correspondences {
        let (world, image) = read_correspondences(path)?;
        let cam = dlt::calibrate(&world, &image)
            .with_context(|| format!("calibrating from {}", path.display()))?;
        let rms = reprojection_rms(&cam, &world, &image);
        return Ok(report("dlt", &cam, rms, world.len(), Vec::new()));
    }
    let spec = args.checkerboard.as_deref().ok_or_else(|| {
        anyhow!(
            "no input: give --correspondences <CSV> (3D-2D points X,Y,Z,u,v; DLT) or \
             --checkerboard <DIR|glob> (images of a checkerboard; Zhang)"
        )
    })?;
    let files = list_frames(spec)?;
    let (cols, rows_) = args.squares;
    let s = args.square_size;
    let mut views = Vec::new();
    let mut used = Vec::new();
    let mut skipped = Vec::new();
    // every view's fate, in file order, for the error when too few are usable
    let mut list = String::new();
    for f in &files {
        let corners = GreyImage::load(f)
            .map_err(|e| format!("cannot read the image: {e:#}"))
            .and_then(|img| checkerboard::detect(&img, cols, rows_).map_err(|e| e.to_string()));
        match corners {
            Ok(corners) => {
                let plane = (0..cols * rows_)
                    .map(|j| Vector2::new((j % cols) as f64 * s, (j / cols) as f64 * s))
                    .collect();
                views.push(zhang::View {
                    plane,
                    image: corners,
                });
                used.push(f.display().to_string());
                list.push_str(&format!("\n  {}: usable", f.display()));
            }
            Err(reason) => {
                list.push_str(&format!("\n  {}: {reason}", f.display()));
                skipped.push(SkippedView {
                    file: f.display().to_string(),
                    reason,
                });
            }
        }
    }
    if views.len() < 3 {
        bail!(
            "{} usable checkerboard view(s) of {} ({cols}x{rows_} inner corners), need at least 3:{list}",
            views.len(),
            files.len()
        );
    }
    let cal = zhang::calibrate(&views)
        .with_context(|| format!("calibrating from {} checkerboard images", views.len()))?;
    let poses = cal
        .cameras
        .iter()
        .zip(&used)
        .zip(&views)
        .map(|((c, f), v)| ViewPose {
            file: f.clone(),
            r: rows(&c.r),
            t: [c.t.x, c.t.y, c.t.z],
            // through the estimated lens, as the overall RMS is
            rms: zhang::view_rms(c, &cal.distortion, v),
        })
        .collect();
    let mut r = report(
        "zhang",
        &cal.cameras[0],
        cal.rms,
        cols * rows_ * views.len(),
        poses,
    );
    r.distortion = Some(cal.distortion);
    r.distortion_model = ZHANG_MODEL;
    r.skipped = skipped;
    r.warnings.extend(orientation_warning(&views, cols, rows_));
    Ok(r)
}

/// Cells of the capture aid's coverage grid across and down the image.
const COVERAGE_GRID: (usize, usize) = (4, 3);

/// The capture aid of `--camera`: grabs a frame per Enter on standard input, keeps the views
/// where the whole board is found (saved in `--out`), and prints each view's corners and the
/// coverage of the image so far; `q` (or the end of the input) ends it. Returns the directory
/// of the views.
fn capture(args: &Args) -> anyhow::Result<PathBuf> {
    use std::io::BufRead;
    let (Some(config), Some(out)) = (&args.config, &args.out) else {
        bail!("--camera needs --config ARM.toml (its camera) and --out DIR (for the views)");
    };
    let arm = crate::servo::arm::Arm::load(config)?;
    std::fs::create_dir_all(out).with_context(|| format!("cannot create {}", out.display()))?;
    // A rendered camera looks from where the arm is (read without touching the boards).
    let q = if arm.camera.source == crate::config::arm::CameraKind::Render {
        crate::servo::arm::peek_pose(&arm)?
    } else {
        nalgebra::Vector6::zeros()
    };
    let joints = std::sync::Arc::new(std::sync::Mutex::new(q));
    let mut camera = crate::servo::arm::open_camera(&arm, &joints)?;
    let (cols, rows) = args.squares;
    let (gc, gr) = COVERAGE_GRID;
    let mut coverage = Coverage::new(arm.camera.width, arm.camera.height, gc, gr);
    let mut kept = 0usize;
    println!(
        "capture: Enter grabs a view of the {cols}x{rows}-corner board, q then Enter ends and \
         calibrates; aim for every cell of the {gc}x{gr} grid, tilted views among them"
    );
    for line in std::io::stdin().lock().lines() {
        let line = line.context("reading standard input")?;
        match line.trim() {
            "q" | "Q" => break,
            "" => {}
            other => {
                println!("{other:?}: Enter grabs a view, q ends");
                continue;
            }
        }
        let frame = camera.grab().context("grabbing a frame")?;
        match checkerboard::detect(&frame.image, cols, rows) {
            Ok(corners) => {
                kept += 1;
                let path = out.join(format!("view-{kept:02}.png"));
                frame.image.save(&path)?;
                coverage.add(&corners);
                print!(
                    "view {kept}: {} corners, kept as {}; {} of {} cells covered:\n{}",
                    corners.len(),
                    path.display(),
                    coverage.covered(),
                    coverage.cells(),
                    coverage.map()
                );
            }
            Err(e) => println!("frame {}: not kept: {e}", frame.index),
        }
    }
    println!("capture: {kept} view(s) kept in {}", out.display());
    Ok(out.clone())
}

/// A warning when the board's X axis (the C of `--squares CxR`) runs down rather than across
/// the image in most views, the sign of a board given as RxC. A square board cannot tell.
fn orientation_warning(views: &[zhang::View], cols: usize, rows: usize) -> Option<String> {
    if cols == rows {
        return None;
    }
    let down = views.iter().filter(|v| v.x_axis_runs_down(cols)).count();
    (2 * down > views.len()).then(|| {
        format!(
            "the board's X axis ({cols} corners, the first number of --squares) runs down the \
             image in {down} of {} views: --squares counts the corners across the image first; \
             is the board {rows}x{cols}? (the intrinsics do not change, the poses' axes do)",
            views.len()
        )
    })
}

/// Runs `vservo calibrate`.
pub fn run(mut args: Args) -> anyhow::Result<()> {
    if args.camera {
        let out = capture(&args)?;
        args.checkerboard = Some(out.join("view-*.png").to_string_lossy().into_owned());
    }
    let r = calibrate(&args)?;
    if args.json {
        println!("{}", serde_json::to_string_pretty(&r)?);
        return Ok(());
    }
    println!("method {} ({} points)", r.method, r.points);
    println!(
        "fx {:.3}\nfy {:.3}\nu0 {:.3}\nv0 {:.3}\nskew {:.4}",
        r.fx, r.fy, r.u0, r.v0, r.skew
    );
    println!(
        "R{}",
        if r.views.is_empty() {
            ""
        } else {
            " (first view)"
        }
    );
    for row in &r.r {
        println!("  {:9.6} {:9.6} {:9.6}", row[0], row[1], row[2]);
    }
    println!("t {:.6} {:.6} {:.6}", r.t[0], r.t[1], r.t[2]);
    match &r.distortion {
        Some(d) => println!(
            "distortion: {{k1: {:.6}, k2: {:.6}, p1: {:.6}, p2: {:.6}, k3: {:.6}}}",
            d.k1, d.k2, d.p1, d.p2, d.k3
        ),
        None => println!("distortion: {}", r.distortion_model),
    }
    println!("reprojection RMS {:.4} px", r.rms);
    for v in &r.views {
        println!("view {}: RMS {:.4} px", v.file, v.rms);
    }
    for v in &r.skipped {
        println!("skipped {}: {}", v.file, v.reason);
    }
    for w in &r.warnings {
        eprintln!("warning: {w}");
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::vision::calib::{intrinsics, rotation_from_vector};

    #[test]
    fn units_and_grids_parse() {
        assert_eq!(parse_grid("7x7"), Ok((7, 7)));
        assert_eq!(parse_grid("9X6"), Ok((9, 6)));
        assert!(parse_grid("7").is_err() && parse_grid("1x5").is_err());
        assert!((parse_length("2.75cm").unwrap() - 0.0275).abs() < 1e-12);
        assert!((parse_length("27.5mm").unwrap() - 0.0275).abs() < 1e-12);
        assert!((parse_length("0.0275m").unwrap() - 0.0275).abs() < 1e-12);
        assert!(parse_length("-1cm").is_err() && parse_length("abc").is_err());
    }

    #[test]
    fn correspondences_file_round_trip_and_errors() {
        let cam = Camera {
            k: intrinsics(800.0, 810.0, 0.0, 320.0, 240.0),
            r: rotation_from_vector(&Vector3::new(0.1, 0.2, 0.0)),
            t: Vector3::new(0.0, 0.0, 1.0),
        };
        let mut csv = String::from("X,Y,Z,u,v\n");
        for i in 0..20 {
            let p = Vector3::new(
                (i % 4) as f64 * 0.1,
                ((i / 4) % 3) as f64 * 0.1,
                (i % 5) as f64 * 0.07,
            );
            let m = cam.project(&p).unwrap();
            csv.push_str(&format!("{},{},{},{},{}\n", p.x, p.y, p.z, m.x, m.y));
        }
        let dir = tempfile::tempdir().unwrap();
        let f = dir.path().join("points.csv");
        std::fs::write(&f, &csv).unwrap();
        let args = Args {
            correspondences: Some(f.clone()),
            checkerboard: None,
            squares: (7, 7),
            square_size: 0.0275,
            json: true,
            camera: false,
            config: None,
            out: None,
        };
        let r = calibrate(&args).unwrap();
        assert!((r.fx - 800.0).abs() < 1e-3 && (r.fy - 810.0).abs() < 1e-3 && r.rms < 1e-6);
        // the DLT says it models no distortion, in the JSON too
        assert!(r.distortion.is_none() && r.distortion_model.contains("does not model"));
        let json = serde_json::to_string(&r).unwrap();
        assert!(json.contains("\"distortion\":null") && json.contains("does not model"));
        std::fs::write(&f, format!("{csv}1,2,3,oops,5\n")).unwrap();
        let err = format!("{:#}", calibrate(&args).unwrap_err());
        assert!(
            err.contains("points.csv") && err.contains("line 22"),
            "{err}"
        );
    }
}
