//! What the page can make the arm do. Every motion runs the servo loop on a thread of its own
//! (the operations the CLI runs too: [`crate::servo::operate`]), holding the bus for its whole
//! length; a request is checked before that thread starts, so a refused one moves nothing.

use super::state::Activity;
use super::{lock, Station};
use crate::servo::faults;
use crate::servo::operate::{Outcome, Rehearsal};
use crate::servo::{arm, operate, teach};
use std::sync::atomic::Ordering;
use std::sync::Arc;
use std::time::Duration;

/// A refused request: the HTTP status and what to tell the operator.
#[derive(Debug, Clone, PartialEq)]
pub struct Refused {
    /// HTTP status (4xx).
    pub status: u16,
    /// The reason.
    pub message: String,
}

impl Refused {
    /// 400: the request itself is wrong.
    pub fn bad(message: impl Into<String>) -> Refused {
        Refused {
            status: 400,
            message: message.into(),
        }
    }
    /// 409: not now (the arm is busy, nothing taught yet).
    pub fn conflict(message: impl Into<String>) -> Refused {
        Refused {
            status: 409,
            message: message.into(),
        }
    }
}

/// Longest jog step (deg): a jog is a small move; larger ones go through `servo play`.
pub const MAX_JOG_DEG: f64 = 30.0;

/// How long an action waits for an e-stop pressed before it to reach the boards (it needs
/// only the bus, which a stopping loop frees at its next tick).
const ESTOP_SEND_WAIT: Duration = Duration::from_secs(2);

/// Marks the arm busy with `activity`, or refuses when it already is. It begins after every
/// e-stop pressed before it has reached the boards ([`super::stops`]), and clears the stop
/// asked of the last motion.
fn begin(st: &Station, activity: Activity) -> Result<(), Refused> {
    let Some(mut stops) = st.shared.stop.settled(ESTOP_SEND_WAIT) else {
        return Err(Refused::conflict(format!(
            "an emergency stop is still on its way to the boards (the bus was busy for {} s): \
             try again",
            ESTOP_SEND_WAIT.as_secs()
        )));
    };
    let mut v = lock(&st.shared.view);
    if v.activity != Activity::Idle {
        return Err(Refused::conflict(format!(
            "the arm is busy ({:?}): stop it or wait for the end",
            v.activity
        )));
    }
    v.activity = activity;
    v.since = std::time::Instant::now();
    v.message.clear();
    stops.reason = None;
    Ok(())
}

fn end(st: &Station, result: anyhow::Result<Outcome>) {
    let mut v = lock(&st.shared.view);
    match result {
        Ok(o) => {
            v.message = match &o.report.end {
                e if e.is_fault() => format!("stopped: every joint stopped ({})", json_end(e)),
                e => format!("ended: {}", json_end(e)),
            };
            v.last_end = serde_json::to_value(&o.report.end).ok();
        }
        Err(e) => {
            v.message = format!("refused: {e:#}");
            v.last_end = Some(serde_json::json!({ "kind": "error", "error": format!("{e:#}") }));
        }
    }
    v.activity = Activity::Idle;
    v.motions += 1;
    st.shared.vision_active.store(false, Ordering::Relaxed);
}

fn json_end(e: &crate::servo::EndReason) -> String {
    serde_json::to_string(e).unwrap_or_default()
}

/// Runs `motion` on its own thread, the bus held throughout. The boards' faults are gated
/// first, before the request is answered: a latch refuses it (409, naming every board and how
/// to clear it) and nothing moves.
fn spawn_motion(
    st: &Arc<Station>,
    name: &str,
    motion: impl FnOnce(&arm::Arm) -> anyhow::Result<Outcome> + Send + 'static,
) -> Result<(), Refused> {
    let gated = {
        let _bus = lock(&st.shared.bus);
        arm::gate_faults(&st.arm, false)
    };
    if let Err(e) = gated {
        let mut v = lock(&st.shared.view);
        v.activity = Activity::Idle;
        v.message = format!("refused: {e:#}");
        st.shared.vision_active.store(false, Ordering::Relaxed);
        return Err(Refused::conflict(format!("{e:#}")));
    }
    let s = st.clone();
    std::thread::Builder::new()
        .name(format!("station-{name}"))
        .spawn(move || {
            let result = {
                let _bus = lock(&s.shared.bus);
                motion(&s.arm)
            };
            end(&s, result);
        })
        .expect("spawn a motion thread");
    Ok(())
}

/// Jogs joint `joint` (1-based) by `by_deg`. Refused before anything moves: an unknown joint,
/// a step that is not a number or larger than [`MAX_JOG_DEG`], a target outside the joint's
/// limits (from where the arm is now), a busy arm.
pub fn jog(st: &Arc<Station>, joint: i64, by_deg: f64) -> Result<String, Refused> {
    let n = st.arm.joints.len();
    if joint < 1 || joint > n as i64 {
        return Err(Refused::bad(format!(
            "unknown joint {joint}: the arm has joints 1..={n}"
        )));
    }
    let i = joint as usize - 1;
    if !by_deg.is_finite() || by_deg.abs() > MAX_JOG_DEG || by_deg == 0.0 {
        return Err(Refused::bad(format!(
            "a jog step must be a non-zero number of degrees within ±{MAX_JOG_DEG}, got {by_deg}"
        )));
    }
    let j = &st.arm.joints[i];
    let from = lock(&st.shared.view).latest.q[i].to_degrees();
    let to = from + by_deg;
    let [lo, hi] = j.limits_deg;
    if !(lo..=hi).contains(&to) {
        return Err(Refused::bad(format!(
            "joint {joint} ({}): {to:.2} deg is outside its limits [{lo}, {hi}] deg",
            j.name
        )));
    }
    begin(st, Activity::Jogging)?;
    let log = st.opts.log.clone();
    spawn_motion(st, "jog", move |arm| {
        let p = operate::plan_jog(arm, joint as usize, by_deg, true)?;
        operate::move_joints(arm, p.motion, p.target, p.duration_s, Some(&log))
    })?;
    Ok(format!("jogging joint {joint} by {by_deg} deg"))
}

/// Servos back to the taught goal for at most `duration_s`.
pub fn run(st: &Arc<Station>, duration_s: f64) -> Result<String, Refused> {
    if !(duration_s.is_finite() && duration_s > 0.0 && duration_s <= 600.0) {
        return Err(Refused::bad(format!(
            "a run's duration must be in (0, 600] s, got {duration_s}"
        )));
    }
    if !st.opts.goal.exists() {
        return Err(Refused::conflict(
            "no goal taught yet: take a view, pick the features and save the goal first",
        ));
    }
    begin(st, Activity::Running)?;
    st.shared.vision_active.store(true, Ordering::Relaxed);
    let (goal, log) = (st.opts.goal.clone(), st.opts.log.clone());
    spawn_motion(st, "run", move |arm| {
        operate::servo_to_goal(arm, &goal, duration_s, &log, Rehearsal::default())
    })?;
    Ok(format!("servoing to the goal for at most {duration_s} s"))
}

/// A controlled stop of the running motion: the loop ends with every joint stopped.
pub fn stop(st: &Station) -> String {
    st.shared.stop.ask("stop from the station");
    "stopping".into()
}

/// The emergency stop: the running loop ends at its next tick (its stop sends the boards'
/// broadcast e-stop); then, the bus free, one more broadcast e-stop, so the boards latch it
/// whatever was running. Nothing begins until that broadcast is out ([`begin`]).
pub fn estop(st: &Arc<Station>) -> String {
    st.shared
        .stop
        .press_estop("emergency stop from the station");
    let s = st.clone();
    let spawned = std::thread::Builder::new()
        .name("station-estop".into())
        .spawn(move || {
            // Dropped last, after the message: what begins next speaks after it.
            let _sent = s.shared.stop.sent_on_drop();
            let _bus = lock(&s.shared.bus);
            let r = s.arm.open_joints().and_then(|mut j| {
                j.stop(true)?;
                Ok(())
            });
            lock(&s.shared.view).message = match r {
                Ok(()) => {
                    "emergency stop sent: every board latched it; clear faults to move again".into()
                }
                Err(e) => format!(
                    "emergency stop: the broadcast failed ({e:#}); the boards' watchdogs stop them"
                ),
            };
        });
    match spawned {
        Ok(_) => "emergency stop".into(),
        Err(e) => {
            st.shared.stop.estop_sent();
            format!(
                "emergency stop: the loop stops at its next tick, but the broadcast could not \
                 start ({e}); the boards' watchdogs stop them"
            )
        }
    }
}

/// Takes a teaching view: the pose, a frame there, and the suggested features in it.
pub fn teach_view(st: &Arc<Station>) -> Result<Vec<(f64, f64)>, Refused> {
    begin(st, Activity::Busy)?;
    let r = {
        let _bus = lock(&st.shared.bus);
        arm::gate_faults(&st.arm, false).and_then(|_| teach::view(&st.arm))
    };
    let mut v = lock(&st.shared.view);
    v.activity = Activity::Idle;
    match r {
        Ok((q, frame)) => {
            let corners = teach::suggest_features(&frame, 4);
            v.suggested = corners.clone();
            v.latest.q = q;
            v.message = format!("view taken: {} features suggested", corners.len());
            drop(v);
            st.shared.publish(frame.clone());
            *lock(&st.shared.teach_view) = Some((q, frame));
            Ok(corners)
        }
        Err(e) => {
            v.message = format!("refused: {e:#}");
            Err(Refused::conflict(format!("{e:#}")))
        }
    }
}

/// Saves the goal: `features` picked on the teaching view. Refused: no view, a view the arm
/// has moved away from since, features off the image or too few.
pub fn teach_save(st: &Arc<Station>, features: &[[f64; 2]]) -> Result<String, Refused> {
    if lock(&st.shared.view).activity != Activity::Idle {
        return Err(Refused::conflict("the arm is busy: save the goal at rest"));
    }
    let view = lock(&st.shared.teach_view).clone();
    let Some((q, frame)) = view else {
        return Err(Refused::conflict("take a view first"));
    };
    let now = lock(&st.shared.view).latest.q;
    if (now - q).amax() > 0.01f64.to_radians() {
        return Err(Refused::conflict(
            "the arm moved since the view was taken: take a new view",
        ));
    }
    if !(3..=16).contains(&features.len()) {
        return Err(Refused::bad(format!(
            "a goal needs 3 to 16 features, got {}",
            features.len()
        )));
    }
    let (w, h) = (frame.width() as f64, frame.height() as f64);
    for (k, [u, v]) in features.iter().enumerate() {
        if !(u.is_finite() && v.is_finite() && (0.0..w).contains(u) && (0.0..h).contains(v)) {
            return Err(Refused::bad(format!(
                "feature {} at ({u}, {v}) is off the {w}x{h} image",
                k + 1
            )));
        }
    }
    let picked: Vec<(f64, f64)> = features.iter().map(|p| (p[0], p[1])).collect();
    let g = teach::save_goal(&st.arm, &q, &frame, &picked, &st.opts.goal)
        .map_err(|e| Refused::bad(format!("{e:#}")))?;
    let mut v = lock(&st.shared.view);
    v.goal = true;
    v.message = format!(
        "goal saved: {} features, in {}",
        g.features_px.len(),
        st.opts.goal.display()
    );
    Ok(v.message.clone())
}

/// Clears every board's latched faults (the operator's explicit act); says what it cleared.
pub fn clear_faults(st: &Arc<Station>) -> Result<Vec<String>, Refused> {
    begin(st, Activity::Busy)?;
    let r = {
        let _bus = lock(&st.shared.bus);
        arm::gate_faults(&st.arm, true)
    };
    let mut v = lock(&st.shared.view);
    v.activity = Activity::Idle;
    match r {
        Ok(lines) => {
            v.message = lines.join("; ");
            v.faults.iter_mut().for_each(|f| f.clear());
            Ok(lines)
        }
        Err(e) => {
            v.message = format!("clearing failed: {e:#}");
            Err(Refused::conflict(format!("{e:#}")))
        }
    }
}

/// At rest, reads every board's latched faults twice a second, for the page.
pub fn watch_faults(st: &Arc<Station>) {
    while !st.closing() {
        std::thread::sleep(Duration::from_millis(500));
        if lock(&st.shared.view).activity != Activity::Idle {
            continue;
        }
        let Ok(_bus) = st.shared.bus.try_lock() else {
            continue;
        };
        let read = st.arm.open_joints().and_then(|mut j| {
            let last = faults::StopLedger::default_location()
                .map(|l| l.last(&j.port()))
                .unwrap_or_default();
            Ok(faults::findings(&j.board_status()?, &last))
        });
        if let Ok(found) = read {
            let mut v = lock(&st.shared.view);
            v.faults.iter_mut().for_each(|f| f.clear());
            // The watchdog latch a clean stop leaves is cleared by the next start itself.
            for f in found.iter().filter(|f| !f.expected) {
                if let Some(slot) = v.faults.get_mut(f.status.joint - 1) {
                    *slot = faults::latched_names(f.status.faults);
                }
            }
        }
    }
}
