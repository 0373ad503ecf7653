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

use super::joints::JointReading;
use super::stats::{Stage, Timings};
use crate::control::{ControlInput, ControlOutput, Controller, Feature, VisualModel};
use crate::robot::Drives;
use nalgebra::{Vector2, Vector6};
use std::time::Instant;

mod backend;
mod predict;
mod settings;
#[cfg(test)]
mod tests;

pub use backend::{Backend, Measurement, Tick};
pub use predict::Prediction;
pub use settings::{EndReason, LoopConfig, LoopReport};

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
    let mut qd = Vector6::<f64>::zeros();
    // when each joint's angle in `q` was sampled
    let mut sampled_t = [backend.now(); 6];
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
        // Each joint's velocity over the time between its own samples: legacy boards are read
        // one after another, and a cycle's reads can be milliseconds apart on a loaded host,
        // where the times of the reads' ends would make a jog's steady motion look several
        // times as fast as it is (and trip the velocity limit).
        for i in 0..6 {
            let t = t_read - reading.age_s[i];
            let dt = t - sampled_t[i];
            if dt > 0.0 && st.ticks > 0 {
                let raw = (reading.q[i] - q[i]) / dt;
                let a = dt / (cfg.velocity_filter_s + dt);
                qd[i] += (raw - qd[i]) * a;
            }
            sampled_t[i] = t;
        }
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
