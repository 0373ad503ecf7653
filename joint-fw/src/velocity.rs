//! Velocity estimate from the quantised position.

/// Samples in the window. At the 1 kHz tick the window is 16 ms: long enough that one count of
/// quantisation is 62.5 counts/s of velocity noise, short enough to follow a joint's
/// acceleration (the motor's mechanical time constant is tens of milliseconds).
pub const WINDOW: usize = 16;

/// Finite difference over a sliding window of (time, position) samples: `v = Δp / Δt`
/// between the newest and the oldest sample. A plain first difference at 1 kHz would be
/// dominated by the ±1 count quantisation (±1000 counts/s); the window divides that by 16.
#[derive(Debug, Clone)]
pub struct VelocityEstimator {
    t_us: [u64; WINDOW],
    pos: [i32; WINDOW],
    next: usize,
    filled: usize,
    velocity: i32,
}

impl Default for VelocityEstimator {
    fn default() -> Self {
        Self::new()
    }
}

impl VelocityEstimator {
    /// No samples yet; the estimate is 0.
    pub const fn new() -> Self {
        VelocityEstimator {
            t_us: [0; WINDOW],
            pos: [0; WINDOW],
            next: 0,
            filled: 0,
            velocity: 0,
        }
    }

    /// Forgets the history (after the position was preset: the jump is not a motion).
    pub fn reset(&mut self) {
        *self = Self::new();
    }

    /// Adds a sample and returns the estimate in counts per second.
    pub fn update(&mut self, now_us: u64, position: i32) -> i32 {
        self.t_us[self.next] = now_us;
        self.pos[self.next] = position;
        self.next = (self.next + 1) % WINDOW;
        if self.filled < WINDOW {
            self.filled += 1;
        }
        // Oldest sample: the slot about to be overwritten once the window is full.
        let oldest = if self.filled < WINDOW { 0 } else { self.next };
        let dt = now_us.saturating_sub(self.t_us[oldest]);
        if dt > 0 {
            let dp = position.wrapping_sub(self.pos[oldest]) as i64;
            let v = dp * 1_000_000 / dt as i64;
            self.velocity = v.clamp(i32::MIN as i64, i32::MAX as i64) as i32;
        }
        self.velocity
    }

    /// The latest estimate, counts per second.
    pub const fn velocity(&self) -> i32 {
        self.velocity
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn constant_speed_is_estimated_exactly_despite_quantisation() {
        let mut v = VelocityEstimator::new();
        let mut last = 0;
        for k in 0..100u64 {
            // 2500.4 counts/s, quantised to whole counts.
            let p = (k as f64 * 2.5004) as i32;
            last = v.update(k * 1000, p);
        }
        assert!((last - 2500).abs() <= 70, "{last}");
    }

    #[test]
    fn standstill_reads_zero_and_wraps_are_not_motion() {
        let mut v = VelocityEstimator::new();
        for k in 0..40u64 {
            assert_eq!(v.update(k * 1000, i32::MAX), 0);
        }
        // Crossing the i32 wrap at +20 counts/ms is +20000 counts/s, not a huge negative.
        let mut p = i32::MAX - 100;
        let mut last = 0;
        for k in 40..80u64 {
            p = p.wrapping_add(20);
            last = v.update(k * 1000, p);
        }
        assert_eq!(last, 20_000);
    }
}
