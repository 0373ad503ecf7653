//! The station's page in a real browser: headless Chromium (Debian's `chromium` and
//! `chromium-driver`) driven over WebDriver, against the rehearsal arm served in this process.
//! The page shows a live camera that changes while a joint is jogged; clicks on the image teach
//! the features and a run then converges to the goal; the e-stop button (and Space) stops every
//! joint within 100 ms, read on the boards' applied duties; a second page cannot command
//! motion; closing the controlling page during a run stops the arm. It writes the page's
//! screenshots to docs/.

mod station_support;
use fantoccini::actions::{
    InputSource, KeyAction, KeyActions, MouseActions, PointerAction, MOUSE_BUTTON_LEFT,
};
use fantoccini::{Client, ClientBuilder, Locator};
use serde_json::Value;
use station_support::*;
use std::os::unix::process::CommandExt;
use std::time::{Duration, Instant};
use vservo::station::Handle;

const CHROMIUM: &str = "/usr/bin/chromium";
const CHROMEDRIVER: &str = "/usr/bin/chromedriver";

/// The browser's tools, or None (said loudly) outside CI; under CI a missing tool fails.
fn tools() -> Option<()> {
    let missing: Vec<&str> = [CHROMIUM, CHROMEDRIVER]
        .into_iter()
        .filter(|p| !std::path::Path::new(p).exists())
        .collect();
    if missing.is_empty() {
        return Some(());
    }
    let msg = format!(
        "the browser tests need {} (Debian packages chromium and chromium-driver; \
         scripts/test.sh installs them)",
        missing.join(" and ")
    );
    if std::env::var("CI").is_ok_and(|v| v == "true") {
        panic!("{msg}");
    }
    eprintln!("\n*** NOT RUN: {msg} ***\n");
    None
}

/// chromedriver on a free port, in a process group of its own, which is killed when dropped:
/// the browser it started goes too, even when a failed assertion left the session open.
struct Driver(std::process::Child, u16);

impl Drop for Driver {
    fn drop(&mut self) {
        if let Ok(pgid) = i32::try_from(self.0.id()) {
            // SAFETY: kill(2) with a negative pid signals the group chromedriver leads; it
            // touches no memory of this process.
            unsafe {
                libc::kill(-pgid, libc::SIGKILL);
            }
        }
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

fn driver() -> Driver {
    let port = std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port();
    let child = std::process::Command::new(CHROMEDRIVER)
        .process_group(0)
        .arg(format!("--port={port}"))
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::null())
        .spawn()
        .expect("chromedriver starts");
    let t0 = Instant::now();
    while std::net::TcpStream::connect(("127.0.0.1", port)).is_err() {
        assert!(
            t0.elapsed() < Duration::from_secs(20),
            "chromedriver never listened"
        );
        std::thread::sleep(Duration::from_millis(50));
    }
    Driver(child, port)
}

async fn browser(d: &Driver) -> Client {
    let mut caps = serde_json::Map::new();
    caps.insert(
        "goog:chromeOptions".into(),
        serde_json::json!({
            "binary": CHROMIUM,
            "args": ["--headless=new", "--no-sandbox", "--disable-gpu", "--disable-dev-shm-usage",
                     "--window-size=1500,1000", "--disable-background-timer-throttling",
                     "--disable-renderer-backgrounding", "--disable-backgrounding-occluded-windows"],
        }),
    );
    ClientBuilder::new(hyper_util::client::legacy::connect::HttpConnector::new())
        .capabilities(caps)
        .connect(&format!("http://127.0.0.1:{}", d.1))
        .await
        .expect("a browser session")
}

async fn js(c: &Client, script: &str) -> Value {
    c.execute(script, vec![]).await.unwrap()
}

/// The page's latest status, as the station serves it.
fn status(h: &Handle) -> Value {
    get(h.addr, "/api/status").json()
}

async fn click(c: &Client, id: &str) {
    c.find(Locator::Id(id))
        .await
        .unwrap()
        .click()
        .await
        .unwrap();
}

/// Waits until `f` holds (at most `secs`), polling every 10 ms.
async fn until(secs: f64, what: &str, mut f: impl FnMut() -> bool) {
    let t0 = Instant::now();
    while !f() {
        assert!(
            t0.elapsed().as_secs_f64() < secs,
            "{what}: not within {secs} s"
        );
        tokio::time::sleep(Duration::from_millis(10)).await;
    }
}

/// A checksum of the image the page shows now (waits for one to be shown).
async fn shown_image(c: &Client) -> f64 {
    for _ in 0..100 {
        let v = js(
            c,
            "try { const i = document.getElementById('camera');
               if (!i.complete || !i.naturalWidth) return -1;
               const k = document.createElement('canvas');
               k.width = i.naturalWidth; k.height = i.naturalHeight; const g = k.getContext('2d');
               g.drawImage(i, 0, 0); const d = g.getImageData(0, 0, k.width, k.height).data;
               let s = 0; for (let n = 0; n < d.length; n += 4) s += d[n] * ((n / 4) % 640 + 1);
               return s; } catch (e) { return -1; }",
        )
        .await
        .as_f64()
        .unwrap_or(-1.0);
        if v >= 0.0 {
            return v;
        }
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
    panic!("the page never showed a camera image");
}

async fn screenshot(c: &Client, name: &str) {
    let png = c.screenshot().await.unwrap();
    let path = concat!(env!("CARGO_MANIFEST_DIR"), "/../docs/");
    std::fs::write(format!("{path}{name}"), png).unwrap();
}

async fn set_step(c: &Client, deg: f64) {
    let step = c.find(Locator::Id("step")).await.unwrap();
    step.clear().await.unwrap();
    step.send_keys(&deg.to_string()).await.unwrap();
}

/// Jogs `joint` by `deg` from the page and waits for the jog's end: the station's status.
async fn jog_by(c: &Client, h: &Handle, joint: usize, deg: f64) -> Value {
    let before = status(h)["motions"].as_u64().unwrap();
    set_step(c, deg.abs()).await;
    let sign = if deg < 0.0 { "minus" } else { "plus" };
    click(c, &format!("jog-{joint}-{sign}")).await;
    // Polled by hand so that a jog that never ends says why: the page's refusal, if any, and
    // the station's status.
    let t0 = Instant::now();
    loop {
        let s = status(h);
        if s["motions"].as_u64().unwrap() > before && s["activity"] == "idle" {
            break;
        }
        if t0.elapsed() > Duration::from_secs(30) {
            let e = js(c, "return window.station.lastError;").await;
            let r = js(c, "return window.station.lastReply;").await;
            panic!(
                "the jog of joint {joint} by {deg} deg: no end within 30 s; the page's last \
                 error {e}, its last reply {r}; status {s}"
            );
        }
        tokio::time::sleep(Duration::from_millis(10)).await;
    }
    let s = status(h);
    assert_eq!(
        s["last_end"]["kind"], "finished",
        "jog {joint} by {deg}: {s}"
    );
    s
}

/// Starts a jog of joint 1 by `deg` from the page and waits until a board drives.
async fn jog_and_wait_for_drive(c: &Client, h: &Handle, deg: f64) {
    set_step(c, deg.abs()).await;
    click(
        c,
        if deg < 0.0 {
            "jog-1-minus"
        } else {
            "jog-1-plus"
        },
    )
    .await;
    until(10.0, "a board drives", || duties(h).iter().any(|d| *d != 0)).await;
}

/// Presses the e-stop with `act`, then waits until every board's applied duty reads 0: the
/// time from the press on the page (its click or key event, `window.station.estopAt`, on the
/// same machine's clock) to that, and the time from before `act` (which adds WebDriver's own
/// round trip).
async fn time_to_stop<F: std::future::Future<Output = ()>>(
    c: &Client,
    h: &Handle,
    act: F,
) -> (Duration, Duration) {
    let t0 = Instant::now();
    act.await;
    while duties(h).iter().any(|d| *d != 0) {
        assert!(
            t0.elapsed() < Duration::from_secs(2),
            "the joints kept moving"
        );
        std::thread::sleep(Duration::from_millis(1));
    }
    let stopped = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .unwrap()
        .as_secs_f64()
        * 1000.0;
    let total = t0.elapsed();
    let pressed = js(c, "return window.station.estopAt || 0;")
        .await
        .as_f64()
        .unwrap();
    assert!(pressed > 0.0, "the page never saw the e-stop");
    (
        Duration::from_secs_f64(((stopped - pressed) / 1000.0).max(0.0)),
        total,
    )
}

/// Waits until every board's applied duty reads 0: the time from before `act`.
async fn time_to_zero<F: std::future::Future<Output = ()>>(h: &Handle, act: F) -> Duration {
    let t0 = Instant::now();
    act.await;
    while duties(h).iter().any(|d| *d != 0) {
        assert!(
            t0.elapsed() < Duration::from_secs(3),
            "the joints kept moving"
        );
        std::thread::sleep(Duration::from_millis(1));
    }
    t0.elapsed()
}

async fn clear_faults(c: &Client, h: &Handle) {
    click(c, "clear").await;
    let text = c.get_alert_text().await.unwrap();
    assert!(
        text.contains("Clear every board's latched faults"),
        "{text}"
    );
    c.accept_alert().await.unwrap();
    until(10.0, "faults cleared", || {
        status(h)["message"]
            .as_str()
            .unwrap_or("")
            .contains("cleared")
    })
    .await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_page_watches_teaches_runs_and_stops_the_arm_in_a_real_browser() {
    if tools().is_none() {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let h = station(dir.path(), None);
    let d = driver();
    let c = browser(&d).await;
    let url = format!("http://{}/", h.addr);
    c.goto(&url).await.unwrap();
    click(&c, "claim").await;
    until(10.0, "control", || status(&h)["control"]["claimed"] == true).await;

    // The live camera: at least 10 frames a second, and the view changes with a jog.
    until(20.0, "first frames", || true).await;
    let n0 = js(&c, "return window.station.framesShown();")
        .await
        .as_f64()
        .unwrap();
    tokio::time::sleep(Duration::from_secs(2)).await;
    let n1 = js(&c, "return window.station.framesShown();")
        .await
        .as_f64()
        .unwrap();
    let fps = (n1 - n0) / 2.0;
    println!("page camera: {fps:.1} frames/s");
    assert!(fps >= 10.0, "{fps} frames/s");
    let before = shown_image(&c).await;
    let home = status(&h)["joints"][0]["angle_deg"].as_f64().unwrap();
    let s = jog_by(&c, &h, 1, 3.0).await;
    let q1 = s["joints"][0]["angle_deg"].as_f64().unwrap();
    assert!((q1 - home - 3.0).abs() < 0.5, "{home} -> {q1}");
    tokio::time::sleep(Duration::from_millis(300)).await;
    let after = shown_image(&c).await;
    assert_ne!(
        before, after,
        "the camera image did not change with the jog"
    );
    // Back home for teaching.
    jog_by(&c, &h, 1, -3.0).await;

    // Teach by clicking the suggested corners on the image.
    click(&c, "view").await;
    until(20.0, "a teaching view", || {
        status(&h)["suggested"]
            .as_array()
            .is_some_and(|s| s.len() == 4)
    })
    .await;
    let suggested = status(&h)["suggested"].as_array().unwrap().clone();
    let img = c.find(Locator::Id("camera")).await.unwrap();
    for p in &suggested {
        let (u, v) = (p[0].as_f64().unwrap(), p[1].as_f64().unwrap());
        let m = MouseActions::new("mouse".into())
            .then(PointerAction::MoveToElement {
                element: img.clone(),
                duration: None,
                x: (u - 320.0).round(),
                y: (v - 240.0).round(),
            })
            .then(PointerAction::Down {
                button: MOUSE_BUTTON_LEFT,
            })
            .then(PointerAction::Up {
                button: MOUSE_BUTTON_LEFT,
            });
        c.perform_actions(m).await.unwrap();
    }
    let picks = js(&c, "return window.station.picks();").await;
    assert_eq!(picks.as_array().unwrap().len(), 4, "{picks}");
    for (p, s) in picks.as_array().unwrap().iter().zip(&suggested) {
        let du = p[0].as_f64().unwrap() - s[0].as_f64().unwrap();
        let dv = p[1].as_f64().unwrap() - s[1].as_f64().unwrap();
        assert!(du.hypot(dv) < 1.5, "clicked {p} for {s}");
    }
    click(&c, "save").await;
    until(10.0, "the goal saved", || status(&h)["goal"] == true).await;
    screenshot(&c, "station-teach.png").await;

    // Away, then run: the run converges to the goal.
    jog_by(&c, &h, 1, 3.0).await;
    jog_by(&c, &h, 5, -2.0).await;
    click(&c, "run").await;
    until(5.0, "the run starts", || {
        status(&h)["activity"] == "running"
    })
    .await;
    tokio::time::sleep(Duration::from_millis(1500)).await;
    screenshot(&c, "station.png").await;
    until(60.0, "the run's end", || status(&h)["activity"] == "idle").await;
    let s = status(&h);
    println!("run: {}", s["last_end"]);
    assert_eq!(s["last_end"]["kind"], "settled", "{s}");
    assert!(s["error_px"].as_f64().unwrap() < 2.0, "{s}");
    assert!(duties(&h).iter().all(|d| *d == 0));

    // The e-stop button, then Space, stop every joint within 100 ms, on the boards.
    jog_and_wait_for_drive(&c, &h, 20.0).await;
    let (by_button, round) = time_to_stop(&c, &h, click(&c, "estop")).await;
    println!("e-stop button: every duty 0 {by_button:?} after the click ({round:?} with WebDriver's round trip)");
    until(5.0, "the jog's end", || status(&h)["activity"] == "idle").await;
    assert!(by_button < Duration::from_millis(100), "{by_button:?}");
    clear_faults(&c, &h).await;
    jog_and_wait_for_drive(&c, &h, -20.0).await;
    let space = async {
        let k = KeyActions::new("keys".into())
            .then(KeyAction::Down { value: ' ' })
            .then(KeyAction::Up { value: ' ' });
        c.perform_actions(k).await.unwrap();
    };
    let (by_space, round) = time_to_stop(&c, &h, space).await;
    println!(
        "Space: every duty 0 {by_space:?} after the key ({round:?} with WebDriver's round trip)"
    );
    until(5.0, "the jog's end", || status(&h)["activity"] == "idle").await;
    assert!(by_space < Duration::from_millis(100), "{by_space:?}");
    clear_faults(&c, &h).await;

    // A second page watches: its jog is refused, and nothing moves.
    let first = c.window().await.unwrap();
    let second = c.new_window(false).await.unwrap().handle;
    c.switch_to_window(second.clone()).await.unwrap();
    c.goto(&url).await.unwrap();
    until(10.0, "the second page", || true).await;
    tokio::time::sleep(Duration::from_millis(500)).await;
    click(&c, "claim").await;
    tokio::time::sleep(Duration::from_millis(200)).await;
    let counts0 = counts(&h);
    click(&c, "jog-1-plus").await;
    tokio::time::sleep(Duration::from_millis(300)).await;
    let e = js(&c, "return window.station.lastError;").await;
    assert!(e.as_str().unwrap_or("").contains("only watches"), "{e}");
    assert_eq!(counts(&h), counts0);
    assert!(duties(&h).iter().all(|d| *d == 0));

    // Closing the controlling page during a run stops the arm.
    c.switch_to_window(first).await.unwrap();
    let q = status(&h)["joints"][0]["angle_deg"].as_f64().unwrap();
    if (home - q).abs() > 0.05 {
        jog_by(&c, &h, 1, home - q).await;
    }
    // Near enough for the run to find its features in the first frame whatever the pose's
    // jitter (3 deg of the waist alone was once refused at NCC 0.55 against the 0.6 needed, a
    // safe refusal this part does not test), far enough for it to drive.
    jog_by(&c, &h, 1, 1.5).await;
    click(&c, "run").await;
    // Polled by hand so that a run that never drives says why: the page's refusal, if any,
    // and the station's status.
    let t0 = Instant::now();
    while !duties(&h).iter().any(|d| *d != 0) {
        if t0.elapsed() > Duration::from_secs(10) {
            let e = js(&c, "return window.station.lastError;").await;
            panic!(
                "the run drives: not within 10 s; the page's last error {e}; status {}",
                status(&h)
            );
        }
        tokio::time::sleep(Duration::from_millis(10)).await;
    }
    tokio::time::sleep(Duration::from_millis(300)).await;
    // Still running on the page's heartbeats.
    let s = status(&h);
    assert_eq!(s["activity"], "running", "{s}");
    assert!(s["control"]["silent_ms"].as_u64().unwrap() < 300, "{s}");
    let closed = time_to_zero(&h, async { c.close_window().await.unwrap() }).await;
    until(5.0, "the run's end", || status(&h)["activity"] == "idle").await;
    let s = status(&h);
    println!(
        "page closed: every duty 0 after {closed:?}; {}",
        s["last_end"]
    );
    // The closing page gives up control as it goes (a beacon), or, if that is lost, its
    // heartbeat stops: either ends the run.
    let what = s["last_end"]["what"].as_str().unwrap_or("");
    assert!(
        what.contains("no page controls the arm") || what.contains("no heartbeat"),
        "{s}"
    );
    assert!(closed < Duration::from_millis(900), "{closed:?}");
    c.switch_to_window(second).await.unwrap();
    c.close().await.unwrap();
}
