//! A simulated joint shared between its board and the outside world.
//!
//! The motor, bridge, encoder and current sense are the firmware's own model
//! ([`joint_fw::SimJoint`]), so the mock bus and the `qemu` build move joints the same way.
//! [`JointHandle`] shares it between the board (through [`SimHardware`], the board's
//! [`joint_fw::JointHardware`]) and whoever couples it to a larger model: the closed-loop
//! simulator reads the duty each board applies ([`JointHandle::duty`]) and, in external mode,
//! sets the encoder from its arm dynamics ([`JointHandle::set_external_counts`]) instead of
//! the built-in motor. It also keeps the history of applied duties, so a test can check that
//! no duty the host never sent was ever applied, and the board's brake output
//! ([`JointHandle::brake_released`]), which an outside model uses to hold a braked joint (the
//! built-in motor holds its shaft by itself when its `brake_torque` is set).

use std::sync::{Arc, Mutex, MutexGuard};

use joint_fw::{Brake, CurrentSense, Encoder, HBridge, JointHardware, MotorParams, SimJoint};

/// The shared state behind a [`JointHandle`].
#[derive(Debug)]
pub struct JointState {
    /// The built-in motor model.
    pub motor: SimJoint,
    /// The 16-bit counter's reading at count 0.
    pub counter_origin: u16,
    /// `Some(counts)`: the joint is driven from outside and the encoder reads these counts.
    pub external: Option<i64>,
    /// Duty (±1000) the bridge was last given.
    pub duty: i16,
    /// Every distinct duty the bridge was given, in order.
    pub applied: Vec<i16>,
    /// The board's brake output: `true` while the coil is energised (brake released).
    pub brake_released: bool,
}

/// A cheap, cloneable handle on one simulated joint.
#[derive(Debug, Clone)]
pub struct JointHandle(Arc<Mutex<JointState>>);

impl Default for JointHandle {
    fn default() -> Self {
        JointHandle::new(MotorParams::default(), 0)
    }
}

impl JointHandle {
    /// A joint at rest with motor `params`, whose 16-bit counter reads `counter_origin`.
    pub fn new(params: MotorParams, counter_origin: u16) -> Self {
        JointHandle(Arc::new(Mutex::new(JointState {
            motor: SimJoint::new(params, counter_origin),
            counter_origin,
            external: None,
            duty: 0,
            applied: Vec::new(),
            brake_released: false,
        })))
    }

    /// Locks the joint (a poisoned lock is taken over: the state is plain data).
    pub fn lock(&self) -> MutexGuard<'_, JointState> {
        self.0.lock().unwrap_or_else(|e| e.into_inner())
    }

    /// Duty (±1000) the board applies now.
    pub fn duty(&self) -> i16 {
        self.lock().duty
    }

    /// Whether the board has released the joint's brake (it does so only while it drives the
    /// joint; see [`joint_fw::Board::brake_released`]). `false` at power-up.
    pub fn brake_released(&self) -> bool {
        self.lock().brake_released
    }

    /// Encoder counts turned since start (external counts in external mode).
    pub fn counts(&self) -> i64 {
        let s = self.lock();
        s.external.unwrap_or(s.motor.counts())
    }

    /// Drives the encoder from outside: from now on it reads `counts` (call as often as the
    /// outside model steps); the built-in motor stops integrating.
    pub fn set_external_counts(&self, counts: i64) {
        self.lock().external = Some(counts);
    }

    /// Hands the joint back to the built-in motor.
    pub fn clear_external(&self) {
        self.lock().external = None;
    }

    /// The board's view of the joint, for [`joint_fw::Board`].
    pub fn hardware(&self) -> SimHardware {
        SimHardware(self.clone())
    }
}

/// The hardware a simulated board drives: a [`JointHandle`] behind the firmware's traits.
#[derive(Debug, Clone)]
pub struct SimHardware(JointHandle);

impl HBridge for SimHardware {
    fn set_duty(&mut self, duty: i16) {
        let mut s = self.0.lock();
        s.duty = duty;
        if s.applied.last() != Some(&duty) {
            s.applied.push(duty);
        }
        s.motor.set_duty(duty);
    }
}

impl Encoder for SimHardware {
    fn count(&mut self) -> u16 {
        let mut s = self.0.lock();
        match s.external {
            Some(c) => s.counter_origin.wrapping_add(c as u16),
            None => s.motor.count(),
        }
    }
}

impl CurrentSense for SimHardware {
    fn read(&mut self) -> u16 {
        self.0.lock().motor.read()
    }
}

impl Brake for SimHardware {
    fn set_brake_released(&mut self, released: bool) {
        let mut s = self.0.lock();
        s.brake_released = released;
        s.motor.set_brake_released(released);
    }
}

impl JointHardware for SimHardware {
    fn advance_to(&mut self, now_us: u64) {
        let mut s = self.0.lock();
        if s.external.is_none() {
            s.motor.advance_to(now_us);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn duty_moves_the_motor_and_external_mode_overrides_the_encoder() {
        let j = JointHandle::new(MotorParams::default(), 0x8000);
        let mut hw = j.hardware();
        hw.set_duty(500);
        hw.advance_to(200_000);
        assert!(j.counts() > 100, "{}", j.counts());
        assert_eq!(j.duty(), 500);
        j.set_external_counts(-3);
        assert_eq!(hw.count(), 0x7FFD);
        hw.set_duty(-200);
        assert_eq!(j.lock().applied, vec![500, -200]);
    }
}
