//! The grey image every vision routine works on, and its file input/output.
//!
//! Pixels are `f32` grey levels in [0, 255], row-major, (u, v) = (column, row) with the origin
//! at the centre of the top-left pixel: pixel (u, v) covers [u - 0.5, u + 0.5]. `f32` rather
//! than `u8` because the tracker's memory cells are blends of patches ([3.28]) and the synthetic
//! renderer produces sub-grey-level values; PNG/PGM decoding and encoding go through the `image`
//! crate.

use std::path::Path;

use super::VisionError;

/// A grey image: `width * height` grey levels in [0, 255], row-major.
#[derive(Debug, Clone, PartialEq)]
pub struct GreyImage {
    width: usize,
    height: usize,
    data: Vec<f32>,
}

impl GreyImage {
    /// A `width x height` image filled with `value`.
    pub fn new(width: usize, height: usize, value: f32) -> Self {
        Self {
            width,
            height,
            data: vec![value; width * height],
        }
    }

    /// Wraps row-major data; `None` if its length is not `width * height`.
    pub fn from_vec(width: usize, height: usize, data: Vec<f32>) -> Option<Self> {
        (data.len() == width * height).then_some(Self {
            width,
            height,
            data,
        })
    }

    /// An image whose row v is filled by `fill(v, row)`, the rows in parallel: for a pure
    /// `fill` over a large image (the scenes' textures, a million pixels each).
    pub fn from_rows_par(
        width: usize,
        height: usize,
        fill: impl Fn(usize, &mut [f32]) + Sync,
    ) -> Self {
        use rayon::prelude::*;
        let mut data = vec![0.0f32; width * height];
        data.par_chunks_mut(width.max(1))
            .enumerate()
            .for_each(|(v, row)| fill(v, row));
        Self {
            width,
            height,
            data,
        }
    }

    /// An image whose pixel (u, v) is `f(u, v)`.
    pub fn from_fn(width: usize, height: usize, mut f: impl FnMut(usize, usize) -> f32) -> Self {
        let mut data = Vec::with_capacity(width * height);
        for v in 0..height {
            for u in 0..width {
                data.push(f(u, v));
            }
        }
        Self {
            width,
            height,
            data,
        }
    }

    /// Converts from the `image` crate's 8-bit grey image.
    pub fn from_gray(img: &image::GrayImage) -> Self {
        Self {
            width: img.width() as usize,
            height: img.height() as usize,
            data: img.as_raw().iter().map(|&p| f32::from(p)).collect(),
        }
    }

    /// Converts to an 8-bit grey image (rounded, clamped to [0, 255]).
    pub fn to_gray(&self) -> image::GrayImage {
        let raw = self
            .data
            .iter()
            .map(|&p| p.round().clamp(0.0, 255.0) as u8)
            .collect();
        image::GrayImage::from_raw(self.width as u32, self.height as u32, raw)
            .expect("buffer length is width * height by construction")
    }

    /// Reads a PNG or PGM (any colour type is converted to grey). The error names the file.
    pub fn load(path: &Path) -> Result<Self, VisionError> {
        let reader = image::ImageReader::open(path)
            .map_err(|e| VisionError::Image {
                path: path.to_path_buf(),
                reason: e.to_string(),
            })?
            .with_guessed_format()
            .map_err(|e| VisionError::Image {
                path: path.to_path_buf(),
                reason: e.to_string(),
            })?;
        let img = reader.decode().map_err(|e| VisionError::Image {
            path: path.to_path_buf(),
            reason: e.to_string(),
        })?;
        Ok(Self::from_gray(&img.to_luma8()))
    }

    /// Writes the image as 8-bit grey; the format follows the extension (`.png`, `.pgm`).
    pub fn save(&self, path: &Path) -> Result<(), VisionError> {
        self.to_gray().save(path).map_err(|e| VisionError::Image {
            path: path.to_path_buf(),
            reason: e.to_string(),
        })
    }

    /// Width in pixels.
    pub fn width(&self) -> usize {
        self.width
    }

    /// Height in pixels.
    pub fn height(&self) -> usize {
        self.height
    }

    /// Row-major pixels.
    pub fn data(&self) -> &[f32] {
        &self.data
    }

    /// Mutable row-major pixels.
    pub fn data_mut(&mut self) -> &mut [f32] {
        &mut self.data
    }

    /// Pixel (u, v). Panics outside the image (callers check windows first).
    #[inline]
    pub fn get(&self, u: usize, v: usize) -> f32 {
        self.data[v * self.width + u]
    }

    /// Sets pixel (u, v).
    #[inline]
    pub fn set(&mut self, u: usize, v: usize, value: f32) {
        self.data[v * self.width + u] = value;
    }

    /// Row `v`.
    #[inline]
    pub fn row(&self, v: usize) -> &[f32] {
        &self.data[v * self.width..(v + 1) * self.width]
    }

    /// Asks for every cache line of the `w x h` block at (u0, v0) up front (clipped to the
    /// image). A new frame is not in the cache, and a consumer that walks the block in a long
    /// dependency chain (a running sum) or in scattered windows (the tracker's clones) would
    /// discover the misses one at a time and wait for each; requested together they are
    /// fetched in parallel. Only a hint: it changes no result.
    #[inline]
    pub fn prefetch(&self, u0: usize, v0: usize, w: usize, h: usize) {
        #[cfg(target_arch = "x86_64")]
        {
            use std::arch::x86_64::{_mm_prefetch, _MM_HINT_T0};
            const LINE: usize = 16; // f32 per 64-byte line
            let u1 = (u0 + w).min(self.width);
            for y in v0..(v0 + h).min(self.height) {
                let Some(row) = self.row(y).get(u0..u1) else {
                    return;
                };
                for chunk in row.chunks(LINE).chain(row.last().map(std::slice::from_ref)) {
                    // SAFETY: prefetching is a hint; the address is inside `row`.
                    unsafe { _mm_prefetch::<_MM_HINT_T0>(chunk.as_ptr().cast()) };
                }
            }
        }
        #[cfg(not(target_arch = "x86_64"))]
        let _ = (u0, v0, w, h);
    }

    /// Pixel with coordinates clamped to the image (replicated border).
    #[inline]
    pub fn get_clamped(&self, u: isize, v: isize) -> f32 {
        let u = u.clamp(0, self.width as isize - 1) as usize;
        let v = v.clamp(0, self.height as isize - 1) as usize;
        self.get(u, v)
    }

    /// Bilinear interpolation at real (u, v), replicating the border outside the image.
    /// Always inlined: the renderer's row loops sample a texture per pixel, and the call cost
    /// about as much as the interpolation.
    #[inline(always)]
    pub fn sample(&self, u: f32, v: f32) -> f32 {
        let u0 = u.floor();
        let v0 = v.floor();
        let fu = u - u0;
        let fv = v - v0;
        let (iu, iv) = (u0 as isize, v0 as isize);
        if iu >= 0 && iv >= 0 && (iu as usize) + 1 < self.width && (iv as usize) + 1 < self.height {
            // the 2x2 patch is inside: the same arithmetic without the border clamps
            let i = iv as usize * self.width + iu as usize;
            let (a, b) = (
                &self.data[i..i + 2],
                &self.data[i + self.width..i + self.width + 2],
            );
            let top = a[0] + fu * (a[1] - a[0]);
            let bottom = b[0] + fu * (b[1] - b[0]);
            return top + fv * (bottom - top);
        }
        let p00 = self.get_clamped(iu, iv);
        let p10 = self.get_clamped(iu + 1, iv);
        let p01 = self.get_clamped(iu, iv + 1);
        let p11 = self.get_clamped(iu + 1, iv + 1);
        let top = p00 + fu * (p10 - p00);
        let bottom = p01 + fu * (p11 - p01);
        top + fv * (bottom - top)
    }

    /// Bilinear interpolation where (u, v) and (u + 1, v + 1) are known to be inside the image
    /// (no border handling: the caller checked the whole patch once). Panics outside.
    #[inline]
    pub fn sample_inside(&self, u: f32, v: f32) -> f32 {
        debug_assert!(
            u >= 0.0 && v >= 0.0 && u < (self.width - 1) as f32 && v < (self.height - 1) as f32
        );
        let (u0, v0) = (u as usize, v as usize);
        let (fu, fv) = (u - u0 as f32, v - v0 as f32);
        let i = v0 * self.width + u0;
        let d = &self.data[i..i + self.width + 2];
        let top = d[0] + fu * (d[1] - d[0]);
        let bottom = d[self.width] + fu * (d[self.width + 1] - d[self.width]);
        top + fv * (bottom - top)
    }

    /// Whether the `size x size` window centred on integer pixel (u, v) lies in the image.
    pub fn contains_window(&self, u: isize, v: isize, size: usize) -> bool {
        let h = (size / 2) as isize;
        u - h >= 0
            && v - h >= 0
            && u - h + size as isize <= self.width as isize
            && v - h + size as isize <= self.height as isize
    }

    /// Copies the `w x h` block with top-left (u0, v0) (replicated border outside the image).
    pub fn crop(&self, u0: isize, v0: isize, w: usize, h: usize) -> GreyImage {
        let inside =
            u0 >= 0 && v0 >= 0 && u0 as usize + w <= self.width && v0 as usize + h <= self.height;
        if inside {
            // row by row (the renderer's blur crops every tracked rectangle of a frame)
            let (u0, v0) = (u0 as usize, v0 as usize);
            let mut data = Vec::with_capacity(w * h);
            for v in v0..v0 + h {
                data.extend_from_slice(&self.row(v)[u0..u0 + w]);
            }
            return GreyImage::from_vec(w, h, data).expect("w * h values");
        }
        GreyImage::from_fn(w, h, |u, v| {
            self.get_clamped(u0 + u as isize, v0 + v as isize)
        })
    }

    /// Mean grey level.
    pub fn mean(&self) -> f32 {
        if self.data.is_empty() {
            return 0.0;
        }
        (self.data.iter().map(|&p| f64::from(p)).sum::<f64>() / self.data.len() as f64) as f32
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_crop_copies_the_block_and_replicates_the_border_beyond_the_image() {
        let img = GreyImage::from_fn(7, 5, |u, v| (10 * u + 100 * v) as f32);
        let per_pixel = |u0: isize, v0: isize, w: usize, h: usize| {
            GreyImage::from_fn(w, h, |u, v| {
                img.get_clamped(u0 + u as isize, v0 + v as isize)
            })
        };
        for (u0, v0, w, h) in [
            (0, 0, 7, 5),
            (2, 1, 3, 4),
            (4, 3, 3, 2),
            (-2, 1, 4, 3),
            (5, 4, 4, 3),
        ] {
            assert_eq!(
                img.crop(u0, v0, w, h),
                per_pixel(u0, v0, w, h),
                "({u0}, {v0}) {w}x{h}"
            );
        }
        assert_eq!(img.crop(2, 1, 3, 4).get(0, 0), 120.0);
        assert_eq!(img.crop(-2, 1, 4, 3).get(0, 0), 100.0);
    }

    #[test]
    fn bilinear_sampling_interpolates_and_hits_pixel_centres() {
        let img = GreyImage::from_fn(4, 3, |u, v| (10 * u + 100 * v) as f32);
        assert_eq!(img.sample(2.0, 1.0), 120.0);
        assert!((img.sample(1.5, 0.5) - 65.0).abs() < 1e-4);
        assert!((img.sample(0.25, 0.0) - 2.5).abs() < 1e-4);
        // Outside the image the border is replicated.
        assert_eq!(img.sample(-3.0, 0.0), 0.0);
        assert_eq!(img.sample(10.0, 10.0), 230.0);
    }

    #[test]
    fn window_containment() {
        let img = GreyImage::new(30, 30, 0.0);
        assert!(img.contains_window(12, 12, 25));
        assert!(img.contains_window(17, 17, 25));
        assert!(!img.contains_window(11, 12, 25));
        assert!(!img.contains_window(18, 12, 25));
    }

    #[test]
    fn png_round_trip_and_corrupt_file_error_names_the_file() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("a.png");
        let img = GreyImage::from_fn(7, 5, |u, v| (u * 30 + v) as f32);
        img.save(&path).unwrap();
        assert_eq!(GreyImage::load(&path).unwrap(), img);
        let bad = dir.path().join("corrupt.png");
        std::fs::write(&bad, b"\x89PNG\r\n\x1a\nthis is not a png").unwrap();
        let err = GreyImage::load(&bad).unwrap_err().to_string();
        assert!(err.contains("corrupt.png"), "{err}");
        let missing = dir.path().join("missing.pgm");
        let err = GreyImage::load(&missing).unwrap_err().to_string();
        assert!(err.contains("missing.pgm"), "{err}");
    }
}
