//! Closed-loop simulation (exact features, or the whole chain: a rendered camera, the tracker and the bus).
//!
//! One loop runs every simulation: the servo loop of the live arm ([`crate::servo::run()`]). Its
//! backends here step the arm's dynamics at 1 kHz (RK4) between its ticks and sample the camera
//! at its frame rate: [`exact_backend`] with exact features ([`feature_source::FeatureSource`])
//! and the drives modelled directly ([`actuation::SimDrives`]), for the studies and sweeps;
//! [`chain`] with rendered frames, the AIS tracker and simulated boards on the mock bus.

pub mod ablation;
pub mod actuation;
pub mod adaptation;
pub mod chain;
pub mod chain_rates;
pub mod evaluate;
pub mod exact_backend;
pub mod feature_source;
pub mod hil;
pub mod plot;
pub mod runner;
pub mod sweep;

pub use runner::{run, RunOptions, SimResult, Summary};
