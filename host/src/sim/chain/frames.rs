//! The camera's frames rendered and tracked beside the loop, on the other threads of its pool.
//!
//! Why: a frame's features reach the controller one frame period after its shutter
//! ([`super::backend`]), and nothing the loop does in that period (the bus, the boards, the
//! controller on the features before, the arm) depends on them. So the frame is rendered and
//! tracked beside those 33 ticks instead of before them, and the loop waits for it only when
//! its features are due or the next shutter needs the tracker. Everything a frame reads is
//! taken at its shutter, and the renderer's and tracker's results do not depend on the thread
//! they run on, so a run is the same to the bit as one that renders in line.
//!
//! A run started outside any thread pool (`vservo sim`) gets a pool of its own, the loop on
//! one of its threads and the frames on the others; waiting for a frame, the loop runs the
//! frame's work too. A run on a pool's thread already (a sweep's runs, which use every core
//! between them) renders in line: waiting there would run other runs' work.

use crate::render::{self, Region, RenderOptions, Scene};
use crate::robot::camera::Intrinsics;
use crate::vision::{AisTracker, FeatureState, GreyImage, VisionError};
use nalgebra::{Isometry3, Vector2};
use std::sync::mpsc;
use std::time::Instant;

/// What renders and tracks the frames: the tracker and the scene it looks at. A frame in
/// flight holds them.
pub(super) struct FrameWork {
    pub(super) tracker: AisTracker,
    pub(super) scene: Scene,
}

/// What one frame needs, taken at its shutter.
pub(super) struct FrameInputs {
    /// The camera's poses over the exposure ([`super::backend::exposure_poses`]).
    pub(super) poses: Vec<Isometry3<f64>>,
    pub(super) k: Intrinsics,
    pub(super) opts: RenderOptions,
    pub(super) noise_seed: u64,
    /// The pixels to render (`None`: the whole frame).
    pub(super) region: Option<Region>,
    /// Where an occluder hides features (raw pixels; empty: none).
    pub(super) hidden: Vec<Vector2<f64>>,
    /// The tracker's search hints (raw pixels).
    pub(super) hints: Vec<Option<(f32, f32)>>,
}

/// One frame rendered and tracked.
pub(super) struct FrameDone {
    pub(super) work: FrameWork,
    pub(super) img: GreyImage,
    pub(super) states: Result<Vec<FeatureState>, VisionError>,
    /// Wall time of the rendering and of the tracking (s).
    pub(super) render_s: f64,
    pub(super) track_s: f64,
}

/// Renders the frame and tracks the features in it.
pub(super) fn render_and_track(mut work: FrameWork, inputs: FrameInputs) -> FrameDone {
    let wall = Instant::now();
    let mut img = render::render_exposure_within(
        &work.scene,
        &inputs.poses,
        &inputs.k,
        &inputs.opts,
        inputs.noise_seed,
        inputs.region.as_ref(),
    );
    if !inputs.hidden.is_empty() {
        super::backend::occlude(&mut img, &inputs.hidden, 30);
    }
    let render_s = wall.elapsed().as_secs_f64();
    let wall = Instant::now();
    let states = work.tracker.update_with_hints(&img, &inputs.hints);
    FrameDone {
        work,
        img,
        states,
        render_s,
        track_s: wall.elapsed().as_secs_f64(),
    }
}

/// Where frames are rendered and tracked.
pub(super) struct FrameThreads {
    /// Beside the loop, on the other threads of its pool ([`super::run_chain`]); else in line,
    /// when the shutter closes.
    beside: bool,
}

impl FrameThreads {
    pub(super) fn new(beside: bool) -> Self {
        Self { beside }
    }

    /// Starts rendering and tracking a frame.
    pub(super) fn start(&self, work: FrameWork, inputs: FrameInputs) -> InFlight {
        if !self.beside {
            return InFlight {
                done: Some(Box::new(render_and_track(work, inputs))),
                running: None,
            };
        }
        let (tx, rx) = mpsc::sync_channel(1);
        rayon::spawn(move || {
            // a panic is carried to the loop, which waits for this frame (a panic in a
            // spawned job would otherwise abort the process)
            let done = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
                render_and_track(work, inputs)
            }));
            // the loop has gone: nobody wants the frame
            let _ = tx.send(done);
        });
        InFlight {
            done: None,
            running: Some(rx),
        }
    }
}

/// A frame being rendered and tracked beside the loop, or done.
pub(super) struct InFlight {
    done: Option<Box<FrameDone>>,
    running: Option<mpsc::Receiver<std::thread::Result<FrameDone>>>,
}

impl InFlight {
    /// The frame, once it is done.
    pub(super) fn wait(mut self) -> FrameDone {
        if let Some(done) = self.done.take() {
            return *done;
        }
        let rx = self
            .running
            .take()
            .expect("a frame is either done or running");
        match help_until(&rx) {
            Ok(done) => done,
            Err(panic) => std::panic::resume_unwind(panic),
        }
    }
}

impl Drop for InFlight {
    /// A run that ends with a frame in flight waits for it, so that no frame outlives its run.
    fn drop(&mut self) {
        if let Some(rx) = self.running.take() {
            let _ = help_until(&rx);
        }
    }
}

/// Waits for the frame of `rx`, meanwhile running work of the pool: the frame's own parallel
/// loops, or the frame itself if no other thread has taken it (a pool of one thread has no
/// other). The pool is the run's own ([`super::run_chain`]), so that work is this run's.
fn help_until(
    rx: &mpsc::Receiver<std::thread::Result<FrameDone>>,
) -> std::thread::Result<FrameDone> {
    loop {
        match rx.try_recv() {
            Ok(done) => return done,
            Err(mpsc::TryRecvError::Disconnected) => {
                panic!("the camera's thread ended without its frame")
            }
            Err(mpsc::TryRecvError::Empty) => {}
        }
        if rayon::yield_now() != Some(rayon::Yield::Executed) {
            // nothing to help with now: the frame is on another thread, which may yet split
            // off work
            match rx.recv_timeout(std::time::Duration::from_micros(50)) {
                Ok(done) => return done,
                Err(mpsc::RecvTimeoutError::Timeout) => {}
                Err(mpsc::RecvTimeoutError::Disconnected) => {
                    panic!("the camera's thread ended without its frame")
                }
            }
        }
    }
}
