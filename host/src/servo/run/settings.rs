//! The loop's settings ([`LoopConfig`]), why a run ended ([`EndReason`]) and its result
//! ([`LoopReport`]).

use crate::servo::stats::Timings;
use nalgebra::Vector6;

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
