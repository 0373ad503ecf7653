//! Frames with the tracked and desired features drawn on them, and the animated GIF of a run's
//! tracked view.

use super::*;

/// Colour of a tracked feature.
pub const TRACKED: image::Rgb<u8> = image::Rgb([0, 200, 0]);
/// Colour of a lost feature.
pub const LOST: image::Rgb<u8> = image::Rgb([230, 0, 0]);
/// Colour of a desired feature.
pub const DESIRED: image::Rgb<u8> = image::Rgb([40, 90, 255]);
/// Half-size of a feature's cross and box marks (px).
pub const MARK_HALF: i64 = 8;
/// Radius of a desired feature's circle (px).
pub const DESIRED_RADIUS: f64 = 10.0;
/// A grey camera frame in colour with the tracked features as crosses in boxes (green, red if
/// lost) and the desired features as blue circles. `tracked` is `(u, v, ok)`; `ok = false`
/// means the tracker lost the feature. Marks partly outside the frame are clipped.
pub fn overlay(
    frame: &GreyImage,
    tracked: &[(f64, f64, bool)],
    desired: &[Vector2<f64>],
) -> image::RgbImage {
    let g = frame.to_gray();
    let mut img = image::RgbImage::from_fn(g.width(), g.height(), |x, y| {
        let p = g.get_pixel(x, y).0[0];
        image::Rgb([p, p, p])
    });
    for d in desired {
        circle(&mut img, d.x, d.y, DESIRED_RADIUS, DESIRED);
    }
    for &(u, v, ok) in tracked {
        let col = if ok { TRACKED } else { LOST };
        if !(u.is_finite() && v.is_finite()) {
            continue;
        }
        let (cu, cv) = (u.round() as i64, v.round() as i64);
        let h = MARK_HALF;
        for d in -h..=h {
            put(&mut img, cu + d, cv, col);
            put(&mut img, cu, cv + d, col);
            put(&mut img, cu + d, cv - h, col);
            put(&mut img, cu + d, cv + h, col);
            put(&mut img, cu - h, cv + d, col);
            put(&mut img, cu + h, cv + d, col);
        }
    }
    img
}
fn put(img: &mut image::RgbImage, u: i64, v: i64, col: image::Rgb<u8>) {
    if u >= 0 && v >= 0 && (u as u32) < img.width() && (v as u32) < img.height() {
        img.put_pixel(u as u32, v as u32, col);
    }
}
/// A one-pixel circle outline, sampled finely enough that it has no gaps.
fn circle(img: &mut image::RgbImage, cu: f64, cv: f64, radius: f64, col: image::Rgb<u8>) {
    if !(cu.is_finite() && cv.is_finite()) {
        return;
    }
    let n = (8.0 * radius).ceil().max(8.0) as usize;
    for k in 0..n {
        let a = std::f64::consts::TAU * k as f64 / n as f64;
        let (u, v) = (cu + radius * a.cos(), cv + radius * a.sin());
        put(img, u.round() as i64, v.round() as i64, col);
    }
}
/// Largest frame an [`Animation`] stores (px); frames are scaled down to fit.
pub const ANIMATION_SIZE: (u32, u32) = (320, 240);
/// Most frames an [`Animation`] holds (at 320x240 RGB, about 69 MB).
pub const ANIMATION_MAX_FRAMES: usize = 300;
/// Overlaid frames of a run collected into an animated GIF. Keeps every `every`-th pushed frame,
/// scaled down to fit [`ANIMATION_SIZE`]; when [`ANIMATION_MAX_FRAMES`] are held it drops every
/// other one and doubles `every`, so memory stays bounded and the GIF still covers the whole run.
#[derive(Debug, Clone)]
pub struct Animation {
    every: usize,
    pushed: usize,
    delay_ms: u32,
    frames: Vec<image::RgbImage>,
}
impl Animation {
    /// Keeps every `every`-th frame (0 counts as 1); plays at 100 ms per kept frame.
    pub fn new(every: usize) -> Animation {
        Animation {
            every: every.max(1),
            pushed: 0,
            delay_ms: 100,
            frames: Vec::new(),
        }
    }

    /// Sets the playback time per kept frame (ms, at least 10: GIF counts hundredths).
    pub fn with_delay_ms(mut self, ms: u32) -> Animation {
        self.delay_ms = ms.max(10);
        self
    }

    /// Offers a frame; only every `every`-th is kept.
    pub fn push(&mut self, frame: &image::RgbImage) {
        let keep = self.pushed.is_multiple_of(self.every);
        self.pushed += 1;
        if !keep {
            return;
        }
        if self.frames.len() >= ANIMATION_MAX_FRAMES {
            let mut i = 0;
            self.frames.retain(|_| {
                i += 1;
                i % 2 == 1
            });
            self.every *= 2;
            if !(self.pushed - 1).is_multiple_of(self.every) {
                return;
            }
        }
        let (w, h) = (frame.width().max(1), frame.height().max(1));
        let s = (f64::from(ANIMATION_SIZE.0) / f64::from(w))
            .min(f64::from(ANIMATION_SIZE.1) / f64::from(h))
            .min(1.0);
        let (nw, nh) = (
            ((f64::from(w) * s).round() as u32).max(1),
            ((f64::from(h) * s).round() as u32).max(1),
        );
        let small = if (nw, nh) == (frame.width(), frame.height()) {
            frame.clone()
        } else {
            image::imageops::resize(frame, nw, nh, image::imageops::FilterType::Triangle)
        };
        self.frames.push(small);
    }

    /// Frames held.
    pub fn len(&self) -> usize {
        self.frames.len()
    }

    /// No frames held.
    pub fn is_empty(&self) -> bool {
        self.frames.is_empty()
    }

    /// Writes the animated GIF (looping). Errors name the file.
    pub fn write(&self, path: &Path) -> anyhow::Result<()> {
        use image::codecs::gif::{GifEncoder, Repeat};
        anyhow::ensure!(
            !self.frames.is_empty(),
            "no frames to write to {}",
            path.display()
        );
        let file = std::fs::File::create(path)
            .with_context(|| format!("cannot create {}", path.display()))?;
        // Speed 10 of 1..30: NeuQuant quantisation at speed 1 takes seconds per frame.
        let mut enc = GifEncoder::new_with_speed(std::io::BufWriter::new(file), 10);
        enc.set_repeat(Repeat::Infinite)
            .with_context(|| format!("cannot write {}", path.display()))?;
        let delay = image::Delay::from_numer_denom_ms(self.delay_ms, 1);
        for f in &self.frames {
            let rgba = image::DynamicImage::ImageRgb8(f.clone()).into_rgba8();
            enc.encode_frame(image::Frame::from_parts(rgba, 0, 0, delay))
                .with_context(|| format!("cannot write {}", path.display()))?;
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn animation_memory_is_bounded_and_covers_the_run() {
        let mut a = Animation::new(1);
        let f = image::RgbImage::new(8, 6);
        for _ in 0..(4 * ANIMATION_MAX_FRAMES) {
            a.push(&f);
        }
        assert!(a.len() <= ANIMATION_MAX_FRAMES && a.len() >= ANIMATION_MAX_FRAMES / 2);
        // Small frames are not scaled up.
        assert_eq!(a.frames[0].dimensions(), (8, 6));
    }
}
