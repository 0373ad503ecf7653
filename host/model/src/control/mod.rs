//! Visual-servo controllers behind one trait (docs/reference.md §6): proportional IBVS with a joint
//! PID [5.1-5.3], quasi-Newton with a Broyden-updated Jacobian [5.4], and the robust adaptive
//! controller [4.23, 4.30-4.32].
//!
//! Every controller takes measured features (pixels, with a lost flag each), the desired
//! features, the measured joint state and the time step, and returns joint torques; the drives'
//! [5.3] turns them into volts ([`crate::robot::Drives::torque_to_volts`]). The same code runs in
//! the simulator and on the arm. When a feature is lost or leaves the view, every controller
//! makes a controlled stop ([`hold`]): it holds the joints where they are, with bounded torque,
//! until it is reset.

pub mod depth;
pub mod gain;
pub mod hold;
pub mod joint_move;
pub mod model;
pub mod pid;
pub mod proportional;
pub mod quasi_newton;
pub mod reference;
pub mod robust;

use nalgebra::{Vector2, Vector6};

pub use model::{JacobianAt, VisualModel};

/// One measured image feature.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Feature {
    /// Pixel position (u, v), image coordinates (not centred).
    pub px: Vector2<f64>,
    /// The tracker lost it, or it is outside the view: its position means nothing.
    pub lost: bool,
}

/// What a controller sees at one control step.
#[derive(Debug, Clone, Copy)]
pub struct ControlInput<'a> {
    /// The latest camera measurement (held between frames).
    pub features: &'a [Feature],
    /// True when `features` is a new camera frame since the previous step.
    pub new_frame: bool,
    /// Desired feature pixels, same order as `features`.
    pub desired: &'a [Vector2<f64>],
    /// Measured joint angles (rad).
    pub q: Vector6<f64>,
    /// Measured joint velocities (rad/s).
    pub qd: Vector6<f64>,
    /// Time since the previous step (s).
    pub dt: f64,
}

/// What a controller asks for.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ControlOutput {
    /// Joint torques (N m).
    pub tau: Vector6<f64>,
    /// True while the controller is in its controlled stop.
    pub stopped: bool,
}

/// A visual-servo control law.
pub trait Controller: Send {
    /// Short name (`robust`, `proportional`, `quasi-newton`).
    fn name(&self) -> &'static str;
    /// Starts over at joint angles q (reference trajectory, integrators, estimates).
    fn reset(&mut self, q: &Vector6<f64>);
    /// One control step.
    fn step(&mut self, input: &ControlInput) -> ControlOutput;
    /// What the law's parameter adaptation did at its latest step, for traces and plots; None
    /// for a law without a dynamic model.
    fn adaptation(&self) -> Option<Adaptation> {
        None
    }
}

/// The dynamic model at work in an adaptive law: how far its estimate has moved and the torque it
/// predicts against the torque the law applied. Their difference is what the feedback terms had
/// to make up for; an estimate that learns the plant makes it shrink.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Adaptation {
    /// ||theta_hat - theta_hat(0)|| over the whole parameter vector (mixed units: a summary of
    /// whether and when the estimate moves, not a physical size).
    pub theta_change: f64,
    /// The estimate of link 6's mass (kg), the entry a payload at the flange changes.
    pub link6_mass_kg: f64,
    /// Y_d theta_hat: the torque the model predicts for the motion asked for (N m).
    pub tau_model: Vector6<f64>,
    /// The torque the law applied (N m, within the drives' limits).
    pub tau_applied: Vector6<f64>,
}

/// Forwards to a law and keeps its latest [`Adaptation`] where a loop that owns the law only as
/// `&mut dyn Controller` (the servo loop) leaves it readable: the whole chain's trace reads it
/// at every tick.
pub struct Recorder<'c> {
    inner: &'c mut dyn Controller,
    latest: std::sync::Arc<std::sync::Mutex<Option<Adaptation>>>,
}

impl<'c> Recorder<'c> {
    /// Wraps `inner`; the returned handle reads its latest adaptation.
    pub fn new(
        inner: &'c mut dyn Controller,
    ) -> (
        Recorder<'c>,
        std::sync::Arc<std::sync::Mutex<Option<Adaptation>>>,
    ) {
        let latest = std::sync::Arc::new(std::sync::Mutex::new(None));
        (
            Recorder {
                inner,
                latest: latest.clone(),
            },
            latest,
        )
    }
}

impl Controller for Recorder<'_> {
    fn name(&self) -> &'static str {
        self.inner.name()
    }
    fn reset(&mut self, q: &Vector6<f64>) {
        self.inner.reset(q);
    }
    fn step(&mut self, input: &ControlInput) -> ControlOutput {
        let out = self.inner.step(input);
        if let Ok(mut l) = self.latest.lock() {
            *l = self.inner.adaptation();
        }
        out
    }
    fn adaptation(&self) -> Option<Adaptation> {
        self.inner.adaptation()
    }
}

/// The three controllers by name.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, serde::Serialize, serde::Deserialize)]
#[cfg_attr(feature = "clap", derive(clap::ValueEnum))]
#[serde(rename_all = "kebab-case")]
pub enum Kind {
    /// Robust adaptive [4.23, 4.30-4.32].
    Robust,
    /// Proportional IBVS with joint PID [5.1-5.3].
    Proportional,
    /// Quasi-Newton (Broyden) [5.4] with the P control.
    QuasiNewton,
}

impl Kind {
    /// All three, in the order tables list them.
    pub const ALL: [Kind; 3] = [Kind::Proportional, Kind::QuasiNewton, Kind::Robust];

    /// The CLI name.
    pub fn name(self) -> &'static str {
        match self {
            Kind::Robust => "robust",
            Kind::Proportional => "proportional",
            Kind::QuasiNewton => "quasi-newton",
        }
    }

    /// A controller of this kind with its default (reference) gains on `model`.
    pub fn build(self, model: VisualModel) -> Box<dyn Controller> {
        match self {
            Kind::Robust => Box::new(robust::Robust::new(model, robust::Gains::default())),
            Kind::Proportional => Box::new(proportional::Proportional::new(
                model,
                proportional::Gains::default(),
            )),
            Kind::QuasiNewton => Box::new(quasi_newton::QuasiNewton::new(
                model,
                quasi_newton::Gains::default(),
            )),
        }
    }
}

impl std::fmt::Display for Kind {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

/// True when any feature is lost (the trigger of the controlled stop).
pub fn any_lost(features: &[Feature]) -> bool {
    features.iter().any(|f| f.lost)
}

/// Feature error s~ = s - s_d [4.21], stacked (u1, v1, u2, v2, ...) in pixels.
pub fn feature_error(features: &[Feature], desired: &[Vector2<f64>]) -> nalgebra::DVector<f64> {
    let mut e = nalgebra::DVector::zeros(2 * features.len());
    for (k, (f, d)) in features.iter().zip(desired).enumerate() {
        e[2 * k] = f.px.x - d.x;
        e[2 * k + 1] = f.px.y - d.y;
    }
    e
}
