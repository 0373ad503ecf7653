//! The live backend of the servo loop: the wall clock, the joints on a real transport, and a
//! vision pipeline of two threads joined by bounded queues (capture -> tracker -> loop).
//!
//! The capture thread grabs frames and hands each to the tracker through a queue of one: when
//! the tracker is still busy the older frame is dropped (and counted), so the loop always works
//! on the newest view rather than on a backlog. The tracker thread searches each frame around
//! the loop's feature prediction evaluated at the joints of that frame's exposure (interpolated
//! from the loop's joint readings), not at the joints of now: a frame that waited 100 ms for the
//! tracker shows the arm where it was then. Measurements go back through a queue of two.

use super::joints::JointBus;
use super::run::{Backend, Measurement, Prediction, Tick};
use super::stats::Stage;
use crate::camera::{render::SharedJoints, CameraSource, Frame};
use crate::control::Feature;
use crate::vision::calib::Lens;
use crate::vision::AisTracker;
use nalgebra::{Vector2, Vector6};
use std::collections::VecDeque;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::mpsc::{sync_channel, Receiver, TryRecvError, TrySendError};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

/// Set to request a stop from anywhere (Ctrl-C handler, key press, a test).
pub type StopFlag = Arc<AtomicBool>;

/// What the tracker thread needs to place its search centres: the loop's latest prediction and
/// its recent joint readings (backend seconds, q).
#[derive(Default)]
struct Hints {
    prediction: Prediction,
    q_history: VecDeque<(f64, Vector6<f64>)>,
}

/// Joint readings kept for the exposure lookup: 2 s at 1 kHz.
const Q_HISTORY: usize = 2000;

impl Hints {
    /// The joints at time `t`, linearly interpolated between readings (the nearest at the ends).
    fn q_at(&self, t: f64) -> Option<Vector6<f64>> {
        let h = &self.q_history;
        let after = h.partition_point(|(ti, _)| *ti < t);
        match (after.checked_sub(1).and_then(|i| h.get(i)), h.get(after)) {
            (Some((t0, q0)), Some((t1, q1))) if t1 > t0 => {
                Some(q0 + (q1 - q0) * ((t - t0) / (t1 - t0)))
            }
            (_, Some((_, q))) | (Some((_, q)), None) => Some(*q),
            (None, None) => None,
        }
    }

    /// Search centres for a frame exposed at `t`.
    fn for_exposure(&self, t: f64) -> Vec<Option<(f32, f32)>> {
        match self.q_at(t) {
            Some(q) if !self.prediction.is_empty() => self.prediction.hints_at(&q),
            _ => Vec::new(),
        }
    }
}

type SharedHints = Arc<Mutex<Hints>>;
/// A caller's end condition.
type EndWhen = Box<dyn FnMut(&Tick) -> bool>;

/// A reason to stop, asked on every tick.
pub type StopHook = Arc<dyn Fn() -> Option<String> + Send + Sync>;
/// Called with every tick.
pub type TickHook = Arc<dyn Fn(&Tick) + Send + Sync>;
/// Called with every frame grabbed.
pub type FrameHook = Arc<dyn Fn(&Frame) + Send + Sync>;
/// Wraps every connection to the joints (to watch the bus's health).
pub type JointsHook = Arc<dyn Fn(Box<dyn JointBus>) -> Box<dyn JointBus> + Send + Sync>;

/// What an operator's front end (the station's page) attaches to a run, beside the CLI's
/// Ctrl-C: each hook is called from the loop's own thread or the capture thread, so it must
/// return at once (copy the data out, decide from shared flags).
#[derive(Clone, Default)]
pub struct Hooks {
    /// Asked on every tick: a reason to stop (an e-stop pressed, a page gone silent) ends the
    /// run as an operator stop with that reason, every joint stopped.
    pub stop: Option<StopHook>,
    /// Every tick, as the loop saw it (joints, features, volts, error).
    pub tick: Option<TickHook>,
    /// Every frame the capture thread grabbed, before the tracker sees it.
    pub frame: Option<FrameHook>,
    /// Every connection to the joints a command opens goes through this.
    pub joints: Option<JointsHook>,
}

/// Counters of the vision pipeline.
#[derive(Debug, Default)]
pub struct PipelineStats {
    /// Frames captured.
    pub captured: AtomicU64,
    /// Frames dropped because the tracker was busy.
    pub dropped: AtomicU64,
    /// Capture (grab) time, µs.
    pub capture_us: AtomicU64,
    /// Tracking time, µs.
    pub track_us: AtomicU64,
}

/// The live backend.
pub struct LiveBackend {
    start: Instant,
    joints: Box<dyn JointBus>,
    measurements: Option<Receiver<Result<Measurement, String>>>,
    hints: SharedHints,
    shared_q: Option<SharedJoints>,
    stop: StopFlag,
    halt_vision: Arc<AtomicBool>,
    stats: Arc<PipelineStats>,
    vision_error: Option<String>,
    end_when: Option<EndWhen>,
    hooks: Hooks,
}

impl LiveBackend {
    /// A backend on `joints`; without a camera (`jog`, `play`) the loop runs on joints alone.
    pub fn new(joints: Box<dyn JointBus>, stop: StopFlag) -> LiveBackend {
        LiveBackend {
            start: Instant::now(),
            joints,
            measurements: None,
            hints: Arc::new(Mutex::new(Hints::default())),
            shared_q: None,
            stop,
            halt_vision: Arc::new(AtomicBool::new(false)),
            stats: Arc::new(PipelineStats::default()),
            vision_error: None,
            end_when: None,
            hooks: Hooks::default(),
        }
    }

    /// The instant the backend's clock counts from: [`Backend::now`], and so every time in the
    /// loop's report (`lost_at_s`, `t_end`), is seconds since it.
    pub fn epoch(&self) -> Instant {
        self.start
    }

    /// Where the loop publishes the measured joint angles (for a rendered camera).
    pub fn publish_joints(mut self, q: SharedJoints) -> Self {
        self.shared_q = Some(q);
        self
    }

    /// Ends the run (as finished) when `f` says so.
    pub fn end_when(mut self, f: impl FnMut(&Tick) -> bool + 'static) -> Self {
        self.end_when = Some(Box::new(f));
        self
    }

    /// Attaches an operator front end's hooks (before [`LiveBackend::with_vision`], which
    /// hands the frame hook to the capture thread).
    pub fn with_hooks(mut self, hooks: Hooks) -> Self {
        self.hooks = hooks;
        self
    }

    /// Starts the capture and tracking threads. The tracker works on the raw frames; `lens`
    /// turns its features into the ideal pixels the loop works in, and the loop's predictions
    /// back into raw search centres ([`super::lens`]).
    pub fn with_vision(
        mut self,
        mut camera: Box<dyn CameraSource>,
        mut tracker: AisTracker,
        lens: Lens,
    ) -> Self {
        let (frame_tx, frame_rx) = sync_channel::<Frame>(1);
        let (meas_tx, meas_rx) = sync_channel::<Result<Measurement, String>>(2);
        let halt = self.halt_vision.clone();
        let stats = self.stats.clone();
        let err_tx = meas_tx.clone();
        let tap = self.hooks.frame.clone();
        std::thread::Builder::new()
            .name("capture".into())
            .spawn(move || {
                while !halt.load(Ordering::Relaxed) {
                    let t0 = Instant::now();
                    match camera.grab() {
                        Ok(f) => {
                            stats.captured.fetch_add(1, Ordering::Relaxed);
                            stats
                                .capture_us
                                .fetch_add(t0.elapsed().as_micros() as u64, Ordering::Relaxed);
                            if let Some(tap) = &tap {
                                tap(&f);
                            }
                            match frame_tx.try_send(f) {
                                Ok(()) => {}
                                Err(TrySendError::Full(_)) => {
                                    stats.dropped.fetch_add(1, Ordering::Relaxed);
                                }
                                Err(TrySendError::Disconnected(_)) => break,
                            }
                        }
                        Err(e) => {
                            let _ = err_tx.send(Err(e.to_string()));
                            break;
                        }
                    }
                }
            })
            .expect("spawn the capture thread");
        let halt = self.halt_vision.clone();
        let stats = self.stats.clone();
        let hints = self.hints.clone();
        let start = self.start;
        std::thread::Builder::new()
            .name("tracker".into())
            .spawn(move || {
                while !halt.load(Ordering::Relaxed) {
                    let frame = match frame_rx.recv_timeout(Duration::from_millis(200)) {
                        Ok(f) => f,
                        Err(std::sync::mpsc::RecvTimeoutError::Timeout) => continue,
                        Err(_) => break,
                    };
                    let exposure_t = frame
                        .captured
                        .saturating_duration_since(start)
                        .as_secs_f64();
                    let h = hints
                        .lock()
                        .map(|h| h.for_exposure(exposure_t))
                        .unwrap_or_default();
                    let h = super::lens::hints_to_raw(&lens, h);
                    let t0 = Instant::now();
                    let r = tracker.update_with_hints(&frame.image, &h);
                    stats
                        .track_us
                        .fetch_add(t0.elapsed().as_micros() as u64, Ordering::Relaxed);
                    let m = r
                        .map(|states| {
                            let mut features: Vec<Feature> = states
                                .iter()
                                .map(|s| Feature {
                                    px: Vector2::new(s.u as f64, s.v as f64),
                                    lost: s.lost,
                                })
                                .collect();
                            super::lens::to_ideal(&lens, &mut features);
                            Measurement {
                                features,
                                exposure_t,
                            }
                        })
                        .map_err(|e| format!("tracker: {e}"));
                    if meas_tx.send(m).is_err() {
                        break;
                    }
                }
            })
            .expect("spawn the tracker thread");
        self.measurements = Some(meas_rx);
        self
    }

    /// Counters of the vision pipeline.
    pub fn pipeline(&self) -> &PipelineStats {
        &self.stats
    }

    /// A camera or tracker failure that ended the vision pipeline.
    pub fn vision_error(&self) -> Option<&str> {
        self.vision_error.as_deref()
    }
}

impl Drop for LiveBackend {
    fn drop(&mut self) {
        self.halt_vision.store(true, Ordering::Relaxed);
    }
}

impl Backend for LiveBackend {
    fn now(&self) -> f64 {
        self.start.elapsed().as_secs_f64()
    }

    fn wait_until(&mut self, t: f64) {
        let now = self.now();
        if t > now {
            std::thread::sleep(Duration::from_secs_f64(t - now));
        }
    }

    fn joints(&mut self) -> &mut dyn JointBus {
        self.joints.as_mut()
    }

    fn poll_features(
        &mut self,
        t: f64,
        q: &Vector6<f64>,
        prediction: &Prediction,
    ) -> Option<Measurement> {
        if let Ok(mut h) = self.hints.lock() {
            h.prediction = prediction.clone();
            if h.q_history.len() == Q_HISTORY {
                h.q_history.pop_front();
            }
            h.q_history.push_back((t, *q));
        }
        let rx = self.measurements.as_ref()?;
        let mut latest = None;
        loop {
            match rx.try_recv() {
                Ok(Ok(m)) => latest = Some(m),
                Ok(Err(e)) => {
                    self.vision_error = Some(e);
                    break;
                }
                Err(TryRecvError::Empty) => break,
                Err(TryRecvError::Disconnected) => {
                    self.vision_error
                        .get_or_insert_with(|| "the vision pipeline stopped".into());
                    break;
                }
            }
        }
        latest
    }

    fn stop_requested(&mut self) -> Option<String> {
        if self.stop.load(Ordering::Relaxed) {
            return Some("operator stop (Ctrl-C)".into());
        }
        if let Some(why) = self.hooks.stop.as_ref().and_then(|f| f()) {
            return Some(why);
        }
        self.vision_error
            .as_ref()
            .map(|e| format!("vision pipeline failed: {e}"))
    }

    fn observe(&mut self, tick: &Tick) -> bool {
        if let Some(q) = &self.shared_q {
            if let Ok(mut s) = q.lock() {
                *s = tick.q;
            }
        }
        if let Some(f) = &self.hooks.tick {
            f(tick);
        }
        self.end_when.as_mut().is_some_and(|f| f(tick))
    }

    fn stage_times(&self) -> Vec<(Stage, f64)> {
        vec![
            (
                Stage::Render,
                self.stats.capture_us.load(Ordering::Relaxed) as f64 * 1e-6,
            ),
            (
                Stage::Track,
                self.stats.track_us.load(Ordering::Relaxed) as f64 * 1e-6,
            ),
        ]
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn joints_at_an_exposure_are_interpolated_between_readings() {
        let mut h = Hints::default();
        assert_eq!(h.q_at(0.5), None);
        h.q_history.push_back((1.0, Vector6::repeat(1.0)));
        h.q_history.push_back((2.0, Vector6::repeat(3.0)));
        assert_eq!(h.q_at(1.25), Some(Vector6::repeat(1.5)));
        // Before the first reading and after the last: the nearest reading.
        assert_eq!(h.q_at(0.0), Some(Vector6::repeat(1.0)));
        assert_eq!(h.q_at(5.0), Some(Vector6::repeat(3.0)));
        // Without a prediction there is nothing to search around.
        assert!(h.for_exposure(1.5).is_empty());
    }
}
