//! What the loop runs against ([`Backend`]: the simulator or the live arm), what it gets
//! from it ([`Measurement`]) and what it shows it after every tick ([`Tick`]).

use super::Prediction;
use crate::control::Feature;
use crate::servo::joints::JointBus;
use crate::servo::stats::Stage;
use nalgebra::{Vector2, Vector6};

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
    /// ends the run as [`super::EndReason::Finished`].
    fn observe(&mut self, _tick: &Tick) -> bool {
        false
    }
    /// Wall time the backend spent in its own stages (rendering, tracking, plant...), added to
    /// the loop's figures.
    fn stage_times(&self) -> Vec<(Stage, f64)> {
        Vec::new()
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
