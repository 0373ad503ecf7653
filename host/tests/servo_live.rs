//! `vservo servo` end to end against six simulated v2 boards (the firmware's board core) served
//! over TCP in real time, with the rendered camera driven by the joint angles read back from
//! the boards: teach at the home pose, jog away, servo back. The boards' state is checked from
//! the bus side: every joint stopped at the end.

use std::io::Write;
use std::net::TcpListener;
use std::path::Path;
use std::process::Command;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::Duration;

use vservo::bus::mock::serve_stream;
use vservo::bus::MockBus;
use vservo::robot::Robot;
use vservo::sim::world::{default_tool_to_camera, World};
use vservo::sim::Scenario;

/// A mock bus served on a local TCP port until dropped.
struct Served {
    bus: MockBus,
    addr: String,
    stop: Arc<AtomicBool>,
    thread: Option<std::thread::JoinHandle<()>>,
}

impl Served {
    fn start() -> Served {
        let bus = MockBus::v2(6, 1_000_000);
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
            addr,
            stop,
            thread: Some(thread),
        }
    }

    fn duties(&self) -> Vec<i16> {
        (1..=6).map(|a| self.bus.joint(a).unwrap().duty()).collect()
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

/// The arm configuration of the six simulated boards: the PUMA's gears, the boards' motors
/// (4096-count encoders, 40 V bridges: `joint_fw::MotorParams::default()`), the home pose at
/// the scenario's taught pose, the rendered camera looking at the scenario's target.
fn write_config(dir: &Path, port: &str, world: &World, s: &Scenario) -> std::path::PathBuf {
    let robot = Robot::puma560();
    let gears = robot.gears();
    let limits = robot.joint_limits();
    let mut t = format!("[bus]\nport = \"{port}\"\nbaud = 1000000\nprotocol = \"v2\"\n\n");
    for i in 0..6 {
        t += &format!(
            "[[joint]]\nname = \"j{}\"\naddress = {}\ncounts_per_rev = 4096\ngear_ratio = {}\n\
             sign = {}\nlimits_deg = [{}, {}]\nmax_velocity_deg_s = 60.0\n\
             volts_per_duty = 0.040\nhome_offset_deg = {}\n\n",
            i + 1,
            i + 1,
            gears[i].abs(),
            if gears[i] < 0.0 { -1 } else { 1 },
            limits[i].0.to_degrees(),
            limits[i].1.to_degrees(),
            world.q_desired[i].to_degrees(),
        );
    }
    let k = world.camera.intrinsics;
    t += &format!(
        "[camera]\nsource = \"render\"\nscene = \"{}\"\nwidth = {}\nheight = {}\nrate_hz = 30.0\n\
         fx = {}\nfy = {}\nu0 = {}\nv0 = {}\n\n",
        s.name, k.width, k.height, k.fx, k.fy, k.u0, k.v0
    );
    let tc = default_tool_to_camera();
    let (r, p, y) = tc.rotation.euler_angles();
    let tr = tc.translation.vector * 100.0;
    t += &format!(
        "[tool_to_camera]\ntranslation_cm = [{}, {}, {}]\nrotation_deg = [{}, {}, {}]\n\n",
        tr.x,
        tr.y,
        tr.z,
        r.to_degrees(),
        p.to_degrees(),
        y.to_degrees()
    );
    t += &format!(
        "[controller]\nkind = \"proportional\"\nrate_hz = 100.0\ndesired_depth_cm = {}\n\n\
         [safety]\nwatchdog_ms = 100\n",
        s.desired_depth_cm
    );
    let path = dir.join("arm.toml");
    std::fs::File::create(&path)
        .unwrap()
        .write_all(t.as_bytes())
        .unwrap();
    path
}

fn vservo(args: &[&str]) -> (bool, String) {
    let out = Command::new(env!("CARGO_BIN_EXE_vservo"))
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
    let s = Scenario::load("planar-translation").unwrap();
    let robot = Robot::puma560();
    let world = World::new(&s, &robot).unwrap();
    let served = Served::start();
    let dir = tempfile::tempdir().unwrap();
    let cfg = write_config(dir.path(), &served.addr, &world, &s);
    let cfg = cfg.to_str().unwrap();
    let goal = dir.path().join("goal.toml");
    let goal = goal.to_str().unwrap();
    // Teach at the home pose (read back from the boards), with the target points as features.
    let mut args = vec!["servo", "teach", "--config", cfg, "--out", goal];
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
    assert!(
        served.duties().iter().all(|d| *d == 0),
        "{:?}",
        served.duties()
    );
}
