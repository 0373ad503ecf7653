//! The PUMA 560 parameter set (docs/reference.md §1): standard DH, SI units, rigid-body
//! inertial parameters and motor data as in Corke's Robotics Toolbox `Puma560`.

use nalgebra::{Matrix3, Vector3, Vector6};

/// One link: standard (distal) DH parameters, inertial parameters in the link frame, and the
/// motor/gear data of the joint that moves it.
#[derive(Debug, Clone, PartialEq)]
pub struct Link {
    /// DH link length a (m).
    pub a: f64,
    /// DH link offset d (m).
    pub d: f64,
    /// DH link twist alpha (rad).
    pub alpha: f64,
    /// Joint limits (rad), (min, max).
    pub qlim: (f64, f64),
    /// Mass (kg).
    pub m: f64,
    /// Centre of mass in the link frame (m).
    pub r: Vector3<f64>,
    /// Inertia tensor about the centre of mass, in the link frame (kg m^2).
    pub inertia: Matrix3<f64>,
    /// Motor armature inertia, motor side (kg m^2).
    pub jm: f64,
    /// Gear ratio, motor turns per joint turn; the sign gives the direction.
    pub gear: f64,
    /// Viscous friction, motor side (N m s/rad).
    pub b: f64,
    /// Coulomb friction, motor side (N m), for positive and negative velocity.
    pub tc: (f64, f64),
}

/// A 6-joint serial arm: its links, gravity and whether the motor terms (armature inertia and
/// friction) are part of the dynamics. Base and tool transforms are identity (docs/reference.md §1).
#[derive(Debug, Clone, PartialEq)]
pub struct Robot {
    /// The six links, base to tool.
    pub links: [Link; 6],
    /// Gravity in the base frame (m/s^2).
    pub gravity: Vector3<f64>,
    /// Include joint-side armature inertia Jm G^2 and friction in the dynamics. The reference
    /// values of docs/reference.md §1 are rigid-body only; the simulated arm has them on.
    pub motor_terms: bool,
}

/// Zero angles.
pub const QZ: [f64; 6] = [0.0; 6];
/// The "ready" pose: arm straight up.
pub const QR: [f64; 6] = [
    0.0,
    std::f64::consts::FRAC_PI_2,
    -std::f64::consts::FRAC_PI_2,
    0.0,
    0.0,
    0.0,
];
/// The "nominal" pose used by the reference values of docs/reference.md §1.
pub const QN: [f64; 6] = [
    0.0,
    std::f64::consts::FRAC_PI_4,
    -std::f64::consts::PI,
    0.0,
    std::f64::consts::FRAC_PI_4,
    0.0,
];

/// A principal-axes inertia tensor (kg m^2): the toolbox's `I` of each link, whose products of
/// inertia are zero.
fn principal(i: [f64; 3]) -> Matrix3<f64> {
    Matrix3::from_diagonal(&Vector3::from(i))
}

impl Robot {
    /// The PUMA 560 of docs/reference.md §1 with motor inertia and friction switched on (the toolbox's
    /// default, and what the simulation uses).
    pub fn puma560() -> Robot {
        use std::f64::consts::{FRAC_PI_2 as H, FRAC_PI_4};
        let links = [
            Link {
                a: 0.0,
                d: 0.67183,
                alpha: H,
                qlim: (-2.792527, 2.792527),
                m: 0.0,
                r: Vector3::zeros(),
                inertia: principal([0.0, 0.35, 0.0]),
                jm: 2.0e-4,
                gear: -62.6111,
                b: 1.48e-3,
                tc: (0.395, -0.435),
            },
            Link {
                a: 0.4318,
                d: 0.0,
                alpha: 0.0,
                qlim: (-FRAC_PI_4, 5.0 * FRAC_PI_4),
                m: 17.4,
                r: Vector3::from([-0.3638, 0.006, 0.2275]),
                inertia: principal([0.13, 0.524, 0.539]),
                jm: 2.0e-4,
                gear: 107.815,
                b: 8.17e-4,
                tc: (0.126, -0.071),
            },
            Link {
                a: 0.0203,
                d: 0.15005,
                alpha: -H,
                qlim: (-5.0 * FRAC_PI_4, FRAC_PI_4),
                m: 4.8,
                r: Vector3::from([-0.0203, -0.0141, 0.070]),
                inertia: principal([0.066, 0.086, 0.0125]),
                jm: 2.0e-4,
                gear: -53.7063,
                b: 1.38e-3,
                tc: (0.132, -0.105),
            },
            Link {
                a: 0.0,
                d: 0.4318,
                alpha: H,
                qlim: (-1.919862, 2.96706),
                m: 0.82,
                r: Vector3::from([0.0, 0.019, 0.0]),
                inertia: principal([1.8e-3, 1.3e-3, 1.8e-3]),
                jm: 3.3e-5,
                gear: 76.0364,
                b: 7.12e-5,
                tc: (0.0112, -0.0169),
            },
            Link {
                a: 0.0,
                d: 0.0,
                alpha: -H,
                qlim: (-1.745329, 1.745329),
                m: 0.34,
                r: Vector3::zeros(),
                inertia: principal([3e-4, 4e-4, 3e-4]),
                jm: 3.3e-5,
                gear: 71.923,
                b: 8.26e-5,
                tc: (0.00926, -0.0145),
            },
            Link {
                a: 0.0,
                d: 0.0,
                alpha: 0.0,
                qlim: (-4.642576, 4.642576),
                m: 0.09,
                r: Vector3::from([0.0, 0.0, 0.032]),
                inertia: principal([1.5e-4, 1.5e-4, 4e-5]),
                jm: 3.3e-5,
                gear: 76.686,
                b: 3.67e-5,
                tc: (0.00396, -0.0105),
            },
        ];
        Robot {
            links,
            gravity: Vector3::new(0.0, 0.0, -9.81),
            motor_terms: true,
        }
    }

    /// The same arm without armature inertia and friction: the model that the check values of
    /// docs/reference.md §1 are for.
    pub fn rigid_body(mut self) -> Robot {
        self.motor_terms = false;
        self
    }

    /// Gear ratios G (motor turns per joint turn).
    pub fn gears(&self) -> Vector6<f64> {
        Vector6::from_fn(|i, _| self.links[i].gear)
    }

    /// Joint limits (rad), (min, max) per joint.
    pub fn joint_limits(&self) -> [(f64, f64); 6] {
        std::array::from_fn(|i| self.links[i].qlim)
    }

    /// True when every joint of `q` is inside its limits.
    pub fn within_limits(&self, q: &Vector6<f64>) -> bool {
        (0..6).all(|i| q[i] >= self.links[i].qlim.0 && q[i] <= self.links[i].qlim.1)
    }
}
