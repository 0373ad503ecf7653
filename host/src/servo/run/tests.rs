//! The loop's own protections against a scripted backend (simulated clock, joints that stay
//! where they are, frames whose exposure and arrival the test chooses): stale measurements
//! and failed bus cycles in a row.

use super::{run, Backend, EndReason, LoopConfig, Measurement, Prediction, Tick};
use crate::bus::BusStats;
use crate::control::depth::DepthSource;
use crate::control::{ControlInput, ControlOutput, Controller, Feature, VisualModel};
use crate::robot::camera::{Camera, Intrinsics};
use crate::robot::{Drives, Robot};
use crate::servo::joints::{JointBus, JointError, JointReading};
use nalgebra::{Vector2, Vector6};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;

/// Joints that never move; cycles in `failing` (by number, from 0) lose every reply, or with
/// `corrupt` have every joint answer but count a corrupted frame.
struct Joints {
    cycle: u64,
    failing: std::ops::Range<u64>,
    corrupt: bool,
    /// Cycles of this range with an even number fail too.
    every_other: Option<std::ops::Range<u64>>,
    q: Vector6<f64>,
    /// How far each joint moves per cycle (rad).
    step: Vector6<f64>,
    /// Exchanges that take time, with joint 1 moving at a steady speed (see [`Timed`]).
    timed: Option<Timed>,
    /// The backend's clock when the exchange began, and when it returns.
    now: f64,
    busy_until: f64,
}

/// Exchanges that take `durations` s in turn, like a legacy cycle on a loaded host, with joint
/// 1 at `speed` rad/s sampled as the exchange begins, and that sample's age reported
/// (`report_age`) or not.
struct Timed {
    speed: f64,
    durations: [f64; 2],
    report_age: bool,
}

impl JointBus for Joints {
    fn describe(&self) -> String {
        "scripted".into()
    }
    fn len(&self) -> usize {
        6
    }
    fn start(&mut self, _: u16, _: Option<&Vector6<f64>>) -> Result<JointReading, JointError> {
        Ok(self.reading(true))
    }
    fn exchange(&mut self, _: &Vector6<f64>) -> Result<JointReading, JointError> {
        let scattered = self
            .every_other
            .as_ref()
            .is_some_and(|r| r.contains(&self.cycle) && self.cycle.is_multiple_of(2));
        let ok = !self.failing.contains(&self.cycle) && !scattered;
        self.q += self.step;
        let mut reading = self.reading(ok);
        if let Some(timed) = &self.timed {
            let took = timed.durations[self.cycle as usize % 2];
            reading.q[0] = timed.speed * self.now;
            self.busy_until = self.now + took;
            if timed.report_age {
                reading.age_s[0] = took;
            }
        }
        self.cycle += 1;
        Ok(reading)
    }
    fn stop(&mut self, _: bool) -> Result<(), JointError> {
        Ok(())
    }
    fn stats(&self) -> BusStats {
        BusStats::default()
    }
    fn port(&self) -> String {
        "scripted".into()
    }
}

impl Joints {
    fn reading(&self, ok: bool) -> JointReading {
        JointReading {
            q: self.q,
            answered: [ok || self.corrupt; 6],
            latched_fault: None,
            board_reset: None,
            errors: u32::from(!ok),
            age_s: [0.0; 6],
        }
    }
}

/// A simulated clock and frames exposed every `frame_s` (arriving `delay_s` later), none
/// exposed in `stall`.
struct Scripted {
    t: f64,
    joints: Joints,
    frame_s: f64,
    delay_s: f64,
    stall: (f64, f64),
    next_exposure: f64,
    features: Vec<Feature>,
    /// Exposure times of the frames delivered.
    delivered: Vec<f64>,
    /// (tick time, controller steps so far, holding) per tick.
    ticks: Vec<(f64, u64, bool)>,
    steps: Arc<AtomicU64>,
    /// Ticks in this window of time take `slow.2` s of work each (a loaded machine).
    slow: (f64, f64, f64),
}

impl Backend for Scripted {
    fn now(&self) -> f64 {
        self.t.max(self.joints.busy_until)
    }
    fn wait_until(&mut self, t: f64) {
        self.t = self.now().max(t);
    }
    fn joints(&mut self) -> &mut dyn JointBus {
        self.joints.now = self.now();
        &mut self.joints
    }
    fn poll_features(&mut self, t: f64, _: &Vector6<f64>, _: &Prediction) -> Option<Measurement> {
        if (self.slow.0..self.slow.1).contains(&t) {
            self.t = self.now() + self.slow.2;
        }
        let mut latest = None;
        while self.next_exposure + self.delay_s <= t {
            let e = self.next_exposure;
            self.next_exposure += self.frame_s;
            if !(self.stall.0..self.stall.1).contains(&e) {
                self.delivered.push(e);
                latest = Some(Measurement {
                    features: self.features.clone(),
                    exposure_t: e,
                });
            }
        }
        latest
    }
    fn observe(&mut self, tick: &Tick) -> bool {
        let steps = self.steps.load(Ordering::Relaxed);
        self.ticks.push((tick.t, steps, tick.holding));
        false
    }
}

/// A law that always asks for motion, and counts its steps.
struct Pushing(Arc<AtomicU64>);

impl Controller for Pushing {
    fn name(&self) -> &'static str {
        "pushing"
    }
    fn reset(&mut self, _: &Vector6<f64>) {}
    fn step(&mut self, _: &ControlInput) -> ControlOutput {
        self.0.fetch_add(1, Ordering::Relaxed);
        ControlOutput {
            tau: Vector6::repeat(1.0),
            stopped: false,
        }
    }
}

fn model() -> VisualModel {
    let cam = Camera {
        intrinsics: Intrinsics::reference_camera(),
        tool_to_camera: crate::robot::camera::default_tool_to_camera(),
    };
    VisualModel::new(Robot::puma560(), cam, vec![1.0; 4], DepthSource::Desired)
}

fn scripted(stall: (f64, f64), failing: std::ops::Range<u64>) -> (Scripted, Pushing) {
    let steps = Arc::new(AtomicU64::new(0));
    let desired = [
        (300.0, 200.0),
        (340.0, 200.0),
        (340.0, 240.0),
        (300.0, 240.0),
    ];
    let backend = Scripted {
        t: 0.0,
        joints: Joints {
            cycle: 0,
            failing,
            corrupt: false,
            every_other: None,
            step: Vector6::zeros(),
            q: Vector6::new(0.0, 0.5, -0.5, 0.0, 0.3, 0.0),
            timed: None,
            now: 0.0,
            busy_until: 0.0,
        },
        frame_s: 1.0 / 30.0,
        delay_s: 0.02,
        stall,
        next_exposure: 0.0,
        features: desired
            .iter()
            .map(|&(u, v)| Feature {
                px: Vector2::new(u + 10.0, v),
                lost: false,
            })
            .collect(),
        delivered: Vec::new(),
        ticks: Vec::new(),
        steps: steps.clone(),
        slow: (0.0, 0.0, 0.0),
    };
    (backend, Pushing(steps))
}

fn run_scripted(b: &mut Scripted, ctrl: &mut Pushing, cfg: &LoopConfig) -> super::LoopReport {
    let m = model();
    let drives = Drives::puma(&m.robot);
    let desired: Vec<Vector2<f64>> = b
        .features
        .iter()
        .map(|f| f.px - Vector2::new(10.0, 0.0))
        .collect();
    run(b, ctrl, &m, &drives, &desired, cfg, None)
}

fn config() -> LoopConfig {
    LoopConfig {
        rate_hz: 200.0,
        duration_s: 5.0,
        settle_s: None,
        max_frame_age_s: 0.1,
        hold_s: 1.0,
        max_silent_s: 10.0,
        ..LoopConfig::default()
    }
}

/// A camera that stops delivering at 1 s: the controller is never stepped on a measurement
/// older than the limit (the arm holds instead), and 1 s of hold later the run ends as
/// `camera-stalled`.
#[test]
fn a_stalled_camera_holds_then_stops_and_never_commands_from_an_old_frame() {
    let (mut b, mut ctrl) = scripted((1.0, f64::INFINITY), 0..0);
    let r = run_scripted(&mut b, &mut ctrl, &config());
    let EndReason::CameraStalled { age_s } = r.end else {
        panic!("{:?}", r.end)
    };
    // The last frame was exposed just before 1 s; stale from 1.1 s, stopped 1 s later.
    assert!((2.05..2.2).contains(&r.t_end), "{r:?}");
    assert!(age_s > 1.0, "{age_s}");
    let last_exposure = *b.delivered.last().unwrap();
    assert!((0.95..1.0).contains(&last_exposure), "{last_exposure}");
    let mut stepped_after = None;
    for w in b.ticks.windows(2) {
        let (t, steps, holding) = w[1];
        let age = t - last_exposure;
        if steps > w[0].1 && age > 0.1 + 1e-9 {
            stepped_after = Some((t, age));
        }
        if age > 0.1 + 0.005 {
            assert!(holding, "not holding at {t} s with a frame {age} s old");
        }
    }
    assert_eq!(stepped_after, None, "the law ran on a stale measurement");
    // Before the stall, the law ran every tick.
    assert!(b.ticks.iter().any(|&(t, _, h)| t > 0.5 && t < 1.0 && !h));
}

/// A stall shorter than the hold: the arm holds, then control resumes on fresh frames.
#[test]
fn a_short_stall_holds_and_resumes() {
    let (mut b, mut ctrl) = scripted((1.0, 1.4), 0..0);
    let r = run_scripted(&mut b, &mut ctrl, &config());
    assert_eq!(r.end, EndReason::Duration, "{r:?}");
    let held: Vec<f64> = b.ticks.iter().filter(|x| x.2).map(|x| x.0).collect();
    assert!(!held.is_empty());
    assert!(held.iter().all(|t| (1.09..1.45).contains(t)), "{held:?}");
}

/// `max_failed_cycles_in_row` counts failed cycles in a row: two in a row are survived, three
/// end the run as `bus-errors`, however many scattered ones came before.
#[test]
fn failed_bus_cycles_stop_the_run_when_in_a_row() {
    let cfg = LoopConfig {
        vision: false,
        max_failed_cycles_in_row: 3,
        ..config()
    };
    let (mut b, mut ctrl) = scripted((0.0, 0.0), 100..102);
    let r = run_scripted(&mut b, &mut ctrl, &cfg);
    assert_eq!(r.end, EndReason::Duration, "{r:?}");
    let (mut b, mut ctrl) = scripted((0.0, 0.0), 100..103);
    let r = run_scripted(&mut b, &mut ctrl, &cfg);
    // Every joint missed all three: the boards fell silent.
    assert_eq!(r.end, EndReason::BoardSilent { joint: 1 }, "{r:?}");
    assert!((0.5..0.52).contains(&r.t_end), "{r:?}");
    // Corrupted replies, every joint heard: bus errors.
    let (mut b, mut ctrl) = scripted((0.0, 0.0), 100..103);
    b.joints.corrupt = true;
    let r = run_scripted(&mut b, &mut ctrl, &cfg);
    assert_eq!(
        r.end,
        EndReason::BusErrors {
            in_row: 3,
            errors: 3
        },
        "{r:?}"
    );
    // Scattered failures (every other cycle, for 2 s) never stop it.
    let (mut b, mut ctrl) = scripted((0.0, 0.0), 0..0);
    b.joints.corrupt = true;
    b.joints.failing = 0..0;
    b.joints.every_other = Some(100..500);
    let r = run_scripted(&mut b, &mut ctrl, &cfg);
    assert_eq!(r.end, EndReason::Duration, "{r:?}");
    assert!(r.bus_errors >= 200, "{r:?}");
}

/// A joint past its soft limit, and a joint faster than its speed limit, each end the run at
/// once, naming the joint.
#[test]
fn a_joint_past_its_limit_or_too_fast_stops_the_run() {
    let cfg = LoopConfig {
        vision: false,
        limits: [(-1.0, 1.0); 6],
        velocity_limit: Vector6::repeat(3.0),
        ..config()
    };
    // Joint 3 creeps 1 mrad a cycle from -0.5: past 1.0 rad after 1500 cycles (7.5 s at 200
    // Hz); the run lasts 5 s, so start it nearer.
    let (mut b, mut ctrl) = scripted((0.0, 0.0), 0..0);
    b.joints.q[2] = 0.5;
    b.joints.step[2] = 1e-3;
    let r = run_scripted(&mut b, &mut ctrl, &cfg);
    let EndReason::JointLimit { joint, q } = r.end else {
        panic!("{:?}", r.end)
    };
    assert_eq!(joint, 3);
    assert!(q > 1.0 && q < 1.01, "{q}");
    assert!((2.49..2.52).contains(&r.t_end), "{r:?}");
    // Joint 4 at 4 rad/s (20 mrad a cycle at 200 Hz) against a 3 rad/s limit.
    let (mut b, mut ctrl) = scripted((0.0, 0.0), 0..0);
    b.joints.step[3] = 0.02;
    b.joints.q[3] = -0.9;
    let r = run_scripted(&mut b, &mut ctrl, &cfg);
    assert!(
        matches!(r.end, EndReason::VelocityLimit { joint: 4, qd } if qd > 3.0),
        "{:?}",
        r.end
    );
    // The same motion within the limit runs on.
    let (mut b, mut ctrl) = scripted((0.0, 0.0), 0..0);
    b.joints.step[3] = 1e-4;
    let r = run_scripted(&mut b, &mut ctrl, &cfg);
    assert_eq!(r.end, EndReason::Duration, "{r:?}");
}

/// A joint read at the start of exchanges that take 8 and 1 ms in turn (a legacy cycle on a
/// loaded host, its first link read before a preemption) moves at a steady 2 rad/s against a
/// 3 rad/s limit. Its velocity is taken over the times of its own samples, and the run goes
/// on; over the times the exchanges returned, the same motion reads up to 8 times as fast
/// and trips the limit.
#[test]
fn a_joint_sampled_early_in_a_slow_exchange_is_not_taken_for_a_fast_one() {
    let cfg = LoopConfig {
        velocity_limit: Vector6::repeat(3.0),
        max_missed_in_row: u32::MAX,
        ..config()
    };
    let timed = |report_age| {
        let (mut b, mut ctrl) = scripted((0.0, 0.0), 0..0);
        b.joints.timed = Some(Timed {
            speed: 2.0,
            durations: [0.008, 0.001],
            report_age,
        });
        let r = run_scripted(&mut b, &mut ctrl, &cfg);
        (r, b.joints.cycle)
    };
    let (r, cycles) = timed(true);
    assert_eq!(r.end, EndReason::Duration, "{r:?}");
    assert!(cycles > 500, "{cycles} exchanges");
    let (r, _) = timed(false);
    assert!(
        matches!(r.end, EndReason::VelocityLimit { joint: 1, qd } if qd > 3.0),
        "{:?}",
        r.end
    );
}

/// Every tick from 1 s on takes longer than the 5 ms period: the run stops once more than
/// `max_missed_in_row` deadlines in a row were missed, and a shorter burst of late ticks
/// does not stop it.
#[test]
fn missed_deadlines_in_a_row_stop_the_run_and_a_short_burst_does_not() {
    let cfg = LoopConfig {
        max_missed_in_row: 5,
        duration_s: 2.0,
        ..config()
    };
    let (mut b, mut ctrl) = scripted((f64::INFINITY, f64::INFINITY), 0..0);
    b.slow = (1.0, f64::INFINITY, 0.008);
    let r = run_scripted(&mut b, &mut ctrl, &cfg);
    assert_eq!(r.end, EndReason::MissedDeadlines { in_row: 6 }, "{r:?}");
    assert!((1.0..1.1).contains(&r.t_end), "ended at {} s", r.t_end);
    assert!(r.joints_stopped);

    // Five late ticks in a row, then on time again: the run goes on to its duration.
    let (mut b, mut ctrl) = scripted((f64::INFINITY, f64::INFINITY), 0..0);
    b.slow = (1.0, 1.0 + 5.0 * 0.008 - 1e-9, 0.008);
    let r = run_scripted(&mut b, &mut ctrl, &cfg);
    assert_eq!(r.end, EndReason::Duration, "{r:?}");
    assert!(
        r.timings.missed_deadlines >= 5,
        "{}",
        r.timings.missed_deadlines
    );
}
