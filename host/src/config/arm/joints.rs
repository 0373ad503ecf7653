//! `[[joints]]`: one board's joint: its address, encoder, gear, sign, limits and drive scale.

use super::*;

/// One `[[joint]]`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct JointConfig {
    /// Name for messages ("waist", "J1").
    pub name: String,
    /// v2 board address (1..=15); required with protocol "v2".
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub address: Option<u8>,
    /// Legacy link number (1..=15); required with protocol "legacy".
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub link: Option<u8>,
    /// Encoder counts per motor revolution as the board counts them (after any quadrature
    /// multiplication: a 250-line encoder gives 1000 in x4 mode, 250 on one edge of A).
    pub counts_per_rev: u32,
    /// Gear ratio, motor turns per joint turn (positive; the direction is `sign`).
    pub gear_ratio: f64,
    /// +1, or -1 when positive duty and rising counts turn the joint negative.
    pub sign: i8,
    /// Soft joint limits [lo, hi] (deg).
    pub limits_deg: [f64; 2],
    /// Joint speed limit (deg/s).
    pub max_velocity_deg_s: f64,
    /// Volts at the motor per unit of duty command (supply / full-scale duty: 24 V / 1000 for
    /// the v2 boards, 24 V / 800 for the PIC boards).
    pub volts_per_duty: f64,
    /// Joint angle (deg) at which the encoder reads 0 (where the count is preset at homing).
    #[serde(default)]
    pub home_offset_deg: f64,
    /// Rotor inertia of the joint's motor (kg m^2, motor side). It bounds the damping the
    /// joint controllers apply at the control rate (`Drives::sampled_damping`). Unset: the PUMA
    /// 560's Jm of that joint.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub armature_kg_m2: Option<f64>,
    /// The joint has a power-off holding brake wired to its board's brake output (v2 boards):
    /// the board releases it only while it drives the joint, so every stop engages it. A
    /// description of the arm, not a switch: a joint without one sags under gravity once its
    /// drive lets go, and the run report says so.
    #[serde(default)]
    pub brake: bool,
}
impl JointConfig {
    /// The board's bus id: the v2 address or the legacy link.
    pub fn board_id(&self) -> u8 {
        self.address.or(self.link).unwrap_or(0)
    }

    /// Signed gear s G (the simulator's `Link::gear`).
    fn signed_gear(&self) -> f64 {
        f64::from(self.sign) * self.gear_ratio
    }

    /// Joint angle (rad) for an encoder count. Evaluated in the same order as
    /// `robot::Drives::angles_from_counts`, so that with home 0 the results are identical.
    pub fn counts_to_rad(&self, counts: i64) -> f64 {
        counts as f64 * TAU / (self.signed_gear() * f64::from(self.counts_per_rev))
            + self.home_offset_deg.to_radians()
    }

    /// The count an encoder reads at joint angle `q` (rad): rounded down, as a counter counts
    /// the edges passed (and as `robot::Drives::encoder_counts` does).
    pub fn rad_to_counts(&self, q: f64) -> i64 {
        ((q - self.home_offset_deg.to_radians())
            * self.signed_gear()
            * f64::from(self.counts_per_rev)
            / TAU)
            .floor() as i64
    }

    /// Joint velocity (rad/s) for a count rate (counts/s), e.g. a v2 board's estimate.
    pub fn counts_per_s_to_rad_s(&self, counts_per_s: f64) -> f64 {
        counts_per_s * TAU / (self.signed_gear() * f64::from(self.counts_per_rev))
    }

    /// Duty command for motor volts (joint-positive volts), rounded and clamped to the full
    /// scale `full` ([`Protocol::duty_full_scale`]).
    pub fn volts_to_duty(&self, volts: f64, full: i32) -> i32 {
        let d = (f64::from(self.sign) * volts / self.volts_per_duty).round();
        d.clamp(-f64::from(full), f64::from(full)) as i32
    }

    /// Limits (rad).
    pub fn limits_rad(&self) -> (f64, f64) {
        (
            self.limits_deg[0].to_radians(),
            self.limits_deg[1].to_radians(),
        )
    }
}
