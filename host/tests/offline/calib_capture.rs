//! The capture aid, `vservo calibrate --camera`: frames of a lab's calibration set (see
//! `calib_boards`) replayed as the configured camera, one grabbed per Enter; each view's
//! corners and the image's coverage are shown, the views kept, and `q` calibrates from them.

use crate::calib_boards::*;
use std::io::Write;
use std::process::{Command, Stdio};

#[test]
fn the_capture_aid_grabs_shows_coverage_and_calibrates_from_the_kept_views() {
    let dir = tempfile::tempdir().unwrap();
    let frames = dir.path().join("frames");
    std::fs::create_dir_all(&frames).unwrap();
    let poses = poses();
    for (i, p) in poses.iter().take(8).enumerate() {
        let img = render_view(p, &lab_lens(), 0.8, 2.0, 300 + i as u64);
        img.save(&frames.join(format!("f{i:02}.png"))).unwrap();
    }
    // A blank frame among them: grabbed, not kept.
    vservo::vision::GreyImage::new(640, 480, 0.5)
        .save(&frames.join("f08.png"))
        .unwrap();
    let bench = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../configs/bench-one-motor.toml"
    );
    let text = std::fs::read_to_string(bench).unwrap();
    let from = "frames = \"frames\"";
    assert!(text.contains(from));
    let cfg = dir.path().join("arm.toml");
    std::fs::write(
        &cfg,
        text.replace(from, &format!("frames = {:?}", frames.to_str().unwrap()))
            .replace("loop = true", "loop = false"),
    )
    .unwrap();
    let out = dir.path().join("views");
    let mut child = Command::new(env!("CARGO_BIN_EXE_vservo"))
        .args(["calibrate", "--camera", "--config"])
        .arg(&cfg)
        .arg("--out")
        .arg(&out)
        .args([
            "--squares",
            &format!("{COLS}x{ROWS}"),
            "--square-size",
            "27.5mm",
        ])
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    // nine grabs, a stray key, then q
    child
        .stdin
        .take()
        .unwrap()
        .write_all(b"\n\n\n\n\n\n\n\n\nx\nq\n")
        .unwrap();
    let o = child.wait_with_output().unwrap();
    let text = format!(
        "{}{}",
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    );
    println!("{text}");
    assert!(o.status.success(), "{text}");
    let n = COLS * ROWS;
    for k in 1..=8 {
        assert!(
            text.contains(&format!("view {k}: {n} corners")),
            "view {k}:\n{text}"
        );
    }
    assert!(text.contains("not kept"), "the blank frame:\n{text}");
    assert!(text.contains("\"x\": Enter grabs a view, q ends"), "{text}");
    assert!(text.contains("capture: 8 view(s) kept"), "{text}");
    assert!(text.contains("cells covered"), "{text}");
    let saved = std::fs::read_dir(&out).unwrap().count();
    assert_eq!(saved, 8);
    // the calibration from the kept views: the lab set's camera (f = 800 px) and its lens
    assert!(text.contains("method zhang"), "{text}");
    let fx: f64 = text
        .lines()
        .find_map(|l| l.strip_prefix("fx "))
        .unwrap()
        .trim()
        .parse()
        .unwrap();
    assert!((fx - camera().fx).abs() < 0.01 * camera().fx, "fx {fx}");
    assert!(text.contains("distortion: {k1: -0.1"), "{text}");
    // each view's RMS is through the estimated lens, as the overall one is
    let view_rms: Vec<f64> = text
        .lines()
        .filter(|l| l.starts_with("view /") || l.starts_with("view C:"))
        .filter_map(|l| l.rsplit_once("RMS ")?.1.strip_suffix(" px")?.parse().ok())
        .collect();
    assert_eq!(view_rms.len(), 8, "{text}");
    assert!(view_rms.iter().all(|r| *r < 0.5), "{view_rms:?}");
}
