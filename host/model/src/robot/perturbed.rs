//! The plant is not the model: a scenario's `[plant]` table (and an arm configuration's
//! `[simulated_arm]`) makes the simulated arm, and the drives it is driven through, differ from
//! the nominal PUMA 560 every controller is built on.
//!
//! A payload at the flange, and per-link mass, per-joint friction and per-motor errors, each a
//! factor drawn uniformly in [1 - e, 1 + e] from the table's own seed. The controllers never see
//! these numbers: they start from the nominal parameters (`sim::runner::model_robot`), and the
//! robust law's adaptation [4.32] is the only part of any law that can learn them.

use super::{Arm, Drives, Robot};
use nalgebra::{Matrix3, Vector3, Vector6};
use rand::{Rng, SeedableRng};
use serde::{Deserialize, Serialize};

/// The PUMA 560's rated payload (kg).
pub const RATED_PAYLOAD_KG: f64 = 2.5;
/// Largest payload a scenario may put at the flange (kg): four times the rating, beyond which the
/// wrist drives cannot hold it and a run says nothing about the controllers.
pub const MAX_PAYLOAD_KG: f64 = 10.0;
/// Largest relative error of any drawn factor (a factor of 0.1 is still a physical arm).
pub const MAX_RELATIVE_ERROR: f64 = 0.9;
/// Largest payload offset from the flange along each axis (cm).
pub const MAX_OFFSET_CM: f64 = 50.0;

/// The `[plant]` table of a scenario: how the simulated arm differs from the nominal model.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PlantError {
    /// A point mass at the flange (kg), carried by link 6: 0 to 10 (the rated payload is 2.5).
    #[serde(default)]
    pub payload_kg: f64,
    /// The payload's centre of mass in the flange (link 6) frame (cm).
    #[serde(default)]
    pub payload_offset_cm: [f64; 3],
    /// Fraction e in [0, 0.9]: each link's mass, first moments and inertia are scaled by its own
    /// factor drawn uniformly in [1 - e, 1 + e].
    #[serde(default)]
    pub mass_error: f64,
    /// Each joint's viscous and Coulomb friction scaled by its own factor in [1 - e, 1 + e].
    #[serde(default)]
    pub friction_error: f64,
    /// Each motor's torque constant (and with it its back-EMF constant, the same number in SI
    /// units) and armature inertia scaled by its own factor in [1 - e, 1 + e].
    #[serde(default)]
    pub motor_error: f64,
    /// Seed of the factors: a stream of its own, so the scenario's other draws (Jacobian error,
    /// noise, camera mount) are the same whatever the plant.
    #[serde(default = "default_plant_seed")]
    pub seed: u64,
}

fn default_plant_seed() -> u64 {
    1
}

impl Default for PlantError {
    fn default() -> Self {
        PlantError {
            payload_kg: 0.0,
            payload_offset_cm: [0.0; 3],
            mass_error: 0.0,
            friction_error: 0.0,
            motor_error: 0.0,
            seed: default_plant_seed(),
        }
    }
}

/// A `[plant]` value out of range: the key (as written in the scenario) and what is wrong.
pub type PlantProblem = (&'static str, String);

impl PlantError {
    /// True when the plant is the nominal model (no payload and no error).
    pub fn is_nominal(&self) -> bool {
        self.payload_kg == 0.0
            && self.mass_error == 0.0
            && self.friction_error == 0.0
            && self.motor_error == 0.0
    }

    /// Checks every value's range; the error names the key.
    pub fn validate(&self) -> Result<(), PlantProblem> {
        if !(self.payload_kg.is_finite() && (0.0..=MAX_PAYLOAD_KG).contains(&self.payload_kg)) {
            return Err((
                "plant.payload_kg",
                format!(
                    "must be in [0, {MAX_PAYLOAD_KG}] kg (the rated payload is \
                     {RATED_PAYLOAD_KG} kg), got {}",
                    self.payload_kg
                ),
            ));
        }
        if !self
            .payload_offset_cm
            .iter()
            .all(|x| x.is_finite() && x.abs() <= MAX_OFFSET_CM)
        {
            return Err((
                "plant.payload_offset_cm",
                format!("must be three finite offsets within +-{MAX_OFFSET_CM} cm"),
            ));
        }
        for (key, e) in [
            ("plant.mass_error", self.mass_error),
            ("plant.friction_error", self.friction_error),
            ("plant.motor_error", self.motor_error),
        ] {
            if !(e.is_finite() && (0.0..=MAX_RELATIVE_ERROR).contains(&e)) {
                return Err((
                    key,
                    format!("must be a fraction in [0, {MAX_RELATIVE_ERROR}], got {e}"),
                ));
            }
        }
        Ok(())
    }
}

/// What was applied to the plant: the table's values and the drawn factors (the `plant` object
/// of `vservo sim --json`).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct AppliedPlant {
    /// Payload at the flange (kg).
    pub payload_kg: f64,
    /// Its centre of mass in the flange frame (cm).
    pub payload_offset_cm: [f64; 3],
    /// Largest relative errors asked for (mass, friction, motor).
    pub mass_error: f64,
    /// See `mass_error`.
    pub friction_error: f64,
    /// See `mass_error`.
    pub motor_error: f64,
    /// Seed of the factors.
    pub seed: u64,
    /// Factor of each link's mass, first moments and inertia (links 1..6).
    pub mass_factors: [f64; 6],
    /// Factor of each joint's viscous and Coulomb friction.
    pub friction_factors: [f64; 6],
    /// Factor of each motor's torque constant and armature inertia.
    pub motor_factors: [f64; 6],
    /// The plant is the nominal model.
    pub nominal: bool,
}

/// The simulated arm and what the controllers believe it is.
#[derive(Debug, Clone)]
pub struct SimArm {
    /// The nominal model every controller (and the host's torque-to-volts conversion) uses.
    pub model: Robot,
    /// The arm as simulated.
    pub robot: Robot,
    /// The drives as simulated (their torque constants and armature inertia perturbed).
    pub drives: Drives,
    /// What was applied.
    pub applied: AppliedPlant,
}

impl SimArm {
    /// The arm `p` makes of the nominal model `model`.
    pub fn new(model: Robot, p: &PlantError) -> SimArm {
        let p = *p;
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(p.seed);
        // A stream of its own: the other draws of a scenario seed the same generator type.
        rng.set_stream(0x0070_6c61_6e74); // "plant" in ASCII
                                          // All 18 factors are always drawn, in this order, so one error's size never changes the
                                          // others' draws.
        let mut factors = |e: f64| -> [f64; 6] {
            std::array::from_fn(|_| 1.0 + e * rng.random_range(-1.0..=1.0))
        };
        let mass_factors = factors(p.mass_error);
        let friction_factors = factors(p.friction_error);
        let motor_factors = factors(p.motor_error);
        let mut robot = model.clone();
        for (i, l) in robot.links.iter_mut().enumerate() {
            // Mass scaled with the centre of mass kept: the first moment m c and the inertia
            // scale by the same factor.
            l.m *= mass_factors[i];
            l.inertia *= mass_factors[i];
            l.b *= friction_factors[i];
            l.tc = (l.tc.0 * friction_factors[i], l.tc.1 * friction_factors[i]);
            l.jm *= motor_factors[i];
        }
        let offset = Vector3::from(p.payload_offset_cm) / 100.0;
        add_point_mass(&mut robot.links[5], p.payload_kg, &offset);
        let mut drives = Drives::puma(&robot);
        drives.ke = drives
            .ke
            .component_mul(&Vector6::from_column_slice(&motor_factors));
        SimArm {
            model,
            robot,
            drives,
            applied: AppliedPlant {
                payload_kg: p.payload_kg,
                payload_offset_cm: p.payload_offset_cm,
                mass_error: p.mass_error,
                friction_error: p.friction_error,
                motor_error: p.motor_error,
                seed: p.seed,
                mass_factors,
                friction_factors,
                motor_factors,
                nominal: p.is_nominal(),
            },
        }
    }

    /// The simulated arm at rest at `q`, on the perturbed drives.
    pub fn arm(&self, q: Vector6<f64>) -> Arm {
        let mut arm = Arm::new(self.robot.clone(), q);
        arm.drives = self.drives.clone();
        arm
    }

    /// The controllers' drives: the nominal ones.
    pub fn model_drives(&self) -> Drives {
        Drives::puma(&self.model)
    }

    /// One line saying how the arm differs from the model (the text summary's).
    pub fn describe(&self) -> String {
        let a = &self.applied;
        if a.nominal {
            return "the simulated arm is the nominal model".into();
        }
        let spread = |f: &[f64; 6]| {
            let lo = f.iter().copied().fold(f64::INFINITY, f64::min);
            let hi = f.iter().copied().fold(f64::NEG_INFINITY, f64::max);
            format!("x{lo:.2}..{hi:.2}")
        };
        format!(
            "the arm is not the model: payload {:.2} kg at ({:.1}, {:.1}, {:.1}) cm, masses {}, \
             friction {}, motors {} (seed {})",
            a.payload_kg,
            a.payload_offset_cm[0],
            a.payload_offset_cm[1],
            a.payload_offset_cm[2],
            spread(&a.mass_factors),
            spread(&a.friction_factors),
            spread(&a.motor_factors),
            a.seed
        )
    }
}

/// Adds a point mass `m` at `p` (link frame) to `link`: the mass adds, the centre of mass moves to
/// the weighted mean c' = (m_l c + m p) / (m_l + m), and the inertia about c' is the sum of both
/// bodies' inertias carried there by the parallel-axis (Steiner) theorem,
/// I_c' = I_c + m_l (|d|^2 E - d d^T) for a body of mass m_l displaced by d from c'
/// (Steiner's theorem as in Siciliano, Sciavicco, Villani and Oriolo, *Robotics: Modelling,
/// Planning and Control*, 2009, §7.2.1, where it carries each link's inertia to its frame for the
/// kinetic energy; the same identity builds the regressor's inertia about the frame origin in
/// [`crate::robot::theta_nominal`]). A point mass
/// has no inertia about its own centre. The regressor's parameters of the link (m, m c, the
/// inertia about the frame origin) then equal those of link and payload summed, which is what
/// makes a payload exactly learnable by [4.32].
pub fn add_point_mass(link: &mut super::Link, m: f64, p: &Vector3<f64>) {
    if m <= 0.0 {
        return;
    }
    let ml = link.m;
    let total = ml + m;
    let c = (link.r * ml + p * m) / total;
    let steiner =
        |mass: f64, d: Vector3<f64>| (Matrix3::identity() * d.dot(&d) - d * d.transpose()) * mass;
    link.inertia = link.inertia + steiner(ml, link.r - c) + steiner(m, p - c);
    link.m = total;
    link.r = c;
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::robot::{rne, theta_nominal};

    #[test]
    fn a_payload_adds_its_mass_and_first_moment_to_link_6() {
        let p = PlantError {
            payload_kg: 2.5,
            payload_offset_cm: [1.0, -2.0, 10.0],
            ..PlantError::default()
        };
        let a = SimArm::new(Robot::puma560(), &p);
        let (t0, t1) = (theta_nominal(&a.model), theta_nominal(&a.robot));
        let pm = Vector3::new(0.01, -0.02, 0.10);
        assert!((t1[50] - t0[50] - 2.5).abs() < 1e-12);
        for k in 0..3 {
            assert!((t1[51 + k] - t0[51 + k] - 2.5 * pm[k]).abs() < 1e-12);
        }
        // The inertia about the frame origin gains the point's m (|p|^2 E - p p^T).
        let io = (Matrix3::identity() * pm.dot(&pm) - pm * pm.transpose()) * 2.5;
        let idx = [(0, 0), (0, 1), (0, 2), (1, 1), (1, 2), (2, 2)];
        for (k, (r, c)) in idx.iter().enumerate() {
            assert!(
                (t1[54 + k] - t0[54 + k] - io[(*r, *c)]).abs() < 1e-12,
                "{k}"
            );
        }
        // Nothing else moved.
        for k in (0..50).chain(60..84) {
            assert_eq!(t1[k], t0[k], "{k}");
        }
        // And the arm feels it: more gravity torque at the shoulder with the arm out.
        let q = Vector6::from(crate::robot::QN);
        let z = Vector6::zeros();
        assert!((rne(&a.robot, &q, &z, &z)[1] - rne(&a.model, &q, &z, &z)[1]).abs() > 5.0);
    }

    #[test]
    fn each_factor_is_within_its_error_and_drawn_from_the_plant_seed_alone() {
        let p = PlantError {
            mass_error: 0.3,
            friction_error: 0.5,
            motor_error: 0.1,
            seed: 7,
            ..PlantError::default()
        };
        let a = SimArm::new(Robot::puma560(), &p);
        let within = |f: &[f64; 6], e: f64| f.iter().all(|x| (x - 1.0).abs() <= e);
        assert!(within(&a.applied.mass_factors, 0.3));
        assert!(within(&a.applied.friction_factors, 0.5));
        assert!(within(&a.applied.motor_factors, 0.1));
        assert!(a
            .applied
            .mass_factors
            .iter()
            .any(|x| (x - 1.0).abs() > 0.05));
        for i in 0..6 {
            let (l0, l1) = (&a.model.links[i], &a.robot.links[i]);
            assert!((l1.m - l0.m * a.applied.mass_factors[i]).abs() < 1e-12);
            assert!((l1.b - l0.b * a.applied.friction_factors[i]).abs() < 1e-15);
            assert!((l1.jm - l0.jm * a.applied.motor_factors[i]).abs() < 1e-15);
        }
        let d0 = a.model_drives();
        assert!(
            (0..6).all(|i| (a.drives.ke[i] / d0.ke[i] - a.applied.motor_factors[i]).abs() < 1e-12)
        );
        // The plant seed changes the plant (the table is all a plant is drawn from).
        let other = PlantError { seed: 8, ..p };
        assert_ne!(SimArm::new(Robot::puma560(), &other).applied, a.applied);
        // The mass draws do not depend on the size of the friction error.
        let less = PlantError {
            friction_error: 0.0,
            ..p
        };
        let b = SimArm::new(Robot::puma560(), &less);
        assert_eq!(b.applied.mass_factors, a.applied.mass_factors);
    }

    #[test]
    fn no_table_is_the_nominal_arm() {
        let a = SimArm::new(Robot::puma560(), &PlantError::default());
        assert_eq!(a.robot, a.model);
        assert_eq!(a.drives, a.model_drives());
        assert!(a.applied.nominal);
        assert!(a.describe().contains("nominal"));
    }
}
