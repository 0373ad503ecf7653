//! Extending the 16-bit hardware encoder counter to 32 bits.

/// Turns successive readings of a wrapping 16-bit counter into a 32-bit count.
///
/// Each reading adds the signed 16-bit difference to the last one, so wrap-around in either
/// direction is invisible as long as the counter moves less than half its range (32768 counts)
/// between two readings. The 32-bit count itself wraps (two's complement) after 2^31 counts.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Extender {
    last: u16,
    count: i32,
}

impl Extender {
    /// Starts at count 0 with the counter reading `raw`.
    pub const fn new(raw: u16) -> Self {
        Extender {
            last: raw,
            count: 0,
        }
    }

    /// Takes a new counter reading and returns the extended count.
    pub fn update(&mut self, raw: u16) -> i32 {
        let delta = raw.wrapping_sub(self.last) as i16;
        self.last = raw;
        self.count = self.count.wrapping_add(delta as i32);
        self.count
    }

    /// The extended count at the last reading.
    pub const fn count(&self) -> i32 {
        self.count
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    #[test]
    fn crosses_the_wrap_both_ways() {
        let mut e = Extender::new(65_530);
        assert_eq!(e.update(4), 10);
        assert_eq!(e.update(65_528), -2);
        assert_eq!(e.update(32_759), 32_765); // the largest forward step, +32767
    }

    proptest! {
        /// Any walk whose steps stay below half the counter range is reproduced exactly from
        /// the wrapped readings, across any number of wraps.
        #[test]
        fn extended_count_equals_true_count(
            start in any::<u16>(),
            steps in proptest::collection::vec(-32_767i32..=32_767, 1..400),
        ) {
            let mut truth: i64 = 0;
            let mut e = Extender::new(start);
            for s in steps {
                truth += s as i64;
                let raw = (start as i64 + truth).rem_euclid(65_536) as u16;
                prop_assert_eq!(e.update(raw) as i64, truth);
            }
        }
    }
}
