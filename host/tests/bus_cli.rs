//! The legacy client's bytes through a real pseudo-terminal: the golden vectors of
//! docs/reference.md §2 / PROTOCOL.md, and both CLIs talking to each other over a pty and TCP.

use std::io::{BufRead, BufReader, Read, Write};
use std::process::{Child, Command, Stdio};
use std::sync::mpsc;
use std::time::{Duration, Instant};

use protocol::legacy::{BoardEvent, BoardParser};
use serialport::SerialPort;
use vservo::bus::transport::SerialTransport;
use vservo::bus::{LegacyClient, V2Client};

/// Plays six PIC boards on the master side of a pty: records every byte and answers encoder
/// reads with 0x12 then 0x34 and ADC reads with 0x56.
fn fake_boards(mut master: serialport::TTYPort, done: mpsc::Receiver<()>) -> Vec<u8> {
    let mut parsers: Vec<BoardParser> = (1..=6).map(BoardParser::new).collect();
    let mut seen = Vec::new();
    let mut buf = [0u8; 64];
    master.set_timeout(Duration::from_millis(5)).unwrap();
    while done.try_recv().is_err() {
        let n = match master.read(&mut buf) {
            Ok(n) => n,
            Err(_) => continue,
        };
        for &b in &buf[..n] {
            seen.push(b);
            for p in parsers.iter_mut() {
                let reply = match p.feed(b) {
                    Some(BoardEvent::ReadEncoderHigh) => Some(0x12),
                    Some(BoardEvent::ReadEncoderLow) => Some(0x34),
                    Some(BoardEvent::ReadAdc) => Some(0x56),
                    _ => None,
                };
                if let Some(r) = reply {
                    master.write_all(&[r]).unwrap();
                }
            }
        }
    }
    seen
}

#[test]
fn legacy_client_sends_the_golden_bytes_through_a_pty() {
    let (master, slave) = serialport::TTYPort::pair().expect("openpty");
    let path = slave.name().unwrap();
    let (tx, rx) = mpsc::channel();
    let boards = std::thread::spawn(move || fake_boards(master, rx));
    let port = SerialTransport::open(&path, 115_200)
        .unwrap()
        .with_latency(Duration::from_millis(50));
    let mut c = LegacyClient::new(port);
    c.write_pwm(3, -500).unwrap();
    c.write_pwm(3, 500).unwrap();
    c.write_pwm(1, 1000).unwrap();
    let r = c.read_encoder(5).unwrap();
    c.preset_encoder(2, 0x8000).unwrap();
    let adc = c.read_adc(6).unwrap();
    std::thread::sleep(Duration::from_millis(50));
    tx.send(()).unwrap();
    let seen = boards.join().unwrap();
    drop(slave);
    assert_eq!(
        seen,
        vec![
            0x32, 0x7D, 0x00, // PWM link 3, -500
            0x32, 0x7D, 0x04, // PWM link 3, +500
            0x12, 0xE1, 0x04, // PWM link 1, 1000 clamped to 900
            0x50, 0x51, // read encoder link 5: high, then low
            0x23, 0x80, 0x00, // preset link 2 to 0x8000
            0x64, // read ADC link 6
        ]
    );
    assert_eq!(r.raw, 0x1234);
    assert_eq!(adc, 0x56);
}

#[test]
fn a_missing_serial_device_is_an_error_naming_it() {
    let e = SerialTransport::open("/dev/ttyDOES_NOT_EXIST", 115_200)
        .err()
        .unwrap()
        .to_string();
    assert!(e.contains("/dev/ttyDOES_NOT_EXIST"), "{e}");
    let e = SerialTransport::open("/dev/null", 0)
        .err()
        .unwrap()
        .to_string();
    assert!(e.contains("bad baud rate 0"), "{e}");
}

/// Kills the child on drop so a failing test leaves no server behind.
struct Server(Child);
impl Drop for Server {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

fn spawn_mock_bus(args: &[&str]) -> (Server, String) {
    let mut child = Command::new(env!("CARGO_BIN_EXE_vservo"))
        .arg("mock-bus")
        .args(args)
        .stdout(Stdio::piped())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    let mut line = String::new();
    BufReader::new(child.stdout.take().unwrap())
        .read_line(&mut line)
        .unwrap();
    (Server(child), line.trim().to_string())
}

/// Where these tests' commands record their clean stops (`servo::faults::StopLedger`): a
/// directory of this test process, not the user's.
fn state_dir() -> &'static std::path::Path {
    static DIR: std::sync::OnceLock<tempfile::TempDir> = std::sync::OnceLock::new();
    DIR.get_or_init(|| tempfile::tempdir().unwrap()).path()
}

fn vservo_bus(args: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_vservo"))
        .env("VSERVO_STATE_DIR", state_dir())
        .arg("bus")
        .args(args)
        .output()
        .unwrap()
}

#[test]
fn cli_reads_legacy_boards_served_on_a_pty() {
    let (_server, path) = spawn_mock_bus(&["--boards", "6", "--protocol", "legacy", "--pty"]);
    assert!(path.starts_with("/dev/"), "{path}");
    let out = vservo_bus(&[
        "--port",
        &path,
        "--protocol",
        "legacy",
        "read",
        "--links",
        "1,2,6",
        "--json",
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let links: Vec<_> = v
        .as_array()
        .unwrap()
        .iter()
        .map(|r| r["link"].as_u64().unwrap())
        .collect();
    assert_eq!(links, vec![1, 2, 6]);
    for r in v.as_array().unwrap() {
        assert_eq!(r["raw"], 0x8000);
        assert_eq!(r["position"], 0);
    }
    // A link with no board: a clear error naming the port and the link, not a hang.
    let t0 = Instant::now();
    let out = vservo_bus(&[
        "--port",
        &path,
        "--protocol",
        "legacy",
        "read",
        "--links",
        "9",
    ]);
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains(&format!("port {path}: link 9")), "{err}");
    assert!(t0.elapsed() < Duration::from_secs(5));
}

#[test]
fn v2_client_scans_and_drives_boards_served_over_tcp() {
    let (_server, url) = spawn_mock_bus(&[
        "--boards",
        "3",
        "--protocol",
        "v2",
        "--baud",
        "1000000",
        "--listen",
        "tcp://127.0.0.1:0",
    ]);
    let addr = url.strip_prefix("tcp://").unwrap();
    let t = vservo::bus::transport::TcpTransport::connect(addr, 1_000_000).unwrap();
    let mut c = V2Client::new(t);
    let ids = c.scan(4).unwrap();
    assert_eq!(ids.len(), 3);
    // A host configures every board before driving (a board drives nothing until then).
    for a in 1..=3 {
        c.configure(a, protocol::v2::Config::default()).unwrap();
    }
    c.sync(&[500, -500, 0]).unwrap();
    std::thread::sleep(Duration::from_millis(30));
    let r = c.sync(&[500, -500, 0]).unwrap();
    assert!(r.complete(), "{r:?}");
    let p: Vec<i32> = r.replies.iter().map(|s| s.unwrap().position).collect();
    assert!(p[0] > 0 && p[1] < 0, "{p:?}");
    drop(c);
    // The CLI against the same server (the server takes the next client).
    let out = vservo_bus(&[
        "--port", &url, "--baud", "1000000", "scan", "--json", "--max", "4",
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(v.as_array().unwrap().len(), 3);
}

/// Reads the state of `addrs` from a fresh client on `addr`.
fn states(addr: &str, addrs: &[u8]) -> Vec<protocol::v2::State> {
    let t = vservo::bus::transport::TcpTransport::connect(addr, 1_000_000).unwrap();
    let mut c = V2Client::new(t);
    addrs.iter().map(|&a| c.state(a).unwrap()).collect()
}

fn spawn_duty(url: &str) -> Child {
    Command::new(env!("CARGO_BIN_EXE_vservo"))
        .env("VSERVO_STATE_DIR", state_dir())
        .args([
            "bus", "--port", url, "--baud", "1000000", "duty", "--link", "1",
        ])
        .args(["--value", "600", "--hold", "30"])
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap()
}

/// A host killed while driving a joint: the board's watchdog stops it (and latches the
/// fault). Ctrl-C instead: the host itself sets the duty to 0 before it exits.
#[test]
fn a_killed_or_interrupted_host_never_leaves_a_joint_driven() {
    let (_server, url) = spawn_mock_bus(&[
        "--boards",
        "2",
        "--protocol",
        "v2",
        "--baud",
        "1000000",
        "--listen",
        "tcp://127.0.0.1:0",
    ]);
    let addr = url.strip_prefix("tcp://").unwrap().to_string();

    let mut host = spawn_duty(&url);
    std::thread::sleep(Duration::from_millis(400));
    host.kill().unwrap(); // SIGKILL: no chance to clean up
    host.wait().unwrap();
    // The watchdog (100 ms by default, armed by `duty`) stops the joint.
    std::thread::sleep(Duration::from_millis(200));
    let s = &states(&addr, &[1])[0];
    assert_eq!(s.duty, 0, "{s:?}");
    assert!(s.faults.contains(protocol::v2::Faults::WATCHDOG), "{s:?}");
    assert!(s.position > 1000, "the joint was driven: {s:?}");

    // That latch is not the trace of a clean stop: the next `duty` moves nothing until the
    // operator clears it, and `clear` says what it cleared.
    let out = vservo_bus(&[
        "--port", &url, "--baud", "1000000", "duty", "--link", "1", "--value", "300",
    ]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        !out.status.success() && err.contains("link 1: watchdog latched"),
        "{err}"
    );
    assert_eq!(states(&addr, &[1])[0].duty, 0);
    let out = vservo_bus(&["--port", &url, "--baud", "1000000", "clear", "--link", "1"]);
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success() && text.contains("link 1: cleared watchdog"),
        "{text}"
    );

    let host = spawn_duty(&url);
    std::thread::sleep(Duration::from_millis(400));
    ctrl_c(&host);
    let out = host.wait_with_output().unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(String::from_utf8_lossy(&out.stdout).contains("duty now 0"));
    let s = &states(&addr, &[1])[0];
    assert_eq!(s.duty, 0, "{s:?}");
}

/// `bus watch` on idle boards (the paced in-process mock, on the wall clock like real boards)
/// reads them often enough that no watchdog trips between two reads, and Ctrl-C ends it with
/// every joint at duty 0.
#[test]
fn watching_idle_boards_trips_no_watchdog() {
    let host = Command::new(env!("CARGO_BIN_EXE_vservo"))
        .args(["bus", "--port", "mock", "watch", "--hz", "5"])
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    std::thread::sleep(Duration::from_millis(1200));
    ctrl_c(&host);
    let out = host.wait_with_output().unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{stderr}");
    assert!(stdout.lines().count() >= 4, "{stdout}");
    assert!(!stdout.contains("watchdog"), "{stdout}");
    assert!(stderr.contains("stopped: duty 0"), "{stderr}");
}

/// Sends Ctrl-C (SIGINT) to `child`.
fn ctrl_c(child: &std::process::Child) {
    let pid = child.id().to_string();
    assert!(Command::new("kill")
        .args(["-INT", &pid])
        .status()
        .unwrap()
        .success());
}
