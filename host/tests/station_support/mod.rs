//! What the station's tests share: the station on the shipped rehearsal arm, served in this
//! process (so the tests read the simulated boards' applied duties directly), and a plain
//! HTTP/1.1 client.

#![allow(dead_code)]

use std::io::{Read, Write};
use std::net::{SocketAddr, TcpStream};
use std::path::{Path, PathBuf};
use std::time::Duration;
use vservo::servo::arm::Arm;
use vservo::station::{self, Handle, Options};

/// The shipped rehearsal arm's configuration.
pub fn shipped() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../configs/sim-arm.toml")
}

/// The tests run the arm in real time: one at a time, so they do not starve each other's
/// loops (and the clean-stop records of one station are not another's).
static REAL_TIME: std::sync::Mutex<()> = std::sync::Mutex::new(());

/// Holds the real-time lock.
pub fn serial() -> std::sync::MutexGuard<'static, ()> {
    REAL_TIME.lock().unwrap_or_else(|e| e.into_inner())
}

/// A station on the rehearsal arm, on a free loopback port, its files in `dir`.
pub fn station(dir: &Path, token: Option<&str>) -> Handle {
    station_on(rehearsal_arm(), dir, token)
}

/// The shipped rehearsal arm, its simulated boards powered up (with this process's clean-stop
/// records, not the user's).
pub fn rehearsal_arm() -> Arm {
    static STATE: std::sync::OnceLock<tempfile::TempDir> = std::sync::OnceLock::new();
    let state = STATE.get_or_init(|| tempfile::tempdir().unwrap()).path();
    std::env::set_var("VSERVO_STATE_DIR", state);
    Arm::load(&shipped()).unwrap()
}

/// A station on `arm`, on a free loopback port, its files in `dir`.
pub fn station_on(arm: Arm, dir: &Path, token: Option<&str>) -> Handle {
    station::start(
        arm,
        Options {
            bind: "127.0.0.1:0".parse().unwrap(),
            token: token.map(str::to_string),
            goal: dir.join("goal.toml"),
            log: dir.join("run.csv"),
        },
    )
    .unwrap()
}

/// Every board's applied duty, read on the simulated boards.
pub fn duties(h: &Handle) -> Vec<i16> {
    let bus = h.station.arm.mock_bus().unwrap();
    bus.addresses()
        .iter()
        .map(|&a| bus.joint(a).unwrap().duty())
        .collect()
}

/// Every board's encoder count.
pub fn counts(h: &Handle) -> Vec<i64> {
    let bus = h.station.arm.mock_bus().unwrap();
    bus.addresses()
        .iter()
        .map(|&a| bus.joint(a).unwrap().counts())
        .collect()
}

/// A reply: status and body.
pub struct Reply {
    pub status: u16,
    pub body: String,
}

impl Reply {
    pub fn json(&self) -> serde_json::Value {
        serde_json::from_str(&self.body).unwrap_or_else(|e| panic!("not JSON ({e}): {}", self.body))
    }
}

/// One HTTP/1.1 request; `headers` as (name, value).
pub fn request(
    addr: SocketAddr,
    method: &str,
    path: &str,
    headers: &[(&str, &str)],
    body: &str,
) -> Reply {
    let mut s = TcpStream::connect(addr).unwrap();
    s.set_read_timeout(Some(Duration::from_secs(20))).unwrap();
    let mut req = format!(
        "{method} {path} HTTP/1.1\r\nHost: {addr}\r\nConnection: close\r\nContent-Length: {}\r\n",
        body.len()
    );
    if !body.is_empty() {
        req.push_str("Content-Type: application/json\r\n");
    }
    for (k, v) in headers {
        req.push_str(&format!("{k}: {v}\r\n"));
    }
    req.push_str("\r\n");
    req.push_str(body);
    s.write_all(req.as_bytes()).unwrap();
    let mut raw = Vec::new();
    s.read_to_end(&mut raw).unwrap();
    let text = String::from_utf8_lossy(&raw).to_string();
    let status = text
        .split(' ')
        .nth(1)
        .and_then(|c| c.parse().ok())
        .unwrap_or_else(|| panic!("no status line in {text:?}"));
    let body = text
        .split_once("\r\n\r\n")
        .map(|(_, b)| b.to_string())
        .unwrap_or_default();
    Reply { status, body }
}

pub fn post(addr: SocketAddr, path: &str, body: &str) -> Reply {
    request(addr, "POST", path, &[], body)
}

pub fn get(addr: SocketAddr, path: &str) -> Reply {
    request(addr, "GET", path, &[], "")
}

/// Claims control: the session id.
pub fn claim(addr: SocketAddr) -> String {
    let r = post(addr, "/api/claim", "{}");
    assert_eq!(r.status, 200, "{}", r.body);
    r.json()["session"].as_str().unwrap().to_string()
}

/// Waits until the station is idle again (at most `secs`): its status.
pub fn wait_idle(addr: SocketAddr, session: &str, secs: f64) -> serde_json::Value {
    let t0 = std::time::Instant::now();
    loop {
        let r = request(
            addr,
            "GET",
            "/api/status",
            &[("x-station-session", session)],
            "",
        );
        let v = r.json();
        if v["activity"] == "idle" {
            return v;
        }
        assert!(
            t0.elapsed().as_secs_f64() < secs,
            "still {} after {secs} s",
            v["activity"]
        );
        std::thread::sleep(Duration::from_millis(50));
    }
}
