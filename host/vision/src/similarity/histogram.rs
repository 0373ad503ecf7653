//! 15-bin grey histograms with the Bhattacharyya [3.12] and Hellinger [3.13] measures.

use crate::image::GreyImage;

/// Number of histogram bins (docs/reference.md §4: bin = pixel / 17.05, so 255 falls in bin 14).
pub const HIST_BINS: usize = 15;

/// A normalised 15-bin grey histogram.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Histogram(pub [f32; HIST_BINS]);

impl Histogram {
    /// Bin of a grey level: `pixel / 17.05`, clamped to the 15 bins.
    #[inline]
    pub fn bin(p: f32) -> usize {
        ((p / 17.05) as usize).min(HIST_BINS - 1)
    }

    /// Histogram of the `size x size` window with top-left (u, v) (must be inside the image).
    pub fn of_window(img: &GreyImage, u: usize, v: usize, size: usize) -> Self {
        let mut counts = [0u32; HIST_BINS];
        for r in 0..size {
            for &p in &img.row(v + r)[u..u + size] {
                counts[Self::bin(p)] += 1;
            }
        }
        let n = (size * size) as f32;
        Histogram(counts.map(|c| c as f32 / n))
    }

    /// Histogram of a list of grey levels.
    pub fn of_values(values: &[f32]) -> Self {
        let mut h = [0.0f32; HIST_BINS];
        for &p in values {
            h[Self::bin(p)] += 1.0;
        }
        let n = values.len().max(1) as f32;
        Histogram(h.map(|c| c / n))
    }

    /// Bhattacharyya coefficient `sum sqrt(p q)` in [0, 1] [3.12]; 1 for equal histograms.
    pub fn bhattacharyya(&self, other: &Histogram) -> f32 {
        self.0
            .iter()
            .zip(&other.0)
            .map(|(&p, &q)| (p * q).sqrt())
            .sum::<f32>()
            .min(1.0)
    }

    /// Hellinger distance `sqrt(1 - BC)` in [0, 1] [3.13]; 0 for equal histograms.
    pub fn hellinger_distance(&self, other: &Histogram) -> f32 {
        (1.0 - self.bhattacharyya(other)).max(0.0).sqrt()
    }

    /// Hellinger affinity `1 - H` in [0, 1], the tracker's f for histograms.
    pub fn hellinger_affinity(&self, other: &Histogram) -> f32 {
        1.0 - self.hellinger_distance(other)
    }

    /// Blend for somatic mutation [3.28]: `a self + (1 - a) other` (stays normalised).
    pub fn blend(&self, other: &Histogram, a: f32) -> Histogram {
        let mut h = self.0;
        for (x, &y) in h.iter_mut().zip(&other.0) {
            *x = a * *x + (1.0 - a) * y;
        }
        Histogram(h)
    }
}
