//! A covered lens, on purpose: a source whose frames go black for a time window, to rehearse
//! the loop's lost-features stop on the bench (`vservo servo run --occlude T[+D]`) with any
//! camera. A covered frame is the sensor's dark level and its noise, and nothing of the scene:
//! even 2 % of the scene left in would be tracked (zero-mean NCC does not see contrast).
//!
//! The window is on the loop's clock (seconds from the backend's epoch, the clock of the
//! report's `lost_at_s` and `t_end`), not from the first frame: the first frame is grabbed
//! before the start-up acquisition, whose length depends on the machine.

use super::{CameraError, CameraSource, Frame};
use rand::{Rng, SeedableRng};
use std::time::Instant;

/// When the lens is covered, in seconds on the loop's clock.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CoverWindow {
    /// Start (s after the epoch).
    pub from_s: f64,
    /// Length (s); infinite: covered until the end.
    pub for_s: f64,
}

impl std::str::FromStr for CoverWindow {
    type Err = String;
    /// `T` (covered from T s on) or `T+D` (for D s).
    fn from_str(s: &str) -> Result<Self, String> {
        let bad = || format!("`{s}`: expected T or T+D in seconds, e.g. 2 or 2+0.5");
        let (t, d) = match s.split_once('+') {
            Some((t, d)) => (t, Some(d)),
            None => (s, None),
        };
        let t: f64 = t.trim().parse().map_err(|_| bad())?;
        let d: f64 = match d {
            Some(d) => d.trim().parse().map_err(|_| bad())?,
            None => f64::INFINITY,
        };
        if !(t.is_finite() && t >= 0.0 && d > 0.0) {
            return Err(bad());
        }
        Ok(CoverWindow {
            from_s: t,
            for_s: d,
        })
    }
}

impl CoverWindow {
    /// Whether a frame captured at `captured` falls in the window counted from `epoch`.
    pub fn holds(&self, epoch: Instant, captured: Instant) -> bool {
        let t = captured.saturating_duration_since(epoch).as_secs_f64();
        t >= self.from_s && t - self.from_s < self.for_s
    }
}

/// `inner` with its frames covered during `window`.
pub struct Covered {
    inner: Box<dyn CameraSource>,
    window: CoverWindow,
    epoch: Instant,
    rng: rand_chacha::ChaCha8Rng,
}

impl Covered {
    /// Covers `inner`'s frames exposed during `window`, counted from `epoch` (the loop's
    /// clock: [`crate::servo::live::LiveBackend::epoch`]).
    pub fn new(inner: Box<dyn CameraSource>, window: CoverWindow, epoch: Instant) -> Covered {
        Covered {
            inner,
            window,
            epoch,
            rng: rand_chacha::ChaCha8Rng::seed_from_u64(7),
        }
    }
}

impl CameraSource for Covered {
    fn name(&self) -> String {
        format!(
            "{} (covered from {} s)",
            self.inner.name(),
            self.window.from_s
        )
    }
    fn size(&self) -> (u32, u32) {
        self.inner.size()
    }
    fn rate_hz(&self) -> f64 {
        self.inner.rate_hz()
    }
    fn grab(&mut self) -> Result<Frame, CameraError> {
        let mut f = self.inner.grab()?;
        if self.window.holds(self.epoch, f.captured) {
            for p in f.image.data_mut() {
                *p = 0.02 + 0.01 * self.rng.random::<f32>();
            }
        }
        Ok(f)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::camera::ReplayCamera;

    #[test]
    fn windows_parse_and_bad_ones_say_what_is_expected() {
        let w: CoverWindow = "2+0.5".parse().unwrap();
        assert_eq!((w.from_s, w.for_s), (2.0, 0.5));
        let w: CoverWindow = "3".parse().unwrap();
        assert!(w.for_s.is_infinite());
        for bad in ["", "x", "-1", "2+0", "2+x", "nan"] {
            let e = bad.parse::<CoverWindow>().unwrap_err();
            assert!(e.contains("expected T or T+D"), "{bad}: {e}");
        }
    }

    #[test]
    fn frames_in_the_window_are_dark_and_the_others_untouched() {
        let dir = tempfile::tempdir().unwrap();
        let img = crate::vision::synth::value_noise(64, 48, 1);
        for i in 0..6 {
            img.save(&dir.path().join(format!("f{i}.png"))).unwrap();
        }
        let replay = ReplayCamera::open(dir.path().to_str().unwrap(), 20.0, false).unwrap();
        // 20 Hz: frames at 0, 0.05, 0.10, ... after the epoch (the first is due when grabbed);
        // covered from 0.075 s for 0.1 s: frames 2 and 3.
        let mut cam = Covered::new(
            Box::new(replay),
            CoverWindow {
                from_s: 0.075,
                for_s: 0.1,
            },
            Instant::now(),
        );
        let means: Vec<f32> = (0..6).map(|_| cam.grab().unwrap().image.mean()).collect();
        let m0 = img.mean();
        for (i, m) in means.iter().enumerate() {
            if i == 2 || i == 3 {
                assert!(*m < 0.05 * m0, "frame {i}: mean {m}");
            } else {
                assert!((m - m0).abs() < 0.01, "frame {i}: mean {m} vs {m0}");
            }
        }
    }
}
