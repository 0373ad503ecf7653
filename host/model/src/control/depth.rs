//! Depths for the image Jacobian (§5): the desired pose's depth of each point, their average
//! (the reference's choice for the 3D scene), a fixed value (the "depth used in J" experiment of
//! §7), or an online estimate from the measured camera motion (beyond the reference).
//!
//! The online estimate inverts the translational part of [4.5-4.17]: for a point at centred
//! pixels (u, v), ds - L_w dw = (1/Z) a with a = (-fx dVx + u dVz, -fy dVy + v dVz), so
//! 1/Z = a.(ds - L_w dw) / a.a, filtered and accepted only when the camera translated enough
//! for a to be well above the pixel noise.

use nalgebra::{Vector2, Vector6};

/// Where depths come from.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum DepthSource {
    /// Each point's depth at the desired (taught) pose.
    Desired,
    /// The average of the desired depths, for every point.
    Average,
    /// One fixed depth (m) for every point.
    Fixed(f64),
    /// Online estimate, starting from the desired depths.
    Online,
}

/// Current depth estimates.
#[derive(Debug, Clone, PartialEq)]
pub struct DepthEstimator {
    source: DepthSource,
    desired: Vec<f64>,
    inv_depth: Vec<f64>,
}

/// Smallest |a| (px) for an online update: below it the measured motion is mostly noise.
const MIN_EXCITATION_PX: f64 = 3.0;
/// Filter gain of the online estimate per accepted frame.
const ONLINE_GAIN: f64 = 0.3;

impl DepthEstimator {
    /// Estimates for `source` given the desired-pose depths.
    pub fn new(source: DepthSource, desired: &[f64]) -> DepthEstimator {
        let mut d = DepthEstimator {
            source,
            desired: desired.to_vec(),
            inv_depth: vec![],
        };
        d.inv_depth = d.desired_pose_depths().iter().map(|z| 1.0 / z).collect();
        d
    }

    /// The source.
    pub fn source(&self) -> DepthSource {
        self.source
    }

    /// Depths the source gives for the desired pose.
    pub fn desired_pose_depths(&self) -> Vec<f64> {
        let n = self.desired.len();
        match self.source {
            DepthSource::Desired | DepthSource::Online => self.desired.clone(),
            DepthSource::Average => vec![self.desired.iter().sum::<f64>() / n.max(1) as f64; n],
            DepthSource::Fixed(z) => vec![z; n],
        }
    }

    /// Current estimates (m).
    pub fn depths(&self) -> Vec<f64> {
        self.inv_depth.iter().map(|r| 1.0 / r).collect()
    }

    /// Starts over.
    pub fn reset(&mut self) {
        *self = DepthEstimator::new(self.source, &self.desired.clone());
    }

    /// Online update from one frame to the next: centred pixels before (`s0`) and after (`s1`),
    /// the camera displacement `dr` = (dV; dw) between the two frames in the camera frame, and
    /// the focal lengths. A no-op for the other sources.
    pub fn update(
        &mut self,
        s0: &[Vector2<f64>],
        s1: &[Vector2<f64>],
        dr: &Vector6<f64>,
        fx: f64,
        fy: f64,
    ) {
        if self.source != DepthSource::Online {
            return;
        }
        for k in 0..s0.len().min(s1.len()).min(self.inv_depth.len()) {
            let (u, v) = (0.5 * (s0[k].x + s1[k].x), 0.5 * (s0[k].y + s1[k].y));
            let (x, y) = (u / fx, v / fy);
            let (wx, wy, wz) = (dr[3], dr[4], dr[5]);
            let rot = Vector2::new(
                fx * (x * y * wx - (1.0 + x * x) * wy + y * wz),
                fy * ((1.0 + y * y) * wx - x * y * wy - x * wz),
            );
            let a = Vector2::new(-fx * dr[0] + u * dr[2], -fy * dr[1] + v * dr[2]);
            if a.norm() < MIN_EXCITATION_PX {
                continue;
            }
            let b = s1[k] - s0[k] - rot;
            let meas = (a.dot(&b) / a.dot(&a)).clamp(1.0 / 10.0, 1.0 / 0.05);
            self.inv_depth[k] += ONLINE_GAIN * (meas - self.inv_depth[k]);
        }
    }
}
