//! Unwrapping a 16-bit encoder count into a continuous position.

/// Turns successive 16-bit counts into a continuous position, assuming the joint moves less
/// than half the counter range (32768 counts) between two reads: the shortest signed
/// difference is the motion. The first count read is the reference: position = count −
/// 0x8000 (the counter resets to 0x8000).
#[derive(Debug, Clone, Default)]
pub struct Unwrapper {
    last: Option<u16>,
    position: Option<i64>,
}

impl Unwrapper {
    /// An unwrapper that takes its reference from the first count.
    pub fn new() -> Self {
        Self::default()
    }

    /// Feeds a count; returns the continuous position.
    pub fn update(&mut self, raw: u16) -> i64 {
        let p = match (self.last, self.position) {
            (Some(last), Some(p)) => p + raw.wrapping_sub(last) as i16 as i64,
            // Rebased: hold the position, difference from this count on.
            (None, Some(p)) => p,
            (_, None) => raw as i64 - protocol::legacy::ENCODER_RESET as i64,
        };
        self.last = Some(raw);
        self.position = Some(p);
        p
    }

    /// The next count continues from the current position instead of being differenced
    /// against the last one (after a resynchronisation, when the counter may have jumped).
    pub fn rebase(&mut self) {
        self.last = None;
    }

    /// The counter was preset to `raw`, meaning `position`.
    pub fn preset(&mut self, raw: u16, position: i64) {
        self.last = Some(raw);
        self.position = Some(position);
    }

    /// The last position, if any count was read.
    pub fn position(&self) -> Option<i64> {
        self.position
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn unwraps_across_the_16_bit_boundary_both_ways() {
        let mut u = Unwrapper::new();
        assert_eq!(u.update(0x8000), 0);
        assert_eq!(u.update(0xFFF0), 0x7FF0);
        assert_eq!(u.update(0x0010), 0x8010); // wrapped upwards
        assert_eq!(u.update(0x0010 + 30000), 0x8010 + 30000);
        let mut d = Unwrapper::new();
        d.update(0x0005);
        assert_eq!(d.update(0xFFFB), -0x8000 + 5 - 10); // wrapped downwards
    }

    #[test]
    fn rebase_holds_the_position_through_a_counter_jump() {
        let mut u = Unwrapper::new();
        u.update(0x8100);
        u.rebase();
        assert_eq!(u.update(0x1234), 0x100);
        assert_eq!(u.update(0x1244), 0x110);
    }
}
