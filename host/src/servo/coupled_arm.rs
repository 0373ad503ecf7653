//! The simulated arm coupled to simulated joint boards: each board's duty drives its joint's
//! motor, each board's brake output its joint's brake, and each joint's angle its board's
//! encoder, as a lab wires a real arm to its boards.
//!
//! One implementation for both users: the whole-chain simulation ([`crate::sim::chain`]) steps it
//! from its backend, and the rehearsal arm (an arm configuration's `[simulated_arm]`) attaches
//! it to the mock bus ([`crate::bus::mock::CoupledPlant`]), which advances it with the bus's
//! virtual time.

use crate::bus::mock::{CoupledPlant, JointHandle, MockBus};
use crate::config::ArmConfig;
use crate::robot::perturbed::SimArm;
use crate::robot::plant::Brakes;
use crate::robot::{Arm, Drive, Robot};
use crate::servo::JointScale;
use nalgebra::Vector6;

/// The plant step (s): the dynamics are integrated by RK4 at 1 kHz, as everywhere in the
/// simulator.
pub const PLANT_DT_S: f64 = 1e-3;

/// A simulated arm wired to six boards.
pub struct CoupledArm {
    /// The arm (its dynamics, drives, brakes and state).
    pub arm: Arm,
    handles: Vec<JointHandle>,
    scales: Vec<JointScale>,
    /// Duty the boards' bridges count full scale at (the board core's ±1000).
    duty_full_scale: f64,
    /// Simulated time of the arm (s).
    t: f64,
}

impl CoupledArm {
    /// `arm` wired to the boards behind `handles` (joint k on the k-th), whose encoders count as
    /// `scales` say (the arm configuration's counts per radian and home offsets). The encoders
    /// are set at once.
    pub fn new(arm: Arm, handles: Vec<JointHandle>, scales: Vec<JointScale>) -> CoupledArm {
        let c = CoupledArm {
            arm,
            handles,
            scales,
            duty_full_scale: 1000.0,
            t: 0.0,
        };
        c.feed_encoders();
        c
    }

    /// The rehearsal arm of an arm configuration with a `[simulated_arm]` table: the PUMA 560
    /// perturbed as the table says, at rest at the joints' home offsets (where the encoders
    /// read 0), with a brake on every joint the configuration says has one (sized from the
    /// nominal arm, as a lab sizes them from the data sheet), wired to `bus`'s boards. None
    /// without the table.
    pub fn for_config(cfg: &ArmConfig, bus: &MockBus) -> Option<CoupledArm> {
        let error = cfg.simulated_arm.as_ref()?;
        let nominal = Robot::puma560();
        let scales = JointScale::for_config(cfg);
        let home = Vector6::from_fn(|i, _| scales.get(i).map_or(0.0, |s| s.offset_rad));
        let mut arm = SimArm::new(nominal.clone(), error).arm(home);
        let fitted = std::array::from_fn(|i| cfg.joints.get(i).is_some_and(|j| j.brake));
        arm.brakes = Brakes::sized_for(&nominal, fitted);
        let handles = bus
            .addresses()
            .iter()
            .filter_map(|a| bus.joint(*a))
            .collect();
        Some(CoupledArm::new(arm, handles, scales))
    }

    /// Simulated time of the arm (s).
    pub fn time(&self) -> f64 {
        self.t
    }

    /// The boards' handles.
    pub fn handles(&self) -> &[JointHandle] {
        &self.handles
    }

    /// Whether every board's bridge is off.
    pub fn boards_stopped(&self) -> bool {
        self.handles.iter().all(|h| h.duty() == 0)
    }

    /// One plant step on the duties and brake outputs the boards apply now; then the encoders
    /// read the new angles. False once the state is no longer finite (the arm is then left
    /// where it is).
    pub fn step(&mut self) -> bool {
        let full = self.duty_full_scale;
        let duty = Vector6::from_fn(|i, _| {
            self.handles
                .get(i)
                .map_or(0.0, |h| f64::from(h.duty()) / full)
        });
        for (i, h) in self.handles.iter().enumerate().take(6) {
            self.arm.brakes.engaged[i] = !h.brake_released();
        }
        self.arm.step(PLANT_DT_S, &Drive::Duty(duty));
        self.t += PLANT_DT_S;
        if !self.arm.state.q.iter().all(|x| x.is_finite()) {
            return false;
        }
        self.feed_encoders();
        true
    }

    /// Steps until the arm's time reaches `t` (s), within a step.
    pub fn run_to(&mut self, t: f64) {
        while self.t + PLANT_DT_S <= t + 1e-12 {
            if !self.step() {
                break;
            }
        }
    }

    /// Sets each board's encoder from its joint's angle, counted as the configuration says
    /// (rounded down, as a quadrature counter counts the edges passed).
    fn feed_encoders(&self) {
        for ((h, s), q) in self
            .handles
            .iter()
            .zip(&self.scales)
            .zip(self.arm.state.q.iter())
        {
            h.set_external_counts(((q - s.offset_rad) * s.counts_per_rad).floor() as i64);
        }
    }
}

impl CoupledPlant for CoupledArm {
    fn advance_to(&mut self, t_ns: u64) {
        self.run_to(t_ns as f64 * 1e-9);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn coupled(bus: &MockBus, q0: Vector6<f64>) -> CoupledArm {
        let robot = Robot::puma560();
        let mut arm = Arm::new(robot.clone(), q0);
        arm.brakes = Brakes::sized_for(&robot, [true; 6]);
        let mut scales = JointScale::from_drives(&arm.drives, &robot.joint_limits()).to_vec();
        for (s, q) in scales.iter_mut().zip(q0.iter()) {
            s.offset_rad = *q;
        }
        let handles = (1..=6).filter_map(|a| bus.joint(a)).collect();
        CoupledArm::new(arm, handles, scales)
    }

    #[test]
    fn the_wire_advances_the_arm_and_the_encoders_read_it_relative_to_home() {
        let bus = MockBus::v2(6, 1_000_000);
        let q0 = Vector6::new(0.0, 0.3, -2.8, 0.0, -0.5, 0.0);
        let plant = coupled(&bus, q0);
        let h = plant.handles()[1].clone();
        assert_eq!(h.counts(), 0, "the encoders read 0 at home");
        bus.attach_plant(Box::new(plant));
        // Unpowered, braked: the boards never drive, so the brakes hold the loaded arm.
        bus.advance_to(std::time::Duration::from_millis(500));
        assert!(h.counts().abs() <= 1, "a braked arm holds: {}", h.counts());
    }

    #[test]
    fn without_brakes_the_unpowered_arm_sags_under_gravity() {
        let bus = MockBus::v2(6, 1_000_000);
        let q0 = Vector6::new(0.0, 0.3, -2.8, 0.0, -0.5, 0.0);
        let mut plant = coupled(&bus, q0);
        plant.arm.brakes = Brakes::none();
        let shoulder = plant.handles()[1].clone();
        bus.attach_plant(Box::new(plant));
        bus.advance_to(std::time::Duration::from_millis(500));
        assert!(
            shoulder.counts().abs() > 100,
            "gravity turns the shoulder: {} counts",
            shoulder.counts()
        );
    }
}
