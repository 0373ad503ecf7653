//! `[controller]`: the law, its rate and depth, and the gains that override the reference's.

use super::*;

/// `[controller]`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ControllerConfig {
    /// Control law.
    #[serde(default = "default_kind")]
    pub kind: Kind,
    /// Control rate (Hz).
    #[serde(default = "default_rate")]
    pub rate_hz: f64,
    /// Gains that differ from the controller's reference gains.
    #[serde(default)]
    pub gains: GainOverrides,
    /// Depth of the features at the taught pose (cm), for the image Jacobian (the camera cannot
    /// measure it; the robust controller tolerates +-50 % error in it).
    #[serde(default = "default_depth_cm")]
    pub desired_depth_cm: f64,
    /// Lower any joint damping or stiffness the sampled loop cannot apply at `rate_hz`
    /// (`Drives::sampled_damping`, `Drives::sampled_stiffness`); false applies the gains as
    /// given, for drives whose own friction damps them.
    #[serde(default = "default_gain_bound")]
    pub gain_bound: bool,
}
fn default_gain_bound() -> bool {
    true
}
fn default_depth_cm() -> f64 {
    80.0
}
fn default_kind() -> Kind {
    Kind::Robust
}
fn default_rate() -> f64 {
    200.0
}
impl Default for ControllerConfig {
    fn default() -> Self {
        ControllerConfig {
            kind: default_kind(),
            rate_hz: default_rate(),
            gains: GainOverrides::default(),
            desired_depth_cm: default_depth_cm(),
            gain_bound: default_gain_bound(),
        }
    }
}
/// `[controller.gains]`: each key left out keeps the controller's reference value.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GainOverrides {
    /// Visual gain (per second): K of [4.23] (robust) or kp (proportional, quasi-Newton).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub visual: Option<f64>,
    /// Robust: joint Kp, one per joint.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub kp: Option<Vec<f64>>,
    /// Robust: joint Kd, one per joint.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub kd: Option<Vec<f64>>,
    /// Robust: rho of [4.31].
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub rho: Option<f64>,
    /// Robust: Lambda^-1 of [4.32].
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub lambda_inv: Option<f64>,
    /// Joint speed cap of the control law (deg/s).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub max_joint_speed_deg_s: Option<f64>,
    /// Damping mu of every law's least-squares inverse (`control::model::dls_solve`): of the
    /// image Jacobian in the proportional and quasi-Newton laws (px per m/s or rad/s), of the
    /// system Jacobian J in the robust law (px per rad). Unset: 0, the reference's
    /// pseudo-inverse. Tens of px keep tracker noise from moving the arm along the motions the
    /// image hardly sees.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub pinv_damping: Option<f64>,
    /// Joint PID [5.2] of the proportional and quasi-Newton laws and of `jog`/`play`: KP per
    /// joint (motor-side N m per rad of joint error).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub pid_kp: Option<Vec<f64>>,
    /// Joint PID: KD per joint (N m s/rad).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub pid_kd: Option<Vec<f64>>,
    /// Joint PID: KI per joint (N m per rad s).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub pid_ki: Option<Vec<f64>>,
    /// Joint PID: Coulomb-friction feed-forward per joint (volts, in the direction of the joint
    /// error; `control::pid`). Set it a little below the volts that break the joint free at
    /// rest; unset: 0, as in the reference.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub pid_friction_v: Option<Vec<f64>>,
}
impl GainOverrides {
    /// The joint PID [5.2]: the reference's gains with these overrides (joints 1..n).
    pub fn pid(&self) -> crate::control::pid::PidGains {
        let mut g = crate::control::pid::PidGains::default();
        for (dst, src) in [
            (&mut g.kp, &self.pid_kp),
            (&mut g.kd, &self.pid_kd),
            (&mut g.ki, &self.pid_ki),
            (&mut g.friction_v, &self.pid_friction_v),
        ] {
            if let Some(v) = src {
                for (d, s) in dst.iter_mut().zip(v) {
                    *d = *s;
                }
            }
        }
        g
    }

    /// The robust controller's reference gains with these overrides (`kp`/`kd` fill joints
    /// 1..n of a bench with fewer than six).
    pub fn robust(&self) -> crate::control::robust::Gains {
        let mut g = crate::control::robust::Gains::default();
        if let Some(k) = self.visual {
            g.k = crate::control::gain::AdaptiveGain::constant(k);
        }
        for (dst, src) in [(&mut g.kp, &self.kp), (&mut g.kd, &self.kd)] {
            if let Some(v) = src {
                for (d, s) in dst.iter_mut().zip(v) {
                    *d = *s;
                }
            }
        }
        if let Some(rho) = self.rho {
            g.rho = rho;
        }
        if let Some(l) = self.lambda_inv {
            g.lambda_inv = l;
        }
        if let Some(v) = self.max_joint_speed_deg_s {
            g.max_joint_speed = v.to_radians();
        }
        if let Some(m) = self.pinv_damping {
            g.damping = m;
        }
        g
    }

    /// The proportional controller's reference gains with these overrides.
    pub fn proportional(&self) -> crate::control::proportional::Gains {
        let mut g = crate::control::proportional::Gains {
            pid: self.pid(),
            ..Default::default()
        };
        if let Some(k) = self.visual {
            g.kp = crate::control::gain::AdaptiveGain::constant(k);
        }
        if let Some(v) = self.max_joint_speed_deg_s {
            g.max_joint_speed = v.to_radians();
        }
        if let Some(m) = self.pinv_damping {
            g.damping = m;
        }
        g
    }

    /// The quasi-Newton controller's reference gains with these overrides.
    pub fn quasi_newton(&self) -> crate::control::quasi_newton::Gains {
        let mut g = crate::control::quasi_newton::Gains {
            pid: self.pid(),
            ..Default::default()
        };
        if let Some(k) = self.visual {
            g.kp = crate::control::gain::AdaptiveGain::constant(k);
        }
        if let Some(v) = self.max_joint_speed_deg_s {
            g.max_joint_speed = v.to_radians();
        }
        if let Some(m) = self.pinv_damping {
            g.damping = m;
        }
        g
    }
}
