//! The station's refusals over plain HTTP: every malformed, out-of-range or unauthorised
//! request is a 4xx with a JSON error naming what is wrong, and nothing moves (checked on the
//! simulated boards: every applied duty 0, every encoder where it was).

mod station_support;
use station_support::*;

/// The refusal's status and its error text.
fn refused(r: &Reply) -> (u16, String) {
    let e = r.json()["error"]
        .as_str()
        .unwrap_or_else(|| panic!("no JSON error in {}", r.body))
        .to_string();
    (r.status, e)
}

#[test]
fn refused_requests_say_why_and_move_nothing() {
    let _one_at_a_time = serial();
    let dir = tempfile::tempdir().unwrap();
    let h = station(dir.path(), None);
    let a = h.addr;
    let before = counts(&h);
    let me = claim(a);
    let jog = |body: String| post(a, "/api/jog", &body);

    // Malformed JSON, and a body of the wrong shape.
    let (s, e) = refused(&post(a, "/api/jog", "{\"session\": "));
    assert!(s == 400 && e.contains("bad request"), "{s} {e}");
    let (s, e) = refused(&jog(format!(
        "{{\"session\":\"{me}\",\"joint\":\"one\",\"by_deg\":1}}"
    )));
    assert!(s == 400 && e.contains("bad request"), "{s} {e}");
    let (s, e) = refused(&jog(format!(
        "{{\"session\":\"{me}\",\"joint\":1,\"by_deg\":1,\"speed\":9}}"
    )));
    assert!(s == 400 && e.contains("unknown field"), "{s} {e}");
    // An unknown joint, a step too large, a jog past a limit (the wrist bend sits at -50.2
    // deg, its limit is -100).
    let (s, e) = refused(&jog(format!(
        "{{\"session\":\"{me}\",\"joint\":7,\"by_deg\":1}}"
    )));
    assert!(s == 400 && e.contains("unknown joint 7"), "{s} {e}");
    let (s, e) = refused(&jog(format!(
        "{{\"session\":\"{me}\",\"joint\":0,\"by_deg\":1}}"
    )));
    assert!(s == 400 && e.contains("unknown joint 0"), "{s} {e}");
    let (s, e) = refused(&jog(format!(
        "{{\"session\":\"{me}\",\"joint\":1,\"by_deg\":45}}"
    )));
    assert!(s == 400 && e.contains("within ±30"), "{s} {e}");
    let r = jog(format!(
        "{{\"session\":\"{me}\",\"joint\":5,\"by_deg\":-29.9}}"
    ));
    assert_eq!(r.status, 200, "{}", r.body);
    wait_idle(a, &me, 30.0);
    let (s, e) = refused(&jog(format!(
        "{{\"session\":\"{me}\",\"joint\":5,\"by_deg\":-25}}"
    )));
    assert!(s == 400 && e.contains("outside its limits"), "{s} {e}");
    let moved = counts(&h);
    // Back, so the rest starts from home.
    assert_eq!(
        jog(format!(
            "{{\"session\":\"{me}\",\"joint\":5,\"by_deg\":29.9}}"
        ))
        .status,
        200
    );
    wait_idle(a, &me, 30.0);
    let home = counts(&h);
    // A run before anything was taught; a goal off the image; a save with no view.
    let (s, e) = refused(&post(a, "/api/run", &format!("{{\"session\":\"{me}\"}}")));
    assert!(s == 409 && e.contains("no goal"), "{s} {e}");
    let (s, e) = refused(&post(
        a,
        "/api/teach/save",
        &format!("{{\"session\":\"{me}\",\"features\":[[1,1],[2,2],[3,3]]}}"),
    ));
    assert!(s == 409 && e.contains("take a view"), "{s} {e}");
    let r = post(a, "/api/teach/view", &format!("{{\"session\":\"{me}\"}}"));
    assert_eq!(r.status, 200, "{}", r.body);
    let (s, e) = refused(&post(
        a,
        "/api/teach/save",
        &format!("{{\"session\":\"{me}\",\"features\":[[100,100],[200,200],[900,100]]}}"),
    ));
    assert!(s == 400 && e.contains("off the 640x480 image"), "{s} {e}");
    let (s, e) = refused(&post(
        a,
        "/api/teach/save",
        &format!("{{\"session\":\"{me}\",\"features\":[[100,100],[200,200]]}}"),
    ));
    assert!(s == 400 && e.contains("3 to 16 features"), "{s} {e}");
    // Another page: it watches; its commands are refused, its claim too.
    let (s, e) = refused(&post(a, "/api/claim", "{}"));
    assert!(s == 409 && e.contains("only watches"), "{s} {e}");
    let (s, e) = refused(&jog(
        "{\"session\":\"not-mine\",\"joint\":1,\"by_deg\":1}".into()
    ));
    assert!(s == 403 && e.contains("only watches"), "{s} {e}");
    let (s, e) = refused(&post(a, "/api/run", "{\"session\":\"not-mine\"}"));
    assert!(s == 403 && e.contains("only watches"), "{s} {e}");
    let (s, e) = refused(&post(a, "/api/clear", "{\"session\":\"not-mine\"}"));
    assert!(s == 403 && e.contains("only watches"), "{s} {e}");
    // Nothing moved but the two jogs that were accepted.
    assert_eq!(counts(&h), home);
    assert!(duties(&h).iter().all(|d| *d == 0), "{:?}", duties(&h));
    assert_ne!(moved, before, "the accepted jog moved the wrist");
    for (b, e) in home.iter().zip(&before) {
        // Back within a few counts of where it started.
        assert!((b - e).abs() < 200, "{home:?} {before:?}");
    }
    let (s, _) = refused(&get(a, "/api/nothing-here"));
    assert_eq!(s, 404);
}

#[test]
fn with_an_access_token_every_request_without_it_is_refused() {
    let _one_at_a_time = serial();
    let dir = tempfile::tempdir().unwrap();
    let h = station(dir.path(), Some("s3cret-token"));
    let a = h.addr;
    for (m, p) in [
        ("GET", "/"),
        ("GET", "/api/status"),
        ("POST", "/api/claim"),
        ("POST", "/api/estop"),
    ] {
        let r = request(a, m, p, &[], "");
        assert_eq!(r.status, 401, "{m} {p}: {}", r.body);
        assert!(r.json()["error"].as_str().unwrap().contains("access token"));
        let r = request(a, m, p, &[("x-station-token", "wrong")], "");
        assert_eq!(r.status, 401, "{m} {p}");
    }
    assert_eq!(
        request(a, "GET", "/?token=s3cret-token", &[], "").status,
        200
    );
    let r = request(
        a,
        "GET",
        "/api/status",
        &[("x-station-token", "s3cret-token")],
        "",
    );
    assert_eq!(r.status, 200, "{}", r.body);
    assert!(duties(&h).iter().all(|d| *d == 0));
}

/// Off loopback the command prints an access token at start, and refuses requests without it.
#[test]
fn off_loopback_the_station_prints_a_token_and_needs_it() {
    use std::io::BufRead;
    let _one_at_a_time = serial();
    let dir = tempfile::tempdir().unwrap();
    let mut child = std::process::Command::new(env!("CARGO_BIN_EXE_vservo"))
        .env("VSERVO_STATE_DIR", dir.path())
        .current_dir(dir.path())
        .args([
            "station",
            "--config",
            shipped().to_str().unwrap(),
            "--bind",
            "0.0.0.0:0",
        ])
        .stdout(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    let mut lines = std::io::BufReader::new(child.stdout.take().unwrap()).lines();
    let first = lines.next().unwrap().unwrap();
    let second = lines.next().unwrap().unwrap();
    let port: u16 = first
        .trim_start_matches("station on http://0.0.0.0:")
        .split('/')
        .next()
        .and_then(|p| p.parse().ok())
        .unwrap_or(0);
    let a: std::net::SocketAddr = ([127, 0, 0, 1], port).into();
    let token = first.split("?token=").nth(1).unwrap_or("").to_string();
    let without = (port != 0).then(|| request(a, "GET", "/api/status", &[], ""));
    let with =
        (port != 0).then(|| request(a, "GET", "/api/status", &[("x-station-token", &token)], ""));
    let _ = child.kill();
    let _ = child.wait();
    assert!(first.starts_with("station on http://0.0.0.0:"), "{first}");
    assert!(second.starts_with("access token: "), "{second}");
    assert_eq!(token.len(), 32, "{first}");
    assert!(second.contains(&token));
    assert_eq!(without.unwrap().status, 401);
    assert_eq!(with.unwrap().status, 200);
}

/// Waits until every board's applied duty is 0: the time it took from `t0`.
fn stopped_after(h: &vservo::station::Handle, t0: std::time::Instant) -> std::time::Duration {
    while duties(h).iter().any(|d| *d != 0) {
        assert!(t0.elapsed().as_secs() < 5, "the joints kept moving");
        std::thread::sleep(std::time::Duration::from_millis(1));
    }
    t0.elapsed()
}

fn drive(h: &vservo::station::Handle) {
    let t0 = std::time::Instant::now();
    while duties(h).iter().all(|d| *d == 0) {
        assert!(t0.elapsed().as_secs() < 10, "the jog never drove a joint");
        std::thread::sleep(std::time::Duration::from_millis(2));
    }
}

/// The controlling page goes silent during a jog: the loop stops every joint once 500 ms
/// pass without a heartbeat, and says why.
#[test]
fn a_silent_controlling_page_stops_the_moving_arm() {
    let _one_at_a_time = serial();
    let dir = tempfile::tempdir().unwrap();
    let h = station(dir.path(), None);
    let me = claim(h.addr);
    let r = post(
        h.addr,
        "/api/jog",
        &format!("{{\"session\":\"{me}\",\"joint\":1,\"by_deg\":25}}"),
    );
    assert_eq!(r.status, 200, "{}", r.body);
    let t0 = std::time::Instant::now();
    drive(&h);
    // No heartbeat from here on (the status read below carries no session).
    let took = stopped_after(&h, t0);
    let s = loop {
        let s = get(h.addr, "/api/status").json();
        if s["activity"] == "idle" {
            break s;
        }
        std::thread::sleep(std::time::Duration::from_millis(20));
    };
    println!(
        "silent page: every duty 0 after {took:?}; {}",
        s["last_end"]
    );
    assert_eq!(s["last_end"]["kind"], "operator", "{s}");
    assert!(
        s["last_end"]["what"]
            .as_str()
            .unwrap()
            .contains("no heartbeat"),
        "{s}"
    );
    // A 25 deg jog at 30 deg/s takes 0.8 s and more: it was cut short.
    assert!(took < std::time::Duration::from_millis(750), "{took:?}");
}

/// Any page may press the e-stop, controlling or not: every joint stops within 100 ms, the
/// boards latch it, and the next jog is refused until the faults are cleared.
#[test]
fn the_estop_from_a_watching_page_stops_every_joint_and_latches() {
    let _one_at_a_time = serial();
    let dir = tempfile::tempdir().unwrap();
    let h = station(dir.path(), None);
    let me = claim(h.addr);
    let jog = format!("{{\"session\":\"{me}\",\"joint\":1,\"by_deg\":20}}");
    assert_eq!(post(h.addr, "/api/jog", &jog).status, 200);
    drive(&h);
    let t0 = std::time::Instant::now();
    let r = post(h.addr, "/api/estop", "");
    assert_eq!(r.status, 200, "{}", r.body);
    let took = stopped_after(&h, t0);
    println!("e-stop over HTTP: every duty 0 after {took:?}");
    assert!(took < std::time::Duration::from_millis(100), "{took:?}");
    let s = wait_idle(h.addr, &me, 10.0);
    assert_eq!(
        s["last_end"]["what"], "emergency stop from the station",
        "{s}"
    );
    // Latched: the next jog is refused by the fault check (409, before anything moves),
    // naming the e-stop and how to clear it; the page's status says the same.
    std::thread::sleep(std::time::Duration::from_millis(300));
    let (status, e) = refused(&post(h.addr, "/api/jog", &jog));
    assert!(status == 409 && e.contains("estop"), "{status} {e}");
    let s = wait_idle(h.addr, &me, 10.0);
    assert!(
        s["message"].as_str().unwrap().contains("estop"),
        "{}",
        s["message"]
    );
    assert!(duties(&h).iter().all(|d| *d == 0));
    // Cleared by the operator's explicit act, which says what it cleared.
    let r = post(h.addr, "/api/clear", &format!("{{\"session\":\"{me}\"}}"));
    assert_eq!(r.status, 200, "{}", r.body);
    let cleared = r.json()["cleared"].to_string();
    assert!(
        cleared.contains("cleared") && cleared.contains("estop"),
        "{cleared}"
    );
    assert_eq!(post(h.addr, "/api/jog", &jog).status, 200);
    let s = wait_idle(h.addr, &me, 30.0);
    assert_eq!(s["last_end"]["kind"], "finished", "{s}");
}

/// An e-stop reaches the boards on a thread of its own once the bus is free. A clear of the
/// faults asked for before that must not be overtaken by it (the boards latched again after
/// the operator saw them cleared): the clear waits for the e-stop, and while the bus stays
/// busy it is refused, saying why. Once the e-stop is out, the clear clears it.
#[test]
fn a_clear_asked_while_an_estop_is_on_its_way_comes_after_it() {
    let _one_at_a_time = serial();
    let dir = tempfile::tempdir().unwrap();
    let h = station(dir.path(), None);
    let me = claim(h.addr);
    let clear = format!("{{\"session\":\"{me}\"}}");
    let bus = vservo::station::lock(&h.station.shared.bus);
    assert_eq!(post(h.addr, "/api/estop", "").status, 200);
    let t0 = std::time::Instant::now();
    let (code, e) = refused(&post(h.addr, "/api/clear", &clear));
    let waited = t0.elapsed();
    assert!(
        code == 409 && e.contains("emergency stop is still on its way"),
        "{code} {e}"
    );
    assert!(
        waited >= std::time::Duration::from_millis(1500),
        "{waited:?}"
    );
    // The bus free, the e-stop goes out; a clear now comes after it, and clears it.
    drop(bus);
    let r = post(h.addr, "/api/clear", &clear);
    assert_eq!(r.status, 200, "{}", r.body);
    let cleared = r.json()["cleared"].to_string();
    assert!(cleared.contains("estop"), "{cleared}");
    let jog = format!("{{\"session\":\"{me}\",\"joint\":1,\"by_deg\":1}}");
    assert_eq!(post(h.addr, "/api/jog", &jog).status, 200);
    let s = wait_idle(h.addr, &me, 30.0);
    assert_eq!(s["last_end"]["kind"], "finished", "{s}");
}

/// A station opening on boards that a host left latched mid-motion (it died: its watchdog ran
/// out) changes nothing on them: the page shows the latch, and a jog is refused (409, naming
/// it) until the operator clears it.
#[test]
fn a_station_opening_on_a_dead_hosts_latch_shows_it_and_refuses_to_move() {
    let _one_at_a_time = serial();
    let dir = tempfile::tempdir().unwrap();
    let arm = rehearsal_arm();
    // A host drives board 1 and dies: its watchdog (100 ms) trips and latches.
    let bus = arm.mock_bus().unwrap().clone();
    let mut c = vservo::bus::v2::V2Client::new(bus.port());
    c.arm_watchdog(1, 100).unwrap();
    c.set_duty(1, 50).unwrap();
    bus.advance_to(bus.now() + std::time::Duration::from_millis(300));
    let st = c.state(1).unwrap();
    assert!(
        st.faults.contains(protocol::v2::Faults::WATCHDOG),
        "{:?}",
        st.faults
    );
    let h = station_on(arm, dir.path(), None);
    let me = claim(h.addr);
    // The page's fault column names it (the watcher reads the boards twice a second).
    let t0 = std::time::Instant::now();
    loop {
        let s = request(
            h.addr,
            "GET",
            "/api/status",
            &[("x-station-session", &me)],
            "",
        )
        .json();
        if s["joints"][0]["fault"]
            .as_str()
            .is_some_and(|f| f.contains("watchdog"))
        {
            break;
        }
        assert!(t0.elapsed().as_secs_f64() < 5.0, "no fault shown: {s}");
        std::thread::sleep(std::time::Duration::from_millis(100));
    }
    let before = counts(&h);
    let jog = format!("{{\"session\":\"{me}\",\"joint\":2,\"by_deg\":2}}");
    let (code, e) = refused(&post(h.addr, "/api/jog", &jog));
    assert!(
        code == 409 && e.contains("watchdog") && e.contains("not left by a clean stop"),
        "{code} {e}"
    );
    assert_eq!(counts(&h), before, "nothing moved");
    assert!(duties(&h).iter().all(|d| *d == 0));
}
