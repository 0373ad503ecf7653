//! `[safety]`: the watchdog, the bus-error and missed-frame limits, and the joint-limit check.

use super::*;

/// `[safety]`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SafetyConfig {
    /// Board watchdog period (ms): no valid command for this long -> duty 0, latched fault.
    #[serde(default = "default_watchdog")]
    pub watchdog_ms: u32,
    /// Consecutive failed bus cycles (a dropped or corrupted reply, a joint that did not
    /// answer) at which the loop makes a controlled stop (1 or more).
    #[serde(default = "default_bus_errors")]
    pub max_bus_errors: u32,
    /// Oldest feature measurement the controller may command motion from (ms, from the
    /// frame's exposure to the control tick). Older: the arm holds, and a camera or tracker
    /// that stays stalled ends the run (`camera-stalled`). Default: three frame periods of the
    /// camera ([`SafetyConfig::frame_age_limit_s`]).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub max_frame_age_ms: Option<f64>,
    /// Removed: a lost feature always ends in the controlled stop (hold, then every joint
    /// stopped), since the controllers' stop is latched and there is nothing a `false` could
    /// mean but keeping a powered arm without a view. Refused with that reason when given.
    #[serde(default, skip_serializing)]
    pub lost_feature_stop: Option<bool>,
    /// Consecutive missed control deadlines before a controlled stop.
    #[serde(default = "default_missed")]
    pub max_missed_deadlines: u32,
}
fn default_watchdog() -> u32 {
    100
}
fn default_bus_errors() -> u32 {
    3
}
fn default_missed() -> u32 {
    5
}
impl Default for SafetyConfig {
    fn default() -> Self {
        SafetyConfig {
            watchdog_ms: default_watchdog(),
            max_bus_errors: default_bus_errors(),
            max_frame_age_ms: None,
            lost_feature_stop: None,
            max_missed_deadlines: default_missed(),
        }
    }
}
impl SafetyConfig {
    /// The oldest measurement the controller may act on (s): `max_frame_age_ms`, or three
    /// periods of a camera at `camera_rate_hz` (one late frame is jitter, three are a stall).
    pub fn frame_age_limit_s(&self, camera_rate_hz: f64) -> f64 {
        match self.max_frame_age_ms {
            Some(ms) => ms / 1000.0,
            None => 3.0 / camera_rate_hz,
        }
    }
}
/// A joint angle outside its soft limits.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("joint {index} ({name}) at {q_deg:.2} deg is outside its limits [{lo_deg}, {hi_deg}] deg")]
pub struct LimitError {
    /// Joint number (from 1).
    pub index: usize,
    /// Joint name.
    pub name: String,
    /// The angle (deg).
    pub q_deg: f64,
    /// Lower limit (deg).
    pub lo_deg: f64,
    /// Upper limit (deg).
    pub hi_deg: f64,
}
