//! Bus protocols of the joint boards, shared by the firmware (`joint-fw`) and the host (`vservo`).
//!
//! - [`v2`]: the protocol of the new (STM32F405) boards: half-duplex multi-drop, host is the only
//!   master, frames delimited by COBS with a one-byte header, a postcard message and a CRC-16.
//! - [`legacy`]: the byte codec of the original PIC18F1220 boards (docs/reference.md §2), host side
//!   and board side.
//!
//! This crate is the one place that defines every message and byte; everything else uses it.
//! `no_std`, no allocation: every buffer has a bound given by a constant here.
//! Byte layouts and worked examples: `protocol/PROTOCOL.md`.
//!
//! The `defmt` feature derives `defmt::Format` for the enums a board logs ([`v2::ResetCause`],
//! [`v2::NackReason`], [`v2::FrameError`], [`v2::EncodeError`], [`v2::Address`]); the
//! firmware turns it on. The enums are not `#[non_exhaustive]`, on purpose: the firmware and
//! the host match every request, refusal and drop reason exhaustively, so a new variant is a
//! compile error at every place that must handle it (a drop reason that no counter counts
//! cannot ship).
#![cfg_attr(not(test), no_std)]
#![deny(missing_docs)]

pub mod legacy;
pub mod v2;
