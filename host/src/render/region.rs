//! Part of a frame: the pixels a consumer will read (the tracker's search neighbourhoods,
//! [`crate::vision::AisTracker::reads`]), so that a simulated frame can be rendered there
//! alone. Every pixel of a region comes out with the bits it has in the whole frame: each
//! stage reads its input a fixed reach around a pixel (the edge pass 1 px, the lens blur its
//! kernel's radius), so the stages before it run over the region grown by that reach
//! ([`Region::grown`]), and the sensor noise of a pixel does not depend on the pixels drawn
//! before it ([`super::sensor`]).

use crate::vision::PixelRect;

/// A set of pixels of a `width x height` frame: a union of rectangles.
#[derive(Debug, Clone, PartialEq)]
pub struct Region {
    rects: Vec<PixelRect>,
    width: usize,
    height: usize,
}

impl Region {
    /// The union of `rects`, each cut to a `width x height` frame.
    pub fn new(rects: impl IntoIterator<Item = PixelRect>, width: usize, height: usize) -> Region {
        let rects = rects
            .into_iter()
            .map(|r| PixelRect {
                u0: r.u0.min(width),
                v0: r.v0.min(height),
                u1: r.u1.min(width),
                v1: r.v1.min(height),
            })
            .filter(|r| r.u0 < r.u1 && r.v0 < r.v1)
            .collect();
        Region {
            rects,
            width,
            height,
        }
    }

    /// This region with every rectangle `m` pixels wider on every side (within the frame).
    pub fn grown(&self, m: usize) -> Region {
        Region {
            rects: self
                .rects
                .iter()
                .map(|r| r.grown(m, self.width, self.height))
                .collect(),
            ..*self
        }
    }

    /// Its rectangles.
    pub fn rects(&self) -> &[PixelRect] {
        &self.rects
    }

    /// The rows from its first to its last (empty if it is).
    pub fn rows(&self) -> std::ops::Range<usize> {
        let v0 = self.rects.iter().map(|r| r.v0).min().unwrap_or(0);
        let v1 = self.rects.iter().map(|r| r.v1).max().unwrap_or(0);
        v0..v1.max(v0)
    }

    /// Whether pixel (u, v) is in it.
    pub fn contains(&self, u: usize, v: usize) -> bool {
        self.rects.iter().any(|r| r.contains(u, v))
    }

    /// Its pixels in row `v`, as disjoint column ranges in increasing order, into `out`.
    pub fn spans(&self, v: usize, out: &mut Vec<(usize, usize)>) {
        out.clear();
        out.extend(
            self.rects
                .iter()
                .filter(|r| (r.v0..r.v1).contains(&v))
                .map(|r| (r.u0, r.u1)),
        );
        out.sort_unstable();
        let mut merged = 0;
        for i in 0..out.len() {
            if merged > 0 && out[i].0 <= out[merged - 1].1 {
                out[merged - 1].1 = out[merged - 1].1.max(out[i].1);
            } else {
                out[merged] = out[i];
                merged += 1;
            }
        }
        out.truncate(merged);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn rect(u0: usize, v0: usize, u1: usize, v1: usize) -> PixelRect {
        PixelRect { u0, v0, u1, v1 }
    }

    #[test]
    fn a_rows_spans_are_the_union_of_its_rectangles_in_order() {
        let r = Region::new(
            [
                rect(50, 0, 60, 10),
                rect(10, 5, 20, 8),
                rect(15, 0, 30, 6),
                rect(30, 0, 35, 3),
                rect(600, 0, 700, 2),
            ],
            640,
            480,
        );
        let mut s = Vec::new();
        r.spans(0, &mut s);
        assert_eq!(s, [(15, 35), (50, 60), (600, 640)]);
        r.spans(5, &mut s);
        assert_eq!(s, [(10, 30), (50, 60)]);
        r.spans(9, &mut s);
        assert_eq!(s, [(50, 60)]);
        r.spans(10, &mut s);
        assert!(s.is_empty());
        assert!(r.contains(12, 7) && !r.contains(12, 8) && !r.contains(35, 0));
        let g = r.grown(2);
        g.spans(11, &mut s);
        assert_eq!(s, [(48, 62)]);
    }
}
