//! What the page shows, gathered from the loop's hooks: the latest tick (joints, features,
//! volts), the feature error of the last minute, the run's state and how it ended.

use crate::servo::run::Tick;
use crate::vision::calib::Lens;
use nalgebra::Vector6;
use serde::Serialize;
use std::collections::VecDeque;
use std::time::Instant;

/// How much feature-error history the page plots.
pub const HISTORY_S: f64 = 60.0;

/// What the arm is doing.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum Activity {
    /// Nothing moves.
    Idle,
    /// A jog is running.
    Jogging,
    /// A servo run to the goal is running.
    Running,
    /// A view is being taken for teaching, or faults are being read or cleared.
    Busy,
}

impl Activity {
    /// Whether the arm may be moving.
    pub fn moving(self) -> bool {
        matches!(self, Activity::Jogging | Activity::Running)
    }
}

/// A feature on the image.
#[derive(Debug, Clone, Copy, Serialize)]
pub struct Px {
    /// Column (px).
    pub u: f64,
    /// Row (px).
    pub v: f64,
    /// The tracker lost it.
    pub lost: bool,
}

/// The latest tick's figures.
#[derive(Debug, Clone, Default)]
pub struct Latest {
    /// Joint angles (rad).
    pub q: Vector6<f64>,
    /// Joint speeds (rad/s).
    pub qd: Vector6<f64>,
    /// Commanded volts.
    pub volts: Vector6<f64>,
    /// Tracked (or predicted) features.
    pub features: Vec<Px>,
    /// Desired features.
    pub desired: Vec<Px>,
    /// Mean feature error (px; NaN without features).
    pub error_px: f64,
    /// The controller holds (features lost or stale).
    pub holding: bool,
}

/// The station's view of the arm.
#[derive(Debug)]
pub struct View {
    /// What the arm is doing.
    pub activity: Activity,
    /// When it started.
    pub since: Instant,
    /// The latest tick.
    pub latest: Latest,
    /// (seconds since the station started, px) of the last minute.
    pub history: VecDeque<(f64, f64)>,
    /// How the last motion ended (the loop's end reason, or an error).
    pub last_end: Option<serde_json::Value>,
    /// The last message for the operator.
    pub message: String,
    /// The boards' latched faults at the last read, per joint.
    pub faults: Vec<String>,
    /// The suggested features of the last teaching view.
    pub suggested: Vec<(f64, f64)>,
    /// Whether a goal has been taught.
    pub goal: bool,
    /// Motions ended (jogs and runs) since the station started.
    pub motions: u64,
    epoch: Instant,
}

impl View {
    /// At rest, at `q`.
    pub fn new(q: Vector6<f64>, joints: usize) -> View {
        View {
            activity: Activity::Idle,
            since: Instant::now(),
            latest: Latest {
                q,
                error_px: f64::NAN,
                ..Latest::default()
            },
            history: VecDeque::new(),
            last_end: None,
            message: String::new(),
            faults: vec![String::new(); joints],
            suggested: Vec::new(),
            goal: false,
            motions: 0,
            epoch: Instant::now(),
        }
    }

    /// Takes in one tick of the loop.
    pub fn tick(&mut self, t: &Tick, lens: &Lens) {
        // The loop's features are ideal pixels; the page draws them on the raw frame.
        let raw = |p: &nalgebra::Vector2<f64>, lost: bool| {
            let r = lens.raw(*p);
            Px {
                u: r.x,
                v: r.y,
                lost,
            }
        };
        self.latest.q = t.q;
        self.latest.qd = t.qd;
        self.latest.volts = t.volts;
        self.latest.features = t.features.iter().map(|f| raw(&f.px, f.lost)).collect();
        self.latest.desired = t.desired.iter().map(|d| raw(d, false)).collect();
        self.latest.error_px = t.error_px;
        self.latest.holding = t.holding;
        if t.error_px.is_finite() {
            let now = self.epoch.elapsed().as_secs_f64();
            // 20 points a second are plenty for a one-minute plot.
            if self.history.back().is_none_or(|(t0, _)| now - t0 >= 0.05) {
                self.history.push_back((now, t.error_px));
            }
            while self
                .history
                .front()
                .is_some_and(|(t0, _)| now - t0 > HISTORY_S)
            {
                self.history.pop_front();
            }
        }
    }

    /// Seconds since the station started.
    pub fn clock(&self) -> f64 {
        self.epoch.elapsed().as_secs_f64()
    }
}
