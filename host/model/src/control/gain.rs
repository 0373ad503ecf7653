//! ViSP's adaptive gain (`vpAdaptiveGain`, beyond the reference): lambda(x) = (l0 - linf)
//! exp(-l0' x / (l0 - linf)) + linf, with x = ||e||. It is l0 near convergence and linf far from
//! it, so a controller can be fast at the end without jerking at the start (the reference's
//! kp = 3 "near 10 it jerks and loses features").

/// The gain schedule.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct AdaptiveGain {
    /// Gain at zero error.
    pub at_zero: f64,
    /// Gain for very large error.
    pub at_infinity: f64,
    /// Slope of lambda at zero error (per unit of x).
    pub slope_at_zero: f64,
}

impl AdaptiveGain {
    /// A constant gain.
    pub fn constant(k: f64) -> AdaptiveGain {
        AdaptiveGain {
            at_zero: k,
            at_infinity: k,
            slope_at_zero: 0.0,
        }
    }

    /// lambda(x).
    pub fn value(&self, x: f64) -> f64 {
        let d = self.at_zero - self.at_infinity;
        if d.abs() < 1e-12 {
            return self.at_zero;
        }
        d * (-self.slope_at_zero * x / d).exp() + self.at_infinity
    }
}
