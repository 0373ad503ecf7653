//! The whole chain as the servo loop's backend: the simulated arm and boards advanced tick by
//! tick, the camera rendered and tracked at its frame rate, and the faults injected on time.

use super::*;

/// One per run, so the size of its variants does not matter.
#[allow(clippy::large_enum_variant)]
pub(super) enum Vision {
    Exact(ExactProjection),
    Tracked {
        /// The tracker and the scene, unless a frame in flight has them.
        work: Option<FrameWork>,
        /// The frame being rendered and tracked: when its features are due, the middle of its
        /// exposure, and the frame.
        in_flight: Option<(f64, f64, InFlight)>,
        threads: FrameThreads,
        next_exposure: f64,
        period: f64,
        pending: VecDeque<(f64, Measurement)>,
        camera: CameraRun,
        /// Where the camera's lens puts each ray (for the occluder).
        image_lens: Lens,
        /// Raw (tracker) pixels to the controller's ideal ones and back.
        lens: Lens,
    },
}
/// How long the joint history for motion blur reaches back (s): longer than any exposure.
pub(super) const HISTORY_S: f64 = 0.15;
/// Largest image motion of a feature between two sub-views of a blurred exposure (px).
pub(super) const BLUR_STEP_PX: f64 = 1.0;
/// Most sub-views of one exposure.
pub(super) const BLUR_MAX_VIEWS: usize = 8;
pub(super) struct SimChain<'a, 'h> {
    pub(super) world: &'a World,
    pub(super) opts: &'a ChainOptions,
    /// The simulated arm wired to the boards.
    pub(super) plant: CoupledArm,
    pub(super) bus: MockBus,
    pub(super) joints: Box<dyn JointBus>,
    pub(super) vision: Vision,
    pub(super) eval: Evaluator,
    pub(super) faults: Vec<(Fault, bool)>,
    pub(super) render_s: f64,
    pub(super) track_s: f64,
    pub(super) plant_s: f64,
    pub(super) progress: Option<ProgressHook<'h>>,
    pub(super) frame_hook: Option<FrameHook<'h>>,
    pub(super) adaptation: std::sync::Arc<std::sync::Mutex<Option<Adaptation>>>,
    /// The arm's joint angles at every plant step of the last [`HISTORY_S`], for the camera's
    /// motion during an exposure.
    pub(super) history: VecDeque<(f64, Vector6<f64>)>,
}
impl SimChain<'_, '_> {
    fn inject_faults(&mut self, t: f64) {
        for (f, done) in self.faults.iter_mut() {
            if *done {
                continue;
            }
            match *f {
                Fault::SilentBoard { joint, at_s } if t >= at_s => {
                    self.bus.set_silent(joint, true);
                    *done = true;
                }
                Fault::BoardReset { joint, at_s } if t >= at_s => {
                    self.bus.reset(joint);
                    *done = true;
                }
                Fault::BitErrors { ber, at_s } if t >= at_s => {
                    self.bus.set_line_faults(LineFaults {
                        bit_error_rate: ber,
                        drop_rate: 0.0,
                    });
                    *done = true;
                }
                _ => {}
            }
        }
    }

    fn occlusions(&self, t: f64) -> Vec<Option<usize>> {
        self.faults
            .iter()
            .filter_map(|(f, _)| match *f {
                Fault::Occlusion {
                    feature,
                    at_s,
                    for_s,
                } if t >= at_s && t < at_s + for_s => Some(feature),
                _ => None,
            })
            .collect()
    }

    /// Shows the frame still in flight when the loop has ended to the frame hook, as a run
    /// that renders in line shows it (the loop never gets its features: the run is over).
    pub(super) fn flush_frames(&mut self) {
        if let Vision::Tracked { in_flight, .. } = &mut self.vision {
            if let Some((_, exposure, frame)) = in_flight.take() {
                let done = frame.wait();
                if let Some(hook) = self.frame_hook.as_deref_mut() {
                    let features = tracked_features(&done, &self.world.camera.intrinsics);
                    hook(exposure, &done.img, &features);
                }
            }
        }
    }

    pub(super) fn camera_pose(&self) -> nalgebra::Isometry3<f64> {
        self.world
            .camera
            .pose(&fkine(&self.plant.arm.robot, &self.plant.arm.state.q))
    }
}
/// A tracked frame's features in raw pixels: lost where the tracker lost them or within 12 px
/// of the image's edge.
fn tracked_features(done: &FrameDone, k: &crate::robot::camera::Intrinsics) -> Vec<Feature> {
    match &done.states {
        Ok(st) => st
            .iter()
            .map(|s| {
                let px = nalgebra::Vector2::new(s.u as f64, s.v as f64);
                Feature {
                    px,
                    lost: s.lost || !k.in_view(&px, 12.0),
                }
            })
            .collect(),
        // Frame sizes never change in the simulator; count it as all lost.
        Err(_) => vec![
            Feature {
                px: nalgebra::Vector2::zeros(),
                lost: true
            };
            done.work.tracker.len()
        ],
    }
}
/// The joint angles at time `t`, linearly between the recorded plant steps (before the
/// history: its oldest sample; after it: `now`).
pub(super) fn joints_at(
    history: &VecDeque<(f64, Vector6<f64>)>,
    now: &Vector6<f64>,
    t: f64,
) -> Vector6<f64> {
    let i = history.partition_point(|(th, _)| *th < t);
    match (
        i.checked_sub(1).and_then(|j| history.get(j)),
        history.get(i),
    ) {
        (Some((ta, qa)), Some((tb, qb))) if tb > ta => qa + (qb - qa) * ((t - ta) / (tb - ta)),
        (_, Some((_, q))) | (Some((_, q)), None) => *q,
        (None, None) => *now,
    }
}
/// The camera poses of an exposure of `exposure_s` ending at `t`: the middles of as many equal
/// parts as keep every target point's image motion between two of them within
/// [`BLUR_STEP_PX`] (at most [`BLUR_MAX_VIEWS`]; a still camera: one view).
pub(super) fn exposure_poses(
    world: &World,
    robot: &crate::robot::Robot,
    history: &VecDeque<(f64, Vector6<f64>)>,
    now: &Vector6<f64>,
    t: f64,
    exposure_s: f64,
    points: &[nalgebra::Point3<f64>],
) -> Vec<nalgebra::Isometry3<f64>> {
    let pose = |tq: f64| {
        world
            .camera
            .pose(&fkine(robot, &joints_at(history, now, tq)))
    };
    if exposure_s <= 0.0 {
        return vec![pose(t)];
    }
    let (a, b) = (pose(t - exposure_s), pose(t));
    let (pa, pb) = (
        world.camera.project_world(&a, points),
        world.camera.project_world(&b, points),
    );
    let travel = pa
        .iter()
        .zip(&pb)
        .filter_map(|(x, y)| Some((x.as_ref()? - y.as_ref()?).norm()))
        .fold(0.0f64, f64::max);
    let n = ((travel / BLUR_STEP_PX).ceil() as usize).clamp(1, BLUR_MAX_VIEWS);
    (0..n)
        .map(|i| pose(t - exposure_s + (i as f64 + 0.5) * exposure_s / n as f64))
        .collect()
}
/// Paints a flat occluder (a hand, a cable) over the features it hides.
pub(super) fn occlude(img: &mut GreyImage, centres: &[nalgebra::Vector2<f64>], half: isize) {
    let (w, h) = (img.width() as isize, img.height() as isize);
    for c in centres {
        let (cu, cv) = (c.x.round() as isize, c.y.round() as isize);
        for v in (cv - half).max(0)..(cv + half).min(h) {
            for u in (cu - half).max(0)..(cu + half).min(w) {
                img.set(u as usize, v as usize, 0.08);
            }
        }
    }
}
impl Backend for SimChain<'_, '_> {
    fn now(&self) -> f64 {
        self.bus.now().as_secs_f64()
    }

    fn wait_until(&mut self, t: f64) {
        let wall = Instant::now();
        while self.plant.time() + PLANT_DT_S <= t + 1e-12 {
            if !self.plant.step() {
                break;
            }
            let tp = self.plant.time();
            self.history.push_back((tp, self.plant.arm.state.q));
            while self
                .history
                .front()
                .is_some_and(|(th, _)| *th < tp - HISTORY_S)
            {
                self.history.pop_front();
            }
            let tb = std::time::Duration::from_secs_f64(tp);
            if self.bus.now() < tb {
                self.bus.advance_to(tb);
            }
        }
        let tb = std::time::Duration::from_secs_f64(t.max(0.0));
        if self.bus.now() < tb {
            self.bus.advance_to(tb);
        }
        self.inject_faults(t);
        if let Some(p) = self.progress.as_deref_mut() {
            p(t);
        }
        self.plant_s += wall.elapsed().as_secs_f64();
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
        let cam = self.camera_pose();
        let pts = self.world.points_at(t);
        let occluded = self.occlusions(t);
        match &mut self.vision {
            Vision::Exact(src) => {
                let latency = src.latency_s;
                let mut f = src.poll(&SceneView {
                    t,
                    camera_pose: &cam,
                    points: &pts,
                })?;
                for (i, f) in f.iter_mut().enumerate() {
                    if occluded.iter().any(|o| o.is_none_or(|k| k == i)) {
                        f.lost = true;
                    }
                }
                Some(Measurement {
                    features: f,
                    exposure_t: t - latency,
                })
            }
            Vision::Tracked {
                work,
                in_flight,
                threads,
                next_exposure,
                period,
                pending,
                camera,
                image_lens,
                lens,
            } => {
                let shutter_due = t + 1e-9 >= *next_exposure;
                // The frame in flight, when its features are due or the next shutter needs the
                // tracker back: its features join the queue as if it had been tracked in line.
                if in_flight
                    .as_ref()
                    .is_some_and(|(due, ..)| shutter_due || *due <= t + 1e-9)
                {
                    let (due, exposure, frame) = in_flight.take().expect("checked above");
                    let done = frame.wait();
                    // the frame's own times, on the camera's threads (the loop's wait for it
                    // is their part that the loop did not hide)
                    self.render_s += done.render_s;
                    self.track_s += done.track_s;
                    let mut features = tracked_features(&done, &self.world.camera.intrinsics);
                    if let Some(hook) = self.frame_hook.as_deref_mut() {
                        hook(exposure, &done.img, &features);
                    }
                    crate::servo::lens::to_ideal(lens, &mut features);
                    pending.push_back((
                        due,
                        Measurement {
                            features,
                            exposure_t: exposure,
                        },
                    ));
                    *work = Some(done.work);
                }
                if shutter_due {
                    let shutter = *next_exposure;
                    *next_exposure += *period;
                    let wall = Instant::now();
                    let mut w = work.take().expect("no frame is in flight at a shutter");
                    let frame = camera.frame(t, &self.opts.render);
                    // The image is timed at the middle of its exposure.
                    let exposure = shutter - frame.exposure_s / 2.0;
                    w.scene.follow(self.world, exposure);
                    let k = self.world.camera.intrinsics;
                    let q_now = self.plant.arm.state.q;
                    let poses = exposure_poses(
                        self.world,
                        &self.plant.arm.robot,
                        &self.history,
                        &q_now,
                        t,
                        frame.exposure_s,
                        &pts,
                    );
                    // The loop's clock is the exposure time here: predict at the joints it read.
                    let hints = crate::servo::lens::hints_to_raw(lens, prediction.hints_at(q));
                    // Only what the tracker will read, unless someone looks at the whole frame:
                    // the same pixels, so the same run ([`render::Region`]).
                    let region =
                        (self.frame_hook.is_none() && !self.opts.whole_frames).then(|| {
                            let (w_px, h_px) = (k.width as usize, k.height as usize);
                            let reads = w.tracker.reads(&hints).into_iter().flatten();
                            render::Region::new(reads, w_px, h_px)
                        });
                    let hidden = if occluded.is_empty() {
                        Vec::new()
                    } else {
                        let px = self.world.camera.project_world(&cam, &pts);
                        px.iter()
                            .enumerate()
                            .filter(|(i, _)| occluded.iter().any(|o| o.is_none_or(|k| k == *i)))
                            .filter_map(|(_, p)| p.map(|p| image_lens.raw(p)))
                            .collect()
                    };
                    let inputs = FrameInputs {
                        poses,
                        k,
                        opts: frame.opts,
                        noise_seed: frame.noise_seed,
                        region,
                        hidden,
                        hints,
                    };
                    // what the loop's thread spent on the frame before handing it over
                    self.render_s += wall.elapsed().as_secs_f64();
                    *in_flight = Some((shutter + *period, exposure, threads.start(w, inputs)));
                }
                let mut out = None;
                while pending.front().is_some_and(|(td, _)| *td <= t + 1e-9) {
                    out = pending.pop_front().map(|(_, m)| m);
                }
                out
            }
        }
    }

    fn observe(&mut self, tick: &Tick) -> bool {
        let cam = self.camera_pose();
        let adaptation = self.adaptation.lock().ok().and_then(|a| *a);
        let q = self.plant.arm.state.q;
        self.eval.observe(self.world, tick, &cam, &q, adaptation)
    }

    fn stage_times(&self) -> Vec<(Stage, f64)> {
        vec![
            (Stage::Render, self.render_s),
            (Stage::Track, self.track_s),
            (Stage::Plant, self.plant_s),
        ]
    }
}
