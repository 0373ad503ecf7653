//! Closed-loop simulation (exact features, or the whole chain: a rendered camera, the tracker and the bus).
//!
//! The loop ([`runner`]) steps the arm's dynamics at 1 kHz (RK4), runs the controller at the
//! control rate, and samples the camera at its frame rate. Two seams make the later chain a
//! drop-in: a [`feature_source::FeatureSource`] gives the features (exact projection with
//! optional pixel noise and latency now; rendered frames and the AIS tracker later), and an
//! [`actuation::Actuation`] carries torques to the arm and joint readings back (the drives and
//! encoders directly now; the joint boards over a bus later).

pub mod ablation;
pub mod actuation;
pub mod adaptation;
pub mod chain;
pub mod evaluate;
pub mod feature_source;
pub mod plant_error;
pub mod plot;
pub mod runner;
pub mod scenario;
pub mod world;

pub use runner::{run, RunOptions, SimResult, Summary};
pub use scenario::Scenario;
