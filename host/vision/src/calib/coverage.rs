//! How well a set of calibration views covers the image: the frame cut into a grid of cells,
//! each counting the views that put a checkerboard corner in it. Distortion is estimated from
//! the corners' spread, so a set whose corners all sit in the middle fits the middle and
//! extrapolates to the corners, where the distortion is largest: the capture aid shows which
//! cells are still empty.

use nalgebra::Vector2;

/// Views per cell of a grid over the frame.
#[derive(Debug, Clone, PartialEq)]
pub struct Coverage {
    cols: usize,
    rows: usize,
    width: f64,
    height: f64,
    views: Vec<u32>,
}

impl Coverage {
    /// An empty grid of `cols` x `rows` cells over a `width` x `height` frame.
    pub fn new(width: u32, height: u32, cols: usize, rows: usize) -> Coverage {
        let (cols, rows) = (cols.max(1), rows.max(1));
        Coverage {
            cols,
            rows,
            width: f64::from(width.max(1)),
            height: f64::from(height.max(1)),
            views: vec![0; cols * rows],
        }
    }

    fn cell(&self, p: &Vector2<f64>) -> Option<usize> {
        let (u, v) = (p.x / self.width, p.y / self.height);
        if !(0.0..1.0).contains(&u) || !(0.0..1.0).contains(&v) {
            return None;
        }
        let c = ((u * self.cols as f64) as usize).min(self.cols - 1);
        let r = ((v * self.rows as f64) as usize).min(self.rows - 1);
        Some(r * self.cols + c)
    }

    /// Adds one view's corners: each cell holding at least one of them counts the view once.
    pub fn add(&mut self, corners: &[Vector2<f64>]) {
        let mut hit = vec![false; self.views.len()];
        for p in corners {
            if let Some(i) = self.cell(p) {
                hit[i] = true;
            }
        }
        for (n, h) in self.views.iter_mut().zip(hit) {
            *n += u32::from(h);
        }
    }

    /// Cells that hold a corner of at least one view.
    pub fn covered(&self) -> usize {
        self.views.iter().filter(|&&n| n > 0).count()
    }

    /// Number of cells.
    pub fn cells(&self) -> usize {
        self.views.len()
    }

    /// The grid as text, one line per row: each cell's view count, `.` for none.
    pub fn map(&self) -> String {
        let mut s = String::new();
        for r in 0..self.rows {
            let line: Vec<String> = (0..self.cols)
                .map(|c| match self.views[r * self.cols + c] {
                    0 => ".".to_string(),
                    n if n > 9 => "+".to_string(),
                    n => n.to_string(),
                })
                .collect();
            s.push_str(&line.join(" "));
            s.push('\n');
        }
        s
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn corners_count_once_per_view_in_their_cells() {
        let mut c = Coverage::new(640, 480, 4, 3);
        // two corners in the top-left cell, one in the bottom-right, one outside the frame
        c.add(&[
            Vector2::new(10.0, 10.0),
            Vector2::new(100.0, 100.0),
            Vector2::new(639.0, 479.0),
            Vector2::new(700.0, 10.0),
        ]);
        assert_eq!(c.covered(), 2);
        c.add(&[Vector2::new(20.0, 20.0)]);
        assert_eq!(c.map(), "2 . . .\n. . . .\n. . . 1\n");
        assert_eq!(c.cells(), 12);
    }
}
