//! The station's HTTP side: the page (assets embedded in the binary), its JSON API, and the
//! access check. Every refusal is a 4xx with `{"error": "..."}`; a command from a page that
//! does not control the arm is a 403 saying so.

use super::actions::{self, Refused};
use super::state::Px;
use super::{lock, Station};
use axum::extract::rejection::JsonRejection;
use axum::extract::{Query, Request, State};
use axum::http::{header, HeaderMap, StatusCode};
use axum::middleware::{self, Next};
use axum::response::{Html, IntoResponse, Response};
use axum::routing::{get, post};
use axum::{Json, Router};
use serde::Deserialize;
use serde_json::{json, Value};
use std::sync::Arc;
use std::time::{Duration, Instant};

type St = State<Arc<Station>>;

/// The header that carries the access token (or the `token` query parameter, for images).
pub const TOKEN_HEADER: &str = "x-station-token";

/// The page's routes.
pub fn router(st: Arc<Station>) -> Router {
    Router::new()
        .route(
            "/",
            get(|| async { Html(include_str!("assets/index.html")) }),
        )
        .route(
            "/station.js",
            get(|| async { asset("text/javascript", include_str!("assets/station.js")) }),
        )
        .route(
            "/station.css",
            get(|| async { asset("text/css", include_str!("assets/station.css")) }),
        )
        .route("/api/status", get(status))
        .route("/api/frame.jpg", get(frame))
        .route("/api/log", get(run_log))
        .route("/api/claim", post(claim))
        .route("/api/release", post(release))
        .route("/api/heartbeat", post(heartbeat))
        .route("/api/jog", post(jog))
        .route("/api/run", post(run))
        .route("/api/stop", post(stop))
        .route("/api/estop", post(estop))
        .route("/api/clear", post(clear))
        .route("/api/teach/view", post(teach_view))
        .route("/api/teach/save", post(teach_save))
        .fallback(|| async { err(StatusCode::NOT_FOUND, "no such page or request") })
        .layer(middleware::from_fn_with_state(st.clone(), access))
        .with_state(st)
}

fn asset(kind: &'static str, body: &'static str) -> Response {
    ([(header::CONTENT_TYPE, kind)], body).into_response()
}

fn err(status: StatusCode, message: impl Into<String>) -> Response {
    (status, Json(json!({ "error": message.into() }))).into_response()
}

impl IntoResponse for Refused {
    fn into_response(self) -> Response {
        err(
            StatusCode::from_u16(self.status).unwrap_or(StatusCode::BAD_REQUEST),
            self.message,
        )
    }
}

/// Compares without stopping at the first difference.
fn same(a: &[u8], b: &[u8]) -> bool {
    a.len() == b.len() && a.iter().zip(b).fold(0u8, |acc, (x, y)| acc | (x ^ y)) == 0
}

/// Refuses every request without the access token, when the station has one.
async fn access(State(st): St, req: Request, next: Next) -> Response {
    let Some(token) = &st.opts.token else {
        return next.run(req).await;
    };
    let from_header = req
        .headers()
        .get(TOKEN_HEADER)
        .and_then(|v| v.to_str().ok())
        .map(str::to_string);
    let from_query = req.uri().query().and_then(|q| {
        q.split('&')
            .find_map(|kv| kv.strip_prefix("token="))
            .map(str::to_string)
    });
    match from_header.or(from_query) {
        Some(t) if same(t.as_bytes(), token.as_bytes()) => next.run(req).await,
        _ => err(
            StatusCode::UNAUTHORIZED,
            "this station needs its access token (printed when it started): open the page's \
             address with ?token=...",
        ),
    }
}

/// A JSON body, or a 400 naming what is wrong with it.
fn body<T>(b: Result<Json<T>, JsonRejection>) -> Result<T, Response> {
    b.map(|Json(t)| t).map_err(|e| {
        err(
            StatusCode::BAD_REQUEST,
            format!("bad request: {}", e.body_text()),
        )
    })
}

/// A command's session, checked: the controlling page's, or a 403.
fn controls(st: &Station, session: &str) -> Result<(), Response> {
    lock(&st.shared.control)
        .beat(session, Instant::now())
        .map_err(|r| err(StatusCode::FORBIDDEN, r.to_string()))
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct Session {
    session: String,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct JogReq {
    session: String,
    joint: i64,
    by_deg: f64,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RunReq {
    session: String,
    #[serde(default = "default_duration")]
    duration_s: f64,
}

fn default_duration() -> f64 {
    60.0
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct SaveReq {
    session: String,
    features: Vec<[f64; 2]>,
}

async fn claim(State(st): St) -> Response {
    let moving = lock(&st.shared.view).activity.moving();
    match lock(&st.shared.control).claim(Instant::now(), moving) {
        Ok(id) => Json(json!({ "session": id })).into_response(),
        Err(r) => err(StatusCode::CONFLICT, r.to_string()),
    }
}

async fn release(State(st): St, b: Result<Json<Session>, JsonRejection>) -> Response {
    match body(b) {
        Ok(s) => {
            lock(&st.shared.control).release(&s.session);
            Json(json!({ "ok": true })).into_response()
        }
        Err(r) => r,
    }
}

async fn heartbeat(State(st): St, b: Result<Json<Session>, JsonRejection>) -> Response {
    match body(b).and_then(|s| controls(&st, &s.session)) {
        Ok(()) => Json(json!({ "ok": true })).into_response(),
        Err(r) => r,
    }
}

async fn jog(State(st): St, b: Result<Json<JogReq>, JsonRejection>) -> Response {
    let j = match body(b).and_then(|j| controls(&st, &j.session).map(|()| j)) {
        Ok(j) => j,
        Err(r) => return r,
    };
    // On the blocking pool: it may wait for the bus, or for an e-stop to reach the boards.
    reply(blocking(move || actions::jog(&st, j.joint, j.by_deg)).await)
}

async fn run(State(st): St, b: Result<Json<RunReq>, JsonRejection>) -> Response {
    let j = match body(b).and_then(|j| controls(&st, &j.session).map(|()| j)) {
        Ok(j) => j,
        Err(r) => return r,
    };
    reply(blocking(move || actions::run(&st, j.duration_s)).await)
}

/// Runs an action that may wait (for the bus, or an e-stop on its way) off the server's
/// threads: its result, or the response that refuses it.
async fn blocking<T: Send + 'static>(
    action: impl FnOnce() -> Result<T, actions::Refused> + Send + 'static,
) -> Result<T, Response> {
    match tokio::task::spawn_blocking(action).await {
        Ok(r) => r.map_err(IntoResponse::into_response),
        Err(e) => Err(err(StatusCode::INTERNAL_SERVER_ERROR, e.to_string())),
    }
}

async fn stop(State(st): St, b: Result<Json<Session>, JsonRejection>) -> Response {
    let r = body(b).and_then(|s| {
        controls(&st, &s.session)?;
        Ok(actions::stop(&st))
    });
    reply(r)
}

/// The emergency stop: from any page, with or without a body (stopping is never refused).
async fn estop(State(st): St) -> Response {
    reply(Ok(actions::estop(&st)))
}

async fn clear(State(st): St, b: Result<Json<Session>, JsonRejection>) -> Response {
    let Ok(s) = body(b) else {
        return err(
            StatusCode::BAD_REQUEST,
            "bad request: expected {\"session\": ...}",
        );
    };
    if let Err(r) = controls(&st, &s.session) {
        return r;
    }
    match blocking(move || actions::clear_faults(&st)).await {
        Ok(lines) => Json(json!({ "cleared": lines })).into_response(),
        Err(r) => r,
    }
}

async fn teach_view(State(st): St, b: Result<Json<Session>, JsonRejection>) -> Response {
    let s = match body(b) {
        Ok(s) => s,
        Err(r) => return r,
    };
    if let Err(r) = controls(&st, &s.session) {
        return r;
    }
    match blocking(move || actions::teach_view(&st)).await {
        Ok(c) => Json(json!({ "suggested": c })).into_response(),
        Err(r) => r,
    }
}

async fn teach_save(State(st): St, b: Result<Json<SaveReq>, JsonRejection>) -> Response {
    let r = body(b).and_then(|j| {
        controls(&st, &j.session)?;
        actions::teach_save(&st, &j.features).map_err(IntoResponse::into_response)
    });
    reply(r)
}

fn reply(r: Result<String, Response>) -> Response {
    match r {
        Ok(m) => Json(json!({ "ok": true, "message": m })).into_response(),
        Err(r) => r,
    }
}

fn px(p: &[Px]) -> Vec<Value> {
    p.iter()
        .map(|p| json!({ "u": p.u, "v": p.v, "lost": p.lost }))
        .collect()
}

async fn status(State(st): St, headers: HeaderMap) -> Response {
    let session = headers
        .get("x-station-session")
        .and_then(|v| v.to_str().ok())
        .unwrap_or("");
    let v = lock(&st.shared.view);
    let h = lock(&st.shared.health).clone();
    let (claimed, silent) = {
        let c = lock(&st.shared.control);
        (c.claimed(), c.silent_for(Instant::now()))
    };
    let controlling = !session.is_empty()
        && lock(&st.shared.control)
            .beat(session, Instant::now())
            .is_ok();
    let full = st.arm.bus.protocol.duty_full_scale() as f64;
    let joints: Vec<Value> = st
        .arm
        .joints
        .iter()
        .enumerate()
        .map(|(i, j)| {
            let volts = v.latest.volts[i];
            let vfs = j.volts_per_duty * full;
            json!({
                "joint": i + 1,
                "name": j.name,
                "angle_deg": v.latest.q[i].to_degrees(),
                "speed_deg_s": v.latest.qd[i].to_degrees(),
                "volts": volts,
                "duty": (volts / vfs).clamp(-1.0, 1.0),
                "limits_deg": j.limits_deg,
                "fault": h.latched.get(i).cloned().flatten().or_else(|| {
                    v.faults.get(i).filter(|f| !f.is_empty() && f.as_str() != "-").cloned()
                }),
            })
        })
        .collect();
    let frame_seq = lock(&st.shared.frame.0).seq;
    Json(json!({
        "activity": v.activity,
        "since_s": v.since.elapsed().as_secs_f64(),
        "message": v.message,
        "last_end": v.last_end,
        "goal": v.goal,
        "motions": v.motions,
        "error_px": if v.latest.error_px.is_finite() { json!(v.latest.error_px) } else { Value::Null },
        "holding": v.latest.holding,
        "features": px(&v.latest.features),
        "desired": px(&v.latest.desired),
        "suggested": v.suggested,
        "history": v.history.iter().map(|(t, e)| [*t, *e]).collect::<Vec<_>>(),
        "clock_s": v.clock(),
        "joints": joints,
        "bus": {
            "port": st.arm.bus.port,
            "rate_hz": h.rate_hz,
            "cycles": h.stats.cycles,
            "timeouts": h.stats.timeouts,
            "errors": h.stats.crc_errors + h.stats.framing_errors + h.stats.message_errors + h.stats.collisions,
            "unanswered": h.unanswered,
        },
        "control": { "claimed": claimed, "you": controlling, "silent_ms": silent.map(|d| d.as_millis() as u64) },
        "frame_seq": frame_seq,
        "image": { "width": st.arm.camera.width, "height": st.arm.camera.height },
    }))
    .into_response()
}

#[derive(Deserialize)]
struct FrameQuery {
    #[serde(default)]
    after: u64,
}

/// The newest frame, as JPEG; with `after`, waits (up to 0.5 s) for one newer than it.
async fn frame(State(st): St, Query(q): Query<FrameQuery>) -> Response {
    let after = q.after;
    let st2 = st.clone();
    let got = tokio::task::spawn_blocking(move || {
        let (m, cv) = &st2.shared.frame;
        let slot = lock(m);
        let (slot, _) = cv
            .wait_timeout_while(slot, Duration::from_millis(500), |s| s.seq <= after)
            .unwrap_or_else(|e| e.into_inner());
        slot.image.clone().map(|i| (slot.seq, i))
    })
    .await
    .ok()
    .flatten();
    let Some((seq, img)) = got else {
        return err(StatusCode::SERVICE_UNAVAILABLE, "no camera frame yet");
    };
    match tokio::task::spawn_blocking(move || super::preview::jpeg(&img)).await {
        Ok(Ok(bytes)) => (
            [
                (header::CONTENT_TYPE, "image/jpeg".to_string()),
                (header::CACHE_CONTROL, "no-store".to_string()),
                (
                    header::HeaderName::from_static("x-frame-seq"),
                    seq.to_string(),
                ),
            ],
            bytes,
        )
            .into_response(),
        _ => err(
            StatusCode::INTERNAL_SERVER_ERROR,
            "the frame could not be encoded",
        ),
    }
}

/// The last motion's run log (CSV).
async fn run_log(State(st): St) -> Response {
    match tokio::fs::read(&st.opts.log).await {
        Ok(bytes) => (
            [
                (header::CONTENT_TYPE, "text/csv"),
                (
                    header::CONTENT_DISPOSITION,
                    "attachment; filename=\"servo-run.csv\"",
                ),
            ],
            bytes,
        )
            .into_response(),
        Err(_) => err(StatusCode::NOT_FOUND, "no run log yet: jog or run first"),
    }
}
