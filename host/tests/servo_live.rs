//! `vservo servo` end to end against six simulated boards (the firmware's board core, v2 or in
//! legacy mode) served over TCP in real time, with the rendered camera driven by the joint
//! angles read back from the boards: teach at the home pose, jog away, servo back. The boards'
//! state is checked from the bus side: every joint stopped at the end.

use std::io::Write;
use std::net::TcpListener;
use std::path::Path;
use std::process::Command;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::Duration;

use vservo::bus::mock::serve_stream;
use vservo::bus::MockBus;
use vservo::config::Protocol;
use vservo::robot::Robot;
use vservo::scenario::world::World;
use vservo::scenario::Scenario;

/// The tests here run in real time; one at a time, so they do not starve each other's loops.
static REAL_TIME: std::sync::Mutex<()> = std::sync::Mutex::new(());

fn serial() -> std::sync::MutexGuard<'static, ()> {
    REAL_TIME.lock().unwrap_or_else(|e| e.into_inner())
}

/// A mock bus served on a local TCP port until dropped.
struct Served {
    bus: MockBus,
    protocol: Protocol,
    addr: String,
    stop: Arc<AtomicBool>,
    thread: Option<std::thread::JoinHandle<()>>,
}

impl Served {
    /// Six v2 boards at 1 Mbaud.
    fn start() -> Served {
        Served::serve(MockBus::v2(6, 1_000_000), Protocol::V2)
    }

    /// Six boards in legacy mode (the PIC byte protocol) at the PIC boards' 115200 baud.
    fn start_legacy() -> Served {
        Served::serve(MockBus::legacy(6, 115_200), Protocol::Legacy)
    }

    fn serve(bus: MockBus, protocol: Protocol) -> Served {
        let listener = TcpListener::bind("127.0.0.1:0").unwrap();
        listener.set_nonblocking(true).unwrap();
        let addr = format!("tcp://{}", listener.local_addr().unwrap());
        let stop = Arc::new(AtomicBool::new(false));
        let (b, s) = (bus.clone(), stop.clone());
        let thread = std::thread::spawn(move || {
            while !s.load(Ordering::Relaxed) {
                match listener.accept() {
                    Ok((mut stream, _)) => {
                        stream.set_nonblocking(false).unwrap();
                        stream.set_nodelay(true).unwrap();
                        let _ = serve_stream(&b, &mut stream, &s);
                    }
                    Err(_) => {
                        std::thread::sleep(Duration::from_millis(5));
                        b.advance_to(b.now() + Duration::from_millis(5));
                    }
                }
            }
        });
        Served {
            bus,
            protocol,
            addr,
            stop,
            thread: Some(thread),
        }
    }

    fn duties(&self) -> Vec<i16> {
        (1..=6).map(|a| self.bus.joint(a).unwrap().duty()).collect()
    }

    /// Every board's applied duty is 0 (read on the boards, not from the host's report).
    fn assert_stopped(&self) {
        let d = self.duties();
        assert!(d.iter().all(|d| *d == 0), "duties {d:?}");
    }
}

impl Drop for Served {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

/// The arm configuration of the six simulated boards (`sim::hil::simulated_arm`), written
/// into `dir`.
fn write_config(dir: &Path, served: &Served, world: &World, s: &Scenario) -> std::path::PathBuf {
    let baud = served.bus.baud();
    let rate_hz = match served.protocol {
        // 200 Hz: a v2 sync cycle at 1 Mbaud is 0.8 ms.
        Protocol::V2 => 200.0,
        // The reference's rate: a legacy cycle is 42 bytes, 3.6 ms at 115200 baud.
        Protocol::Legacy => 100.0,
    };
    let (cfg, w) =
        vservo::sim::hil::simulated_arm(&served.addr, baud, &s.name, served.protocol, rate_hz)
            .unwrap();
    assert_eq!(w.q_desired, world.q_desired);
    let path = dir.join("arm.toml");
    std::fs::File::create(&path)
        .unwrap()
        .write_all(toml::to_string(&cfg).unwrap().as_bytes())
        .unwrap();
    path
}

/// Where the runs of these tests record their clean stops (`servo::faults::StopLedger`): a
/// directory of this test process, not the user's.
fn state_dir() -> &'static Path {
    static DIR: std::sync::OnceLock<tempfile::TempDir> = std::sync::OnceLock::new();
    DIR.get_or_init(|| tempfile::tempdir().unwrap()).path()
}

fn vservo(args: &[&str]) -> (bool, String) {
    let out = Command::new(env!("CARGO_BIN_EXE_vservo"))
        .env("VSERVO_STATE_DIR", state_dir())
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

#[test]
fn teach_records_the_goal_over_the_bus_and_bad_requests_move_nothing() {
    let _one_at_a_time = serial();
    let served = Served::start();
    let dir = tempfile::tempdir().unwrap();
    let (cfg, goal, world) = teach(&served, dir.path());
    let (cfg, goal) = (cfg.as_str(), goal.as_str());
    let g = vservo::config::Goal::load(Path::new(goal)).unwrap();
    assert_eq!(g.features_px.len(), 4);
    for (got, want) in g.joints_deg.iter().zip(world.q_desired.iter()) {
        assert!((got - want.to_degrees()).abs() < 0.05, "{:?}", g.joints_deg);
    }
    let img = vservo::vision::GreyImage::load(&g.image_path(Path::new(goal))).unwrap();
    assert_eq!((img.width(), img.height()), (640, 480));
    // The rendered view has texture where the features are (not a blank frame).
    let p = world.desired_px[0];
    let w = img.crop(p.x as isize - 12, p.y as isize - 12, 25, 25);
    let m = w.mean();
    let var = w.data().iter().map(|x| (x - m) * (x - m)).sum::<f32>() / 625.0;
    assert!(var > 1e-4, "blank window at feature 0: variance {var}");
    // A jog outside the joint's limits is refused before anything moves.
    let (ok, text) = vservo(&[
        "servo", "jog", "--config", cfg, "--joint", "2", "--value", "400",
    ]);
    assert!(!ok && text.contains("outside its limits"), "{text}");
    let (ok, text) = vservo(&[
        "servo", "jog", "--config", cfg, "--joint", "7", "--value", "1",
    ]);
    assert!(!ok && text.contains("--joint must be 1..=6"), "{text}");
    // A missing goal is an error naming the file.
    let (ok, text) = vservo(&[
        "servo",
        "run",
        "--config",
        cfg,
        "--goal",
        "/nonexistent/goal.toml",
    ]);
    assert!(!ok && text.contains("/nonexistent/goal.toml"), "{text}");
    served.assert_stopped();
}

#[test]
fn teach_jog_away_and_servo_back_over_the_bus() {
    let _one_at_a_time = serial();
    teach_jog_and_servo_back(&Served::start());
}

#[test]
fn the_same_loop_servos_back_on_legacy_boards() {
    let _one_at_a_time = serial();
    teach_jog_and_servo_back(&Served::start_legacy());
}

fn teach_jog_and_servo_back(served: &Served) {
    let dir = tempfile::tempdir().unwrap();
    let (cfg, goal, _) = teach(served, dir.path());
    let (cfg, goal) = (cfg.as_str(), goal.as_str());
    for (j, by) in [("1", "2.0"), ("5", "-2.0")] {
        jog_in_real_time(served, cfg, j, by);
    }
    let log = dir.path().join("run.csv");
    let (ok, text) = vservo(&[
        "servo",
        "run",
        "--config",
        cfg,
        "--goal",
        goal,
        "--duration",
        "40",
        "--log",
        log.to_str().unwrap(),
        "--json",
    ]);
    assert!(ok, "run failed:\n{text}");
    // The loop's figures (rate, jitter, latency), for `-- --nocapture`.
    println!("{text}");
    let r = report(&text);
    // Settled, or (on a loaded machine, where a real-time loop misses deadlines and the error
    // keeps crossing the 2 px band now and then) at the goal when the duration ran out.
    let end = r["end"]["kind"].as_str().unwrap();
    assert!(end == "settled" || end == "duration", "{text}");
    assert!(r["initial_error_px"].as_f64().unwrap() > 20.0, "{text}");
    assert!(r["final_error_px"].as_f64().unwrap() < 2.0, "{text}");
    assert_eq!(r["joints_stopped"], true);
    served.assert_stopped();
    let lines = std::fs::read_to_string(&log).unwrap().lines().count() as u64;
    assert!(
        lines > r["ticks"].as_u64().unwrap() / 2,
        "{lines} log lines"
    );
}

/// Teaches at the home pose (read back from the boards), with the scenario's target points as
/// the features; returns (config, goal, world).
fn teach(served: &Served, dir: &Path) -> (String, String, World) {
    let s = Scenario::load("planar-translation").unwrap();
    let world = World::new(&s, &Robot::puma560()).unwrap();
    let cfg = write_config(dir, served, &world, &s);
    let cfg = cfg.to_str().unwrap().to_string();
    let goal = dir.join("goal.toml").to_str().unwrap().to_string();
    let mut args = vec!["servo", "teach", "--config", &cfg, "--out", &goal];
    let feats: Vec<String> = world
        .desired_px
        .iter()
        .take(4)
        .map(|p| format!("{:.2},{:.2}", p.x, p.y))
        .collect();
    for f in &feats {
        args.extend(["--feature", f.as_str()]);
    }
    let (ok, text) = vservo(&args);
    assert!(ok, "teach failed:\n{text}");
    (cfg, goal, world)
}

/// Teaches at home and jogs joint 1 away, so a run has somewhere to go; returns (config, goal).
fn taught_and_offset(served: &Served, dir: &Path) -> (String, String) {
    let (cfg, goal, _) = teach(served, dir);
    jog_in_real_time(served, &cfg, "1", "3");
    (cfg, goal)
}

/// Jogs `joint` by `by` deg, and checks that it ended with every joint stopped.
///
/// The joint PID's gains are made for the loop's rate. Where the machine is starved and the
/// loop runs at a fraction of that rate (CI has seen 45 Hz of the 100 Hz asked, each duty
/// held twice as long), the PID swings until the velocity limit or the missed-deadline limit
/// stops the arm: a right stop, which says nothing of the jog. Only such a stop, with every
/// joint stopped and the loop below 3/4 of its rate, is tried again (at most twice, clearing
/// the fault the stop latched); any other failure fails at once.
fn jog_in_real_time(served: &Served, cfg: &str, joint: &str, by: &str) {
    for attempt in 0..3 {
        let mut args = vec![
            "servo", "jog", "--config", cfg, "--joint", joint, "--value", by, "--by",
        ];
        if attempt > 0 {
            args.push("--clear-faults");
        }
        let (ok, text) = vservo(&args);
        served.assert_stopped();
        if ok {
            return;
        }
        let safety_stop = text.contains("VelocityLimit") || text.contains("MissedDeadlines");
        let starved = loop_rate(&text).is_some_and(|(got, asked)| got < 0.75 * asked);
        assert!(
            safety_stop && starved && attempt < 2,
            "jog {joint} failed:\n{text}"
        );
        eprintln!("jog {joint}: a starved loop stopped safely; once more\n{text}");
    }
}

/// The loop's rate and the rate asked (Hz), from the report's `control` line ("66 ticks in
/// 0.67 s (99 Hz; asked 100 Hz)").
fn loop_rate(text: &str) -> Option<(f64, f64)> {
    let line = text.lines().find(|l| l.starts_with("control"))?;
    let inner = line.split_once('(')?.1.split_once(')')?.0;
    let (got, asked) = inner.split_once("; asked ")?;
    let hz = |s: &str| s.trim().strip_suffix(" Hz")?.parse::<f64>().ok();
    Some((hz(got)?, hz(asked)?))
}

/// Starts `vservo servo run` (with `extra` arguments) and waits until it is servoing (a
/// board's duty is non-zero).
fn start_run(
    served: &Served,
    cfg: &str,
    goal: &str,
    log: &Path,
    extra: &[&str],
) -> std::process::Child {
    let child = Command::new(env!("CARGO_BIN_EXE_vservo"))
        .env("VSERVO_STATE_DIR", state_dir())
        .args([
            "servo",
            "run",
            "--config",
            cfg,
            "--goal",
            goal,
            "--duration",
            "30",
        ])
        .args(["--log", log.to_str().unwrap()])
        .args(extra)
        .stdin(std::process::Stdio::null())
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    let t0 = std::time::Instant::now();
    while served.duties().iter().all(|d| *d == 0) {
        assert!(
            t0.elapsed() < Duration::from_secs(20),
            "the run never drove a joint"
        );
        std::thread::sleep(Duration::from_millis(5));
    }
    child
}

/// The `--json` report in a run's output.
fn report(text: &str) -> serde_json::Value {
    // The first JSON value from the first brace (an error line after it may hold braces too).
    let a = text
        .find('{')
        .unwrap_or_else(|| panic!("no JSON report in:\n{text}"));
    serde_json::Deserializer::from_str(&text[a..])
        .into_iter::<serde_json::Value>()
        .next()
        .unwrap_or_else(|| panic!("no JSON report in:\n{text}"))
        .unwrap()
}

fn finish(child: std::process::Child) -> (bool, String) {
    let out = child.wait_with_output().unwrap();
    (
        out.status.success(),
        format!(
            "{}{}",
            String::from_utf8_lossy(&out.stdout),
            String::from_utf8_lossy(&out.stderr)
        ),
    )
}

#[test]
fn ctrl_c_a_killed_host_and_a_silent_board_each_stop_every_joint() {
    let _one_at_a_time = serial();
    let served = Served::start();
    let dir = tempfile::tempdir().unwrap();
    let (cfg, goal) = taught_and_offset(&served, dir.path());
    let log = dir.path().join("run.csv");

    // Ctrl-C: an operator stop, every joint commanded to 0, the log kept.
    let child = start_run(&served, &cfg, &goal, &log, &[]);
    std::thread::sleep(Duration::from_millis(200));
    let killed = Command::new("kill")
        .args(["-INT", &child.id().to_string()])
        .status()
        .unwrap();
    assert!(killed.success());
    let (ok, text) = finish(child);
    assert!(!ok && text.contains("operator"), "{text}");
    served.assert_stopped();
    assert!(std::fs::read_to_string(&log).unwrap().lines().count() > 5);

    // The operator stop latched an emergency stop: the next run clears it only when told.
    let (ok, text) = vservo(&[
        "servo", "jog", "--config", &cfg, "--joint", "1", "--value", "1", "--by",
    ]);
    assert!(!ok && text.contains("estop latched"), "{text}");

    // A killed host: the boards' watchdogs (100 ms) stop the joints.
    let mut child = start_run(&served, &cfg, &goal, &log, &["--clear-faults"]);
    std::thread::sleep(Duration::from_millis(200));
    child.kill().unwrap();
    let _ = child.wait();
    std::thread::sleep(Duration::from_millis(300));
    served.assert_stopped();
    // The watchdog latch of a host that died mid-motion is not the one a clean stop leaves:
    // the next start names it and moves nothing.
    let (ok, text) = vservo(&[
        "servo", "jog", "--config", &cfg, "--joint", "1", "--value", "1", "--by",
    ]);
    assert!(
        !ok && text.contains("board 1 (joint 1 waist): watchdog latched (not left by a clean stop"),
        "{text}"
    );
    served.assert_stopped();

    // A board falling silent: the loop stops every joint.
    let child = start_run(&served, &cfg, &goal, &log, &["--clear-faults"]);
    std::thread::sleep(Duration::from_millis(200));
    served.bus.set_silent(3, true);
    let (ok, text) = finish(child);
    assert!(!ok && text.contains("board-silent"), "{text}");
    served.bus.set_silent(3, false);
    served.assert_stopped();
}

/// Teaches, jogs away and runs back with the rehearsal `flag` (`--occlude`, `--stall`) at
/// 0.5 s into the run; the arm configuration's and run log's paths, whether the run
/// succeeded, and its output.
fn rehearsed_run(
    served: &Served,
    dir: &Path,
    flag: &str,
) -> (String, std::path::PathBuf, bool, String) {
    let (cfg, goal) = taught_and_offset(served, dir);
    let log = dir.join("run.csv");
    let (ok, text) = vservo(&[
        "servo",
        "run",
        "--config",
        &cfg,
        "--goal",
        &goal,
        "--duration",
        "30",
        "--log",
        log.to_str().unwrap(),
        flag,
        "0.5",
        "--json",
    ]);
    (cfg, log, ok, text)
}

#[test]
fn a_covered_lens_ends_the_run_in_a_hold_and_then_every_joint_stopped() {
    let _one_at_a_time = serial();
    let served = Served::start();
    let dir = tempfile::tempdir().unwrap();
    // Covered 0.5 s into the run, while the arm is still moving back.
    let (_, log, ok, text) = rehearsed_run(&served, dir.path(), "--occlude");
    assert!(!ok, "a run that lost its view must fail:\n{text}");
    let r = report(&text);
    assert_eq!(r["end"]["kind"], "features-lost", "{text}");
    assert_eq!(r["joints_stopped"], true);
    // Lost after the cover went on (the window and `lost_at_s` are on one clock, so however
    // long the start-up acquisition took, no frame before 0.5 s is dark), within a few frame
    // periods of it, and the run ended soon after (the hold, then the stop).
    let lost = r["lost_at_s"].as_f64().expect("lost_at_s");
    let end = r["t_end"].as_f64().unwrap();
    println!("covered at 0.5 s: lost at {lost:.3} s, every joint stopped at {end:.3} s");
    assert!(
        (0.5..1.5).contains(&lost) && end - lost < 2.0,
        "lost at {lost} s, ended at {end} s"
    );
    served.assert_stopped();
    // The run log keeps the ticks up to the stop, the lost features among them.
    let text = std::fs::read_to_string(&log).unwrap();
    let header = text.lines().next().unwrap();
    assert!(
        text.lines().count() > 50,
        "{} log lines",
        text.lines().count()
    );
    let c = header.split(',').position(|c| c == "lost0").expect(header);
    assert!(
        text.lines()
            .skip(1)
            .any(|l| l.split(',').nth(c) == Some("1")),
        "no tick logged with feature 0 lost"
    );
}

/// The bench configuration runs as shipped on its in-process mock board (`port = "mock"`,
/// counting as the configured encoder, on the wall clock): a jog reaches its target and ends
/// with the joint stopped.
#[test]
fn the_bench_configuration_jogs_its_mock_board_to_the_target() {
    let _rt = serial();
    let cfg = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../configs/bench-one-motor.toml"
    );
    for value in ["-10", "3"] {
        let (ok, out) = vservo(&[
            "servo", "jog", "--config", cfg, "--joint", "1", "--value", value, "--by", "--json",
        ]);
        assert!(ok, "jog by {value}:\n{out}");
        let r = report(&out);
        assert_eq!(r["end"]["kind"], "finished", "{r}");
        assert_eq!(r["joints_stopped"], true, "{r}");
    }
}

/// Latched faults are the operator's to clear: after `vservo bus estop` a run is refused,
/// naming every board and its fault, before anything moves; with `--clear-faults` it runs and
/// says what it cleared. The watchdog latch a clean stop leaves (every jog's end here) blocks
/// nothing.
#[test]
fn an_estop_latched_on_the_boards_refuses_the_run_until_cleared() {
    let _one_at_a_time = serial();
    let served = Served::start();
    let dir = tempfile::tempdir().unwrap();
    let (cfg, goal) = taught_and_offset(&served, dir.path());
    let baud = served.bus.baud().to_string();
    let bus = |cmd: &[&str]| {
        let mut args = vec!["bus", "--port", &served.addr, "--baud", &baud];
        args.extend(cmd);
        vservo(&args)
    };
    let (ok, text) = bus(&["estop"]);
    assert!(ok, "{text}");
    let log = dir.path().join("run.csv");
    let log = log.to_str().unwrap();
    let run = |extra: &[&str]| {
        let mut args = vec![
            "servo",
            "run",
            "--config",
            &cfg,
            "--goal",
            &goal,
            "--duration",
            "1",
            "--log",
            log,
        ];
        args.extend(extra);
        vservo(&args)
    };
    let (ok, text) = run(&[]);
    assert!(!ok, "{text}");
    for (b, name) in (1..=6).zip([
        "waist",
        "shoulder",
        "elbow",
        "wrist-roll",
        "wrist-bend",
        "flange",
    ]) {
        assert!(
            text.contains(&format!("board {b} (joint {b} {name}): estop latched")),
            "{text}"
        );
    }
    assert!(
        text.contains("--clear-faults") && text.contains("clear --all"),
        "{text}"
    );
    assert!(!Path::new(log).exists(), "the refused run started a log");
    served.assert_stopped();
    let (ok, text) = run(&["--clear-faults"]);
    assert!(ok, "{text}");
    for b in 1..=6 {
        assert!(text.contains(&format!("board {b} (joint {b}")), "{text}");
    }
    assert!(cleared_estop(&text), "{text}");
    served.assert_stopped();
    // `bus clear --all` clears every board and says what each had.
    let (ok, text) = bus(&["estop"]);
    assert!(ok, "{text}");
    let (ok, text) = bus(&["clear", "--all"]);
    assert!(ok, "{text}");
    for b in 1..=6 {
        let line = text
            .lines()
            .find(|l| l.starts_with(&format!("link {b}: cleared ")));
        assert!(line.is_some_and(cleared_estop), "{text}");
    }
    let (ok, text) = vservo(&[
        "servo", "jog", "--config", &cfg, "--joint", "1", "--value", "-1", "--by",
    ]);
    assert!(ok, "{text}");
    assert!(!cleared_estop(&text), "{text}");
}

/// Whether a line of `text` says an e-stop latch was cleared ("cleared watchdog,estop").
fn cleared_estop(text: &str) -> bool {
    text.lines().any(|l| {
        l.split_once("cleared ")
            .is_some_and(|(_, names)| names.split([',', ';', ' ']).any(|n| n == "estop"))
    })
}

/// A camera that stops delivering 0.5 s into the run: the loop never acts on the last frame
/// once it is older than the frame-age limit; it holds, and when no frame has come for the
/// hold it stops every joint (`camera-stalled`).
#[test]
fn a_stalled_camera_ends_the_run_in_a_hold_then_every_joint_stopped() {
    let _one_at_a_time = serial();
    let served = Served::start();
    let dir = tempfile::tempdir().unwrap();
    let (cfg, log, ok, text) = rehearsed_run(&served, dir.path(), "--stall");
    assert!(!ok, "a run whose camera stalled must fail:\n{text}");
    let r = report(&text);
    assert_eq!(r["end"]["kind"], "camera-stalled", "{text}");
    assert_eq!(r["joints_stopped"], true);
    let end = r["t_end"].as_f64().unwrap();
    let age = r["end"]["age_s"].as_f64().unwrap();
    println!("stalled at 0.5 s: stopped at {end:.3} s, the last frame {age:.3} s old");
    // No frame exposed after the stall began was used, and the stop came the 1 s hold after
    // the last frame turned stale (the configuration's frame-age limit): its age at the stop is
    // that limit, 1 s, and a tick or two. (On a loaded machine the last frame used may be
    // older than 0.5 s.)
    let arm = vservo::config::ArmConfig::load(Path::new(&cfg)).unwrap();
    let limit = arm.safety.frame_age_limit_s(arm.camera.rate_hz);
    let last_frame = end - age;
    assert!(
        last_frame < 0.5 + 0.04,
        "a frame exposed at {last_frame} s was used"
    );
    assert!(
        (limit + 1.0..limit + 1.2).contains(&age),
        "the last frame {age} s old at the stop"
    );
    assert!(end < 0.5 + limit + 1.5, "ended at {end} s");
    served.assert_stopped();
    // The ticks after the frame went stale are logged as holding.
    let text = std::fs::read_to_string(&log).unwrap();
    let header = text.lines().next().unwrap();
    let c = header
        .split(',')
        .position(|c| c == "holding")
        .expect(header);
    let held = text
        .lines()
        .skip(1)
        .filter(|l| l.split(',').nth(c) == Some("1"))
        .count();
    assert!(held > 50, "{held} holding ticks logged");
}
