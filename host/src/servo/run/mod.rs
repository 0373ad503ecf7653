//! The servo loop: one control tick per bus cycle, features predicted between frames, safety
//! checks on every tick. The simulator and the live arm run this same function; a
//! [`Backend`] supplies the clock, the joints and the features.
//!
//! One tick at time t_k = k / rate:
//! 1. wait until t_k (the simulator integrates the arm and runs the boards meanwhile);
//! 2. one bus exchange: the previous tick's volts out, joint angles in;
//! 3. take a new feature measurement if one arrived, else predict the features from the last
//!    one and the joint motion since its exposure, s(t) = s(t_e) + J(q) (q(t) - q(t_e)) [4.20];
//! 4. safety: silent boards, failed bus cycles in a row, latched board faults, joint and velocity limits,
//!    operator stop; lost features make the controller hold (its controlled stop), and so
//!    does a measurement older than `max_frame_age_s` (the loop's hold; stalled: a stop);
//! 5. the controller's torques, [5.3] to volts, sent at the next tick's exchange.
//!
//! The run ends on its duration, when the measured feature error has settled, on an operator
//! stop, or on a fault; every ending stops every joint before returning.

use super::joints::{JointBus, JointReading};
use super::stats::{Stage, Timings};
use crate::control::{ControlInput, ControlOutput, Controller, Feature, VisualModel};
use crate::robot::Drives;
use nalgebra::{Vector2, Vector6};
use std::time::Instant;

/// A feature measurement from the camera and tracker.
#[derive(Debug, Clone)]
pub struct Measurement {
    /// Features in the order of the desired ones.
    pub features: Vec<Feature>,
    /// When the frame was exposed, on the backend's clock (s).
    pub exposure_t: f64,
}

/// What the loop runs against: the simulator or the live arm.
pub trait Backend {
    /// Seconds since the run started, on the backend's clock.
    fn now(&self) -> f64;
    /// Waits (live) or simulates (sim) until time `t`.
    fn wait_until(&mut self, t: f64);
    /// The joints.
    fn joints(&mut self) -> &mut dyn JointBus;
    /// A new measurement, if one arrived since the last poll. `q` is the joint position the
    /// loop read at `t`; `prediction` gives the features at any joint position (the tracker's
    /// search centres: a backend evaluates it at the frame's exposure, not at `t`).
    fn poll_features(
        &mut self,
        t: f64,
        q: &Vector6<f64>,
        prediction: &Prediction,
    ) -> Option<Measurement>;
    /// An operator stop (Ctrl-C, key press, a killed pipeline), with its reason.
    fn stop_requested(&mut self) -> Option<String> {
        None
    }
    /// Called after every tick (the simulator evaluates the true error here); returning true
    /// ends the run as [`EndReason::Finished`].
    fn observe(&mut self, _tick: &Tick) -> bool {
        false
    }
    /// Wall time the backend spent in its own stages (rendering, tracking, plant...), added to
    /// the loop's figures.
    fn stage_times(&self) -> Vec<(Stage, f64)> {
        Vec::new()
    }
}

/// Loop settings.
#[derive(Debug, Clone)]
pub struct LoopConfig {
    /// Control (bus) rate (Hz).
    pub rate_hz: f64,
    /// Longest run (s).
    pub duration_s: f64,
    /// The boards' watchdog (ms): a host that stops commanding stops the arm within this.
    pub watchdog_ms: u16,
    /// How long a joint may go without answering before the loop stops the arm (s).
    pub max_silent_s: f64,
    /// Failed bus cycles in a row (a cycle with a dropped or corrupted reply, or a joint that
    /// did not answer) at which the loop stops the arm.
    pub max_failed_cycles_in_row: u32,
    /// Missed deadlines in a row tolerated before stopping.
    pub max_missed_in_row: u32,
    /// How long the controller holds after losing features, or with a stale measurement,
    /// before the joints are stopped (s).
    pub hold_s: f64,
    /// Oldest measurement the controller may command motion from (s, from the frame's exposure
    /// to the tick; before the first frame, from the loop's start).
    pub max_frame_age_s: f64,
    /// Joint speed limits (rad/s).
    pub velocity_limit: Vector6<f64>,
    /// Joint limits (rad): the run stops when a joint gets within `limit_margin_rad` of one.
    pub limits: [(f64, f64); 6],
    /// See `limits`.
    pub limit_margin_rad: f64,
    /// Preset the boards' positions to this pose at start (the arm is known to be there).
    pub home: Option<Vector6<f64>>,
    /// End once the measured error stayed under max(settle_px, settle_fraction x initial error)
    /// for `settle_s` (None: run the whole duration).
    pub settle_s: Option<f64>,
    /// See `settle_s`.
    pub settle_px: f64,
    /// See `settle_s`.
    pub settle_fraction: f64,
    /// Time constant of the velocity estimate from successive positions (s).
    pub velocity_filter_s: f64,
    /// Whether the controller needs features (false for joint moves: it runs from the first
    /// tick with no image).
    pub vision: bool,
}

impl Default for LoopConfig {
    fn default() -> Self {
        LoopConfig {
            rate_hz: 200.0,
            duration_s: 30.0,
            watchdog_ms: 100,
            max_silent_s: 0.02,
            max_failed_cycles_in_row: 3,
            max_missed_in_row: 20,
            hold_s: 1.0,
            // three periods of a 30 Hz camera
            max_frame_age_s: 0.1,
            velocity_limit: Vector6::repeat(3.0),
            limits: [(-f64::INFINITY, f64::INFINITY); 6],
            limit_margin_rad: 0.0,
            home: None,
            settle_s: Some(3.0),
            settle_px: 2.0,
            settle_fraction: 0.02,
            velocity_filter_s: 0.01,
            vision: true,
        }
    }
}

/// Why the loop ended.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
#[serde(tag = "kind", rename_all = "kebab-case")]
pub enum EndReason {
    /// The duration ran out.
    Duration,
    /// The measured feature error settled.
    Settled,
    /// The backend ended the run (the simulator's own end condition).
    Finished,
    /// Operator stop (Ctrl-C, key press).
    Operator {
        /// What the operator did.
        what: String,
    },
    /// Features were lost: the controller held, then the joints were stopped.
    FeaturesLost,
    /// The camera or the tracker stalled: no measurement younger than the frame-age limit
    /// for longer than the hold; the arm held, then the joints were stopped.
    CameraStalled {
        /// Age of the latest measurement at the stop (s).
        age_s: f64,
    },
    /// A joint stopped answering.
    BoardSilent {
        /// Joint number (1-based).
        joint: usize,
    },
    /// Too many failed bus cycles in a row.
    BusErrors {
        /// Failed cycles in a row.
        in_row: u32,
        /// Bus errors counted in the whole run.
        errors: u64,
    },
    /// The bus failed outright (port gone).
    BusFailed {
        /// The error.
        error: String,
    },
    /// A board latched a fault (watchdog, e-stop, over-current, driver).
    BoardFault {
        /// Joint number (1-based).
        joint: usize,
        /// The fault bits.
        fault: String,
    },
    /// A joint's board reset during the run (seen by its unconfigured latch): every joint was
    /// stopped, and the run ends rather than drive on with a board that lost its configuration.
    BoardReset {
        /// Joint number (1-based).
        joint: usize,
        /// Why it reset, as the board reports it (`power-on`, `watchdog`, ...).
        cause: String,
    },
    /// A joint came too close to a limit.
    JointLimit {
        /// Joint number (1-based).
        joint: usize,
        /// Its angle (rad).
        q: f64,
    },
    /// A joint moved faster than its limit.
    VelocityLimit {
        /// Joint number (1-based).
        joint: usize,
        /// Its speed (rad/s).
        qd: f64,
    },
    /// The loop could not keep its rate.
    MissedDeadlines {
        /// Deadlines missed in a row.
        in_row: u32,
    },
}

impl EndReason {
    /// Whether the run ended on a fault or safety stop rather than normally.
    pub fn is_fault(&self) -> bool {
        !matches!(
            self,
            EndReason::Duration | EndReason::Settled | EndReason::Finished
        )
    }
}

/// One tick, as the loop saw it.
#[derive(Debug, Clone)]
pub struct Tick<'a> {
    /// Scheduled time (s).
    pub t: f64,
    /// Measured joints.
    pub q: Vector6<f64>,
    /// Estimated joint velocities.
    pub qd: Vector6<f64>,
    /// Features the controller used (measured or predicted).
    pub features: &'a [Feature],
    /// Desired features.
    pub desired: &'a [Vector2<f64>],
    /// A new measurement arrived this tick.
    pub new_frame: bool,
    /// The controller's torques (N m).
    pub tau: Vector6<f64>,
    /// Commanded volts (sent at the next exchange).
    pub volts: Vector6<f64>,
    /// The controller is in its controlled stop.
    pub holding: bool,
    /// Mean measured feature error (px; lost features excluded, NaN if none).
    pub error_px: f64,
}

/// The loop's result.
#[derive(Debug, Clone, serde::Serialize)]
pub struct LoopReport {
    /// Why it ended.
    pub end: EndReason,
    /// When it ended (s, backend clock).
    pub t_end: f64,
    /// Ticks run.
    pub ticks: u64,
    /// Feature measurements received.
    pub frames: u64,
    /// When features were first lost (s).
    pub lost_at_s: Option<f64>,
    /// Final measured feature error (px).
    pub final_error_px: f64,
    /// Initial measured feature error (px).
    pub initial_error_px: f64,
    /// Whether every joint was commanded to stop at the end and the command went out.
    pub joints_stopped: bool,
    /// Bus errors counted.
    pub bus_errors: u64,
    /// Per-stage timings, jitter, missed deadlines, latency.
    pub timings: Timings,
}

fn mean_error(features: &[Feature], desired: &[Vector2<f64>]) -> f64 {
    let (mut sum, mut n) = (0.0, 0usize);
    for (f, d) in features.iter().zip(desired) {
        if !f.lost {
            sum += (f.px - d).norm();
            n += 1;
        }
    }
    if n == 0 {
        f64::NAN
    } else {
        sum / n as f64
    }
}

/// The features as a function of the joints, linearised about the latest measurement [4.20]:
/// s(q) = s(q_e) + J (q - q_e), with the system Jacobian J of §6 evaluated at the joints of the
/// tick that built it. Empty before the first measurement; when a feature of the measurement is
/// lost the prediction keeps the measurement as it is (nothing to extrapolate from).
#[derive(Debug, Clone, Default)]
pub struct Prediction {
    base: Vec<Feature>,
    q_e: Vector6<f64>,
    j: Option<nalgebra::DMatrix<f64>>,
}

impl Prediction {
    /// Linearises about the measurement `m` taken at `q_e`, with J evaluated at `q`.
    pub fn new(model: &VisualModel, m: &[Feature], q_e: &Vector6<f64>, q: &Vector6<f64>) -> Self {
        let j = (!m.iter().any(|f| f.lost) && m.len() == model.n_features()).then(|| {
            let px: Vec<Vector2<f64>> = m.iter().map(|f| f.px).collect();
            let l = model.image_jacobian(&px, &model.depth.depths());
            model.system_jacobian(&l, q)
        });
        Prediction {
            base: m.to_vec(),
            q_e: *q_e,
            j,
        }
    }

    /// The predicted features at joint position `q`.
    pub fn at(&self, q: &Vector6<f64>) -> Vec<Feature> {
        let Some(j) = &self.j else {
            return self.base.clone();
        };
        let ds = j * nalgebra::DVector::from_iterator(6, (q - self.q_e).iter().copied());
        self.base
            .iter()
            .enumerate()
            .map(|(k, f)| Feature {
                px: f.px + Vector2::new(ds[2 * k], ds[2 * k + 1]),
                lost: f.lost,
            })
            .collect()
    }

    /// [`Prediction::at`] as tracker search centres (none for a lost feature).
    pub fn hints_at(&self, q: &Vector6<f64>) -> Vec<Option<(f32, f32)>> {
        self.at(q)
            .iter()
            .map(|f| (!f.lost).then_some((f.px.x as f32, f.px.y as f32)))
            .collect()
    }

    /// True before the first measurement.
    pub fn is_empty(&self) -> bool {
        self.base.is_empty()
    }
}

/// Runs the loop until it ends; every ending stops the joints.
pub fn run(
    backend: &mut dyn Backend,
    ctrl: &mut dyn Controller,
    model: &VisualModel,
    drives: &Drives,
    desired: &[Vector2<f64>],
    cfg: &LoopConfig,
    mut log: Option<&mut super::log::RunLog>,
) -> LoopReport {
    let period = 1.0 / cfg.rate_hz;
    let mut timings = Timings::new(period);
    let report =
        |end: EndReason, backend: &mut dyn Backend, t: f64, timings: Timings, st: &State| {
            // A soft stop (duty 0) after a normal end; an emergency stop as well after a fault.
            let stopped = backend.joints().stop(end.is_fault()).is_ok();
            let mut timings = timings;
            for (stage, s) in backend.stage_times() {
                timings.add_total(stage, s);
            }
            timings.finish();
            LoopReport {
                end,
                t_end: t,
                ticks: st.ticks,
                frames: st.frames,
                lost_at_s: st.lost_at,
                final_error_px: st.last_error,
                initial_error_px: st.initial_error.unwrap_or(f64::NAN),
                joints_stopped: stopped,
                bus_errors: st.bus_errors,
                timings,
            }
        };
    let mut st = State::default();
    let t0 = backend.now();
    let first = match backend.joints().start(cfg.watchdog_ms, cfg.home.as_ref()) {
        Ok(r) => r,
        Err(e) => {
            return report(
                EndReason::BusFailed {
                    error: e.to_string(),
                },
                backend,
                t0,
                timings,
                &st,
            )
        }
    };
    // A fault latched when the joints started (an e-stop since the start-up check): nothing
    // is driven.
    if let Some((i, fault)) = first.latched_fault.clone() {
        let now = backend.now();
        return report(
            EndReason::BoardFault {
                joint: i + 1,
                fault,
            },
            backend,
            now,
            timings,
            &st,
        );
    }
    let n_joints = backend.joints().len();
    ctrl.reset(&first.q);
    let mut q = first.q;
    let mut qd = Vector6::zeros();
    let mut last_read_t = backend.now();
    let mut volts = Vector6::zeros();
    // (features, q at exposure) of the latest measurement.
    let mut latest: Option<(Vec<Feature>, Vector6<f64>, f64)> = None;
    let mut q_history: std::collections::VecDeque<(f64, Vector6<f64>)> = Default::default();
    let mut last_answer = [backend.now(); 6];
    let mut missed_in_row = 0u32;
    // Since when the latest measurement has been too old, and the hold it makes.
    let mut stale_since: Option<f64> = None;
    let mut stale_hold = crate::control::hold::Hold::new();
    // Failed bus cycles in a row, and which joints missed every one of them.
    let mut failed_in_row = 0u32;
    let mut unanswered_in_row = [true; 6];
    let mut last_out_of_band = 0.0;
    let mut k: u64 = 0;
    let start = backend.now();
    loop {
        let t_k = start + k as f64 * period;
        let wall = Instant::now();
        backend.wait_until(t_k);
        timings.add(Stage::Wait, wall.elapsed().as_secs_f64());
        let now = backend.now();
        timings.lateness(now - t_k);
        if t_k - start >= cfg.duration_s {
            return report(EndReason::Duration, backend, now, timings, &st);
        }
        if let Some(what) = backend.stop_requested() {
            return report(EndReason::Operator { what }, backend, now, timings, &st);
        }
        // 2. The bus.
        let wall = Instant::now();
        let reading: JointReading = match backend.joints().exchange(&volts) {
            Ok(r) => r,
            Err(e) => {
                return report(
                    EndReason::BusFailed {
                        error: e.to_string(),
                    },
                    backend,
                    now,
                    timings,
                    &st,
                )
            }
        };
        timings.add(Stage::Bus, wall.elapsed().as_secs_f64());
        let t_read = backend.now();
        st.bus_errors += reading.errors as u64;
        for (i, last) in last_answer.iter_mut().enumerate().take(n_joints) {
            if reading.answered[i] {
                *last = t_read;
            } else if t_read - *last > cfg.max_silent_s {
                return report(
                    EndReason::BoardSilent { joint: i + 1 },
                    backend,
                    t_read,
                    timings,
                    &st,
                );
            }
        }
        let answered_all = (0..n_joints).all(|i| reading.answered[i]);
        if reading.errors > 0 || !answered_all {
            failed_in_row += 1;
            for (i, u) in unanswered_in_row.iter_mut().enumerate() {
                *u &= !reading.answered[i];
            }
        } else {
            failed_in_row = 0;
            unanswered_in_row = [true; 6];
        }
        if failed_in_row >= cfg.max_failed_cycles_in_row.max(1) {
            // A joint missing from every one of those cycles is a silent board: say which.
            let end = match (0..n_joints).find(|&i| unanswered_in_row[i]) {
                Some(i) => EndReason::BoardSilent { joint: i + 1 },
                None => EndReason::BusErrors {
                    in_row: failed_in_row,
                    errors: st.bus_errors,
                },
            };
            return report(end, backend, t_read, timings, &st);
        }
        if let Some((i, cause)) = reading.board_reset.clone() {
            return report(
                EndReason::BoardReset {
                    joint: i + 1,
                    cause,
                },
                backend,
                t_read,
                timings,
                &st,
            );
        }
        if let Some((i, fault)) = reading.latched_fault.clone() {
            return report(
                EndReason::BoardFault {
                    joint: i + 1,
                    fault,
                },
                backend,
                t_read,
                timings,
                &st,
            );
        }
        let dt_read = t_read - last_read_t;
        if dt_read > 0.0 && st.ticks > 0 {
            let raw = (reading.q - q) / dt_read;
            let a = dt_read / (cfg.velocity_filter_s + dt_read);
            qd += (raw - qd) * a;
        }
        last_read_t = t_read;
        q = reading.q;
        q_history.push_back((t_read, q));
        while q_history.len() > 256 {
            q_history.pop_front();
        }
        for i in 0..n_joints {
            let (lo, hi) = cfg.limits[i];
            if q[i] < lo + cfg.limit_margin_rad || q[i] > hi - cfg.limit_margin_rad {
                return report(
                    EndReason::JointLimit {
                        joint: i + 1,
                        q: q[i],
                    },
                    backend,
                    t_read,
                    timings,
                    &st,
                );
            }
            if qd[i].abs() > cfg.velocity_limit[i] {
                return report(
                    EndReason::VelocityLimit {
                        joint: i + 1,
                        qd: qd[i],
                    },
                    backend,
                    t_read,
                    timings,
                    &st,
                );
            }
        }
        // 3. Features: measured, or predicted from the joint motion since the exposure.
        let prediction = latest
            .as_ref()
            .map(|(f, q_e, _)| Prediction::new(model, f, q_e, &q))
            .unwrap_or_default();
        let wall = Instant::now();
        let m = backend.poll_features(t_read, &q, &prediction);
        timings.add(Stage::Vision, wall.elapsed().as_secs_f64());
        let new_frame = m.is_some();
        let features = match m {
            Some(m) => {
                st.frames += 1;
                let q_e = q_history
                    .iter()
                    .rev()
                    .find(|(t, _)| *t <= m.exposure_t + 1e-9)
                    .or(q_history.front())
                    .map_or(q, |(_, q)| *q);
                timings.latency(t_read - m.exposure_t);
                latest = Some((m.features.clone(), q_e, m.exposure_t));
                Prediction::new(model, &m.features, &q_e, &q).at(&q)
            }
            None => prediction.at(&q),
        };
        // The age of what the controller would act on: from the latest frame's exposure (before
        // the first frame, from the loop's start) to this tick. Too old: the arm holds where it
        // is, and a camera or tracker stalled for longer than the hold ends the run.
        let age = latest
            .as_ref()
            .map_or(t_read - start, |(_, _, exposed)| t_read - exposed);
        let stale = cfg.vision && age > cfg.max_frame_age_s;
        if stale {
            let since = *stale_since.get_or_insert(t_read);
            if t_read - since > cfg.hold_s {
                return report(
                    EndReason::CameraStalled { age_s: age },
                    backend,
                    t_read,
                    timings,
                    &st,
                );
            }
        } else {
            stale_since = None;
            stale_hold.release();
        }
        if features.is_empty() && cfg.vision && !stale {
            // No frame yet: hold still under gravity compensation.
            let g = crate::robot::gravload(&model.robot, &q);
            volts = drives.torque_to_volts(&qd, &g);
            backend.observe(&Tick {
                t: t_k,
                q,
                qd,
                features: &features,
                desired,
                new_frame: false,
                tau: g,
                volts,
                holding: false,
                error_px: f64::NAN,
            });
            k += 1;
            st.ticks += 1;
            continue;
        }
        // 4./5. The controller; on a stale measurement, the hold instead.
        let wall = Instant::now();
        let out = if stale {
            ControlOutput {
                tau: stale_hold.torque(&model.robot, drives, &q, &qd, period),
                stopped: true,
            }
        } else {
            ctrl.step(&ControlInput {
                features: &features,
                new_frame,
                desired,
                q,
                qd,
                dt: period,
            })
        };
        volts = drives.torque_to_volts(&qd, &out.tau);
        if !volts.iter().all(|v| v.is_finite()) {
            volts = Vector6::zeros();
        }
        timings.add(Stage::Control, wall.elapsed().as_secs_f64());
        let e = mean_error(&features, desired);
        if e.is_finite() {
            st.last_error = e;
            st.initial_error.get_or_insert(e);
        }
        if out.stopped && !stale && st.lost_at.is_none() {
            st.lost_at = Some(t_read);
        }
        let tick = Tick {
            t: t_k,
            q,
            qd,
            features: &features,
            desired,
            new_frame,
            tau: out.tau,
            volts,
            holding: out.stopped,
            error_px: e,
        };
        if let Some(l) = log.as_deref_mut() {
            l.write(&tick, backend.now() - t_k);
        }
        let finished = backend.observe(&tick);
        st.ticks += 1;
        k += 1;
        // Deadline: the tick's work must end before the next tick is due.
        let done = backend.now();
        if done > t_k + period {
            timings.missed();
            missed_in_row += 1;
            // Catch up rather than run a burst of late ticks.
            let behind = ((done - start) / period).floor() as u64;
            k = k.max(behind);
            if missed_in_row > cfg.max_missed_in_row {
                return report(
                    EndReason::MissedDeadlines {
                        in_row: missed_in_row,
                    },
                    backend,
                    done,
                    timings,
                    &st,
                );
            }
        } else {
            missed_in_row = 0;
        }
        if finished {
            return report(EndReason::Finished, backend, done, timings, &st);
        }
        if let Some(tl) = st.lost_at {
            if t_read - tl > cfg.hold_s {
                return report(EndReason::FeaturesLost, backend, done, timings, &st);
            }
        }
        if let (Some(w), Some(e0)) = (cfg.settle_s, st.initial_error) {
            let band = cfg.settle_px.max(cfg.settle_fraction * e0);
            if e.is_nan() || e > band {
                last_out_of_band = t_read;
            } else if t_read - last_out_of_band > w {
                return report(EndReason::Settled, backend, done, timings, &st);
            }
        }
    }
}

/// Counters of one run.
#[derive(Debug, Default)]
struct State {
    ticks: u64,
    frames: u64,
    bus_errors: u64,
    lost_at: Option<f64>,
    last_error: f64,
    initial_error: Option<f64>,
}
