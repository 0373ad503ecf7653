//! A stalled camera, on purpose: a source that delivers no frame during a time window, as a
//! camera whose driver hangs or a USB link that drops out, to rehearse the loop's stale-frame
//! stop (`vservo servo run --stall T[+D]`) with any camera. The window is on the loop's clock,
//! as [`super::cover`]'s.

use super::cover::CoverWindow;
use super::{CameraError, CameraSource, Frame};
use std::time::{Duration, Instant};

/// `inner`, silent during `window`.
pub struct Stalled {
    inner: Box<dyn CameraSource>,
    window: CoverWindow,
    epoch: Instant,
}

impl Stalled {
    /// Holds back `inner`'s frames exposed during `window`, counted from `epoch` (the loop's
    /// clock: [`crate::servo::live::LiveBackend::epoch`]); the first frame after the window is
    /// a fresh one.
    pub fn new(inner: Box<dyn CameraSource>, window: CoverWindow, epoch: Instant) -> Stalled {
        Stalled {
            inner,
            window,
            epoch,
        }
    }
}

impl CameraSource for Stalled {
    fn name(&self) -> String {
        format!(
            "{} (stalled from {} s)",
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
        loop {
            let f = self.inner.grab()?;
            if !self.window.holds(self.epoch, f.captured) {
                return Ok(f);
            }
            let w = self.window;
            // Nothing comes out until the window ends (for ever, for an open window).
            let end = w.from_s + w.for_s;
            while self.epoch.elapsed().as_secs_f64() < end {
                std::thread::sleep(Duration::from_millis(20));
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::camera::ReplayCamera;

    #[test]
    fn no_frame_comes_out_during_the_window() {
        let dir = tempfile::tempdir().unwrap();
        let img = crate::vision::synth::value_noise(32, 24, 1);
        for i in 0..4 {
            img.save(&dir.path().join(format!("f{i}.png"))).unwrap();
        }
        let replay = ReplayCamera::open(dir.path().to_str().unwrap(), 50.0, true).unwrap();
        let epoch = Instant::now();
        let window = CoverWindow {
            from_s: 0.05,
            for_s: 0.3,
        };
        let mut cam = Stalled::new(Box::new(replay), window, epoch);
        let mut times = Vec::new();
        while times.len() < 6 {
            let f = cam.grab().unwrap();
            times.push(f.captured.saturating_duration_since(epoch).as_secs_f64());
        }
        assert!(
            times.iter().all(|t| *t < 0.05 || *t >= 0.35),
            "frames at {times:?}"
        );
        assert!(times.iter().any(|t| *t >= 0.35), "{times:?}");
        // The gap: no two frames 0.3 s apart or more but the one across the window.
        let gaps = times.windows(2).filter(|w| w[1] - w[0] > 0.25).count();
        assert_eq!(gaps, 1, "{times:?}");
    }
}
