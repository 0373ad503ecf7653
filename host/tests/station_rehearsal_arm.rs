//! The rehearsal arm as shipped (`configs/sim-arm.toml`: six simulated boards on the
//! in-process mock bus, a rendered camera): every `vservo servo` command works with no
//! hardware, and a run taught at home servos back there from a pose away from it.

use std::path::{Path, PathBuf};
use std::process::Command;

fn shipped() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../configs/sim-arm.toml")
}

/// Runs `vservo` with its clean-stop records in `state` (not the user's).
fn vservo(state: &Path, args: &[&str]) -> (bool, String) {
    let out = Command::new(env!("CARGO_BIN_EXE_vservo"))
        .env("VSERVO_STATE_DIR", state)
        .args(args)
        .output()
        .expect("vservo runs");
    let text = format!(
        "{}{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    (out.status.success(), text)
}

/// The first JSON value in a command's output (its `--json` report).
fn report(text: &str) -> serde_json::Value {
    let a = text
        .find('{')
        .unwrap_or_else(|| panic!("no JSON report in:\n{text}"));
    serde_json::Deserializer::from_str(&text[a..])
        .into_iter::<serde_json::Value>()
        .next()
        .unwrap_or_else(|| panic!("no JSON report in:\n{text}"))
        .unwrap()
}

/// The shipped configuration with the boards powering up `offset_deg` away from its home
/// pose on each joint (a `port = "mock"` arm starts every command at its home pose).
fn started_away(dir: &Path, offset_deg: [f64; 6]) -> PathBuf {
    started_away_from(&shipped(), dir, offset_deg)
}

/// [`started_away`] for the configuration at `config`.
fn started_away_from(config: &Path, dir: &Path, offset_deg: [f64; 6]) -> PathBuf {
    let mut cfg = vservo::config::ArmConfig::load(config).unwrap();
    for (j, d) in cfg.joints.iter_mut().zip(offset_deg) {
        j.home_offset_deg += d;
    }
    let path = dir.join("away.toml");
    std::fs::write(&path, toml::to_string(&cfg).unwrap()).unwrap();
    path
}

#[test]
fn the_shipped_rehearsal_arm_teaches_jogs_plays_and_servos_back_with_no_hardware() {
    let dir = tempfile::tempdir().unwrap();
    let state = dir.path().join("state");
    let cfg = shipped();
    let cfg = cfg.to_str().unwrap();
    // Teach at home with the suggested corners: the home pose sees the scene.
    let goal = dir.path().join("goal.toml");
    let goal = goal.to_str().unwrap();
    let (ok, text) = vservo(&state, &["servo", "teach", "--config", cfg, "--out", goal]);
    assert!(ok, "teach:\n{text}");
    let g = vservo::config::Goal::load(Path::new(goal)).unwrap();
    assert_eq!(g.features_px.len(), 4, "{text}");
    // A jog and a path run to their ends on the simulated boards.
    let (ok, text) = vservo(
        &state,
        &[
            "servo", "jog", "--config", cfg, "--joint", "1", "--value", "3", "--by", "--json",
        ],
    );
    assert!(ok, "jog:\n{text}");
    assert_eq!(report(&text)["end"]["kind"], "finished", "{text}");
    let home: Vec<f64> = g.joints_deg.clone();
    let mut away = home.clone();
    away[0] += 2.0;
    let line = |t: f64, q: &[f64]| {
        let q: Vec<String> = q.iter().map(|x| format!("{x:.6}")).collect();
        format!("{t} {}\n", q.join(" "))
    };
    let path = dir.path().join("path.txt");
    std::fs::write(&path, line(0.0, &home) + &line(1.0, &away)).unwrap();
    let (ok, text) = vservo(
        &state,
        &[
            "servo",
            "play",
            "--config",
            cfg,
            path.to_str().unwrap(),
            "--json",
        ],
    );
    assert!(ok, "play:\n{text}");
    assert_eq!(report(&text)["end"]["kind"], "finished", "{text}");
    // From 3 deg of waist and -2 deg of wrist bend away, the run servos back to the goal.
    let away_cfg = started_away(dir.path(), [3.0, 0.0, 0.0, 0.0, -2.0, 0.0]);
    let log = dir.path().join("run.csv");
    let r = servos_back(&state, &away_cfg, Path::new(goal), &log);
    assert_eq!(r["joints_stopped"], true, "{r}");
}

/// Runs `servo run` from the arm of `config` to `goal` (at most 40 s) and checks that it came
/// back: settled, or (on a loaded machine, where the real-time loop misses deadlines and the
/// error crosses the 2 px band now and then) at the goal when the duration ran out, the
/// criterion of the live-loop tests (servo_live.rs). The run log goes to `log` (not the
/// working directory's default). Returns the run's report.
fn servos_back(state: &Path, config: &Path, goal: &Path, log: &Path) -> serde_json::Value {
    let args = [
        "servo",
        "run",
        "--config",
        config.to_str().unwrap(),
        "--goal",
        goal.to_str().unwrap(),
        "--duration",
        "40",
        "--log",
        log.to_str().unwrap(),
        "--json",
    ];
    let (ok, text) = vservo(state, &args);
    println!("{text}");
    assert!(ok, "run:\n{text}");
    let r = report(&text);
    let end = r["end"]["kind"].as_str().unwrap();
    assert!(end == "settled" || end == "duration", "{text}");
    assert!(r["initial_error_px"].as_f64().unwrap() > 20.0, "{text}");
    assert!(r["final_error_px"].as_f64().unwrap() < 2.0, "{text}");
    r
}

/// The rehearsal arm seen through a distorting lens, its calibration in an intrinsics file
/// (k1 = -0.12, k2 = 0.05, small tangential terms): the rendered camera bends the rays as the
/// file says, the goal keeps raw pixels, and the loop undistorts them and the tracked features
/// for the controller, which servos back to the goal: the whole path from the configured
/// calibration to the run works (what undistortion changes is measured in sim_chain).
#[test]
fn through_a_calibrated_distorting_lens_the_rehearsal_arm_servos_back() {
    let dir = tempfile::tempdir().unwrap();
    let state = dir.path().join("state");
    let mut cfg = vservo::config::ArmConfig::load(&shipped()).unwrap();
    let k = cfg.camera.intrinsics().unwrap().intrinsics;
    let json = format!(
        "{{\"method\":\"zhang\",\"fx\":{},\"fy\":{},\"u0\":{},\"v0\":{},\"skew\":0.0,\
         \"r\":[[1,0,0],[0,1,0],[0,0,1]],\"t\":[0,0,1],\
         \"distortion\":{{\"k1\":-0.12,\"k2\":0.05,\"p1\":0.001,\"p2\":-0.0008,\"k3\":0.0}},\
         \"rms\":0.05,\"points\":196}}",
        k.fx, k.fy, k.u0, k.v0
    );
    std::fs::write(dir.path().join("camera.json"), json).unwrap();
    cfg.camera.intrinsics_file = Some(dir.path().join("camera.json"));
    (
        cfg.camera.fx,
        cfg.camera.fy,
        cfg.camera.u0,
        cfg.camera.v0,
        cfg.camera.skew,
    ) = (None, None, None, None, None);
    let home = dir.path().join("lens.toml");
    std::fs::write(&home, toml::to_string(&cfg).unwrap()).unwrap();
    let goal = dir.path().join("goal.toml");
    let (ok, text) = vservo(
        &state,
        &[
            "servo",
            "teach",
            "--config",
            home.to_str().unwrap(),
            "--out",
            goal.to_str().unwrap(),
        ],
    );
    assert!(ok && text.contains("raw image pixels"), "teach:\n{text}");
    let away = started_away_from(&home, dir.path(), [3.0, 0.0, 0.0, 0.0, -2.0, 0.0]);
    servos_back(&state, &away, &goal, &dir.path().join("run.csv"));
}
