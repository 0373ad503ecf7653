//! A rectangle of pixels: what a tracker declares it will read from the next frame
//! ([`crate::AisTracker::reads`]), so that a simulated camera can render just those pixels.

/// The pixels with columns `u0..u1` and rows `v0..v1` (exclusive ends).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct PixelRect {
    /// First column.
    pub u0: usize,
    /// First row.
    pub v0: usize,
    /// One past the last column.
    pub u1: usize,
    /// One past the last row.
    pub v1: usize,
}

impl PixelRect {
    /// The pixels of a `width x height` frame within the (inclusive) bounds `u0..=u1`,
    /// `v0..=v1`, which may reach past the frame; `None` if none of them is in it.
    pub fn clamped(
        (u0, v0): (isize, isize),
        (u1, v1): (isize, isize),
        width: usize,
        height: usize,
    ) -> Option<PixelRect> {
        let clamp = |x: isize, n: usize| x.clamp(0, n as isize) as usize;
        let r = PixelRect {
            u0: clamp(u0, width),
            v0: clamp(v0, height),
            u1: clamp(u1.saturating_add(1), width),
            v1: clamp(v1.saturating_add(1), height),
        };
        (r.u0 < r.u1 && r.v0 < r.v1).then_some(r)
    }

    /// The whole of a `width x height` frame (`None` if it has no pixels).
    pub fn frame(width: usize, height: usize) -> Option<PixelRect> {
        (width > 0 && height > 0).then_some(PixelRect {
            u0: 0,
            v0: 0,
            u1: width,
            v1: height,
        })
    }

    /// This rectangle `m` pixels wider on every side, within a `width x height` frame.
    pub fn grown(&self, m: usize, width: usize, height: usize) -> PixelRect {
        PixelRect {
            u0: self.u0.saturating_sub(m),
            v0: self.v0.saturating_sub(m),
            u1: self.u1.saturating_add(m).min(width),
            v1: self.v1.saturating_add(m).min(height),
        }
    }

    /// Whether pixel (u, v) is in it.
    pub fn contains(&self, u: usize, v: usize) -> bool {
        (self.u0..self.u1).contains(&u) && (self.v0..self.v1).contains(&v)
    }

    /// Its number of pixels.
    pub fn area(&self) -> usize {
        (self.u1 - self.u0) * (self.v1 - self.v0)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bounds_past_the_frame_are_cut_to_it_and_outside_it_give_nothing() {
        let r = PixelRect::clamped((-5, 3), (700, 9), 640, 480).unwrap();
        assert_eq!((r.u0, r.v0, r.u1, r.v1), (0, 3, 640, 10));
        assert_eq!(r.area(), 640 * 7);
        assert!(r.contains(0, 3) && r.contains(639, 9) && !r.contains(0, 10));
        assert_eq!(PixelRect::clamped((650, 0), (700, 9), 640, 480), None);
        assert_eq!(PixelRect::clamped((5, 0), (4, 9), 640, 480), None);
        let g = PixelRect::clamped((2, 470), (10, 478), 640, 480)
            .unwrap()
            .grown(3, 640, 480);
        assert_eq!((g.u0, g.v0, g.u1, g.v1), (0, 467, 14, 480));
        assert_eq!(PixelRect::frame(0, 4), None);
    }
}
