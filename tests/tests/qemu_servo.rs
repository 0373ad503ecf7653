//! Hardware in the loop: six QEMU boards running the real firmware (their simulated motors
//! turning), the host's real bus code over TCP, the simulator's camera rendering the view from
//! the joint angles read back from the boards, and `vservo servo` teaching at home, jogging away
//! and servoing back. At the end every board reports duty 0 (read from the boards themselves).

use std::io::{Read, Write};
use std::net::TcpListener;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

use clap::Parser;
use joint_fw::Settings;
use system_tests::hub::Hub;
use system_tests::qemu::{assert_running, QemuBus};
use vservo::config::Protocol;

const N: u8 = 6;
/// Sync slot under QEMU (see `qemu_bus.rs`): replies go through the hub, six emulators share two
/// cores, so the time-slot fallback must be far longer than that latency; the boards chain.
const QEMU_SLOT_US: u16 = 65_000;

/// `vservo` as its command line parses it, run in this process (the same code as the binary).
#[derive(Parser)]
struct Cli {
    #[command(subcommand)]
    cmd: Cmd,
}

#[derive(clap::Subcommand)]
enum Cmd {
    Servo(vservo::cli::servo::Args),
}

fn vservo(args: &[&str]) -> anyhow::Result<()> {
    let cli = Cli::try_parse_from(std::iter::once("vservo").chain(args.iter().copied()))?;
    match cli.cmd {
        Cmd::Servo(a) => vservo::cli::servo::run(a),
    }
}

/// Bridges one TCP client at a time to the hub (the host side of the multi-drop wire) until
/// `stop`: the client's bytes go to the boards from a second thread, the boards' bytes go to
/// the client from this one (the hub's receiver is not shared). Both block with a timeout
/// rather than poll: six emulators and the host share two cores, and a polling bridge took
/// most of one.
fn bridge(hub: &Hub, listener: &TcpListener, stop: &AtomicBool) {
    const WAIT: Duration = Duration::from_millis(20);
    listener.set_nonblocking(true).unwrap();
    while !stop.load(Ordering::Relaxed) {
        let mut stream = match listener.accept() {
            Ok((s, _)) => s,
            Err(_) => {
                // No client: drop whatever the boards said to the last one.
                while hub.recv(WAIT).is_some() {}
                continue;
            }
        };
        stream.set_nonblocking(false).unwrap();
        stream.set_nodelay(true).unwrap();
        stream.set_read_timeout(Some(WAIT)).unwrap();
        let mut from_client = stream.try_clone().unwrap();
        let to_boards = hub.host_tx();
        let closed = AtomicBool::new(false);
        std::thread::scope(|s| {
            s.spawn(|| {
                let mut buf = [0u8; 256];
                while !stop.load(Ordering::Relaxed) && !closed.load(Ordering::Relaxed) {
                    match from_client.read(&mut buf) {
                        Ok(0) => break,
                        Ok(n) => {
                            if to_boards.send(&buf[..n]).is_err() {
                                break;
                            }
                        }
                        Err(e)
                            if matches!(
                                e.kind(),
                                std::io::ErrorKind::WouldBlock
                                    | std::io::ErrorKind::TimedOut
                                    | std::io::ErrorKind::Interrupted
                            ) => {}
                        Err(_) => break,
                    }
                }
                closed.store(true, Ordering::Relaxed);
            });
            while !stop.load(Ordering::Relaxed) && !closed.load(Ordering::Relaxed) {
                if let Some(r) = hub.recv(WAIT) {
                    if stream.write_all(&r.bytes).is_err() {
                        break;
                    }
                }
            }
            closed.store(true, Ordering::Relaxed);
        });
    }
}

/// A run log's time and feature error (its first and fourth columns) every 0.5 s, as `t:px`.
fn trajectory(log: &str) -> String {
    let mut next = 0.0;
    let mut out = Vec::new();
    for line in log.lines().skip(1) {
        let f: Vec<&str> = line.split(',').collect();
        let (Some(t), Some(e)) = (f.first(), f.get(3)) else {
            continue;
        };
        let Ok(t) = t.parse::<f64>() else { continue };
        if t >= next {
            out.push(format!("{t:.1}:{e}"));
            next = t + 0.5;
        }
    }
    out.join(" ")
}

/// Every board's applied duty, read from the boards over the hub with the host's client.
fn duties(addr: &str) -> Vec<i16> {
    let t = vservo::bus::transport::TcpTransport::connect(addr, 115_200).unwrap();
    let mut c = vservo::bus::v2::V2Client::new(t);
    (1..=N).map(|a| c.state(a).unwrap().duty).collect()
}

#[test]
fn servo_back_to_a_taught_pose_on_six_qemu_boards() {
    let _turn = system_tests::one_at_a_time();
    let settings: Vec<Settings> = (1..=N).map(Settings::v2).collect();
    let mut bus = QemuBus::start(&settings).expect("start six QEMU boards");
    let listener = TcpListener::bind("127.0.0.1:0").unwrap();
    let addr = listener.local_addr().unwrap().to_string();
    let port = format!("tcp://{addr}");
    let dir = tempfile::tempdir().unwrap();
    // A v2 sync cycle at 115200 baud is 6-7 ms on the wire, plus the emulators' forwarding:
    // 100 Hz does not fit; 50 Hz does.
    let (mut cfg, world) =
        vservo::sim::hil::simulated_arm(&port, 115_200, "planar-translation", Protocol::V2, 50.0)
            .unwrap();
    cfg.bus.sync_slot_us = Some(QEMU_SLOT_US);
    // Six emulators share two cores with the host: one can be starved for a good part of 100 ms
    // on a loaded machine. A longer watchdog (boards and host alike) and reply allowance keep
    // that from ending the run.
    cfg.safety.watchdog_ms = 300;
    cfg.bus.latency_ms = Some(200.0);
    let cfg_path = dir.path().join("arm.toml");
    std::fs::write(&cfg_path, toml::to_string(&cfg).unwrap()).unwrap();
    let cfg_s = cfg_path.to_str().unwrap().to_string();
    let goal = dir.path().join("goal.toml").to_str().unwrap().to_string();
    let log = dir.path().join("run.csv").to_str().unwrap().to_string();
    let done = AtomicBool::new(false);
    let result = std::thread::scope(|s| {
        let seq = s.spawn(|| {
            let r = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
                let feats: Vec<String> = world
                    .desired_px
                    .iter()
                    .take(4)
                    .map(|p| format!("{:.2},{:.2}", p.x, p.y))
                    .collect();
                let mut args = vec!["servo", "teach", "--config", &cfg_s, "--out", &goal];
                for f in &feats {
                    args.extend(["--feature", f.as_str()]);
                }
                vservo(&args).expect("teach");
                for (j, by) in [("1", "2.0"), ("5", "-2.0")] {
                    let jog_log = dir.path().join(format!("jog{j}.csv"));
                    let jog_log = jog_log.to_str().unwrap();
                    let jog = |extra: &[&str]| {
                        let mut args = vec![
                            "servo", "jog", "--config", &cfg_s, "--joint", j, "--value", by,
                            "--by", "--log", jog_log,
                        ];
                        args.extend_from_slice(extra);
                        vservo(&args)
                    };
                    // Six emulators on two cores are now and then starved for a second at a
                    // jog's start (one seen at 17 Hz of the 50 Hz asked), and the joint PID,
                    // tuned for 50 Hz, then oscillates into the velocity limit: the loop's stop
                    // is right, the rate is the emulators'. One more try, after clearing the
                    // e-stop that stop latched; a second failure fails the test.
                    if let Err(e) = jog(&[]) {
                        let why = format!("{e:#}");
                        assert!(
                            why.contains("VelocityLimit") || why.contains("MissedDeadlines"),
                            "jog {j}: {why}"
                        );
                        println!("jog {j} stopped ({why}); once more");
                        jog(&["--clear-faults"]).unwrap_or_else(|e| panic!("jog {j}: {e:#}"));
                    }
                    // The jog wrote its ticks to the log.
                    let text = std::fs::read_to_string(jog_log).unwrap();
                    assert!(text.lines().count() > 10, "jog {j} log:\n{text}");
                }
                let run = vservo(&[
                    "servo",
                    "run",
                    "--config",
                    &cfg_s,
                    "--goal",
                    &goal,
                    "--duration",
                    "120",
                    "--log",
                    &log,
                ]);
                println!(
                    "feature error (px) every 0.5 s: {}",
                    trajectory(&std::fs::read_to_string(&log).unwrap_or_default())
                );
                run.unwrap_or_else(|e| panic!("run: {e:#}"));
                // Settled: the run's last logged error is under 2 px.
                let text = std::fs::read_to_string(&log).unwrap();
                let last = text.lines().last().unwrap();
                let err: f64 = last.split(',').nth(3).unwrap().parse().unwrap();
                assert!(err < 2.0, "final feature error {err} px");
                let d = duties(&addr);
                assert!(d.iter().all(|d| *d == 0), "duties at the end {d:?}");
            }));
            done.store(true, Ordering::Relaxed);
            r
        });
        bridge(&bus.hub, &listener, &done);
        seq.join().unwrap()
    });
    if let Err(e) = result {
        println!(
            "kept the configuration and logs in {}",
            dir.keep().display()
        );
        std::panic::resume_unwind(e);
    }
    assert_running(&mut bus.boards);
}
