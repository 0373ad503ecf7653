//! The robust adaptive IBVS controller (the reference's proposal) [4.23, 4.30-4.32]:
//!
//! q_d_dot = -J_hat^+ K s~                                              [4.23]
//! tau = Y_d theta_hat - Kp q~ - Kd q~_dot - J_hat^T s~ - rho ||s~|| q_u    [4.31]
//! q_u = q~_dot / ||q~_dot||,  theta_hat_dot = -Lambda^-1 (Y_d^T q~_dot + sigma (theta_hat - theta_0))  [4.32, 4.30]
//!
//! with Y_d = Y(q, q_dot, q_d_dot, q_d_ddot) the regressor of [`crate::robot::regressor()`], J_hat the
//! system Jacobian [4.20] from the model (current features, estimated depths, injected error).
//! sigma = 0 is the reference's law; sigma > 0 is the sigma-modification it names as future work
//! (theta_hat cannot drift under disturbances). K can be scheduled by ViSP's adaptive gain.
//!
//! *Readings*: the feature terms J_hat^T s~ and rho ||s~|| q_u use normalised image coordinates
//! (pixels / f), the units in which the reference's rho and gains are of the size of the other
//! torque terms (in pixels they would be 10^6 times larger). Kp and Kd default to the reference's
//! on-robot gains (those of the P control, acting through |G| like its PID) and rho to its
//! on-robot 0.25, because the simulated arm has the real arm's motor inertia and friction;
//! [`Gains::simulation`] gives the reference's simulation gains [4.49] for a rigid-body arm.
//! The reference does not give K; 1.0 /s is used. theta_hat starts at the nominal model.

use super::gain::AdaptiveGain;
use super::hold::Hold;
use super::model::{dls_solve, to_v6, JacobianAt, VisualModel};
use super::reference::{FrameMotion, JointReference};
use super::{feature_error, Adaptation, ControlInput, ControlOutput, Controller};
use crate::robot::{regressor, theta_nominal, Theta};
use nalgebra::{DMatrix, DVector, Vector6};

/// Gains of the robust adaptive controller.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Gains {
    /// K of [4.23] (per second), possibly scheduled by ||s~|| in pixels.
    pub k: AdaptiveGain,
    /// Kp (joint side N m/rad, per unit |G| when `geared`).
    pub kp: Vector6<f64>,
    /// Kd (joint side N m s/rad, per unit |G| when `geared`).
    pub kd: Vector6<f64>,
    /// Multiply Kp and Kd by the gear ratio |G| (the on-robot reading of the reference's gains).
    pub geared: bool,
    /// Lambda^-1 of the adaptive law [4.32].
    pub lambda_inv: f64,
    /// Robust gain rho [4.31] (Assumption 2: ||J - J_hat|| <= rho).
    pub rho: f64,
    /// Sigma-modification of the adaptive law (0: the reference's law).
    pub sigma: f64,
    /// Where the image Jacobian is evaluated.
    pub jacobian_at: JacobianAt,
    /// Joint speed cap of the reference (rad/s).
    pub max_joint_speed: f64,
    /// Damping mu of the least-squares inverse of J in [4.23] (px per rad of joint motion;
    /// [`dls_solve`]); 0 in the reference, which used the pseudo-inverse.
    pub damping: f64,
    /// Feed the estimated target motion forward (beyond the reference, which names "no
    /// target-velocity estimate" as a limitation): [4.23] becomes q_d_dot = -J^+ (K s~ + s_t),
    /// with s_t the feature velocity the arm's own motion does not explain, (s_k - s_k-1)/T - J q_dot,
    /// low-pass filtered. Off by default: with a static target it only feeds J's error back.
    pub target_velocity: bool,
}

impl Default for Gains {
    /// The reference's on-robot gains.
    fn default() -> Self {
        Gains {
            k: AdaptiveGain::constant(1.0),
            kp: Vector6::new(10.0, 10.0, 10.0, 15.0, 15.0, 15.0),
            kd: Vector6::new(3.0, 3.0, 3.0, 2.0, 2.0, 2.0),
            geared: true,
            lambda_inv: 0.13,
            rho: 0.25,
            sigma: 0.0,
            jacobian_at: JacobianAt::Current,
            max_joint_speed: 1.0,
            damping: 0.0,
            target_velocity: false,
        }
    }
}

impl Gains {
    /// The reference's simulation gains [4.49]: Kp = 7 I, Kd = 3 I, Lambda^-1 = 0.13 I, rho = 0.125,
    /// joint side (for an arm without motor friction).
    pub fn simulation() -> Gains {
        Gains {
            kp: Vector6::repeat(7.0),
            kd: Vector6::repeat(3.0),
            geared: false,
            rho: 0.125,
            ..Gains::default()
        }
    }
}

/// The robust adaptive controller.
pub struct Robust {
    model: VisualModel,
    gains: Gains,
    reference: JointReference,
    hold: Hold,
    theta0: Theta,
    theta: Theta,
    motion: FrameMotion,
    /// System Jacobian and feature error of the latest frame (normalised units).
    last: Option<(DMatrix<f64>, DVector<f64>)>,
    /// Previous frame's features (px) and the time since it, for the target-velocity estimate.
    prev_frame: Option<(DVector<f64>, f64)>,
    /// Filtered target-induced feature velocity (px/s).
    target_rate: Option<DVector<f64>>,
    /// The latest step's model torque Y_d theta_hat and applied torque.
    last_torques: Option<(Vector6<f64>, Vector6<f64>)>,
}

/// Filter gain of the target-velocity estimate per frame.
const TARGET_RATE_GAIN: f64 = 0.3;

impl Robust {
    /// A robust adaptive controller on `model`; theta_hat starts at the model's parameters.
    pub fn new(model: VisualModel, gains: Gains) -> Robust {
        let theta0 = theta_nominal(&model.robot);
        Robust {
            model,
            gains,
            reference: JointReference::new(Vector6::zeros(), gains.max_joint_speed),
            hold: Hold::new(),
            theta0,
            theta: theta0,
            motion: FrameMotion::default(),
            last: None,
            prev_frame: None,
            target_rate: None,
            last_torques: None,
        }
    }

    /// Starts the parameter estimate elsewhere (e.g. a deliberately wrong model).
    pub fn with_initial_theta(mut self, theta: Theta) -> Robust {
        self.theta0 = theta;
        self.theta = theta;
        self
    }

    /// The current parameter estimate theta_hat.
    pub fn theta(&self) -> &Theta {
        &self.theta
    }

    fn scaled(&self, v: &Vector6<f64>) -> Vector6<f64> {
        if self.gains.geared {
            v.component_mul(&self.model.drives.gear.abs())
        } else {
            *v
        }
    }
}

impl Controller for Robust {
    fn name(&self) -> &'static str {
        "robust"
    }

    fn reset(&mut self, q: &Vector6<f64>) {
        self.reference = JointReference::new(*q, self.gains.max_joint_speed);
        self.hold.release();
        self.theta = self.theta0;
        self.motion.reset();
        self.last = None;
        self.prev_frame = None;
        self.target_rate = None;
        self.last_torques = None;
        self.model.depth.reset();
    }

    fn step(&mut self, inp: &ControlInput) -> ControlOutput {
        if let Some(stop) = self.hold.engage(&self.model.robot, &self.model.drives, inp) {
            self.last_torques = None;
            return stop;
        }
        if let Some((_, t)) = &mut self.prev_frame {
            *t += inp.dt;
        }
        if inp.new_frame {
            self.model.next_frame();
            let px: Vec<_> = inp.features.iter().map(|f| f.px).collect();
            let s = self.model.centred(&px);
            if let Some((s0, dr)) = self.motion.observe(&s, &self.model.camera_pose(&inp.q)) {
                let k = &self.model.camera.intrinsics;
                self.model.depth.update(&s0, &s, &dr, k.fx, k.fy);
            }
            let e = feature_error(inp.features, inp.desired);
            let l = self
                .model
                .image_jacobian_at(self.gains.jacobian_at, &px, inp.desired);
            let j = self.model.system_jacobian(&l, &inp.q);
            let k = self.gains.k.value(e.norm());
            let mut rhs = &e * -k;
            if self.gains.target_velocity {
                let s_now =
                    DVector::from_iterator(2 * px.len(), px.iter().flat_map(|p| [p.x, p.y]));
                if let Some((s_prev, t)) = self.prev_frame.take() {
                    if t > 0.0 {
                        let own = &j * DVector::from_column_slice(inp.qd.as_slice());
                        let meas = (&s_now - s_prev) / t - own;
                        let est = match self.target_rate.take() {
                            Some(r) => &r + (meas - &r) * TARGET_RATE_GAIN,
                            None => meas * TARGET_RATE_GAIN,
                        };
                        rhs -= &est;
                        self.target_rate = Some(est);
                    }
                }
                self.prev_frame = Some((s_now, 0.0));
            }
            // [4.23]
            let v = to_v6(&dls_solve(&j, &rhs, self.gains.damping));
            self.reference.set_velocity(&v);
            let f = self.model.focal();
            self.last = Some((j / f, e / f));
        }
        self.reference.advance(inp.dt);
        let qt = inp.q - self.reference.q;
        let qtd = inp.qd - self.reference.qd;
        let yd = regressor(
            &self.model.robot,
            &inp.q,
            &inp.qd,
            &self.reference.qd,
            &self.reference.qdd,
        );
        let (jts, es) = match &self.last {
            Some((j, e)) => (to_v6(&(j.transpose() * e)), e.norm()),
            None => (Vector6::zeros(), 0.0),
        };
        let n = qtd.norm();
        let qu = if n > 1e-9 { qtd / n } else { Vector6::zeros() };
        // [4.31], Kp and Kd as a loop sampled every dt can apply them
        // (`Drives::sampled_stiffness`, `Drives::sampled_damping`)
        let drives = &self.model.drives;
        let kp = drives.sampled_stiffness(&self.scaled(&self.gains.kp), inp.dt);
        let kd = drives.sampled_damping(&self.scaled(&self.gains.kd), inp.dt);
        let tau_model = yd * self.theta;
        let tau = tau_model
            - kp.component_mul(&qt)
            - kd.component_mul(&qtd)
            - jts
            - qu * (self.gains.rho * es);
        // [4.32] with the optional sigma-modification.
        let dtheta = -(yd.transpose() * qtd + (self.theta - self.theta0) * self.gains.sigma)
            * self.gains.lambda_inv;
        self.theta += dtheta * inp.dt;
        let lim = self.model.drives.stall_torque();
        let tau = Vector6::from_fn(|i, _| tau[i].clamp(-lim[i], lim[i]));
        self.last_torques = Some((tau_model, tau));
        ControlOutput {
            tau,
            stopped: false,
        }
    }

    fn adaptation(&self) -> Option<Adaptation> {
        let (tau_model, tau_applied) = self.last_torques?;
        Some(Adaptation {
            theta_change: (self.theta - self.theta0).norm(),
            link6_mass_kg: self.theta[50],
            tau_model,
            tau_applied,
        })
    }
}
