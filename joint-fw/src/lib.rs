//! The hardware-independent core of the joint board firmware.
//!
//! [`Board`] is a complete bus slave for one joint: protocol v2 (multi-drop, sync slots,
//! watchdog, limits, emergency stop, error counters; `protocol/PROTOCOL.md`) or, selected by
//! its [`Settings`], the PIC byte protocol of the original boards. It is generic over the small
//! traits of [`hw`], so the same code runs
//! - on the STM32F405 (`joint-fw/stm32f405`, real TIM1/TIM3/ADC drivers),
//! - under QEMU (the same binary with the `qemu` feature, on [`sim::SimJoint`]),
//! - inside the host's mock bus (`host::bus`), also on [`sim::SimJoint`].
//!
//! Integration: call [`Board::on_rx_byte`] for every received byte, [`Board::tick`] at
//! [`board::TICK_HZ`], and [`Board::poll_tx`] whenever the UART can take a byte, keeping the
//! RS-485 driver enabled while [`Board::driver_enable`] is true. All three take the time in
//! microseconds since reset.
#![cfg_attr(not(test), no_std)]
#![deny(missing_docs)]

pub mod board;
pub mod extend;
pub mod hw;
pub mod settings;
pub mod sim;
pub mod tx;
pub mod velocity;

pub use board::{Board, BoardInfo, TICK_HZ};
pub use hw::{
    Brake, BrakePin, Clock, CurrentSense, Encoder, HBridge, JointHardware, NoBrake, Parts,
    PwmDirBridge,
};
pub use settings::{Mode, Settings, SettingsError};
pub use sim::{MotorParams, SimJoint};

#[cfg(test)]
mod tests;
