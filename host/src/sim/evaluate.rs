//! How a simulated run is judged: on the true (noise-free) projection of the target points by
//! the true camera, sampled at the camera rate, whatever the controller was fed (exact
//! features, tracked features, predictions). One evaluator serves the exact-feature runner and
//! the whole chain, so their summaries compare like with like.

use super::runner::{
    Summary, TraceSample, CONVERGED_PX, SETTLING_FRACTION, TRACKING_BAND_PX, WRONG_POSE_CM,
};
use crate::control::Adaptation;
use crate::scenario::world::World;
use crate::scenario::{MotionKind, Scenario};
use nalgebra::{Isometry3, Point3, Vector2, Vector6};

/// Mean pixel distance of projected points from the desired ones (a point behind the camera
/// counts as 10^4 px).
pub fn mean_error(px: &[Option<Vector2<f64>>], desired: &[Vector2<f64>]) -> f64 {
    let n = desired.len().max(1) as f64;
    px.iter()
        .zip(desired)
        .map(|(p, d)| p.map_or(1e4, |p| (p - d).norm()))
        .sum::<f64>()
        / n
}

/// Running evaluation of one run.
#[derive(Debug, Clone)]
pub struct Evaluator {
    fps: f64,
    duration: f64,
    moving: bool,
    stop_when_settled_s: Option<f64>,
    trace_every: usize,
    frame_index: usize,
    err_sum: f64,
    err2_sum: f64,
    frames: usize,
    initial: Option<f64>,
    last_err: f64,
    last_out_of_band: f64,
    /// When the controller first made its controlled stop.
    pub lost_at: Option<f64>,
    /// Largest joint torque commanded (N m).
    pub max_tau: f64,
    /// Trace samples.
    pub trace: Vec<TraceSample>,
    last_t: f64,
    adaptation: Option<Adaptation>,
    /// (t, true error px, camera position, desired camera position) at every frame, for the
    /// error after settling and a moving target's lag.
    frames_seen: Vec<(f64, f64, [f64; 3], [f64; 3])>,
}

/// Longest lag searched for (s): a few frames of latency and the loop's response are well
/// inside it.
const MAX_LAG_S: f64 = 2.0;

impl Evaluator {
    /// An evaluator for scenario `s` over `duration` s; it asks to stop `stop_when_settled_s`
    /// after a static target's error settled, and records every `trace_every` camera frames.
    pub fn new(
        s: &Scenario,
        duration: f64,
        stop_when_settled_s: Option<f64>,
        trace_every: usize,
    ) -> Evaluator {
        Evaluator {
            fps: s.camera_fps,
            duration,
            moving: s.target_motion.kind != MotionKind::None,
            stop_when_settled_s,
            trace_every,
            frame_index: 0,
            err_sum: 0.0,
            err2_sum: 0.0,
            frames: 0,
            initial: None,
            last_err: 0.0,
            last_out_of_band: 0.0,
            lost_at: None,
            max_tau: 0.0,
            trace: Vec::new(),
            last_t: 0.0,
            adaptation: None,
            frames_seen: Vec::new(),
        }
    }

    /// The band the error must enter and stay in: for a static target max(CONVERGED_PX,
    /// SETTLING_FRACTION x the initial error); for a moving one TRACKING_BAND_PX.
    fn band(&self, e0: f64) -> f64 {
        if self.moving {
            TRACKING_BAND_PX
        } else {
            CONVERGED_PX.max(SETTLING_FRACTION * e0)
        }
    }

    /// What a simulated backend's [`crate::servo::Backend::observe`] does after every tick:
    /// notes the controller's output and the adaptive law's estimate, then samples the true
    /// error with the camera at `cam` and the arm at `q`. True ends the run: settled, or the
    /// arm state blew up; after a loss the loop's own hold-then-stop decides the end.
    pub fn observe(
        &mut self,
        world: &World,
        tick: &crate::servo::Tick,
        cam: &Isometry3<f64>,
        q: &Vector6<f64>,
        adaptation: Option<Adaptation>,
    ) -> bool {
        self.control(tick.t, &tick.tau, tick.holding);
        self.adapt(adaptation);
        let pts = world.points_at(tick.t);
        let done = self.sample(world, tick.t, cam, &pts, q, tick.holding);
        done && self.lost_at.is_none()
    }

    /// Notes the controller's output at `t` (its torque and whether it is holding).
    fn control(&mut self, t: f64, tau: &Vector6<f64>, stopped: bool) {
        self.max_tau = self.max_tau.max(tau.amax());
        if stopped && self.lost_at.is_none() {
            self.lost_at = Some(t);
        }
    }

    /// Notes the adaptive law's latest [`Adaptation`] (recorded with the next trace sample).
    fn adapt(&mut self, a: Option<Adaptation>) {
        self.adaptation = a;
    }

    /// Samples the true error at `t` if a camera frame is due; returns true when the run can end
    /// (settled long enough, held long enough after a loss, or the arm state blew up).
    fn sample(
        &mut self,
        world: &World,
        t: f64,
        cam: &Isometry3<f64>,
        pts: &[Point3<f64>],
        q: &Vector6<f64>,
        stopped: bool,
    ) -> bool {
        self.last_t = t;
        let frame_now = (t * self.fps).floor() as usize;
        if frame_now < self.frame_index {
            return false;
        }
        self.frame_index = frame_now + 1;
        let px = world.camera.project_world(cam, pts);
        let e = mean_error(&px, &world.desired_px);
        let e0 = *self.initial.get_or_insert(e);
        self.err_sum += e;
        self.err2_sum += e * e;
        self.frames += 1;
        self.last_err = e;
        let band = self.band(e0);
        self.frames_seen.push((
            t,
            e,
            cam.translation.vector.into(),
            world.desired_camera_at(t).translation.vector.into(),
        ));
        if e > band {
            self.last_out_of_band = t;
        }
        if self.trace_every > 0 && self.frames % self.trace_every == 1 % self.trace_every {
            self.trace.push(TraceSample {
                t,
                error_px: e,
                features: px
                    .iter()
                    .map(|p| p.map_or([f64::NAN; 2], |p| [p.x, p.y]))
                    .collect(),
                q: (*q).into(),
                camera_xyz: cam.translation.vector.into(),
                stopped,
                adaptation: self.adaptation,
            });
        }
        let settled_long = self
            .stop_when_settled_s
            .is_some_and(|w| !self.moving && t - self.last_out_of_band > w && e < band);
        let hold_done = self.lost_at.is_some_and(|tl| t - tl > 1.0);
        settled_long || hold_done || !q.iter().all(|x| x.is_finite())
    }

    /// RMS of the true error over the frames after `ts` (None if there are none).
    fn rms_after(&self, ts: f64) -> Option<f64> {
        let after: Vec<f64> = self
            .frames_seen
            .iter()
            .filter(|f| f.0 > ts)
            .map(|f| f.1)
            .collect();
        (!after.is_empty())
            .then(|| (after.iter().map(|e| e * e).sum::<f64>() / after.len() as f64).sqrt())
    }

    /// How far the camera trails the pose that sees the moving target as desired, after `ts`:
    /// the delay tau (a whole number of frames, up to MAX_LAG_S) that brings the camera's path
    /// closest to the desired camera's path delayed by tau, in the mean distance over the
    /// frames whose delayed time is still after `ts`. None when too few frames follow `ts`.
    fn lag_after(&self, ts: f64) -> Option<f64> {
        let period = 1.0 / self.fps;
        let idx: Vec<usize> = (0..self.frames_seen.len())
            .filter(|&i| self.frames_seen[i].0 > ts)
            .collect();
        let first = *idx.first()?;
        let max_shift = (MAX_LAG_S / period).round() as usize;
        let dist = |a: &[f64; 3], b: &[f64; 3]| {
            ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2) + (a[2] - b[2]).powi(2)).sqrt()
        };
        let mut best: Option<(f64, usize)> = None;
        for shift in 0..=max_shift {
            let pairs: Vec<f64> = idx
                .iter()
                .filter(|&&i| i >= first + shift)
                .map(|&i| dist(&self.frames_seen[i].2, &self.frames_seen[i - shift].3))
                .collect();
            // Half the window at least, so a long shift is not judged on a few frames.
            if pairs.len() < (idx.len() / 2).max(2) {
                break;
            }
            let mean = pairs.iter().sum::<f64>() / pairs.len() as f64;
            if best.is_none_or(|(m, _)| mean < m) {
                best = Some((mean, shift));
            }
        }
        best.map(|(_, shift)| shift as f64 * period)
    }

    /// The summary at the end of the run, with the arm's final camera pose `cam`.
    pub fn finish(
        &self,
        s: &Scenario,
        world: &World,
        controller: &str,
        cam: &Isometry3<f64>,
        wall_time_s: f64,
    ) -> Summary {
        let sim_time = self.last_t;
        let e0 = self.initial.unwrap_or(0.0);
        let band = self.band(e0);
        let lost = self.lost_at.is_some();
        let last_err = self.last_err;
        let want = world.desired_camera_at(sim_time);
        let pose_cm = (cam.translation.vector - want.translation.vector).norm() * 100.0;
        let rot_deg = (cam.rotation.inverse() * want.rotation)
            .angle()
            .to_degrees();
        // A settled static-target run stops early; the rest of its duration counts at the
        // final error, so that means compare runs over the same horizon.
        let settled_early = !lost && !self.moving && last_err < band;
        let rest = if settled_early {
            ((self.duration - sim_time) * self.fps).max(0.0)
        } else {
            0.0
        };
        let (err_sum, err2_sum, frames) = (
            self.err_sum + rest * last_err,
            self.err2_sum + rest * last_err * last_err,
            self.frames as f64 + rest,
        );
        let mean = if frames > 0.0 { err_sum / frames } else { 0.0 };
        // Converged: the error entered the band and stayed in it to the end, for a static and
        // a moving target alike.
        let converged = !lost && last_err < band && self.frames > 0;
        let settling = converged.then_some(self.last_out_of_band);
        Summary {
            scenario: s.name.clone(),
            controller: controller.to_string(),
            converged,
            settling_time_s: settling,
            final_feature_error_px: last_err,
            mean_feature_error_px: mean,
            rms_feature_error_px: if frames > 0.0 {
                (err2_sum / frames).sqrt()
            } else {
                0.0
            },
            initial_feature_error_px: e0,
            features_lost: lost,
            lost_at_s: self.lost_at,
            final_pose_error_cm: pose_cm,
            final_rotation_error_deg: rot_deg,
            wrong_pose: converged
                && !self.moving
                && pose_cm > WRONG_POSE_CM.max(0.02 * s.desired_depth_cm),
            max_torque_nm: self.max_tau,
            sim_time_s: sim_time,
            wall_time_s,
            band_px: band,
            rms_after_settling_px: settling.and_then(|ts| self.rms_after(ts)),
            // After settling, or over the run's second half when the error did not stay in
            // the band (a lag is still measurable).
            lag_s: (self.moving && !lost)
                .then(|| settling.unwrap_or(0.5 * sim_time))
                .and_then(|ts| self.lag_after(ts)),
            backend: String::new(),
            loop_ticks: 0,
            loop_end: String::new(),
        }
    }
}
