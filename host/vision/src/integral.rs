//! Integral and squared-integral images (summed-area tables).
//!
//! They make the mean and variance of any rectangular window cost four look-ups each,
//! `ii(4) + ii(1) - ii(2) - ii(3)` (docs/reference.md §4), which is what lets zero-mean NCC be scored
//! at hundreds of clone positions per frame. The tracker builds them only over each feature's
//! search region, never over the whole frame, so their cost does not grow with the frame size.
//! Sums are `f64`: a squared sum over a 640x480 frame reaches 2e10, beyond `f32`'s 24-bit
//! mantissa.

use super::image::GreyImage;

/// Rows summed together by [`Integral::rebuild`].
const ROWS: usize = 4;

/// Summed-area tables of the pixels and of their squares over a rectangle of an image.
#[derive(Debug, Clone, Default)]
pub struct Integral {
    u0: isize,
    v0: isize,
    width: usize,
    height: usize,
    /// `(width + 1) x (height + 1)`; entry (x, y) is the sum over pixels u0..u0+x, v0..v0+y.
    sum: Vec<f64>,
    sum_sq: Vec<f64>,
}

impl Integral {
    /// Tables over the whole image.
    pub fn new(img: &GreyImage) -> Self {
        Self::over_region(img, 0, 0, img.width(), img.height())
    }

    /// Tables over the `width x height` rectangle with top-left (u0, v0), clipped to the image.
    pub fn over_region(img: &GreyImage, u0: isize, v0: isize, width: usize, height: usize) -> Self {
        let mut ii = Self {
            u0: 0,
            v0: 0,
            width: 0,
            height: 0,
            sum: Vec::new(),
            sum_sq: Vec::new(),
        };
        ii.rebuild(img, u0, v0, width, height);
        ii
    }

    /// [`Integral::over_region`] into these tables, reusing their memory (the tracker rebuilds
    /// a feature's tables every frame; this way it allocates nothing once they are big enough).
    pub fn rebuild(&mut self, img: &GreyImage, u0: isize, v0: isize, width: usize, height: usize) {
        let ua = u0.max(0);
        let va = v0.max(0);
        let ub = (u0 + width as isize).min(img.width() as isize);
        let vb = (v0 + height as isize).min(img.height() as isize);
        let w = (ub - ua).max(0) as usize;
        let h = (vb - va).max(0) as usize;
        let stride = w + 1;
        // the row sums below are one long dependency chain: let the misses overlap
        img.prefetch(ua as usize, va as usize, w, h);
        let len = stride * (h + 1);
        // every entry but the first row and column (zero) is written below
        for t in [&mut self.sum, &mut self.sum_sq] {
            t.resize(len, 0.0);
            t[..stride].fill(0.0);
            for z in t.iter_mut().step_by(stride) {
                *z = 0.0;
            }
        }
        let (sum, sum_sq) = (&mut self.sum[..], &mut self.sum_sq[..]);
        let (ua, va) = (ua as usize, va as usize);
        // Each row's running sum is a chain of dependent additions; four rows at a time give
        // the processor four independent chains to overlap. Each entry is still
        // `ii(x, y - 1) + row sum`, with the same operands as one row at a time. The column
        // value goes down the four rows in a register (`col`, `col_sq`), not through the table:
        // a store followed by a load of the same entry made every entry wait for the one above.
        let mut y = 0;
        while y + ROWS <= h {
            let rows: [&[f32]; ROWS] = std::array::from_fn(|r| &img.row(va + y + r)[ua..ua + w]);
            let (mut rs, mut rq) = ([0.0f64; ROWS], [0.0f64; ROWS]);
            #[allow(clippy::needless_range_loop)] // x indexes all four rows
            for x in 0..w {
                let top = y * stride + x + 1;
                let (mut col, mut col_sq) = (sum[top], sum_sq[top]);
                for r in 0..ROWS {
                    let p = f64::from(rows[r][x]);
                    rs[r] += p;
                    rq[r] += p * p;
                    col += rs[r];
                    col_sq += rq[r];
                    let i = top + (r + 1) * stride;
                    sum[i] = col;
                    sum_sq[i] = col_sq;
                }
            }
            y += ROWS;
        }
        for y in y..h {
            let row = &img.row(va + y)[ua..ua + w];
            let (mut rs, mut rq) = (0.0f64, 0.0f64);
            for (x, &p) in row.iter().enumerate() {
                let p = f64::from(p);
                rs += p;
                rq += p * p;
                let i = (y + 1) * stride + x + 1;
                sum[i] = sum[i - stride] + rs;
                sum_sq[i] = sum_sq[i - stride] + rq;
            }
        }
        (self.u0, self.v0, self.width, self.height) = (ua as isize, va as isize, w, h);
    }

    /// Whether the `w x h` window with top-left (u, v) lies inside the tables.
    pub fn covers(&self, u: isize, v: isize, w: usize, h: usize) -> bool {
        u >= self.u0
            && v >= self.v0
            && u + w as isize <= self.u0 + self.width as isize
            && v + h as isize <= self.v0 + self.height as isize
    }

    #[inline]
    fn rect(table: &[f64], stride: usize, x: usize, y: usize, w: usize, h: usize) -> f64 {
        // ii(4) + ii(1) - ii(2) - ii(3)
        table[(y + h) * stride + x + w] + table[y * stride + x]
            - table[y * stride + x + w]
            - table[(y + h) * stride + x]
    }

    /// Sum and sum of squares of the `w x h` window with top-left (u, v) in image coordinates.
    /// The window must be covered ([`Integral::covers`]); checked in debug builds.
    #[inline]
    pub fn sums(&self, u: isize, v: isize, w: usize, h: usize) -> (f64, f64) {
        debug_assert!(self.covers(u, v, w, h));
        let x = (u - self.u0) as usize;
        let y = (v - self.v0) as usize;
        let stride = self.width + 1;
        (
            Self::rect(&self.sum, stride, x, y, w, h),
            Self::rect(&self.sum_sq, stride, x, y, w, h),
        )
    }

    /// Mean and (population) variance of the window, O(1).
    #[inline]
    pub fn mean_var(&self, u: isize, v: isize, w: usize, h: usize) -> (f64, f64) {
        let n = (w * h) as f64;
        let (s, q) = self.sums(u, v, w, h);
        let mean = s / n;
        (mean, (q / n - mean * mean).max(0.0))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn window_sums_match_direct_sums() {
        let img = GreyImage::from_fn(37, 29, |u, v| ((u * 7 + v * 13) % 255) as f32);
        let full = Integral::new(&img);
        let region = Integral::over_region(&img, 5, 3, 20, 20);
        for &(u, v, w, h) in &[
            (5isize, 3isize, 20usize, 20usize),
            (6, 7, 5, 9),
            (10, 10, 1, 1),
        ] {
            let mut s = 0.0;
            let mut q = 0.0;
            for y in 0..h {
                for x in 0..w {
                    let p = f64::from(img.get(u as usize + x, v as usize + y));
                    s += p;
                    q += p * p;
                }
            }
            for ii in [&full, &region] {
                let (ss, qq) = ii.sums(u, v, w, h);
                assert!((ss - s).abs() < 1e-6 && (qq - q).abs() < 1e-3);
            }
        }
        assert!(!region.covers(4, 3, 2, 2));
        assert!(!region.covers(20, 20, 6, 1));
    }

    #[test]
    fn region_is_clipped_to_the_image() {
        let img = GreyImage::new(10, 10, 2.0);
        let ii = Integral::over_region(&img, -5, -5, 30, 30);
        assert!(ii.covers(0, 0, 10, 10));
        assert_eq!(ii.mean_var(0, 0, 10, 10), (2.0, 0.0));
    }
}
