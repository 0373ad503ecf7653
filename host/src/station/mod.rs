//! `vservo station`: the operator's station, one web page served by the host that runs the
//! arm. The page watches (the live camera with the tracked and desired features, the feature
//! error, every joint, the bus, the run's state) and acts (teach, jog, run, stop, clear faults,
//! the emergency stop), through the same servo loop as `vservo servo` ([`crate::servo::run()`]),
//! run on a thread of its own with the station's hooks attached ([`Hooks`]).
//!
//! Safety of the page: it binds loopback unless told otherwise, and any other address needs
//! an access token on every request; one page controls and the others watch; a controlling
//! page that goes silent for 500 ms while the arm moves stops it; a malformed request is
//! refused (4xx, a JSON error) before anything moves. Stopping is never refused: the
//! emergency stop works from every page.

pub mod actions;
pub mod control;
pub mod http;
pub mod metered;
pub mod preview;
pub mod state;
pub mod stops;

use crate::camera::render::SharedJoints;
use crate::servo::arm::Arm;
use crate::servo::live::Hooks;
use crate::vision::GreyImage;
use control::{Control, MOTION_HEARTBEAT};
use metered::{BusHealth, Metered, SharedHealth};
use nalgebra::Vector6;
use state::View;
use std::net::SocketAddr;
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Condvar, Mutex, MutexGuard};
use std::time::Instant;
use stops::StopLine;

/// How the station is served.
#[derive(Debug, Clone)]
pub struct Options {
    /// Where it listens.
    pub bind: SocketAddr,
    /// The access token every request must carry (required off loopback).
    pub token: Option<String>,
    /// Where a taught goal is written (its image beside it).
    pub goal: PathBuf,
    /// Where the last motion's run log is written.
    pub log: PathBuf,
}

/// The latest camera frame, numbered.
#[derive(Default)]
pub struct FrameSlot {
    /// Frame number (0: none yet).
    pub seq: u64,
    /// The frame.
    pub image: Option<Arc<GreyImage>>,
}

/// What the station's threads and the loop's hooks share.
pub struct Shared {
    /// The page's view of the arm.
    pub view: Mutex<View>,
    /// Who controls.
    pub control: Mutex<Control>,
    /// The bus's health, from every connection.
    pub health: SharedHealth,
    /// The latest frame, and a signal when a new one arrives.
    pub frame: (Mutex<FrameSlot>, Condvar),
    /// A stop asked for (the e-stop, the stop button): the loop ends with its reason; and
    /// the e-stops still owed to the boards, which nothing may begin before.
    pub stop: StopLine,
    /// A run's vision pipeline owns the camera (the preview stands aside).
    pub vision_active: AtomicBool,
    /// The joints as last known, for the preview camera.
    pub q: SharedJoints,
    /// One host on the bus: a motion, a fault read or a clear holds it.
    pub bus: Mutex<()>,
    /// The teaching view: the pose and the frame the features are picked on.
    pub teach_view: Mutex<Option<(Vector6<f64>, GreyImage)>>,
    /// The station is closing: its threads end.
    pub closing: AtomicBool,
}

/// Locks, taking the data of a poisoned lock as it is (a panicked thread must not lock the
/// operator out of the e-stop).
pub fn lock<T>(m: &Mutex<T>) -> MutexGuard<'_, T> {
    m.lock().unwrap_or_else(|e| e.into_inner())
}

impl Shared {
    /// Publishes a new camera frame.
    pub fn publish(&self, image: GreyImage) {
        let mut f = lock(&self.frame.0);
        f.seq += 1;
        f.image = Some(Arc::new(image));
        self.frame.1.notify_all();
    }

    /// Why the loop must stop now, if it must: a stop asked for, or, while the arm moves, a
    /// controlling page silent for longer than [`MOTION_HEARTBEAT`].
    pub fn stop_reason(&self) -> Option<String> {
        if let Some(r) = self.stop.reason() {
            return Some(r);
        }
        if lock(&self.view).activity.moving() {
            match lock(&self.control).silent_for(Instant::now()) {
                Some(s) if s > MOTION_HEARTBEAT => {
                    return Some(format!(
                        "the controlling page sent no heartbeat for {} ms",
                        s.as_millis()
                    ))
                }
                None => return Some("no page controls the arm".into()),
                _ => {}
            }
        }
        None
    }
}

/// The station: the arm, with the hooks that feed the page.
pub struct Station {
    /// The arm (its hooks installed).
    pub arm: Arm,
    /// The shared state.
    pub shared: Arc<Shared>,
    /// How it is served.
    pub opts: Options,
}

impl Station {
    /// The station of `arm`: reads the arm's pose (the boards must answer; nothing on them
    /// changes, so what the last host left latched shows on the page), installs the hooks.
    pub fn new(mut arm: Arm, opts: Options) -> anyhow::Result<Arc<Station>> {
        let q = crate::servo::arm::peek_pose(&arm)?;
        let shared = Arc::new(Shared {
            view: Mutex::new(View::new(q, arm.joints.len())),
            control: Mutex::new(Control::default()),
            health: Arc::new(Mutex::new(BusHealth::default())),
            frame: (Mutex::new(FrameSlot::default()), Condvar::new()),
            stop: StopLine::default(),
            vision_active: AtomicBool::new(false),
            q: Arc::new(Mutex::new(q)),
            bus: Mutex::new(()),
            teach_view: Mutex::new(None),
            closing: AtomicBool::new(false),
        });
        let (s1, s2, s3, s4) = (
            shared.clone(),
            shared.clone(),
            shared.clone(),
            shared.health.clone(),
        );
        let lens = crate::servo::arm::lens(&arm)?;
        arm.hooks = Hooks {
            stop: Some(Arc::new(move || s1.stop_reason())),
            tick: Some(Arc::new(move |t| {
                *lock(&s2.q) = t.q;
                lock(&s2.view).tick(t, &lens);
            })),
            frame: Some(Arc::new(move |f| s3.publish(f.image.clone()))),
            joints: Some(Arc::new(move |j| {
                Box::new(Metered::new(j, s4.clone())) as Box<dyn crate::servo::JointBus>
            })),
        };
        lock(&shared.view).goal = opts.goal.exists();
        Ok(Arc::new(Station { arm, shared, opts }))
    }

    /// Starts the camera preview and the boards' fault reads, on threads of their own.
    pub fn start_threads(self: &Arc<Station>) {
        let s = self.clone();
        std::thread::Builder::new()
            .name("station-preview".into())
            .spawn(move || preview::run(&s))
            .expect("spawn the preview thread");
        let s = self.clone();
        std::thread::Builder::new()
            .name("station-faults".into())
            .spawn(move || actions::watch_faults(&s))
            .expect("spawn the fault reader");
    }

    /// Whether the station is closing.
    pub fn closing(&self) -> bool {
        self.shared.closing.load(Ordering::Relaxed)
    }

    /// Whether the loop runs a vision pipeline now.
    pub fn vision_active(&self) -> bool {
        self.shared.vision_active.load(Ordering::Relaxed)
    }
}

/// A running station: where it listens, and its state (for tests). Dropped, it stops any
/// motion (every joint stopped), then its threads and its server.
pub struct Handle {
    /// The address it listens on.
    pub addr: SocketAddr,
    /// The station.
    pub station: Arc<Station>,
    server: Option<std::thread::JoinHandle<()>>,
}

impl Drop for Handle {
    fn drop(&mut self) {
        self.station.shared.stop.ask("the station closed");
        // The motion's thread ends with the loop's next tick, and frees the bus.
        drop(lock(&self.station.shared.bus));
        self.station.shared.closing.store(true, Ordering::Relaxed);
        // The server ends once its open requests have (not waited for here).
        drop(self.server.take());
    }
}

/// Starts the station on a runtime of its own thread; returns once it listens.
pub fn start(arm: Arm, opts: Options) -> anyhow::Result<Handle> {
    let station = Station::new(arm, opts)?;
    station.start_threads();
    let listener = std::net::TcpListener::bind(station.opts.bind)?;
    listener.set_nonblocking(true)?;
    let addr = listener.local_addr()?;
    let s = station.clone();
    let server = std::thread::Builder::new()
        .name("station-http".into())
        .spawn(move || {
            let rt = tokio::runtime::Builder::new_multi_thread()
                .worker_threads(2)
                .enable_all()
                .build()
                .expect("a tokio runtime");
            rt.block_on(async move {
                let listener = tokio::net::TcpListener::from_std(listener).expect("listener");
                let closing = s.clone();
                let closed = async move {
                    while !closing.closing() {
                        tokio::time::sleep(std::time::Duration::from_millis(50)).await;
                    }
                };
                if let Err(e) = axum::serve(listener, http::router(s))
                    .with_graceful_shutdown(closed)
                    .await
                {
                    eprintln!("station: the server stopped: {e}");
                }
            });
        })?;
    Ok(Handle {
        addr,
        station,
        server: Some(server),
    })
}
