//! The servo loop shared by the simulator (`vservo sim`) and the live arm (`vservo servo`):
//! one loop ([`run::run`]), two kinds of [`run::Backend`]. The joints go through
//! [`joints::JointBus`] (v2 or legacy boards, over any transport: the mock bus, the firmware
//! under QEMU, a serial port), so the bus code on the arm is the bus code in the simulator.

pub mod acquire;
pub mod arm;
pub mod coupled_arm;
pub mod faults;
pub mod joints;
pub mod lens;
pub mod live;
pub mod log;
pub mod operate;
pub mod run;
pub mod stats;
pub mod teach;

pub use joints::{JointBus, JointReading, JointScale, LegacyJoints, V2Joints};
pub use run::{run, Backend, EndReason, LoopConfig, LoopReport, Measurement, Prediction, Tick};
pub use stats::{Stage, Timings};
