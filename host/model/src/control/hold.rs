//! The controlled stop every controller makes when a feature is lost or leaves the view: hold
//! the joints where they were when the stop began, with gravity compensated from the nominal
//! model, a stiff-but-damped joint PD, and every torque clamped to what the drive can give.
//! A stop is latched until the controller is reset: a visual servo that lost its features has no
//! reference to return to, and resuming on a half-visible target is how arms run away.

use crate::robot::{gravload, Drives, Robot};
use nalgebra::Vector6;

/// Joint-side PD gains of the hold, per unit |G| (the gains of the P control's PID, [5.2]).
const HOLD_KP: [f64; 6] = [10.0, 10.0, 10.0, 15.0, 15.0, 15.0];
const HOLD_KD: [f64; 6] = [3.0, 3.0, 3.0, 2.0, 2.0, 2.0];

/// Latched hold state.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Hold {
    target: Option<Vector6<f64>>,
}

impl Hold {
    /// Not holding.
    pub fn new() -> Hold {
        Hold { target: None }
    }

    /// True once a stop has begun.
    pub fn active(&self) -> bool {
        self.target.is_some()
    }

    /// Leaves the stop (on reset).
    pub fn release(&mut self) {
        self.target = None;
    }

    /// The held joint angles, if holding.
    pub fn target(&self) -> Option<Vector6<f64>> {
        self.target
    }

    /// The controlled stop shared by every controller: `Some` (hold torques, `stopped`) while the
    /// stop is latched or as soon as any feature of `inp` is lost; `None` to run the control law.
    pub fn engage(
        &mut self,
        robot: &Robot,
        drives: &Drives,
        inp: &super::ControlInput,
    ) -> Option<super::ControlOutput> {
        if !self.active() && !super::any_lost(inp.features) {
            return None;
        }
        Some(super::ControlOutput {
            tau: self.torque(robot, drives, &inp.q, &inp.qd, inp.dt),
            stopped: true,
        })
    }

    /// Torques of the stop at (q, qd) in a loop sampled every `dt` s (the damping through
    /// [`Drives::sampled_damping`]); the first call latches q as the hold target.
    pub fn torque(
        &mut self,
        robot: &Robot,
        drives: &Drives,
        q: &Vector6<f64>,
        qd: &Vector6<f64>,
        dt: f64,
    ) -> Vector6<f64> {
        let target = *self.target.get_or_insert(*q);
        let g = gravload(robot, q);
        let lim = drives.stall_torque();
        let gear = drives.gear.abs();
        let kd = drives.sampled_damping(&Vector6::from(HOLD_KD).component_mul(&gear), dt);
        let kp = drives.sampled_stiffness(&Vector6::from(HOLD_KP).component_mul(&gear), dt);
        Vector6::from_fn(|i, _| {
            let t = g[i] + kp[i] * (target[i] - q[i]) - kd[i] * qd[i];
            t.clamp(-lim[i], lim[i])
        })
    }
}
